//! `#[derive(Cost)]`: validation of the cost's own attributes (`running`, `terminal`,
//! `control_weight`) on top of the shared state, input and define resolution, and
//! generation of the `Cost` impl (or `compile_error!`s plus a stub impl).

use crate::expand::{Emitter, crate_root};
use crate::parse::{self, CostExpr, ModelSyntax};
use crate::resolve::{self, Node, Role, list_names};
use crate::structure::{define_structures, structure};
use proc_macro2::{Span, TokenStream};
use quote::quote;
use syn::{DeriveInput, Expr, Ident, Lit};

/// A resolved cost, ready for code generation.
struct CostModel {
    states: Vec<Ident>,
    inputs: Vec<Ident>,
    defines: Vec<(Ident, Node)>,
    running: Node,
    /// `None`: m = 0.
    terminal: Option<Node>,
    /// The diagonal of R, one weight per input in input order.
    weights: Vec<f64>,
}

/// Entry point of the derive.
pub fn derive(input: &DeriveInput) -> TokenStream {
    let mut errors = Vec::new();
    let syntax = parse::parse(input, "Cost", &mut errors);
    let root = crate_root(syntax.crate_path.as_ref());
    let cost = resolve_cost(&syntax, &input.ident, &mut errors);
    if let (true, Some(cost)) = (errors.is_empty(), &cost) {
        return expand(input, cost, &root);
    }
    let compile_errors = errors.iter().map(syn::Error::to_compile_error);
    let stub = stub(input, &syntax, &root);
    quote! {
        #(#compile_errors)*
        #stub
    }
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
fn resolve_cost(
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

/// A stub impl emitted next to errors, when the dimensions are known, so that the rest
/// of the user's crate still type-checks against the trait.
fn stub(input: &DeriveInput, syntax: &ModelSyntax, root: &TokenStream) -> TokenStream {
    let (Some(states), Some(inputs)) = (syntax.states.first(), syntax.inputs.first()) else {
        return TokenStream::new();
    };
    if states.names.is_empty() || inputs.names.is_empty() {
        return TokenStream::new();
    }
    let (nx, nu) = (states.names.len(), inputs.names.len());
    let name = &input.ident;
    let (impl_generics, ty_generics, where_clause) = input.generics.split_for_impl();
    quote! {
        #[automatically_derived]
        impl #impl_generics #root::Cost<#nx, #nu> for #name #ty_generics #where_clause {
            fn state_cost<S: #root::Scalar>(&self, _: f64, _: &#root::__private::SVector<S, #nx>) -> S {
                ::core::unimplemented!()
            }
            fn terminal_cost<S: #root::Scalar>(&self, _: f64, _: &#root::__private::SVector<S, #nx>) -> S {
                ::core::unimplemented!()
            }
            fn control_weight(&self) -> #root::__private::SMatrix<f64, #nu, #nu> {
                ::core::unimplemented!()
            }
        }
    }
}

fn expand(input: &DeriveInput, cost: &CostModel, root: &TokenStream) -> TokenStream {
    let (nx, nu) = (cost.states.len(), cost.inputs.len());
    let scalar = Ident::new("NeedleScalar", Span::mixed_site());
    let state_arg = Ident::new("needle_state", Span::mixed_site());
    let unused = Ident::new("_needle_state", Span::mixed_site());
    let emitter = Emitter::new(root, &scalar, &cost.states, &cost.defines);
    // One function body: the bindings its expression needs, then the expression.
    let function = |node: Option<&Node>| -> (TokenStream, &Ident) {
        let Some(node) = node else {
            return (quote!(#root::__private::constant::<#scalar>(0.0)), &unused);
        };
        let (lets, uses_state) = emitter.bindings(&state_arg, &cost.defines, &[node]);
        let value = emitter.to_scalar(emitter.emit(node));
        let arg = if uses_state { &state_arg } else { &unused };
        (quote!(#lets #value), arg)
    };
    let (running_body, running_arg) = function(Some(&cost.running));
    let (terminal_body, terminal_arg) = function(cost.terminal.as_ref());
    // The second derivatives the expressions can have, known here: the Hessians are
    // evaluated on those pairs only.
    let defines = define_structures(&cost.defines);
    let pairs = |node: Option<&Node>| -> TokenStream {
        let pairs = node
            .map(|n| structure(n, &defines).pairs)
            .unwrap_or_default();
        let entries = pairs.iter().map(|(i, j)| quote!((#i, #j)));
        quote!(&[#(#entries),*])
    };
    let (running_pairs, terminal_pairs) =
        (pairs(Some(&cost.running)), pairs(cost.terminal.as_ref()));
    let weights = &cost.weights;
    let state_names = cost.states.iter().map(|s| s.to_string());
    let input_names = cost.inputs.iter().map(|s| s.to_string());
    let name = &input.ident;
    let time = Ident::new("_needle_time", Span::mixed_site());
    let (impl_generics, ty_generics, where_clause) = input.generics.split_for_impl();
    quote! {
        #[automatically_derived]
        impl #impl_generics #root::Cost<#nx, #nu> for #name #ty_generics #where_clause {
            const STATE_NAMES: ::core::option::Option<[&'static str; #nx]> =
                ::core::option::Option::Some([#(#state_names),*]);
            const INPUT_NAMES: ::core::option::Option<[&'static str; #nu]> =
                ::core::option::Option::Some([#(#input_names),*]);

            #[inline]
            fn state_cost<#scalar: #root::Scalar>(
                &self,
                #time: f64,
                #running_arg: &#root::__private::SVector<#scalar, #nx>,
            ) -> #scalar {
                #running_body
            }

            #[inline]
            fn terminal_cost<#scalar: #root::Scalar>(
                &self,
                #time: f64,
                #terminal_arg: &#root::__private::SVector<#scalar, #nx>,
            ) -> #scalar {
                #terminal_body
            }

            fn control_weight(&self) -> #root::__private::SMatrix<f64, #nu, #nu> {
                #root::__private::SMatrix::<f64, #nu, #nu>::from_diagonal(
                    &#root::__private::SVector::<f64, #nu>::from([#(#weights),*]),
                )
            }

            fn is_time_invariant(&self) -> bool {
                true
            }

            fn state_cost_gradient_hessian(
                &self,
                t: f64,
                x: &#root::__private::SVector<f64, #nx>,
            ) -> (
                #root::__private::SVector<f64, #nx>,
                #root::__private::SMatrix<f64, #nx, #nx>,
            ) {
                #root::__private::gradient_hessian_on_pairs(
                    |y| self.state_cost(t, y),
                    |y| self.state_cost(t, y),
                    x,
                    #running_pairs,
                )
            }

            fn terminal_cost_gradient_hessian(
                &self,
                t_final: f64,
                x: &#root::__private::SVector<f64, #nx>,
            ) -> (
                #root::__private::SVector<f64, #nx>,
                #root::__private::SMatrix<f64, #nx, #nx>,
            ) {
                #root::__private::gradient_hessian_on_pairs(
                    |y| self.terminal_cost(t_final, y),
                    |y| self.terminal_cost(t_final, y),
                    x,
                    #terminal_pairs,
                )
            }
        }
    }
}
