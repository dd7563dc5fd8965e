//! Code generation: the `ControlAffine` impl, or `compile_error!`s plus a stub impl so
//! that one mistake does not cascade into many.

use needle_dsl::resolve::{self, Func, Model, Node, Op};
use needle_dsl::syntax as parse;
use proc_macro2::{Literal, Span, TokenStream};
use quote::{ToTokens, format_ident, quote};
use syn::{DeriveInput, Ident};

/// Entry point of the derive.
pub fn derive(input: &DeriveInput) -> TokenStream {
    let mut errors = Vec::new();
    let syntax = parse::parse(input, "ControlAffine", &mut errors);
    let root = crate_root(syntax.crate_path.as_ref());
    let model = resolve::resolve(&syntax, &input.ident, &mut errors);
    if let (true, Some(model)) = (errors.is_empty(), &model) {
        return expand(input, model, &root);
    }
    let compile_errors = errors.iter().map(syn::Error::to_compile_error);
    let stub = syntax_stub(input, &syntax, &root);
    quote! {
        #(#compile_errors)*
        #stub
    }
}

/// The path of needle-core as seen from the crate being compiled.
pub fn crate_root(explicit: Option<&syn::Path>) -> TokenStream {
    use proc_macro_crate::{FoundCrate, crate_name};
    if let Some(path) = explicit {
        return quote!(#path);
    }
    match crate_name("needle") {
        Ok(FoundCrate::Itself) => return quote!(::needle::core),
        Ok(FoundCrate::Name(name)) => {
            let name = Ident::new(&name, Span::call_site());
            return quote!(::#name::core);
        }
        Err(_) => {}
    }
    match crate_name("needle-core") {
        Ok(FoundCrate::Itself) => quote!(::needle_core),
        Ok(FoundCrate::Name(name)) => {
            let name = Ident::new(&name, Span::call_site());
            quote!(::#name)
        }
        Err(_) => quote!(::needle::core),
    }
}

/// A stub impl emitted next to errors, when the dimensions are known, so that the
/// rest of the user's crate still type-checks against the trait.
fn syntax_stub(
    input: &DeriveInput,
    syntax: &parse::ModelSyntax,
    root: &TokenStream,
) -> TokenStream {
    let (Some(states), Some(inputs)) = (syntax.states.first(), syntax.inputs.first()) else {
        return TokenStream::new();
    };
    if states.names.is_empty() || inputs.names.is_empty() {
        return TokenStream::new();
    }
    let nx = states.names.len();
    let nu = inputs.names.len();
    let state_names = states.names.iter().map(|s| s.to_string());
    let input_names = inputs.names.iter().map(|s| s.to_string());
    let name = &input.ident;
    let (impl_generics, ty_generics, where_clause) = input.generics.split_for_impl();
    quote! {
        #[automatically_derived]
        impl #impl_generics #root::ControlAffine<#nx, #nu> for #name #ty_generics #where_clause {
            const STATE_NAMES: [&'static str; #nx] = [#(#state_names),*];
            const INPUT_NAMES: [&'static str; #nu] = [#(#input_names),*];
            fn drift<S: #root::Scalar>(&self, _: &#root::__private::SVector<S, #nx>)
                -> #root::__private::SVector<S, #nx> {
                ::core::unimplemented!()
            }
            fn fields<S: #root::Scalar>(&self, _: &#root::__private::SVector<S, #nx>)
                -> #root::__private::SMatrix<S, #nx, #nu> {
                ::core::unimplemented!()
            }
        }
    }
}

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

fn expand(input: &DeriveInput, model: &Model, root: &TokenStream) -> TokenStream {
    let nx = model.states.len();
    let nu = model.inputs.len();
    let scalar = Ident::new("NeedleScalar", Span::mixed_site());
    let state_arg = Ident::new("needle_state", Span::mixed_site());
    let emitter = Emitter::new(root, &scalar, &model.states, &model.defines);
    let body = |roots: &[&Node]| emitter.bindings(&state_arg, &model.defines, roots);
    let zero = quote!(#root::__private::constant::<#scalar>(0.0));
    let component = |slot: &Option<Node>| -> TokenStream {
        match slot {
            Some(node) => emitter.to_scalar(emitter.emit(node)),
            None => zero.clone(),
        }
    };

    let drift_roots: Vec<&Node> = model.drift.iter().flatten().collect();
    let (drift_lets, drift_uses_state) = body(&drift_roots);
    let drift_components: Vec<TokenStream> = model.drift.iter().map(component).collect();
    let field_roots: Vec<&Node> = model.fields.iter().flatten().flatten().collect();
    let (field_lets, field_uses_state) = body(&field_roots);
    let field_columns: Vec<TokenStream> = model
        .fields
        .iter()
        .map(|column| {
            let entries = column.iter().map(component);
            quote!([#(#entries),*])
        })
        .collect();

    let unused = format_ident!("_needle_state", span = Span::mixed_site());
    let drift_arg = if drift_uses_state {
        &state_arg
    } else {
        &unused
    };
    let field_arg = if field_uses_state {
        &state_arg
    } else {
        &unused
    };
    let dynamics = fused_dynamics(model, root, &emitter, &drift_components, &state_arg);
    let structured = structured_derivatives(model, root, &state_arg);
    let state_names = model.states.iter().map(|s| s.to_string());
    let input_names = model.inputs.iter().map(|s| s.to_string());
    let name = &input.ident;
    let (impl_generics, ty_generics, where_clause) = input.generics.split_for_impl();
    quote! {
        #[automatically_derived]
        impl #impl_generics #root::ControlAffine<#nx, #nu> for #name #ty_generics #where_clause {
            const STATE_NAMES: [&'static str; #nx] = [#(#state_names),*];
            const INPUT_NAMES: [&'static str; #nu] = [#(#input_names),*];

            #structured

            #dynamics

            #[inline]
            fn drift<#scalar: #root::Scalar>(
                &self,
                #drift_arg: &#root::__private::SVector<#scalar, #nx>,
            ) -> #root::__private::SVector<#scalar, #nx> {
                #drift_lets
                #root::__private::SVector::<#scalar, #nx>::from([#(#drift_components),*])
            }

            #[inline]
            fn fields<#scalar: #root::Scalar>(
                &self,
                #field_arg: &#root::__private::SVector<#scalar, #nx>,
            ) -> #root::__private::SMatrix<#scalar, #nx, #nu> {
                #field_lets
                #root::__private::SMatrix::<#scalar, #nx, #nu>::from([#(#field_columns),*])
            }
        }
    }
}

/// `dynamics` as one straight-line body from the drift's components (as `drift` emits
/// them) and the fields' entries: the two share
/// their bindings (so a sin or cos that both use is computed once), and f = g + h·u adds
/// only the fields' entries that exist, input by input as the default `dynamics` sums
/// (the same values, except that a structural zero adds no ±0 and no 0·u).
fn fused_dynamics(
    model: &Model,
    root: &TokenStream,
    emitter: &Emitter<'_>,
    drift: &[TokenStream],
    state_arg: &Ident,
) -> TokenStream {
    let scalar = emitter.scalar;
    let nx = model.states.len();
    let nu = model.inputs.len();
    let input_arg = Ident::new("needle_input", Span::mixed_site());
    let rate = Ident::new("needle_rate", Span::mixed_site());
    let roots: Vec<&Node> = model
        .drift
        .iter()
        .flatten()
        .chain(model.fields.iter().flatten().flatten())
        .collect();
    let (lets, uses_state) = emitter.bindings(state_arg, &model.defines, &roots);
    let mut additions = TokenStream::new();
    for (i, column) in model.fields.iter().enumerate() {
        for (k, slot) in column.iter().enumerate() {
            if let Some(node) = slot {
                let entry = emitter.to_scalar(emitter.emit(node));
                additions.extend(quote!(#rate[#k] += #entry * #input_arg[#i];));
            }
        }
    }
    let unused = format_ident!("_needle_state", span = Span::mixed_site());
    let state_arg = if uses_state { state_arg } else { &unused };
    let input_used = model.fields.iter().flatten().any(Option::is_some);
    let unused_input = format_ident!("_needle_input", span = Span::mixed_site());
    let input_param = if input_used {
        &input_arg
    } else {
        &unused_input
    };
    quote! {
        #[inline]
        fn dynamics<#scalar: #root::Scalar>(
            &self,
            #state_arg: &#root::__private::SVector<#scalar, #nx>,
            #input_param: &#root::__private::SVector<#scalar, #nu>,
        ) -> #root::__private::SVector<#scalar, #nx> {
            #lets
            #[allow(unused_mut)]
            let mut #rate = #root::__private::SVector::<#scalar, #nx>::from([#(#drift),*]);
            #additions
            #rate
        }
    }
}

/// Straight-line sums of f = g + h·v from stored values: for each target (its place,
/// and its terms (F, index into `values`), F₀ = g, F₁₊ᵢ = hᵢ) the drift's value or zero,
/// then + vᵢ·value field by field — the order in which the solvers' term lists sum.
fn sums_with_control(
    targets: &[(TokenStream, Vec<(usize, usize)>)],
    values: &Ident,
    v: &Ident,
) -> TokenStream {
    let mut starts = Vec::new();
    let mut fields = Vec::new();
    for (place, terms) in targets {
        match terms.iter().find(|&&(f, _)| f == 0) {
            Some(&(_, e)) => starts.push(quote!(#place = #values[#e];)),
            None => starts.push(quote!(#place = 0.0;)),
        }
        for &(f, e) in terms.iter().filter(|&&(f, _)| f > 0) {
            fields.push((f, place, e));
        }
    }
    // Field by field, targets in order within one (a stable sort).
    fields.sort_by_key(|&(f, _, _)| f);
    let fields = fields.iter().map(|&(f, place, e)| {
        let input = f - 1;
        quote!(#place += #values[#e] * #v[#input];)
    });
    quote!(#(#starts)* #(#fields)*)
}

/// Up to this many states the macro emits `structured_dynamics_jacobian` (dense Dₓf in
/// straight-line code): needle-core's `SMALL_MODEL_STATES`, up to which the solvers
/// keep Dₓf₁ dense.
const DENSE_JACOBIAN_UP_TO_STATES: usize = 6;

/// The most states for which the macro emits the structured derivatives (beyond, the
/// generated code would grow with NX² entries and pairs; the dense defaults apply).
const MAX_STRUCTURED_STATES: usize = 128;

/// `derivatives_at` and `pair_second_derivatives_at`, from the structure of the
/// expressions: the Jacobians in one forward pass with one dual direction
/// per colour of a column colouring (states that never meet in one entry share a
/// direction) and only the structurally nonzero entries read out, and each pair's
/// second derivatives from only the entries whose expressions can have them. Empty for
/// models with more than 128 states (the defaults, dense, then apply).
fn structured_derivatives(model: &Model, root: &TokenStream, state_arg: &Ident) -> TokenStream {
    use needle_dsl::structure::{Structure, define_structures, structure};
    let nx = model.states.len();
    let nu = model.inputs.len();
    if nx > MAX_STRUCTURED_STATES {
        return TokenStream::new();
    }
    let defines = define_structures(&model.defines);
    let of = |slot: &Option<Node>| -> Structure {
        slot.as_ref()
            .map_or_else(Structure::default, |n| structure(n, &defines))
    };
    // Entry (f, c): F₀ = g, F₁₊ᵢ = hᵢ.
    let mut entries: Vec<Vec<(Structure, Option<&Node>)>> = vec![
        model
            .drift
            .iter()
            .map(|slot| (of(slot), slot.as_ref()))
            .collect(),
    ];
    for column in &model.fields {
        entries.push(
            column
                .iter()
                .map(|slot| (of(slot), slot.as_ref()))
                .collect(),
        );
    }
    // Greedy column colouring: a state gets the first colour none of the states it
    // shares an entry with has.
    let all: Vec<&Structure> = entries.iter().flatten().map(|(s, _)| s).collect();
    let colors = needle_dsl::structure::column_colors(nx, &all);
    let color_count = colors.iter().flatten().map(|c| c + 1).max().unwrap_or(0);
    let color_tokens: Vec<TokenStream> = colors
        .iter()
        .map(|c| match c {
            Some(c) => quote!(::core::option::Option::Some(#c)),
            None => quote!(::core::option::Option::None),
        })
        .collect();
    let mut nonzeros = Vec::new();
    let mut jacobian_entries = Vec::new();
    for (f, column) in entries.iter().enumerate() {
        for (row, (s, _)) in column.iter().enumerate() {
            for &k in &s.states {
                let color = colors[k].unwrap_or(0);
                nonzeros.push(quote!((#f, #row, #k, #color)));
                jacobian_entries.push(quote!((#f, #row, #k)));
            }
        }
    }
    let nonzero_count = nonzeros.len();
    let nc = color_count.max(1);
    let families = 1 + nu;

    // The pairs any entry can have, and per pair the entries that can.
    /// Per pair (i ≤ j), the entries (F, row, expression) that can have ∂²/∂xᵢ∂xⱼ.
    type EntriesByPair<'a> =
        std::collections::BTreeMap<(usize, usize), Vec<(usize, usize, &'a Node)>>;
    let mut pairs = EntriesByPair::new();
    for (f, column) in entries.iter().enumerate() {
        for (c, (s, node)) in column.iter().enumerate() {
            if let Some(node) = node {
                for &pair in &s.pairs {
                    pairs.entry(pair).or_default().push((f, c, node));
                }
            }
        }
    }
    let second_derivative_entries = pairs.iter().flat_map(|(&(i, j), listed)| {
        listed
            .iter()
            .map(move |&(f, c, _)| quote!((#i, #j, #f, #c)))
    });
    let hyper = Ident::new("NeedleHyper", Span::mixed_site());
    let emitter = Emitter::new(root, &hyper, &model.states, &model.defines);
    let x = Ident::new("needle_x", Span::mixed_site());
    let out = Ident::new("needle_out", Span::mixed_site());
    let base = Ident::new("needle_base", Span::mixed_site());
    let arms = pairs.iter().map(|(&(i, j), listed)| {
        let roots: Vec<&Node> = listed.iter().map(|(_, _, n)| *n).collect();
        let (lets, _) = emitter.bindings(state_arg, &model.defines, &roots);
        let writes = listed.iter().map(|&(f, c, node)| {
            let value = emitter.to_scalar(emitter.emit(node));
            let offset = f * nx + c;
            quote!(#out[#base + #offset] = (#value).eps1eps2;)
        });
        quote! {
            (#i, #j) => {
                let #state_arg = #root::__private::seeded_pair(#x, #i, #j);
                #lets
                #(#writes)*
            }
        }
    });
    // The Jacobian pass as straight-line code: each entry of g and h once over the
    // colouring's dual numbers, its value and its listed derivatives read out directly
    // (the same arithmetic as `drift` and `fields` over those numbers).
    let dual = Ident::new("NeedleDual", Span::mixed_site());
    let dual_emitter = Emitter::new(root, &dual, &model.states, &model.defines);
    let drift_out = Ident::new("needle_drift", Span::mixed_site());
    let fields_out = Ident::new("needle_fields", Span::mixed_site());
    let value = Ident::new("needle_value", Span::mixed_site());
    let all_roots: Vec<&Node> = entries.iter().flatten().filter_map(|(_, n)| *n).collect();
    let (dual_lets, _) = dual_emitter.bindings(state_arg, &model.defines, &all_roots);
    let mut jacobian_index = 0usize;
    let mut jacobian_writes = Vec::new();
    for (f, column) in entries.iter().enumerate() {
        for (row, (s, node)) in column.iter().enumerate() {
            let Some(node) = node else { continue };
            let target = if f == 0 {
                quote!(#drift_out[#row])
            } else {
                let input = f - 1;
                quote!(#fields_out[(#row, #input)])
            };
            let code = dual_emitter.emit(node);
            if code.constant {
                let tokens = code.tokens;
                jacobian_writes.push(quote!(#target = #tokens;));
                continue;
            }
            let tokens = code.tokens;
            let parts = s.states.iter().map(|&k| {
                let color = colors[k].unwrap_or(0);
                let e = jacobian_index;
                jacobian_index += 1;
                quote!(#out[#e] = #root::__private::dual_part(&#value, #color);)
            });
            let parts: Vec<TokenStream> = parts.collect();
            jacobian_writes.push(quote! {
                let #value: #dual = #tokens;
                #target = #value.re;
                #(#parts)*
            });
        }
    }
    // Dₓf = Dₓg + Σᵢ vᵢ·Dₓhᵢ and ρᵀDₓF from the entries just listed (index = position in
    // `jacobian_entries`) as straight-line code: Dₓf densely for small models, otherwise
    // on its possible entries column by column (the solvers' order); each entry the
    // drift's value (or zero), then + vᵢ·value field by field, as their term lists sum.
    let jacobian_sums = {
        let v = Ident::new("needle_v", Span::mixed_site());
        let a = Ident::new("needle_a", Span::mixed_site());
        let rho = Ident::new("needle_rho", Span::mixed_site());
        let function = Ident::new("needle_function", Span::mixed_site());
        let mut index = 0usize;
        let mut rho_arms = Vec::new();
        // (column, row) → the terms (F, entry) of Dₓf there.
        let mut by_position =
            std::collections::BTreeMap::<(usize, usize), Vec<(usize, usize)>>::new();
        for (f, column) in entries.iter().enumerate() {
            let mut rho_terms = Vec::new();
            for (row, (s, _)) in column.iter().enumerate() {
                for &k in &s.states {
                    let e = index;
                    index += 1;
                    rho_terms.push(quote!(#a[#k] += #out[#e] * #rho[#row];));
                    by_position.entry((k, row)).or_default().push((f, e));
                }
            }
            rho_arms.push(quote!(#f => { #(#rho_terms)* }));
        }
        let values = Ident::new("needle_values", Span::mixed_site());
        let listed: Vec<_> = by_position
            .values()
            .enumerate()
            .map(|(position, terms)| (quote!(#values[#position]), terms.clone()))
            .collect();
        let listed_sums = sums_with_control(&listed, &out, &v);
        let dense: Vec<_> = by_position
            .iter()
            .map(|(&(k, row), terms)| (quote!(#a[(#row, #k)]), terms.clone()))
            .collect();
        let dense_sums = sums_with_control(&dense, &out, &v);
        let position_count = by_position.len();
        let dense = if nx <= DENSE_JACOBIAN_UP_TO_STATES {
            quote! {
                #[inline(always)]
                #[allow(unused_variables, unused_mut)]
                fn structured_dynamics_jacobian(
                    &self,
                    #out: &[f64],
                    #v: &#root::__private::SVector<f64, #nu>,
                ) -> ::core::option::Option<#root::__private::SMatrix<f64, #nx, #nx>> {
                    let #out = &#out[..#index];
                    let mut #a = #root::__private::SMatrix::<f64, #nx, #nx>::zeros();
                    #dense_sums
                    ::core::option::Option::Some(#a)
                }
            }
        } else {
            TokenStream::new()
        };
        quote! {
            #dense

            #[inline(always)]
            #[allow(unused_variables)]
            fn structured_dynamics_entries(
                &self,
                #out: &[f64],
                #v: &#root::__private::SVector<f64, #nu>,
                #values: &mut [f64],
            ) -> bool {
                let #out = &#out[..#index];
                let #values = &mut #values[..#position_count];
                #listed_sums
                true
            }

            #[inline(always)]
            #[allow(unused_variables, unused_mut)]
            fn structured_rho_jacobian(
                &self,
                #out: &[f64],
                #function: usize,
                #rho: &#root::__private::SVector<f64, #nx>,
            ) -> ::core::option::Option<#root::__private::SVector<f64, #nx>> {
                let #out = &#out[..#index];
                let mut #a = #root::__private::SVector::<f64, #nx>::zeros();
                match #function {
                    #(#rho_arms)*
                    _ => {}
                }
                ::core::option::Option::Some(#a)
            }
        }
    };
    // The pairs' rows with the control and their contraction with ρ, straight-line:
    // rows pair by pair, c ascending; each the drift's value (or zero), then + vᵢ·value
    // field by field, as the solvers' term lists sum them.
    let second_rows = {
        let v = Ident::new("needle_v", Span::mixed_site());
        let rows = Ident::new("needle_rows", Span::mixed_site());
        let rho = Ident::new("needle_rho", Span::mixed_site());
        let visit = Ident::new("needle_visit", Span::mixed_site());
        let sum = Ident::new("needle_sum", Span::mixed_site());
        let mut e = 0usize;
        let mut row = 0usize;
        let (mut row_terms, mut contractions) = (Vec::new(), Vec::new());
        for (&(i, j), listed) in &pairs {
            let mut by_row = std::collections::BTreeMap::<usize, Vec<(usize, usize)>>::new();
            for &(f, c, _) in listed {
                by_row.entry(c).or_default().push((f, e));
                e += 1;
            }
            let mut terms = Vec::new();
            for (c, sources) in by_row {
                row_terms.push((quote!(#rows[#row]), sources));
                terms.push(quote!(#sum += #rho[#c] * #rows[#row];));
                row += 1;
            }
            contractions.push(quote! {
                let mut #sum = 0.0;
                #(#terms)*
                #visit(#i, #j, #sum);
            });
        }
        let row_sums = sums_with_control(&row_terms, &out, &v);
        let (second_len, row_count) = (e, row);
        quote! {
            #[inline(always)]
            #[allow(unused_variables)]
            fn structured_second_rows(
                &self,
                #out: &[f64],
                #v: &#root::__private::SVector<f64, #nu>,
                #rows: &mut [f64],
            ) -> bool {
                let #out = &#out[..#second_len];
                let #rows = &mut #rows[..#row_count];
                #row_sums
                true
            }

            #[inline(always)]
            #[allow(unused_variables, unused_mut)]
            fn structured_weighted_pairs(
                &self,
                #rows: &[f64],
                #rho: &#root::__private::SVector<f64, #nx>,
                mut #visit: impl FnMut(usize, usize, f64),
            ) -> bool {
                let #rows = &#rows[..#row_count];
                #(#contractions)*
                true
            }
        }
    };
    // The same pairs and entries, written compactly in the order of
    // `second_derivative_entries`.
    let mut index = 0usize;
    let blocks: Vec<TokenStream> = pairs
        .iter()
        .map(|(&(i, j), listed)| {
            let roots: Vec<&Node> = listed.iter().map(|(_, _, n)| *n).collect();
            // Only the states the pair's entries read, each seeded on its own (ε₁ on
            // xᵢ, ε₂ on xⱼ, as `seeded_pair` seeds them).
            let (lets, _) = emitter.bindings_with(&model.defines, &roots, |k| {
                let e1 = if k == i { 1.0f64 } else { 0.0 };
                let e2 = if k == j { 1.0f64 } else { 0.0 };
                quote!(#root::__private::HyperDual64::new(#x[#k], #e1, #e2, 0.0))
            });
            let writes: Vec<TokenStream> = listed
                .iter()
                .map(|&(_, _, node)| {
                    let value = emitter.to_scalar(emitter.emit(node));
                    let e = index;
                    index += 1;
                    quote!(#out[#e] = (#value).eps1eps2;)
                })
                .collect();
            quote! {
                {
                    #lets
                    #(#writes)*
                }
            }
        })
        .collect();
    quote! {
        const DERIVATIVE_STRUCTURE: ::core::option::Option<#root::derivatives::DerivativeStructure> =
            ::core::option::Option::Some(#root::derivatives::DerivativeStructure {
                jacobian_entries: &[#(#jacobian_entries),*],
                second_derivative_entries: &[#(#second_derivative_entries),*],
            });

        #jacobian_sums

        #second_rows

        #[inline]
        fn derivatives_at(
            &self,
            #x: &#root::__private::SVector<f64, #nx>,
        ) -> #root::derivatives::PointDerivatives<#nx, #nu> {
            const COLORS: [::core::option::Option<usize>; #nx] = [#(#color_tokens),*];
            const NONZEROS: [(usize, usize, usize, usize); #nonzero_count] = [#(#nonzeros),*];
            #root::__private::point_derivatives_by_colored_ad::<Self, #nx, #nu, #nc>(
                self, #x, &COLORS, &NONZEROS,
            )
        }

        #[inline(always)]
        fn structured_derivatives_at(
            &self,
            #x: &#root::__private::SVector<f64, #nx>,
            #out: &mut [f64],
        ) -> (
            #root::__private::SVector<f64, #nx>,
            #root::__private::SMatrix<f64, #nx, #nu>,
        ) {
            const COLORS: [::core::option::Option<usize>; #nx] = [#(#color_tokens),*];
            #[allow(unused)]
            type #dual = #root::__private::num_dual::DualSVec64<#nc>;
            #[allow(unused_variables)]
            let #state_arg = #root::__private::colored_seed::<#nx, #nc>(#x, &COLORS);
            #dual_lets
            let mut #drift_out = #root::__private::SVector::<f64, #nx>::zeros();
            let mut #fields_out = #root::__private::SMatrix::<f64, #nx, #nu>::zeros();
            #(#jacobian_writes)*
            (#drift_out, #fields_out)
        }

        #[inline(always)]
        #[allow(unused_variables)]
        fn structured_second_derivatives_at(
            &self,
            #x: &#root::__private::SVector<f64, #nx>,
            #out: &mut [f64],
        ) {
            #[allow(unused)]
            type #hyper = #root::__private::HyperDual64;
            #(#blocks)*
        }

        fn pair_second_derivatives_at(
            &self,
            #x: &#root::__private::SVector<f64, #nx>,
            pairs: &[(usize, usize)],
            #out: &mut [f64],
        ) {
            #[allow(unused)]
            type #hyper = #root::__private::HyperDual64;
            for (p, &(i, j)) in pairs.iter().enumerate() {
                let #base = p * #families * #nx;
                #out[#base..#base + #families * #nx].fill(0.0);
                #[allow(unused_variables)]
                match (i, j) {
                    #(#arms)*
                    _ => {}
                }
            }
        }
    }
}
