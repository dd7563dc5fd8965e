//! Validation: resolves every symbol of the DSL, checks the structure of the model and
//! collects all errors (each with the span of the offending token) before reporting.

use crate::syntax::{Assignment, ModelSyntax, NameList};
use std::collections::HashMap;
use syn::spanned::Spanned;
use syn::{BinOp, Expr, Ident, Lit, UnOp};

/// A binary arithmetic operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// `+`
    Add,
    /// `-`
    Sub,
    /// `*`
    Mul,
    /// `/`
    Div,
}

/// A function of the DSL with one or two expression arguments.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Func {
    /// `sin(e)`
    Sin,
    /// `cos(e)`
    Cos,
    /// `tan(e)`
    Tan,
    /// `asin(e)`
    Asin,
    /// `acos(e)`
    Acos,
    /// `atan(e)`
    Atan,
    /// `atan2(y, x)`
    Atan2,
    /// `sinh(e)`
    Sinh,
    /// `cosh(e)`
    Cosh,
    /// `tanh(e)`
    Tanh,
    /// `exp(e)`
    Exp,
    /// `ln(e)`, the natural logarithm
    Ln,
    /// `sqrt(e)`
    Sqrt,
    /// `abs(e)`
    Abs,
    /// `powi(e, n)`, n an integer literal
    Powi,
    /// `powf(e, p)`
    Powf,
    /// `wrap(e)`: the angle e wrapped into (−π, π]
    Wrap,
}

/// Every function name of the DSL with its `Func` and number of arguments.
const FUNCTIONS: &[(&str, Func, usize)] = &[
    ("sin", Func::Sin, 1),
    ("cos", Func::Cos, 1),
    ("tan", Func::Tan, 1),
    ("asin", Func::Asin, 1),
    ("acos", Func::Acos, 1),
    ("atan", Func::Atan, 1),
    ("atan2", Func::Atan2, 2),
    ("sinh", Func::Sinh, 1),
    ("cosh", Func::Cosh, 1),
    ("tanh", Func::Tanh, 1),
    ("exp", Func::Exp, 1),
    ("ln", Func::Ln, 1),
    ("sqrt", Func::Sqrt, 1),
    ("abs", Func::Abs, 1),
    ("powi", Func::Powi, 2),
    ("powf", Func::Powf, 2),
    ("wrap", Func::Wrap, 1),
];

impl Func {
    /// The method of the same meaning on `f64` and on num-dual scalars.
    pub fn method_name(self) -> &'static str {
        FUNCTIONS
            .iter()
            .find(|(_, f, _)| *f == self)
            .map(|(name, _, _)| *name)
            .unwrap_or("sin")
    }
}

/// A resolved expression.
pub enum Node {
    /// A number literal.
    Literal(f64),
    /// The constant `PI`.
    Pi,
    /// State coordinate i.
    State(usize),
    /// A parameter (a field of the struct), by name.
    Parameter(Ident),
    /// Define i (an earlier `#[define]`).
    Define(usize),
    /// Unary minus.
    Neg(Box<Node>),
    /// A binary operation.
    Binary(Op, Box<Node>, Box<Node>),
    /// A function call (every function but `powi`).
    Call(Func, Vec<Node>),
    /// `powi(e, n)` with its integer exponent.
    Powi(Box<Node>, i32),
}

/// A resolved model, ready for code generation.
pub struct Model {
    /// The state names, in order.
    pub states: Vec<Ident>,
    /// The input names, in order.
    pub inputs: Vec<Ident>,
    /// Defines in order: name and expression.
    pub defines: Vec<(Ident, Node)>,
    /// Drift component per state (`None`: zero).
    pub drift: Vec<Option<Node>>,
    /// Field entries per input, per state (`None`: zero).
    pub fields: Vec<Vec<Option<Node>>>,
}

impl Node {
    /// Calls `visit` on every state and define this expression refers to directly.
    pub fn for_each_reference(&self, visit: &mut dyn FnMut(&Node)) {
        match self {
            Node::State(_) | Node::Define(_) => visit(self),
            Node::Literal(_) | Node::Pi | Node::Parameter(_) => {}
            Node::Neg(a) | Node::Powi(a, _) => a.for_each_reference(visit),
            Node::Binary(_, a, b) => {
                a.for_each_reference(visit);
                b.for_each_reference(visit);
            }
            Node::Call(_, args) => args.iter().for_each(|a| a.for_each_reference(visit)),
        }
    }
}

/// Where expressions are being resolved: what a derive's messages call them.
#[derive(Clone, Copy)]
pub enum Role {
    /// `#[derive(ControlAffine)]`: drift, fields and defines.
    Model,
    /// `#[derive(Cost)]`: running and terminal costs and defines.
    Cost,
}

/// The names an expression may use, and how to resolve them.
pub struct Symbols<'a> {
    role: Role,
    states: &'a [Ident],
    inputs: &'a [Ident],
    parameters: &'a [crate::syntax::Parameter],
    /// Every define of the model, by name, with its position.
    all_defines: HashMap<String, usize>,
    /// How many defines precede the expression being resolved.
    defines_visible: usize,
}

/// `a, b, c` (or `(none)`), for messages.
pub fn list_names(names: &[Ident]) -> String {
    if names.is_empty() {
        "(none)".to_owned()
    } else {
        names
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl Symbols<'_> {
    fn describe(&self, defines: &[String]) -> String {
        let params: Vec<String> = self.parameters.iter().map(|p| p.name.to_string()).collect();
        format!(
            "states: {}; parameters: {}; defines: {}; constants: PI",
            list_names(self.states),
            if params.is_empty() {
                "(none)".to_owned()
            } else {
                params.join(", ")
            },
            if defines.is_empty() {
                "(none)".to_owned()
            } else {
                defines.join(", ")
            }
        )
    }

    fn resolve_ident(
        &self,
        ident: &Ident,
        errors: &mut Vec<syn::Error>,
        defines: &[String],
    ) -> Node {
        let name = ident.to_string();
        if let Some(i) = self.states.iter().position(|s| *s == name) {
            return Node::State(i);
        }
        if let Some(&i) = self.all_defines.get(&name) {
            if i < self.defines_visible {
                return Node::Define(i);
            }
            errors.push(syn::Error::new(
                ident.span(),
                format!(
                    "define `{name}` is used before it is defined; a define can use states, \
                     parameters and earlier defines only"
                ),
            ));
            return Node::Literal(0.0);
        }
        if let Some(p) = self.parameters.iter().find(|p| p.name == name) {
            if !is_f64(&p.ty) {
                errors.push(syn::Error::new(
                    p.ty.span(),
                    format!(
                        "parameter `{name}` is used in an expression, so it must have type f64"
                    ),
                ));
                errors.push(syn::Error::new(
                    ident.span(),
                    format!("parameter `{name}` is used here"),
                ));
            }
            return Node::Parameter(p.name.clone());
        }
        if self.inputs.iter().any(|u| *u == name) {
            let message = match self.role {
                Role::Model => format!(
                    "input `{name}` cannot appear in a drift, field or define: the system must \
                     be control-affine, ẋ = g(x) + h(x)·u, with g and h functions of the state only"
                ),
                Role::Cost => format!(
                    "input `{name}` cannot appear in a running or terminal cost or a define: \
                     ℓ and m are functions of the state only, and the control cost is \
                     ½(u − u_ref)ᵀR(u − u_ref) with R from #[control_weight]"
                ),
            };
            errors.push(syn::Error::new(ident.span(), message));
            return Node::Literal(0.0);
        }
        if name == "PI" {
            return Node::Pi;
        }
        errors.push(syn::Error::new(
            ident.span(),
            format!("unknown symbol `{name}`; {}", self.describe(defines)),
        ));
        Node::Literal(0.0)
    }

    /// Resolves one expression; every mistake is pushed to `errors`, with a placeholder in its place.
    pub fn resolve(&self, expr: &Expr, errors: &mut Vec<syn::Error>, defines: &[String]) -> Node {
        match expr {
            Expr::Lit(lit) => match &lit.lit {
                Lit::Float(f) if f.suffix().is_empty() || f.suffix() == "f64" => {
                    match f.base10_parse::<f64>() {
                        Ok(v) => Node::Literal(v),
                        Err(e) => {
                            errors.push(e);
                            Node::Literal(0.0)
                        }
                    }
                }
                Lit::Int(i) if i.suffix().is_empty() || i.suffix() == "f64" => {
                    match i.base10_parse::<f64>() {
                        Ok(v) => Node::Literal(v),
                        Err(e) => {
                            errors.push(e);
                            Node::Literal(0.0)
                        }
                    }
                }
                other => {
                    errors.push(syn::Error::new(
                        other.span(),
                        "expected a number such as `2` or `0.5` (no suffix other than f64)",
                    ));
                    Node::Literal(0.0)
                }
            },
            Expr::Path(path) => match path.path.get_ident() {
                Some(ident) if path.qself.is_none() => self.resolve_ident(ident, errors, defines),
                _ => {
                    errors.push(syn::Error::new_spanned(
                        path,
                        format!("expected a single name; {}", self.describe(defines)),
                    ));
                    Node::Literal(0.0)
                }
            },
            Expr::Paren(p) => self.resolve(&p.expr, errors, defines),
            Expr::Group(g) => self.resolve(&g.expr, errors, defines),
            Expr::Unary(u) => match u.op {
                UnOp::Neg(_) => Node::Neg(Box::new(self.resolve(&u.expr, errors, defines))),
                _ => {
                    errors.push(syn::Error::new(
                        u.op.span(),
                        "unsupported operator; the DSL has + - * / and unary minus",
                    ));
                    Node::Literal(0.0)
                }
            },
            Expr::Binary(b) => {
                let op = match b.op {
                    BinOp::Add(_) => Op::Add,
                    BinOp::Sub(_) => Op::Sub,
                    BinOp::Mul(_) => Op::Mul,
                    BinOp::Div(_) => Op::Div,
                    _ => {
                        errors.push(syn::Error::new(
                            b.op.span(),
                            "unsupported operator; the DSL has + - * / and unary minus \
                             (use powi(e, n) or powf(e, p) for powers)",
                        ));
                        return Node::Literal(0.0);
                    }
                };
                let left = self.resolve(&b.left, errors, defines);
                let right = self.resolve(&b.right, errors, defines);
                Node::Binary(op, Box::new(left), Box::new(right))
            }
            Expr::Call(call) => self.resolve_call(call, errors, defines),
            other => {
                errors.push(syn::Error::new(
                    other.span(),
                    "unsupported expression; the DSL has numbers, + - * /, unary minus, \
                     parentheses, states, parameters, defines, PI and function calls",
                ));
                Node::Literal(0.0)
            }
        }
    }

    fn resolve_call(
        &self,
        call: &syn::ExprCall,
        errors: &mut Vec<syn::Error>,
        defines: &[String],
    ) -> Node {
        let func_ident = match &*call.func {
            Expr::Path(p) if p.qself.is_none() => p.path.get_ident(),
            _ => None,
        };
        let Some(func_ident) = func_ident else {
            errors.push(syn::Error::new(
                call.func.span(),
                "expected a function name such as `sin`",
            ));
            return Node::Literal(0.0);
        };
        let name = func_ident.to_string();
        let Some(&(_, func, arity)) = FUNCTIONS.iter().find(|(n, _, _)| *n == name) else {
            let known: Vec<&str> = FUNCTIONS.iter().map(|(n, _, _)| *n).collect();
            errors.push(syn::Error::new(
                func_ident.span(),
                format!(
                    "unknown function `{name}`; the functions are: {}",
                    known.join(", ")
                ),
            ));
            return Node::Literal(0.0);
        };
        if call.args.len() != arity {
            let expected = match func {
                Func::Atan2 => "atan2(y, x)".to_owned(),
                Func::Powi => "powi(e, n) with n an integer literal".to_owned(),
                Func::Powf => "powf(e, p)".to_owned(),
                _ => format!("{name}(e)"),
            };
            errors.push(syn::Error::new(
                func_ident.span(),
                format!(
                    "`{name}` takes {arity} argument{}, found {}: {expected}",
                    if arity == 1 { "" } else { "s" },
                    call.args.len()
                ),
            ));
            return Node::Literal(0.0);
        }
        let args: Vec<&Expr> = call.args.iter().collect();
        if func == Func::Powi {
            let base = self.resolve(args[0], errors, defines);
            return match integer_literal(args[1]) {
                Some(n) => Node::Powi(Box::new(base), n),
                None => {
                    errors.push(syn::Error::new(
                        args[1].span(),
                        "the exponent of powi must be an integer literal such as `2` or `-1` \
                         (use powf for other exponents)",
                    ));
                    Node::Literal(0.0)
                }
            };
        }
        let args = args
            .into_iter()
            .map(|a| self.resolve(a, errors, defines))
            .collect();
        Node::Call(func, args)
    }
}

fn integer_literal(expr: &Expr) -> Option<i32> {
    match expr {
        Expr::Lit(syn::ExprLit {
            lit: Lit::Int(i), ..
        }) => i.base10_parse::<i32>().ok(),
        Expr::Unary(syn::ExprUnary {
            op: UnOp::Neg(_),
            expr,
            ..
        }) => integer_literal(expr).map(|n| -n),
        Expr::Paren(p) => integer_literal(&p.expr),
        _ => None,
    }
}

fn is_f64(ty: &syn::Type) -> bool {
    match ty {
        syn::Type::Path(p) => p.qself.is_none() && p.path.is_ident("f64"),
        syn::Type::Group(g) => is_f64(&g.elem),
        syn::Type::Paren(p) => is_f64(&p.elem),
        _ => false,
    }
}

/// Checks one `#[state]` or `#[input]` list: exactly one attribute, not empty, no
/// name twice.
pub fn name_list(
    lists: &[NameList],
    what: &str,
    struct_ident: &Ident,
    errors: &mut Vec<syn::Error>,
) -> Vec<Ident> {
    let Some(first) = lists.first() else {
        errors.push(syn::Error::new(
            struct_ident.span(),
            format!("missing #[{what}(..)]: name the {what}s of the model in order"),
        ));
        return Vec::new();
    };
    for extra in &lists[1..] {
        errors.push(syn::Error::new(
            extra.span,
            format!("#[{what}(..)] is given twice; list all {what}s in one attribute"),
        ));
    }
    if first.names.is_empty() {
        errors.push(syn::Error::new(
            first.span,
            format!("empty {what} list: a model needs at least one {what}"),
        ));
    }
    let mut names: Vec<Ident> = Vec::new();
    for name in &first.names {
        if names.iter().any(|n| n == name) {
            errors.push(syn::Error::new(
                name.span(),
                format!("{what} `{name}` is listed twice"),
            ));
        } else {
            names.push(name.clone());
        }
    }
    names
}

/// Resolves the entries `s = expr` of a drift or a field into one slot per state.
fn components(
    entries: &[Assignment],
    what: &str,
    symbols: &Symbols,
    defines: &[String],
    errors: &mut Vec<syn::Error>,
) -> Vec<Option<Node>> {
    let mut slots: Vec<Option<Node>> = symbols.states.iter().map(|_| None).collect();
    for entry in entries {
        let node = symbols.resolve(&entry.value, errors, defines);
        let name = entry.target.to_string();
        match symbols.states.iter().position(|s| *s == name) {
            Some(i) if slots[i].is_some() => errors.push(syn::Error::new(
                entry.target.span(),
                format!("component `{name}` of the {what} is given twice"),
            )),
            Some(i) => slots[i] = Some(node),
            None => errors.push(syn::Error::new(
                entry.target.span(),
                format!(
                    "`{name}` is not a state, so it cannot be a component of the {what}; \
                     states: {}",
                    list_names(symbols.states)
                ),
            )),
        }
    }
    slots
}

/// What both derives resolve the same way: the state and input lists, the defines,
/// and the symbols their expressions may use.
pub struct Common<'a> {
    /// The state names, in order.
    pub states: Vec<Ident>,
    /// The input names, in order.
    pub inputs: Vec<Ident>,
    /// Defines in order: name and expression.
    pub defines: Vec<(Ident, Node)>,
    /// The defines' names, in order.
    pub define_names: Vec<String>,
    /// The struct's fields, candidate parameters.
    pub parameters: &'a [crate::syntax::Parameter],
    /// Every define by name, with its position.
    all_defines: HashMap<String, usize>,
    /// Whether the state and input lists are usable (non-empty, no clashes).
    pub lists_ok: bool,
}

impl Common<'_> {
    /// The symbols every define is visible through (for the derive's own expressions).
    pub fn symbols(&self, role: Role) -> Symbols<'_> {
        Symbols {
            role,
            states: &self.states,
            inputs: &self.inputs,
            parameters: self.parameters,
            all_defines: self.all_defines.clone(),
            defines_visible: self.define_names.len(),
        }
    }
}

/// Resolves the state and input lists and the defines, collecting every error.
pub fn resolve_common<'a>(
    syntax: &'a ModelSyntax,
    struct_ident: &Ident,
    role: Role,
    errors: &mut Vec<syn::Error>,
) -> Common<'a> {
    let errors_before = errors.len();
    let states = name_list(&syntax.states, "state", struct_ident, errors);
    let inputs = name_list(&syntax.inputs, "input", struct_ident, errors);
    for u in &inputs {
        if states.iter().any(|s| s == u) {
            errors.push(syn::Error::new(
                u.span(),
                format!("`{u}` is both a state and an input"),
            ));
        }
    }
    let lists_ok = errors.len() == errors_before && !states.is_empty() && !inputs.is_empty();
    for s in states.iter().chain(&inputs) {
        if syntax.parameters.iter().any(|p| p.name == *s) {
            errors.push(syn::Error::new(
                s.span(),
                format!("`{s}` names both a coordinate and a parameter field of the struct"),
            ));
        }
    }

    let mut all_defines = HashMap::new();
    for (i, d) in syntax.defines.iter().enumerate() {
        let name = d.target.to_string();
        let clash = states.iter().chain(&inputs).any(|s| *s == name)
            || syntax.parameters.iter().any(|p| p.name == name)
            || name == "PI";
        if clash {
            errors.push(syn::Error::new(
                d.target.span(),
                format!("define `{name}` has the name of a state, input, parameter or constant"),
            ));
        } else if all_defines.insert(name.clone(), i).is_some() {
            errors.push(syn::Error::new(
                d.target.span(),
                format!("define `{name}` is given twice"),
            ));
        }
    }
    let define_names: Vec<String> = syntax
        .defines
        .iter()
        .map(|d| d.target.to_string())
        .collect();
    let mut common = Common {
        states,
        inputs,
        defines: Vec::new(),
        define_names,
        parameters: &syntax.parameters,
        all_defines,
        lists_ok,
    };
    let mut defines = Vec::new();
    {
        let mut symbols = common.symbols(role);
        for (i, d) in syntax.defines.iter().enumerate() {
            symbols.defines_visible = i;
            let node = symbols.resolve(&d.value, errors, &common.define_names);
            defines.push((d.target.clone(), node));
        }
    }
    common.defines = defines;
    common
}

/// Validates the whole model. Returns `None` only if the state or input list is
/// unusable; otherwise the model, possibly alongside errors.
pub fn resolve(
    syntax: &ModelSyntax,
    struct_ident: &Ident,
    errors: &mut Vec<syn::Error>,
) -> Option<Model> {
    let common = resolve_common(syntax, struct_ident, Role::Model, errors);
    let symbols = common.symbols(Role::Model);
    let define_names = &common.define_names;
    let inputs = &common.inputs;
    let drift = components(&syntax.drift, "drift", &symbols, define_names, errors);
    let mut fields: Vec<Option<Vec<Option<Node>>>> = inputs.iter().map(|_| None).collect();
    for field in &syntax.fields {
        let what = format!("field of `{}`", field.input);
        let slots = components(&field.entries, &what, &symbols, define_names, errors);
        let name = field.input.to_string();
        match inputs.iter().position(|u| *u == name) {
            Some(i) if fields[i].is_some() => errors.push(syn::Error::new(
                field.input.span(),
                format!("input `{name}` has two #[field] attributes; give each input one"),
            )),
            Some(i) => fields[i] = Some(slots),
            None => errors.push(syn::Error::new(
                field.input.span(),
                format!(
                    "#[field] for unknown input `{name}`; inputs: {}",
                    list_names(inputs)
                ),
            )),
        }
    }
    for (u, f) in inputs.iter().zip(&fields) {
        if f.is_none() {
            errors.push(syn::Error::new(
                u.span(),
                format!("input `{u}` has no field: add #[field({u}: state = expression, ..)]"),
            ));
        }
    }
    if !common.lists_ok {
        return None;
    }
    let states = common.states.clone();
    let fields = fields
        .into_iter()
        .map(|f| f.unwrap_or_else(|| states.iter().map(|_| None).collect()))
        .collect();
    Some(Model {
        states,
        inputs: common.inputs.clone(),
        defines: common.defines,
        drift,
        fields,
    })
}
