//! Compile-fail cases of the derive macros (each with its `.stderr`) and one
//! compile-pass case. Regenerate the snapshots with
//! `TRYBUILD=overwrite cargo test -p needle-macros --test ui` and review the diff.
//!
//! The cases live here, beside the macros, rather than in the `needle` crate: trybuild
//! builds its cases against the dev-dependencies of the crate that runs them, and
//! here those are needle-core and nalgebra alone (the `needle` crate's criterion,
//! plotters and solvers doubled the test's build time).

#[test]
fn derive_macro_diagnostics() {
    let cases = trybuild::TestCases::new();
    cases.compile_fail("tests/ui/fail/*.rs");
    cases.pass("tests/ui/pass/*.rs");
}
