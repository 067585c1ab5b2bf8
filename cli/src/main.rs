//! `lightglue`: DISK, ALIKED or SuperPoint + LightGlue matching on wgpu from the command
//! line (the crate lightglue-cli, with feature `hdf5` for hloc's h5 files).
//!
//! ```sh
//! cargo install lightglue-cli --features hdf5
//! lightglue match a.jpg b.jpg                    # matches.json and matches.png
//! lightglue match a.jpg b.jpg --extractor aliked-n16
//! lightglue match-features a.safetensors b.safetensors
//! lightglue pairs --images DIR --pairs pairs.txt --database out.db [--h5 OUT] [--shard i/n]
//! lightglue pairs --input-features colmap.db --exhaustive   # features COLMAP extracted
//! lightglue merge --database all.db s0.db s1.db
//! lightglue weights verify
//! ```
//!
//! Exit status: 0 when the work is done, 1 when it failed, 2 for bad input (a usage error, a
//! `--shard auto` without a job array, or pairs that failed or were rejected while the rest
//! of the job completed).

mod given;
mod job;
mod job_outputs;
mod match_features;
mod match_pair;
mod merge;
mod model_args;
mod output;
mod pair_list;
mod pairs;
mod progress;
mod shard;
mod weights;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Match images with DISK, ALIKED or SuperPoint + LightGlue on the GPU (WGSL on wgpu).
#[derive(Parser, Debug)]
#[command(name = "lightglue", version)]
struct Cli {
    /// Print no progress (errors and results only).
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Match two images: the matches as JSON and as a picture.
    Match(match_pair::Args),
    /// Match two feature files (safetensors) and write the result as JSON.
    MatchFeatures(match_features::Args),
    /// Match many image pairs into a COLMAP database and/or hloc's h5 files (resumable).
    Pairs(pairs::Args),
    /// Join the databases (or h5 folders) of shards into one, images matched by name.
    Merge(merge::Args),
    /// Manage the cache of released weights.
    Weights(weights::Args),
}

/// How work that did not fail ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// All of it was done.
    Done,
    /// Some of the input was rejected or failed (each reported) and the rest was done.
    Partial,
}

/// An error in what the user asked for rather than in doing it: exit status 2, as for clap's
/// own usage errors.
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let (name, result) = match cli.command {
        Command::Match(a) => ("match", match_pair::run(&a, cli.quiet)),
        Command::MatchFeatures(a) => ("match-features", match_features::run(&a, cli.quiet)),
        Command::Pairs(a) => ("pairs", pairs::run(&a, cli.quiet)),
        Command::Merge(a) => ("merge", merge::run(&a)),
        Command::Weights(a) => ("weights", weights::run(a)),
    };
    match result {
        Ok(Outcome::Done) => ExitCode::SUCCESS,
        Ok(Outcome::Partial) => ExitCode::from(2),
        Err(e) => {
            eprintln!("lightglue {name}: {}", one_line(&e));
            if e.downcast_ref::<BadInput>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// The error and its causes on one line (scripts and the tests read one), each cause once:
/// the library's messages already quote their sources' text.
fn one_line(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            if !text.is_empty() {
                text.push_str(": ");
            }
            text.push_str(&cause);
        }
    }
    text.replace('\n', " ")
}
