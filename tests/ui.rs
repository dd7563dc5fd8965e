//! Compile-fail cases of the derive macro (each with its `.stderr`) and one compile-pass
//! case. Regenerate the snapshots with `TRYBUILD=overwrite cargo test --test ui` and
//! review the diff.

#[test]
fn derive_macro_diagnostics() {
    let cases = trybuild::TestCases::new();
    cases.compile_fail("tests/ui/fail/*.rs");
    cases.pass("tests/ui/pass/*.rs");
}
