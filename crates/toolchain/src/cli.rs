//! The command line, in one place.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

/// The sole deburring toolchain: synthetic data, training and evaluation.
#[derive(Debug, Parser)]
#[command(name = "toolchain", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Procedural top-view sole scenes with burrs, clamps and three lighting
    /// conditions, with COCO annotations, full masks, truth and templates.
    GenSoles(GenSolesArgs),
    /// Writes the COCO files of a dataset generated in shards (`gen-soles --shard`).
    MergeShards(MergeShardsArgs),
}

/// Options common to long-running commands.
#[derive(Debug, Args)]
pub struct Common {
    /// No progress bar and no summary line.
    #[arg(long, short)]
    pub quiet: bool,
}

/// `gen-soles`.
#[derive(Debug, Args)]
pub struct GenSolesArgs {
    /// Output folder: new, empty, or holding this same dataset (shards, re-runs).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of scenes (split 80/10/10; a test scene gives three images).
    #[arg(long, default_value_t = 1000)]
    pub n: u64,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Write only shard I of N (I from 0), for job arrays; then run merge-shards.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// A camera.json (fixed camera) to use instead of the default RealSense one.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    #[command(flatten)]
    pub common: Common,
}

/// `merge-shards`.
#[derive(Debug, Args)]
pub struct MergeShardsArgs {
    /// The dataset folder the shards wrote into.
    pub dir: PathBuf,
}
