//! Parsing of the DSL attributes into a typed syntax tree that keeps every token's span.

use proc_macro2::Span;
use syn::parse::{Parse, ParseStream};
use syn::punctuated::Punctuated;
use syn::{Attribute, DeriveInput, Expr, Ident, Token, Type};

/// `name = expr` inside `#[drift(..)]`, `#[field(u: ..)]` or `#[define(..)]`.
pub struct Assignment {
    /// The name assigned to.
    pub target: Ident,
    /// The expression.
    pub value: Expr,
}

impl Parse for Assignment {
    fn parse(input: ParseStream) -> syn::Result<Self> {
        let target: Ident = input.parse()?;
        input.parse::<Token![=]>()?;
        let value: Expr = input.parse()?;
        Ok(Assignment { target, value })
    }
}

/// `#[field(input: s = expr, ..)]`.
pub struct FieldAttr {
    /// The input whose field this is.
    pub input: Ident,
    /// The field's (or the weights') entries.
    pub entries: Vec<Assignment>,
}

impl Parse for FieldAttr {
    fn parse(input: ParseStream) -> syn::Result<Self> {
        let name: Ident = input.parse()?;
        input.parse::<Token![:]>()?;
        let entries = Punctuated::<Assignment, Token![,]>::parse_terminated(input)?;
        Ok(FieldAttr {
            input: name,
            entries: entries.into_iter().collect(),
        })
    }
}

/// A named list such as `#[state(theta, omega)]`, with the span of the attribute.
pub struct NameList {
    /// The names, in order.
    pub names: Vec<Ident>,
    /// The span of the attribute's name.
    pub span: Span,
}

/// A struct field, a candidate parameter of the model.
pub struct Parameter {
    /// The field's name.
    pub name: Ident,
    /// The field's type (`f64` if an expression uses it).
    pub ty: Type,
}

/// One `#[running(expr)]` or `#[terminal(expr)]`, with the span of its name.
pub struct CostExpr {
    /// The expression.
    pub value: Expr,
    /// The span of the attribute's name.
    pub span: Span,
}

/// Everything the derive input says, before validation: the attributes both derives
/// share (`state`, `input`, `define`, `needle`), the model's (`drift`, `field`) and
/// the cost's (`running`, `terminal`, `control_weight`). Each derive validates the
/// ones it reads.
pub struct ModelSyntax {
    /// Every `#[state(..)]`.
    pub states: Vec<NameList>,
    /// Every `#[input(..)]`.
    pub inputs: Vec<NameList>,
    /// Every `#[define(..)]` entry, in order.
    pub defines: Vec<Assignment>,
    /// Every `#[drift(..)]` entry.
    pub drift: Vec<Assignment>,
    /// Every `#[field(..)]`.
    pub fields: Vec<FieldAttr>,
    /// Every `#[running(..)]`.
    pub running: Vec<CostExpr>,
    /// Every `#[terminal(..)]`.
    pub terminal: Vec<CostExpr>,
    /// Every `#[control_weight(..)]`.
    pub control_weights: Vec<NamedWeights>,
    /// The struct's named fields.
    pub parameters: Vec<Parameter>,
    /// `#[needle(crate = "..")]`, the path of needle-core.
    pub crate_path: Option<syn::Path>,
}

/// `#[control_weight(input = literal, ..)]`, with the span of its name.
pub struct NamedWeights {
    /// The field's (or the weights') entries.
    pub entries: Vec<Assignment>,
    /// The span of the attribute's name.
    pub span: Span,
}

fn parse_name_list(attr: &Attribute) -> syn::Result<NameList> {
    let names = attr.parse_args_with(Punctuated::<Ident, Token![,]>::parse_terminated);
    let names = match &attr.meta {
        // `#[state]` and `#[state()]` are both an empty list.
        syn::Meta::Path(_) => Vec::new(),
        _ => names?.into_iter().collect(),
    };
    Ok(NameList {
        names,
        span: attr_span(attr),
    })
}

/// The span of an attribute's name, `state` in `#[state(..)]`.
pub fn attr_span(attr: &Attribute) -> Span {
    attr.path()
        .get_ident()
        .map_or(attr.pound_token.span, Ident::span)
}

/// Reads the derive input for the derive called `derive` (`ControlAffine` or `Cost`,
/// for the messages). Errors are collected, not returned at the first one.
pub fn parse(input: &DeriveInput, derive: &str, errors: &mut Vec<syn::Error>) -> ModelSyntax {
    let mut model = ModelSyntax {
        states: Vec::new(),
        inputs: Vec::new(),
        defines: Vec::new(),
        drift: Vec::new(),
        fields: Vec::new(),
        running: Vec::new(),
        terminal: Vec::new(),
        control_weights: Vec::new(),
        parameters: Vec::new(),
        crate_path: None,
    };
    for attr in &input.attrs {
        let Some(name) = attr.path().get_ident() else {
            continue;
        };
        let result: syn::Result<()> = match name.to_string().as_str() {
            "state" => parse_name_list(attr).map(|l| model.states.push(l)),
            "input" => parse_name_list(attr).map(|l| model.inputs.push(l)),
            "define" => attr
                .parse_args_with(Punctuated::<Assignment, Token![,]>::parse_terminated)
                .map(|list| model.defines.extend(list)),
            "drift" => attr
                .parse_args_with(Punctuated::<Assignment, Token![,]>::parse_terminated)
                .map(|list| model.drift.extend(list)),
            "field" => attr.parse_args::<FieldAttr>().map(|f| model.fields.push(f)),
            "running" => attr.parse_args::<Expr>().map(|value| {
                model.running.push(CostExpr {
                    value,
                    span: attr_span(attr),
                })
            }),
            "terminal" => attr.parse_args::<Expr>().map(|value| {
                model.terminal.push(CostExpr {
                    value,
                    span: attr_span(attr),
                })
            }),
            "control_weight" => attr
                .parse_args_with(Punctuated::<Assignment, Token![,]>::parse_terminated)
                .map(|list| {
                    model.control_weights.push(NamedWeights {
                        entries: list.into_iter().collect(),
                        span: attr_span(attr),
                    })
                }),
            "needle" => attr.parse_nested_meta(|meta| {
                if meta.path.is_ident("crate") {
                    let lit: syn::LitStr = meta.value()?.parse()?;
                    model.crate_path = Some(lit.parse()?);
                    Ok(())
                } else {
                    Err(meta.error("unknown needle option; expected `crate = \"path\"`"))
                }
            }),
            _ => Ok(()),
        };
        if let Err(e) = result {
            errors.push(e);
        }
    }
    match &input.data {
        syn::Data::Struct(data) => match &data.fields {
            syn::Fields::Named(named) => {
                for f in &named.named {
                    if let Some(name) = &f.ident {
                        model.parameters.push(Parameter {
                            name: name.clone(),
                            ty: f.ty.clone(),
                        });
                    }
                }
            }
            syn::Fields::Unit => {}
            syn::Fields::Unnamed(unnamed) => errors.push(syn::Error::new_spanned(
                unnamed,
                format!(
                    "{derive} needs a struct with named parameter fields (or a unit struct): \
                     expressions refer to parameters by name"
                ),
            )),
        },
        syn::Data::Enum(e) => errors.push(syn::Error::new(
            e.enum_token.span,
            format!("{derive} can only be derived for a struct"),
        )),
        syn::Data::Union(u) => errors.push(syn::Error::new(
            u.union_token.span,
            format!("{derive} can only be derived for a struct"),
        )),
    }
    model
}
