//! `trainer simulate`: closed-loop episodes from a scenario file, one CSV per episode and a
//! `metrics.json`.

use crate::episode_csv::to_csv;
use crate::files::{prepare_output_dir, read, write_atomic};
use crate::SolverKind;
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use dcbf_core::closed_loop::EpisodeError;
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::{EpisodeMetrics, SetMetrics};
use dcbf_core::nmpc::NmpcConfig;
use dcbf_core::policy::Policy;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::scenario::{parse_scenarios, Scenario};
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, SimError, Simulation};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The controllers `simulate` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ControllerKind {
    /// The plain neural ODE `u̇ = y`.
    Node,
    /// The dCBF model `u̇ = BarrierNet(x, u, y)`.
    Dcbf,
    /// The NMPC expert (the reference is ignored).
    Nmpc,
}

impl ControllerKind {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::Node => "node",
            Self::Dcbf => "dcbf",
            Self::Nmpc => "nmpc",
        }
    }
}

/// Where `y` comes from: `model:DIR`, `adversarial`, `random` or `zero`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ReferenceArg {
    /// A model folder holding `model.json` and `model.safetensors`.
    Model(PathBuf),
    /// Full authority toward the obstacle.
    Adversarial,
    /// Seeded noise (each scenario's seed).
    Random,
    /// Hold the controls.
    Zero,
}

impl std::str::FromStr for ReferenceArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "adversarial" => Ok(Self::Adversarial),
            "random" => Ok(Self::Random),
            "zero" => Ok(Self::Zero),
            _ => match s.strip_prefix("model:") {
                Some(dir) if !dir.is_empty() => Ok(Self::Model(PathBuf::from(dir))),
                _ => Err(format!(
                    "'{s}' is not a reference: use model:DIR, adversarial, random or zero"
                )),
            },
        }
    }
}

impl std::fmt::Display for ReferenceArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Model(dir) => write!(f, "model:{}", dir.display()),
            Self::Adversarial => f.write_str("adversarial"),
            Self::Random => f.write_str("random"),
            Self::Zero => f.write_str("zero"),
        }
    }
}

/// Arguments of `trainer simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (JSON, DESIGN.md §5).
    #[arg(long)]
    pub scenarios: PathBuf,
    /// Which controller closes the loop.
    #[arg(long, value_enum)]
    pub controller: ControllerKind,
    /// What produces the reference y: model:DIR, adversarial, random or zero.
    #[arg(long, default_value = "adversarial")]
    pub reference: ReferenceArg,
    /// LiDAR noise level q in [0, 1] (0.4 = the paper's 40 %).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Integrator: adaptive dopri5, or fixed-step rk4 / abm with --substeps per 0.1 s period.
    #[arg(long, value_enum, default_value = "dopri5")]
    pub solver: SolverKind,
    /// Fixed steps per 0.1 s period for rk4, euler and abm.
    #[arg(long, default_value_t = 10)]
    pub substeps: usize,
    /// Output folder (episodes/<controller>/NNNN.csv and metrics.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Write into an output folder that already holds data.
    #[arg(long)]
    pub force: bool,
}

/// One episode's entry in `metrics.json`.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct EpisodeEntry {
    /// The scenario's index.
    pub index: usize,
    /// The scenario's seed.
    pub seed: u64,
    /// What the episode did.
    #[serde(flatten)]
    pub metrics: EpisodeMetrics,
}

#[derive(Debug, Serialize)]
struct MetricsFile<'a> {
    controller: &'a str,
    reference: String,
    solver: String,
    noise: f64,
    summary: SetMetrics,
    episodes: Vec<EpisodeEntry>,
}

/// The reference of one episode (a model is parsed once and re-read from its bytes per episode).
pub(crate) enum Source {
    Model { json: Vec<u8>, weights: Vec<u8> },
    Adversarial,
    Random,
    Zero,
}

impl Source {
    pub(crate) fn load(arg: &ReferenceArg) -> anyhow::Result<Self> {
        Ok(match arg {
            ReferenceArg::Model(dir) => {
                let json = read(&dir.join("model.json"))?;
                let weights = read(&dir.join("model.safetensors"))?;
                Policy::from_bytes(&json, &weights)
                    .with_context(|| format!("model {}", dir.display()))?;
                Self::Model { json, weights }
            }
            ReferenceArg::Adversarial => Self::Adversarial,
            ReferenceArg::Random => Self::Random,
            ReferenceArg::Zero => Self::Zero,
        })
    }

    fn spec(&self) -> anyhow::Result<ReferenceSpec> {
        Ok(match self {
            Self::Model { json, weights } => {
                ReferenceSpec::Policy(Box::new(Policy::from_bytes(json, weights)?))
            }
            Self::Adversarial => ReferenceSpec::Adversarial,
            Self::Random => ReferenceSpec::Random,
            Self::Zero => ReferenceSpec::Zero,
        })
    }
}

/// Runs one scenario; returns its samples' CSV, its metrics and its step times.
///
/// The plain neural ODE has no bound on the steering angle, so its integration can diverge
/// (`tan δ` → ∞): that ends the episode early and is reported, not an error. Anything else that
/// fails is an error.
pub(crate) fn run_one(
    cfg: &SimConfig,
    scenario: &Scenario,
    source: &Source,
) -> anyhow::Result<(String, EpisodeMetrics, Vec<f64>)> {
    let mut sim = Simulation::new(cfg.clone(), scenario, source.spec()?)?;
    let mut times = Vec::with_capacity(cfg.case.periods);
    let mut diverged = None;
    while !sim.done() {
        let start = Instant::now();
        let advanced = sim.advance();
        times.push(start.elapsed().as_secs_f64());
        match advanced {
            Ok(()) => sim.record()?,
            Err(SimError::Episode(EpisodeError::Integrate(e)))
                if cfg.controller == Controller::NeuralOde =>
            {
                sim.record()?;
                diverged = Some(e.to_string());
                break;
            }
            Err(e) => return Err(e.into()),
        }
    }
    let mut metrics = sim.metrics(&times);
    metrics.diverged = diverged;
    Ok((to_csv(sim.samples()), metrics, times))
}

/// `episodes/<controller>/NNNN.csv` under `out`.
pub fn episode_path(out: &Path, controller: &str, index: usize) -> PathBuf {
    out.join("episodes")
        .join(controller)
        .join(format!("{index:04}.csv"))
}

/// Runs `trainer simulate`.
pub fn run(args: &SimulateArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if !(args.noise.is_finite() && (0.0..=1.0).contains(&args.noise)) {
        bail!("--noise must be in [0, 1], got {}", args.noise);
    }
    let case = CaseStudy::default();
    let scenarios = parse_scenarios(&read(&args.scenarios)?, &case)
        .with_context(|| format!("{}", args.scenarios.display()))?;
    let source = Source::load(&args.reference)?;
    let cfg = SimConfig {
        case,
        lidar: LidarConfig {
            noise: args.noise,
            ..LidarConfig::default()
        },
        method: args.solver.method(args.substeps)?,
        controller: match args.controller {
            ControllerKind::Node => Controller::NeuralOde,
            ControllerKind::Dcbf => Controller::Dcbf,
            ControllerKind::Nmpc => Controller::Nmpc(NmpcConfig::default()),
        },
        safety: Default::default(),
    };
    prepare_output_dir(&args.out, args.force)?;
    let name = args.controller.name();
    let bar = ProgressBar::new(scenarios.len() as u64).with_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} episodes {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(format!("simulate {name}"));
    let results: Vec<anyhow::Result<(EpisodeMetrics, Vec<f64>)>> = scenarios
        .par_iter()
        .enumerate()
        .map(|(i, scenario)| {
            let (csv, metrics, times) =
                run_one(&cfg, scenario, &source).with_context(|| format!("scenario {i}"))?;
            write_atomic(&episode_path(&args.out, name, i), csv.as_bytes())?;
            bar.inc(1);
            Ok((metrics, times))
        })
        .collect();
    bar.finish_and_clear();
    let mut episodes = Vec::with_capacity(results.len());
    let mut all_times = Vec::new();
    for (i, r) in results.into_iter().enumerate() {
        let (metrics, times) = r?;
        all_times.extend(times);
        episodes.push(EpisodeEntry {
            index: i,
            seed: scenarios[i].seed,
            metrics,
        });
    }
    let per: Vec<EpisodeMetrics> = episodes.iter().map(|e| e.metrics.clone()).collect();
    let summary = SetMetrics::from_episodes(&per, &all_times);
    let file = MetricsFile {
        controller: name,
        reference: args.reference.to_string(),
        solver: format!("{:?}", cfg.method),
        noise: args.noise,
        summary: summary.clone(),
        episodes,
    };
    write_atomic(
        &args.out.join("metrics.json"),
        serde_json::to_string_pretty(&file)?.as_bytes(),
    )?;
    writeln!(
        out,
        "{name}: {} episodes, min b = {:.4e} (mean {:.3} ± {:.3}), collisions {}, relaxed {}, bound violations {}, overtakes {}, diverged {}, step median {:.1} µs, p99 {:.1} µs -> {}",
        summary.episodes,
        summary.safety,
        summary.conser_mean,
        summary.conser_std,
        summary.collisions,
        summary.relaxed_episodes,
        summary.bound_violations,
        summary.overtakes,
        summary.diverged,
        summary.step_time_median.unwrap_or(f64::NAN) * 1e6,
        summary.step_time_p99.unwrap_or(f64::NAN) * 1e6,
        args.out.display()
    )?;
    Ok(())
}
