//! The Rust of resolved expressions: each expression as straight-line code over the
//! model's scalar type (or f64 where it does not depend on the state), with the states
//! and the defines it needs bound once.

use needle_dsl::resolve::{Func, Node, Op};
use proc_macro2::{Literal, Span, TokenStream};
use quote::{ToTokens, quote};
use syn::Ident;

/// Generated Rust for one expression: f64 if it does not depend on the state,
/// otherwise of the model's scalar type.
pub struct Code {
    pub tokens: TokenStream,
    pub constant: bool,
}

/// Emits the Rust of resolved expressions over the generic scalar `scalar`, with the
/// states bound to `state_vars` and the defines to `define_vars`.
pub struct Emitter<'a> {
    pub root: &'a TokenStream,
    pub scalar: &'a Ident,
    pub state_vars: Vec<Ident>,
    pub define_vars: Vec<Ident>,
    pub define_constant: Vec<bool>,
}

impl<'a> Emitter<'a> {
    /// An emitter for expressions over `states` and `defines`, with hygienic names for
    /// their bindings.
    pub fn new(
        root: &'a TokenStream,
        scalar: &'a Ident,
        states: &[Ident],
        defines: &[(Ident, Node)],
    ) -> Self {
        let mut emitter = Emitter {
            root,
            scalar,
            state_vars: states
                .iter()
                .map(|s| Ident::new(&format!("needle_state_{s}"), Span::mixed_site()))
                .collect(),
            define_vars: defines
                .iter()
                .map(|(d, _)| Ident::new(&format!("needle_define_{d}"), Span::mixed_site()))
                .collect(),
            define_constant: Vec::new(),
        };
        for (_, node) in defines {
            let c = emitter.emit(node).constant;
            emitter.define_constant.push(c);
        }
        emitter
    }

    /// The `let`s that bind the states (from `state_arg`) and defines that `roots`
    /// need, and whether they need any state at all.
    pub fn bindings(
        &self,
        state_arg: &Ident,
        defines: &[(Ident, Node)],
        roots: &[&Node],
    ) -> (TokenStream, bool) {
        self.bindings_with(defines, roots, |i| quote!(#state_arg[#i]))
    }

    /// [`bindings`](Self::bindings) with state `i` bound to `state(i)`.
    pub fn bindings_with(
        &self,
        defines: &[(Ident, Node)],
        roots: &[&Node],
        state: impl Fn(usize) -> TokenStream,
    ) -> (TokenStream, bool) {
        let scalar = self.scalar;
        let (states_needed, defines_needed) = needed(self.state_vars.len(), defines, roots);
        let mut lets = TokenStream::new();
        for (i, var) in self.state_vars.iter().enumerate() {
            if states_needed[i] {
                let value = state(i);
                lets.extend(quote!(let #var: #scalar = #value;));
            }
        }
        for (i, var) in self.define_vars.iter().enumerate() {
            if defines_needed[i] {
                let code = self.emit(&defines[i].1);
                let t = code.tokens;
                if code.constant {
                    lets.extend(quote!(let #var: f64 = #t;));
                } else {
                    lets.extend(quote!(let #var: #scalar = #t;));
                }
            }
        }
        (lets, states_needed.iter().any(|b| *b))
    }

    pub fn to_scalar(&self, code: Code) -> TokenStream {
        let (root, s, tokens) = (self.root, self.scalar, code.tokens);
        if code.constant {
            quote!(#root::__private::constant::<#s>(#tokens))
        } else {
            tokens
        }
    }

    pub fn emit(&self, node: &Node) -> Code {
        let root = self.root;
        match node {
            Node::Literal(v) => Code {
                tokens: Literal::f64_suffixed(*v).into_token_stream(),
                constant: true,
            },
            Node::Pi => Code {
                tokens: quote!(::core::f64::consts::PI),
                constant: true,
            },
            Node::Parameter(name) => Code {
                tokens: quote!(self.#name),
                constant: true,
            },
            Node::State(i) => {
                let var = &self.state_vars[*i];
                Code {
                    tokens: quote!(#var),
                    constant: false,
                }
            }
            Node::Define(i) => {
                let var = &self.define_vars[*i];
                Code {
                    tokens: quote!(#var),
                    constant: self.define_constant[*i],
                }
            }
            Node::Neg(a) => {
                let a = self.emit(a);
                let t = a.tokens;
                Code {
                    tokens: quote!((-#t)),
                    constant: a.constant,
                }
            }
            Node::Binary(op, a, b) => self.emit_binary(*op, self.emit(a), self.emit(b)),
            Node::Powi(a, n) => {
                let a = self.emit(a);
                let t = &a.tokens;
                let tokens = if a.constant {
                    quote!(f64::powi(#t, #n))
                } else {
                    quote!(#root::__private::powi(#t, #n))
                };
                Code {
                    tokens,
                    constant: a.constant,
                }
            }
            Node::Call(func, args) => {
                let args: Vec<Code> = args.iter().map(|a| self.emit(a)).collect();
                self.emit_call(*func, args)
            }
        }
    }

    fn emit_binary(&self, op: Op, a: Code, b: Code) -> Code {
        let constant = a.constant && b.constant;
        let tokens = match (a.constant, b.constant) {
            // f64 ∘ f64 and scalar ∘ f64 (num-dual implements ops with its primitive).
            (_, true) | (false, false) => {
                let (ta, tb) = (a.tokens, b.tokens);
                match op {
                    Op::Add => quote!((#ta + #tb)),
                    Op::Sub => quote!((#ta - #tb)),
                    Op::Mul => quote!((#ta * #tb)),
                    Op::Div => quote!((#ta / #tb)),
                }
            }
            // f64 ∘ scalar: commute where possible, otherwise lift the constant.
            (true, false) => {
                let tb = b.tokens.clone();
                match op {
                    Op::Add => {
                        let ta = a.tokens;
                        quote!((#tb + #ta))
                    }
                    Op::Mul => {
                        let ta = a.tokens;
                        quote!((#tb * #ta))
                    }
                    Op::Sub => {
                        let ta = self.to_scalar(a);
                        quote!((#ta - #tb))
                    }
                    Op::Div => {
                        let ta = self.to_scalar(a);
                        quote!((#ta / #tb))
                    }
                }
            }
        };
        Code { tokens, constant }
    }

    fn emit_call(&self, func: Func, mut args: Vec<Code>) -> Code {
        let root = self.root;
        let method = Ident::new(func.method_name(), Span::call_site());
        let constant = args.iter().all(|a| a.constant);
        let tokens = match func {
            Func::Wrap if constant => {
                let ts = args.into_iter().map(|a| a.tokens);
                quote!(#root::cost::wrap_angle(#(#ts),*))
            }
            Func::Wrap => {
                let ts = args.into_iter().map(|a| self.to_scalar(a));
                quote!(#root::cost::wrap(#(#ts),*))
            }
            Func::Powf => {
                let p = args.pop().map(|c| (c.constant, c.tokens));
                let base = args.pop();
                match (base, p) {
                    (Some(base), Some((true, p))) if base.constant => {
                        let bt = base.tokens;
                        quote!(f64::powf(#bt, #p))
                    }
                    (Some(base), Some((true, p))) => {
                        let bt = base.tokens;
                        quote!(#root::__private::powf(#bt, #p))
                    }
                    (Some(base), Some((false, p))) => {
                        let bt = self.to_scalar(base);
                        quote!(#root::__private::powf_dual(#bt, #p))
                    }
                    _ => TokenStream::new(),
                }
            }
            _ if constant => {
                let ts = args.into_iter().map(|a| a.tokens);
                quote!(f64::#method(#(#ts),*))
            }
            _ => {
                let ts = args.into_iter().map(|a| self.to_scalar(a));
                quote!(#root::__private::#method(#(#ts),*))
            }
        };
        Code { tokens, constant }
    }
}

/// Which states and defines one set of expressions needs, transitively, given every
/// define of the derive (`all_defines`) and the number of states.
pub fn needed(
    state_count: usize,
    all_defines: &[(Ident, Node)],
    roots: &[&Node],
) -> (Vec<bool>, Vec<bool>) {
    let mut states = vec![false; state_count];
    let mut defines = vec![false; all_defines.len()];
    let mut stack: Vec<&Node> = roots.to_vec();
    while let Some(node) = stack.pop() {
        node.for_each_reference(&mut |r| match r {
            Node::State(i) => states[*i] = true,
            Node::Define(i) if !defines[*i] => {
                defines[*i] = true;
                stack.push(&all_defines[*i].1);
            }
            _ => {}
        });
    }
    (states, defines)
}
