//! The dcbf command line, as a library so that end-to-end tests can drive it in-process.

mod audit;
pub mod dataset;
pub mod episode_csv;
pub mod eval;
pub mod files;
mod generate;
pub mod model;
pub mod plots;
mod reproduce;
mod scenarios;
mod simulate;
mod soak;
pub mod train;

pub use audit::{AuditArgs, SolverKind};
pub use generate::{expert_episodes, GenerateArgs};
pub use reproduce::ReproduceArgs;
pub use scenarios::ScenariosArgs;
pub use simulate::{episode_path, ControllerKind, ReferenceArg, SimulateArgs};
pub use soak::SoakArgs;
pub use train::{ModelArg, ThetaArg, TrainArgs, TrainSolver};

use clap::{Parser, Subcommand};
use std::io::Write;

/// Safe neural control for non-affine systems: differentiable high-order CBFs.
#[derive(Debug, Parser)]
#[command(name = "trainer", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the dCBF safety filter (or no filter) in closed loop on seeded starts with a built-in
    /// reference, and report the minimum of `b` over every 0.01 s sample, QP relaxations and
    /// control-bound violations.
    Audit(AuditArgs),
    /// Run closed-loop episodes of a controller on the scenarios of a file; writes one CSV per
    /// episode (episodes/<controller>/NNNN.csv) and metrics.json.
    Simulate(SimulateArgs),
    /// Write a scenario file of seeded safe starts from the default sampler.
    Scenarios(ScenariosArgs),
    /// Generate expert data: the NMPC in closed loop from seeded starts, one safetensors file
    /// per episode and a manifest (resumable).
    Generate(GenerateArgs),
    /// The safety guarantee at scale: 10,000 seeded dCBF episodes over references, LiDAR noise up
    /// to 60 %, one or two obstacles and both integrators, every 0.01 s sample audited.
    Soak(SoakArgs),
    /// Train the neural ODE or the dCBF model by imitation of the expert dataset (candle;
    /// gradients through the ODE solver's stages and the QP); keeps the best epoch by
    /// validation loss, a resumable checkpoint, the history and a loss plot.
    Train(TrainArgs),
    /// Run NMPC, the neural ODE and the dCBF model in closed loop on the same scenarios with the
    /// adaptive and the fixed-step solver; write the paper's Table I (table.md), metrics.json,
    /// the episode CSVs and plots.
    Eval(eval::EvalArgs),
    /// The whole pipeline in one command: generate → train both models → eval → (optionally)
    /// export the models for the page; `--quick` for a few-minute version.
    Reproduce(ReproduceArgs),
}

/// Runs a parsed command line, writing its report to `out`.
pub fn run(cli: &Cli, out: &mut dyn Write) -> anyhow::Result<()> {
    match &cli.command {
        Command::Audit(args) => audit::run(args, out),
        Command::Simulate(args) => simulate::run(args, out),
        Command::Scenarios(args) => scenarios::run(args, out),
        Command::Generate(args) => generate::run(args, out),
        Command::Soak(args) => soak::run(args, out),
        Command::Train(args) => train::run(args, out),
        Command::Eval(args) => eval::run(args, out),
        Command::Reproduce(args) => reproduce::run(args, out),
    }
}
