//! `--shard K/N` and `merge`: three shards of the Fig. 9 sweep merge into exactly what
//! the unsharded run prints and writes, and a missing, duplicated or foreign trial is an
//! error naming it. Runs the `cart_pendulum` example binary that `cargo test` builds.

use std::path::{Path, PathBuf};
use std::process::Command;

/// target/<profile>/examples/cart_pendulum, next to this test binary's deps folder.
pub(crate) fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let profile = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps");
    profile
        .join("examples")
        .join(format!("{name}{}", std::env::consts::EXE_SUFFIX))
}

fn run(args: &[&str]) -> (bool, String, String) {
    let output = Command::new(example("cart_pendulum"))
        .args(args)
        .output()
        .expect("the cart_pendulum example runs (cargo test builds it)");
    (
        output.status.success(),
        String::from_utf8(output.stdout).expect("UTF-8"),
        String::from_utf8(output.stderr).expect("UTF-8"),
    )
}

fn files_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .expect("output folder")
        .map(|e| {
            let e = e.expect("entry");
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).expect("file"),
            )
        })
        .collect();
    files.sort();
    files
}

#[test]
fn three_shards_of_the_sweep_merge_into_the_unsharded_run_bit_for_bit() {
    let scratch = std::env::temp_dir().join(format!("needle-shards-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    std::fs::create_dir_all(&scratch).unwrap();
    let flags = ["--step-deg", "40", "--duration", "6"];
    let whole_dir = scratch.join("whole");
    let (ok, whole, err) = run(&[
        &["sweep"][..],
        &flags,
        &["--json", "--out", whole_dir.to_str().unwrap()],
    ]
    .concat());
    assert!(ok, "{err}");
    let mut parts = Vec::new();
    for k in 1..=3 {
        let shard = format!("{k}/3");
        let (ok, lines, err) = run(&[&["sweep"][..], &flags, &["--shard", &shard]].concat());
        assert!(ok, "{err}");
        // Trials i with i mod 3 = k − 1, one JSON line each (10 angles: 0, 40, …, 360).
        let trials: Vec<u64> = lines
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["trial"]
                    .as_u64()
                    .unwrap()
            })
            .collect();
        assert!(
            !trials.is_empty() && trials.iter().all(|i| i % 3 == k - 1),
            "{trials:?}"
        );
        let path = scratch.join(format!("part{k}.jsonl"));
        std::fs::write(&path, lines).unwrap();
        parts.push(path.to_str().unwrap().to_owned());
    }
    let merged_dir = scratch.join("merged");
    let merge = |files: &[&str]| {
        run(&[
            &["merge", "sweep"][..],
            files,
            &["--json", "--out", merged_dir.to_str().unwrap()],
        ]
        .concat())
    };
    let (ok, merged, err) = merge(&[&parts[2], &parts[0], &parts[1]]);
    assert!(ok, "{err}");
    assert_eq!(merged, whole);
    assert_eq!(files_of(&merged_dir), files_of(&whole_dir));
    assert!(files_of(&whole_dir).len() >= 2, "a CSV and an SVG");

    // A missing shard, a shard twice, a shard of another configuration.
    let (ok, _, err) = merge(&[&parts[0], &parts[1]]);
    assert!(!ok && err.contains("trial 2 is missing"), "{err}");
    let (ok, _, err) = merge(&[&parts[0], &parts[1], &parts[2], &parts[1]]);
    assert!(!ok && err.contains("is duplicated"), "{err}");
    let (ok, foreign, err) = run(&[
        "sweep",
        "--step-deg",
        "40",
        "--duration",
        "5",
        "--shard",
        "3/3",
    ]);
    assert!(ok, "{err}");
    let foreign_path = scratch.join("foreign.jsonl");
    std::fs::write(&foreign_path, foreign).unwrap();
    let (ok, _, err) = merge(&[&parts[0], &parts[1], foreign_path.to_str().unwrap()]);
    assert!(!ok && err.contains("trial 2 is foreign"), "{err}");
    let (ok, _, err) = run(&[&["merge", "robustness"][..], &[parts[0].as_str()]].concat());
    assert!(!ok && err.contains("trial 0 is foreign"), "{err}");
    let _ = std::fs::remove_dir_all(&scratch);
}

/// The cart's front over the LQR with `--{flag}=value` for each of `values` fails with a
/// message that `says` accepts, and without a panic.
fn assert_the_front_refuses(flag: &str, values: &[&str], says: impl Fn(&str, &str) -> bool) {
    let scratch = std::env::temp_dir().join(format!("needle-bad-{flag}-{}", std::process::id()));
    for value in values {
        let (ok, _, err) = run(&[
            "front",
            "--methods",
            "needle_second_over_lqr",
            &format!("--{flag}={value}"),
            "--out",
            scratch.to_str().unwrap(),
        ]);
        assert!(!ok, "--{flag} {value} was accepted");
        assert!(says(&err, value), "--{flag} {value}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let _ = std::fs::remove_dir_all(&scratch);
}

#[test]
fn a_front_refuses_a_gate_level_that_is_not_positive_and_finite() {
    assert_the_front_refuses("lqr-gate", &["0", "-1", "NaN", "inf"], |err, level| {
        err.contains("invalid gate level") && err.contains(level)
    });
}

#[test]
fn a_front_refuses_a_terminal_share_outside_zero_to_one() {
    assert_the_front_refuses(
        "lqr-terminal-share",
        &["-0.1", "1.5", "NaN", "inf"],
        |err, _| err.contains("LQR terminal share") && err.contains("must lie in [0, 1]"),
    );
}

#[test]
fn a_front_refuses_catch_levels_that_are_not_a_latch() {
    for (levels, named) in [
        ("1", "--lqr-catch"),
        ("1,2,3,4", "--lqr-catch"),
        ("10,5,1", "catch release level"),
        ("nan,5", "catch engage level"),
        ("-1,5", "catch engage level"),
        ("10,0", "catch hold level"),
    ] {
        assert_the_front_refuses("lqr-catch", &[levels], |err, _| err.contains(named));
    }
}

#[test]
fn a_swing_up_refuses_mass_factors_that_are_not_two_positive_finite_numbers() {
    for (factors, says) in [
        ("1", "takes two factors"),
        ("1,2,3", "takes two factors"),
        ("0,1", "must be finite and > 0"),
        ("1,-2", "must be finite and > 0"),
        ("NaN,1", "must be finite and > 0"),
        ("1,inf", "must be finite and > 0"),
        ("a,1", "invalid value"),
    ] {
        let output = Command::new(example("acrobot"))
            .args([
                "swing-up",
                "--duration",
                "0.01",
                &format!("--mass-scale={factors}"),
            ])
            .output()
            .expect("the acrobot example runs (cargo test builds it)");
        let err = String::from_utf8(output.stderr).expect("UTF-8");
        assert!(
            !output.status.success(),
            "--mass-scale {factors} was accepted"
        );
        assert!(err.contains(says), "--mass-scale {factors}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// A swing-up's needle settings are checked before anything runs: no table is started
/// for a λ₀ or an action count the controller would refuse.
#[test]
fn a_swing_up_refuses_a_bad_lambda_or_action_count_before_it_runs() {
    for (flag, says) in [
        ("--lambda=0", "--lambda: λ₀ must be finite and > 0"),
        ("--lambda=-1", "--lambda: λ₀ must be finite and > 0"),
        ("--lambda=NaN", "--lambda: λ₀ must be finite and > 0"),
        ("--lambda=inf", "--lambda: λ₀ must be finite and > 0"),
        ("--actions=0", "--actions: at least one action per sample"),
        ("--actions=-1", "invalid value"),
        ("--actions=1.5", "invalid value"),
    ] {
        let output = Command::new(example("acrobot"))
            .args(["swing-up", "--duration", "0.01", flag])
            .output()
            .expect("the acrobot example runs (cargo test builds it)");
        let (out, err) = (
            String::from_utf8(output.stdout).expect("UTF-8"),
            String::from_utf8(output.stderr).expect("UTF-8"),
        );
        assert!(!output.status.success(), "{flag} was accepted");
        assert!(err.contains(says), "{flag}: {err}");
        assert!(out.is_empty(), "{flag}: output before the error: {out}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// `runtime_versus_derived` refuses a round count that is not a positive whole number
/// with a clear error, before it times anything.
#[test]
fn the_runtime_comparison_refuses_a_bad_round_count() {
    for rounds in ["0", "-3", "1.5", "many"] {
        let output = Command::new(example("runtime_versus_derived"))
            .args(["--rounds", rounds])
            .output()
            .expect("the runtime_versus_derived example runs (cargo test builds it)");
        let err = String::from_utf8(output.stderr).expect("UTF-8");
        assert!(!output.status.success(), "--rounds {rounds} was accepted");
        assert!(
            err.starts_with("error: ") && err.contains("positive whole number"),
            "--rounds {rounds}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        assert!(
            output.stdout.is_empty(),
            "--rounds {rounds} timed something"
        );
    }
    let output = Command::new(example("runtime_versus_derived"))
        .arg("--rounds")
        .output()
        .expect("the example runs");
    assert!(
        !output.status.success(),
        "--rounds without a value was accepted"
    );
}
