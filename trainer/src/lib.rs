//! The dcbf command line, as a library so that end-to-end tests can drive it in-process.

mod audit;
pub mod dagger;
pub mod dataset;
pub mod episode_csv;
pub mod eval;
pub mod files;
mod generate;
pub mod model;
pub mod open_loop;
pub mod plots;
mod reproduce;
mod scenarios;
mod simulate;
mod soak;
mod starts;
pub mod train;

pub use audit::{AuditArgs, SolverKind};
pub use generate::{expert_episodes, GenerateArgs};
pub use reproduce::ReproduceArgs;
pub use scenarios::ScenariosArgs;
pub use simulate::{episode_path, ControllerKind, ReferenceArg, SimulateArgs};
pub use soak::SoakArgs;
pub use train::{ModelArg, ObservationArg, ThetaArg, TrainArgs, TrainSolver};

use clap::{Args, Parser, Subcommand, ValueEnum};
use dcbf_core::feasibility::FeasibilityConfig;
use dcbf_core::hocbf::BarrierMode;
use dcbf_core::safety::Safety;
use std::io::Write;

/// `--barrier`: which part of the ego the dCBF rows keep out of the obstacles' disks.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum BarrierArg {
    /// The paper's: the ego's centre outside the disk.
    #[default]
    Disk,
    /// The ego's true rectangle: its four corners outside a disk enlarged to cover the edges.
    Footprint,
}

impl BarrierArg {
    /// The core's mode.
    pub fn mode(self) -> BarrierMode {
        match self {
            Self::Disk => BarrierMode::Disk,
            Self::Footprint => BarrierMode::Footprint,
        }
    }
}

/// `--feasibility`: whether the QP gets the backup manoeuvres' certificate rows.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum FeasibilityArg {
    /// The certificate rows keep the QP feasible from every start in the guarantee's set.
    #[default]
    On,
    /// The paper's QP: dCBF rows and control-bound rows only (may become infeasible).
    Off,
}

/// The safety options shared by the subcommands that run the dCBF filter.
#[derive(Clone, Copy, Debug, Default, Args)]
pub struct SafetyArgs {
    /// Barrier mode of the dCBF rows: disk (the paper's) or footprint (the car's rectangle).
    #[arg(long, value_enum, default_value = "disk")]
    pub barrier: BarrierArg,
    /// Feasibility rows of the backup manoeuvres (on), or the paper's QP alone (off).
    #[arg(long, value_enum, default_value = "on")]
    pub feasibility: FeasibilityArg,
}

impl SafetyArgs {
    /// The core's setting.
    pub fn safety(&self) -> Safety {
        Safety {
            barrier: self.barrier.mode(),
            feasibility: match self.feasibility {
                FeasibilityArg::On => Some(FeasibilityConfig::default()),
                FeasibilityArg::Off => None,
            },
        }
    }
}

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
    /// Run the dCBF safety filter (or no filter) in closed loop on seeded starts inside the
    /// guarantee's start set with a built-in reference, and report the minimum of `b` over every
    /// 0.01 s sample, QP relaxations, control-bound violations and contacts; exits non-zero on
    /// a breach of the guarantee (unless `--allow-violations` or `--no-filter`).
    Audit(AuditArgs),
    /// Run closed-loop episodes of a controller on the scenarios of a file; writes one CSV per
    /// episode (`episodes/<controller>/NNNN.csv`) and `metrics.json`.
    Simulate(SimulateArgs),
    /// Write a scenario file of seeded safe starts from the default sampler.
    Scenarios(ScenariosArgs),
    /// Generate expert data: the NMPC in closed loop from seeded starts, one safetensors file
    /// per episode and a manifest (resumable).
    Generate(GenerateArgs),
    /// The stress suite of the safety guarantee: 10,080 seeded dCBF episodes over start families
    /// (behind, beside, ahead of the vehicle, on the start set's boundary), references
    /// (adversarial, steering-saturating, random, random-weight networks at 0–60 % LiDAR noise),
    /// one or two vehicles and both integrators, every 0.01 s sample audited; exits non-zero on a
    /// breach of the guarantee (unless `--allow-violations`).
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
    /// DAgger: roll the model out in closed loop from wide starts, label the states it visited
    /// with the NMPC expert, aggregate, retrain (warm-started); each round evaluated on a fixed
    /// set of wide starts next to the expert (history.json); resumable, deterministic.
    Dagger(dagger::DaggerArgs),
    /// Print a completion script for a shell (bash, zsh, fish, powershell, elvish) to stdout:
    /// `trainer completions bash > ~/.local/share/bash-completion/completions/trainer`.
    Completions(CompletionsArgs),
}

/// Arguments of `trainer completions`.
#[derive(Debug, clap::Args)]
pub struct CompletionsArgs {
    /// The shell.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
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
        Command::Dagger(args) => dagger::run(args, out),
        Command::Completions(args) => {
            use clap::CommandFactory;
            let mut cmd = Cli::command();
            clap_complete::generate(args.shell, &mut cmd, "trainer", out);
            Ok(())
        }
    }
}
