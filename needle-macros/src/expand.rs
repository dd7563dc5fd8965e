//! Code generation: the `ControlAffine` impl, or `compile_error!`s plus a stub impl so
//! that one mistake does not cascade into many.

use needle_dsl::resolve::{self, Model, Node};
use needle_dsl::syntax as parse;
use proc_macro2::{Span, TokenStream};
use quote::{format_ident, quote};
use syn::{DeriveInput, Ident};

use crate::emit::Emitter;
use crate::structured::structured_derivatives;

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
pub(crate) fn sums_with_control(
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
