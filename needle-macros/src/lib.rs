//! The `#[derive(ControlAffine)]` and `#[derive(Cost)]` macros of needle.
//!
//! The DSL is documented in the README of the `needle` crate ("DSL reference"). This
//! crate holds the entry points and the code generation; parsing and validation are
//! the shared front end in `needle-dsl`.
#![deny(missing_docs)]

mod cost;
mod emit;
mod expand;
mod structured;

use proc_macro::TokenStream;

/// Derives `ControlAffine<NX, NU>` from `#[state]`, `#[input]`, `#[define]`, `#[drift]`
/// and `#[field]` attributes. See the DSL reference in the `needle` README.
#[proc_macro_derive(ControlAffine, attributes(state, input, drift, field, define, needle))]
pub fn derive_control_affine(input: TokenStream) -> TokenStream {
    let input = syn::parse_macro_input!(input as syn::DeriveInput);
    expand::derive(&input).into()
}

/// Derives `Cost<NX, NU>` from `#[state]`, `#[input]`, `#[define]`, `#[running]`,
/// `#[terminal]` and `#[control_weight]` attributes: ℓ(x), m(x) and a diagonal R, the
/// expressions in the grammar of `#[derive(ControlAffine)]`. See the DSL reference in
/// the `needle` README.
#[proc_macro_derive(
    Cost,
    attributes(state, input, define, running, terminal, control_weight, needle)
)]
pub fn derive_cost(input: TokenStream) -> TokenStream {
    let input = syn::parse_macro_input!(input as syn::DeriveInput);
    cost::derive(&input).into()
}
