//! A front's `--lqr-catch` levels that are not a latch are refused with a typed error
//! naming what is wrong, before anything is simulated. Runs the example binaries that
//! `cargo test` builds.

use crate::shards::example;
use std::process::Command;

/// Runs `example front --lqr-catch=<levels>`: whether it succeeded, and its stderr.
fn front_with_catch(example_name: &str, levels: &str) -> (bool, String) {
    let output = Command::new(example(example_name))
        .args(["front", &format!("--lqr-catch={levels}")])
        .output()
        .expect("the example runs (cargo test builds it)");
    (
        output.status.success(),
        String::from_utf8(output.stderr).expect("UTF-8"),
    )
}

#[test]
fn a_front_refuses_catch_levels_that_are_not_a_latch() {
    // (levels, what the error must name)
    let cases = [
        ("1", "--lqr-catch"),
        ("1,2,3,4", "--lqr-catch"),
        ("10,5,1", "catch release level"),
        ("nan,5", "catch engage level"),
        ("-1,5", "catch engage level"),
        ("10,0", "catch hold level"),
    ];
    for example_name in ["cart_pendulum", "acrobot"] {
        for (levels, named) in cases {
            let (ok, stderr) = front_with_catch(example_name, levels);
            assert!(!ok, "{example_name} front --lqr-catch={levels} ran");
            assert!(
                stderr.contains("InvalidArgument") && stderr.contains(named),
                "{example_name} front --lqr-catch={levels}: {stderr}"
            );
        }
    }
}
