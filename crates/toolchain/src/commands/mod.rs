//! One handler a subcommand.

mod add_template;
mod eval;
mod gen_demos;
mod gen_occlusions;
mod gen_soles;
mod import_coco;
mod interop;
mod learn_orientation;
mod merge_shards;
mod predict_pose;
mod render_tool;
mod seal;
mod train;

use crate::cli::{Cli, Command};
use std::process::ExitCode;

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::GenSoles(a) => gen_soles::run(a),
        Command::GenOcclusions(a) => gen_occlusions::run(a),
        Command::RenderTool(a) => render_tool::run(a),
        Command::GenDemos(a) => gen_demos::run(a),
        Command::LearnOrientation(a) => learn_orientation::run(a),
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(*a),
        Command::PredictPose(a) => predict_pose::run(a),
        Command::AddTemplate(a) => add_template::run(a),
        Command::MergeShards(a) => merge_shards::run(a),
        Command::Import(a) => interop::import(a),
        Command::Export(a) => interop::export(a),
        Command::Seal(a) => seal::run(a),
    }
}
