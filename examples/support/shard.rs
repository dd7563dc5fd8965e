//! Sweeps that outgrow one machine: `--shard K/N` runs the trials i with
//! i mod N = K − 1 and prints one JSON line per trial; `merge <sweep> FILES…`
//! assembles the lines of all N shards into exactly what the unsharded run writes.
//!
//! A sweep is a list of trials fixed by its configuration (the flags that define it).
//! Every trial's result is a JSON value, and the unsharded run assembles the same
//! values the merge reads back (floats round-trip exactly: serde_json's
//! `float_roundtrip`), so the two give the same JSON, CSV and plots bit for bit.

use super::Output;
use rayon::prelude::*;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::error::Error;
use std::io::BufRead;
use std::path::PathBuf;

/// A boxed error that can cross threads.
pub type TrialError = Box<dyn Error + Send + Sync>;

/// `K/N`: the K-th of N shards (K = 1..=N).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// K.
    pub index: usize,
    /// N.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("--shard {s:?}: expected K/N with 1 ≤ K ≤ N, e.g. 2/3");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            k.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if index == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    /// Whether trial `i` runs in this shard: i mod N = K − 1.
    pub fn owns(&self, trial: usize) -> bool {
        trial % self.count == self.index - 1
    }
}

/// The flag every sweep takes (`#[command(flatten)]`).
#[derive(clap::Args, Clone, Debug)]
pub struct ShardArgs {
    /// Run only the trials i with i mod N = K − 1 and print one JSON line per trial
    /// (for `merge`)
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
}

/// The arguments of `merge`.
#[derive(clap::Args, Clone, Debug)]
pub struct MergeArgs {
    /// The sweep the shards ran
    pub sweep: String,
    /// The JSON-lines files of the shards, in any order
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

/// A sweep: trials fixed by a configuration, each giving a JSON value, and the
/// assembly of all of them into the outputs.
pub trait Sweep: Sync {
    /// The configuration: the flags that fix the trials.
    type Config: Serialize + DeserializeOwned;
    /// The sweep's name, as on the command line.
    const NAME: &'static str;
    /// The configuration of this sweep.
    fn config(&self) -> &Self::Config;
    /// The number of trials.
    fn trials(&self) -> usize;
    /// How many trials, from the first, run alone and in order before the rest run in
    /// parallel (timed trials).
    fn sequential_trials(&self) -> usize {
        0
    }
    /// Runs trial `i`.
    fn run_trial(&self, i: usize) -> Result<Value, TrialError>;
    /// Writes the outputs from the results of every trial, in order.
    fn assemble(&self, out: &Output, results: &[Value]) -> Result<(), Box<dyn Error>>;
}

/// Runs `sweep`: all of it and assembles, or one shard and prints its lines.
pub fn run_sweep<W: Sweep>(
    sweep: &W,
    out: &Output,
    shard: Option<Shard>,
) -> Result<(), Box<dyn Error>> {
    let n = sweep.trials();
    let owned: Vec<usize> = (0..n)
        .filter(|&i| shard.is_none_or(|s| s.owns(i)))
        .collect();
    let sequential = sweep.sequential_trials();
    let bar = if shard.is_some() {
        indicatif::ProgressBar::hidden()
    } else {
        out.progress(owned.len() as u64, "trials")
    };
    let mut results = Vec::with_capacity(owned.len());
    for &i in owned.iter().filter(|&&i| i < sequential) {
        results.push(sweep.run_trial(i).map_err(|e| e.to_string())?);
        bar.inc(1);
    }
    let parallel: Vec<Value> = owned
        .par_iter()
        .filter(|&&i| i >= sequential)
        .map(|&i| {
            let r = sweep.run_trial(i);
            bar.inc(1);
            r
        })
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    results.extend(parallel);
    match shard {
        None => sweep.assemble(out, &results),
        Some(_) => {
            let config = serde_json::to_value(sweep.config())?;
            for (i, result) in owned.iter().zip(results) {
                println!(
                    "{}",
                    json!({"sweep": W::NAME, "config": config, "trial": i, "trials": n, "result": result})
                );
            }
            Ok(())
        }
    }
}

/// Reads the shards' lines and returns the configuration and every trial's result
/// in order.
///
/// # Errors
/// A line of another sweep or configuration (foreign), a trial twice (duplicated),
/// a trial missing, or a line that is not a trial of this sweep: each named.
pub fn read_shards<C: DeserializeOwned>(
    name: &str,
    files: &[PathBuf],
) -> Result<(C, Vec<Value>), Box<dyn Error>> {
    let mut config: Option<Value> = None;
    let mut total: Option<usize> = None;
    let mut results: BTreeMap<usize, Value> = BTreeMap::new();
    for file in files {
        let reader = std::io::BufReader::new(
            std::fs::File::open(file).map_err(|e| format!("{}: {e}", file.display()))?,
        );
        for (line_number, line) in reader.lines().enumerate() {
            let line = line?;
            if line.trim().is_empty() {
                continue;
            }
            let at = format!("{}:{}", file.display(), line_number + 1);
            let value: Value = serde_json::from_str(&line)
                .map_err(|e| format!("{at}: not a JSON trial line: {e}"))?;
            let trial = value["trial"]
                .as_u64()
                .ok_or_else(|| format!("{at}: no trial index"))? as usize;
            if value["sweep"] != name {
                return Err(format!(
                    "{at}: trial {trial} is foreign: it belongs to sweep {}, not {name}",
                    value["sweep"]
                )
                .into());
            }
            match &config {
                None => config = Some(value["config"].clone()),
                Some(c) if *c != value["config"] => {
                    return Err(format!(
                        "{at}: trial {trial} is foreign: it was run with configuration {}, the first line with {c}",
                        value["config"]
                    )
                    .into());
                }
                Some(_) => {}
            }
            let trials = value["trials"]
                .as_u64()
                .ok_or_else(|| format!("{at}: no trial count"))? as usize;
            if *total.get_or_insert(trials) != trials || trial >= trials {
                return Err(format!(
                    "{at}: trial {trial} is foreign: of {trials} trials, not {}",
                    total.unwrap_or(trials)
                )
                .into());
            }
            if results.insert(trial, value["result"].clone()).is_some() {
                return Err(format!("{at}: trial {trial} is duplicated").into());
            }
        }
    }
    let (Some(config), Some(total)) = (config, total) else {
        return Err(format!("no trials of sweep {name} in {files:?}").into());
    };
    if let Some(missing) = (0..total).find(|i| !results.contains_key(i)) {
        let count = (0..total).filter(|i| !results.contains_key(i)).count();
        return Err(format!(
            "trial {missing} is missing ({count} of {total} trials missing from the shards)"
        )
        .into());
    }
    Ok((
        serde_json::from_value(config)?,
        results.into_values().collect(),
    ))
}
