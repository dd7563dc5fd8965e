//! The structured derivatives of a derived model: the Jacobians by a coloured forward
//! pass and each pair's second derivatives, emitted only for the entries the
//! expressions' structure allows.

use needle_dsl::resolve::{Model, Node};
use proc_macro2::{Span, TokenStream};
use quote::quote;
use syn::Ident;

use crate::emit::Emitter;
use crate::expand::sums_with_control;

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
pub(crate) fn structured_derivatives(
    model: &Model,
    root: &TokenStream,
    state_arg: &Ident,
) -> TokenStream {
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
