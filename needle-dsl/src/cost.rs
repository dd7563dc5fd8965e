//! `#[derive(Cost)]`'s own attributes (`running`, `terminal`, `control_weight`),
//! validated on top of the shared state, input and define resolution.

use crate::resolve::{self, Node, Role, list_names};
use crate::syntax::{CostExpr, ModelSyntax};
use syn::{Expr, Ident, Lit};

/// A resolved cost, ready for code generation.
pub struct CostModel {
    /// The state names, in order.
    pub states: Vec<Ident>,
    /// The input names, in order.
    pub inputs: Vec<Ident>,
    /// Defines in order: name and expression.
    pub defines: Vec<(Ident, Node)>,
    /// ℓ(x), the state part of the running cost.
    pub running: Node,
    /// `None`: m = 0.
    pub terminal: Option<Node>,
    /// The diagonal of R, one weight per input in input order.
    pub weights: Vec<f64>,
}

/// The single `#[running]` or `#[terminal]` expression, resolved; an error for a
/// second one.
fn single_expression(
    attrs: &[CostExpr],
    what: &str,
    symbols: &resolve::Symbols,
    define_names: &[String],
    errors: &mut Vec<syn::Error>,
) -> Option<Node> {
    for extra in attrs.iter().skip(1) {
        errors.push(syn::Error::new(
            extra.span,
            format!("#[{what}(..)] is given twice; write the whole {what} cost in one attribute"),
        ));
    }
    attrs
        .first()
        .map(|a| symbols.resolve(&a.value, errors, define_names))
}

/// A weight literal: a positive, finite number such as `0.2` or `1`.
fn positive_literal(expr: &Expr) -> Option<f64> {
    let value = match expr {
        Expr::Lit(syn::ExprLit {
            lit: Lit::Float(f), ..
        }) if f.suffix().is_empty() || f.suffix() == "f64" => f.base10_parse::<f64>().ok(),
        Expr::Lit(syn::ExprLit {
            lit: Lit::Int(i), ..
        }) if i.suffix().is_empty() || i.suffix() == "f64" => i.base10_parse::<f64>().ok(),
        Expr::Group(g) => positive_literal(&g.expr),
        _ => None,
    }?;
    (value.is_finite() && value > 0.0).then_some(value)
}

/// The diagonal of R from `#[control_weight(input = literal, ..)]`: one positive
/// literal per input, no unknown input, none twice.
fn weights(
    syntax: &ModelSyntax,
    inputs: &[Ident],
    struct_ident: &Ident,
    errors: &mut Vec<syn::Error>,
) -> Vec<f64> {
    let mut weights: Vec<Option<f64>> = inputs.iter().map(|_| None).collect();
    if syntax.control_weights.is_empty() {
        errors.push(syn::Error::new(
            struct_ident.span(),
            format!(
                "missing #[control_weight(..)]: give every input a positive weight, e.g. \
                 #[control_weight({})] for a diagonal R",
                inputs
                    .iter()
                    .map(|u| format!("{u} = 0.1"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    for extra in syntax.control_weights.iter().skip(1) {
        errors.push(syn::Error::new(
            extra.span,
            "#[control_weight(..)] is given twice; list every input's weight in one attribute",
        ));
    }
    for entry in syntax
        .control_weights
        .iter()
        .take(1)
        .flat_map(|w| &w.entries)
    {
        let name = entry.target.to_string();
        let Some(i) = inputs.iter().position(|u| *u == name) else {
            errors.push(syn::Error::new(
                entry.target.span(),
                format!(
                    "weight for unknown input `{name}`; inputs: {}",
                    list_names(inputs)
                ),
            ));
            continue;
        };
        if weights[i].is_some() {
            errors.push(syn::Error::new(
                entry.target.span(),
                format!("the weight of input `{name}` is given twice"),
            ));
            continue;
        }
        match positive_literal(&entry.value) {
            Some(w) => weights[i] = Some(w),
            None => {
                errors.push(syn::Error::new_spanned(
                    &entry.value,
                    format!(
                        "the weight of input `{name}` must be a positive number literal such as \
                         `0.1` (R is diagonal with these entries and must be positive definite)"
                    ),
                ));
                weights[i] = Some(1.0);
            }
        }
    }
    if let Some(first) = syntax.control_weights.first() {
        for (u, w) in inputs.iter().zip(&weights) {
            if w.is_none() {
                errors.push(syn::Error::new(
                    first.span,
                    format!(
                        "input `{u}` has no weight: add `{u} = 0.1` (or another positive number)"
                    ),
                ));
            }
        }
    }
    weights.into_iter().map(|w| w.unwrap_or(1.0)).collect()
}

/// Validates the whole cost; `None` if the lists are unusable or `#[running]` is
/// missing (errors say why).
pub fn resolve_cost(
    syntax: &ModelSyntax,
    struct_ident: &Ident,
    errors: &mut Vec<syn::Error>,
) -> Option<CostModel> {
    for field in &syntax.fields {
        errors.push(syn::Error::new(
            field.input.span(),
            "#[field] belongs to #[derive(ControlAffine)], not to a cost",
        ));
    }
    if let Some(drift) = syntax.drift.first() {
        errors.push(syn::Error::new(
            drift.target.span(),
            "#[drift] belongs to #[derive(ControlAffine)], not to a cost",
        ));
    }
    let common = resolve::resolve_common(syntax, struct_ident, Role::Cost, errors);
    let symbols = common.symbols(Role::Cost);
    let define_names = &common.define_names;
    let running = single_expression(&syntax.running, "running", &symbols, define_names, errors);
    let terminal = single_expression(&syntax.terminal, "terminal", &symbols, define_names, errors);
    if running.is_none() {
        errors.push(syn::Error::new(
            struct_ident.span(),
            "missing #[running(..)]: the state part ℓ(x) of the running cost, e.g. \
             #[running(0.5 * (x * x + v * v))]",
        ));
    }
    let weights = weights(syntax, &common.inputs, struct_ident, errors);
    if !common.lists_ok {
        return None;
    }
    Some(CostModel {
        states: common.states.clone(),
        inputs: common.inputs.clone(),
        defines: common.defines,
        running: running?,
        terminal,
        weights,
    })
}
