//! `trainer simulate`: closed-loop episodes from a scenario file, one CSV per episode and a
//! `metrics.json`.

use crate::episode_csv::to_csv;
use crate::files::{prepare_output_dir, read, write_atomic};
use crate::{SafetyArgs, SolverKind};
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use dcbf_core::closed_loop::EpisodeError;
use dcbf_core::hocbf::BarrierMode;
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::{EpisodeMetrics, SetMetrics};
use dcbf_core::nmpc::NmpcConfig;
use dcbf_core::policy::Policy;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::safety::Safety;
use dcbf_core::scenario::{parse_scenario_entries, Scenario};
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

/// Where `y` comes from: `model:DIR` or one of core's built-in references
/// ([`ReferenceSpec::NAMED`]: `adversarial`, `random`, `saturate-left`, `saturate-right`,
/// `zero`, `expert`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ReferenceArg {
    /// A model folder holding `model.json` and `model.safetensors`.
    Model(PathBuf),
    /// A built-in reference, by its name in [`ReferenceSpec::NAMED`].
    Named(&'static str),
}

impl ReferenceArg {
    /// `y = 0`.
    pub const ZERO: Self = Self::Named("zero");
}

impl std::str::FromStr for ReferenceArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(&name) = ReferenceSpec::NAMED.iter().find(|&&n| n == s) {
            return Ok(Self::Named(name));
        }
        match s.strip_prefix("model:") {
            Some(dir) if !dir.is_empty() => Ok(Self::Model(PathBuf::from(dir))),
            _ => Err(format!(
                "'{s}' is not a reference: use model:DIR or one of {}",
                ReferenceSpec::NAMED.join(", ")
            )),
        }
    }
}

impl std::fmt::Display for ReferenceArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Model(dir) => write!(f, "model:{}", dir.display()),
            Self::Named(name) => f.write_str(name),
        }
    }
}

/// Arguments of `trainer simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (JSON; format in the README's *Command line* section).
    #[arg(long)]
    pub scenarios: PathBuf,
    /// Which controller closes the loop.
    #[arg(long, value_enum)]
    pub controller: ControllerKind,
    /// What produces the reference y: model:DIR, adversarial (full authority toward the
    /// obstacle), random (seeded), saturate-left / saturate-right (full steering to one side and
    /// full throttle) or zero.
    #[arg(long, default_value = "adversarial")]
    pub reference: ReferenceArg,
    /// LiDAR noise level q in [0, 1] (0.4 = the paper's 40 %).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Integrator: adaptive dopri5, or a fixed-step method with --substeps per 0.1 s period.
    #[arg(long, value_enum, default_value = "dopri5")]
    pub solver: SolverKind,
    /// Fixed steps per 0.1 s period for rk4, rk38, euler and abm.
    #[arg(long, default_value_t = 10)]
    pub substeps: usize,
    /// The dCBF's barrier mode and feasibility rows; the entries are checked against its start
    /// set (for every controller), and in footprint mode every CSV gets a b_footprint column.
    /// The neural ODE and the NMPC do not use the rows.
    #[command(flatten)]
    pub safety: SafetyArgs,
    /// Skip the entries that are invalid or outside the start set (their 0-based indices go to
    /// metrics.json as "skipped") instead of rejecting the file.
    #[arg(long)]
    pub skip_invalid: bool,
    /// Output folder (`episodes/<controller>/NNNN.csv` and `metrics.json`).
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
    barrier: &'static str,
    feasibility: &'static str,
    /// 0-based indices of the entries `--skip-invalid` skipped.
    skipped: Vec<usize>,
    summary: SetMetrics,
    episodes: Vec<EpisodeEntry>,
}

/// `"on"` or `"off"`: whether `safety` has the feasibility rows.
pub(crate) fn feasibility_name(safety: &Safety) -> &'static str {
    if safety.feasibility.is_some() {
        "on"
    } else {
        "off"
    }
}

/// The reference of one episode (a model is parsed once and re-read from its bytes per episode).
#[derive(Clone)]
pub(crate) enum Source {
    Model {
        json: Vec<u8>,
        weights: Vec<u8>,
        barrier: BarrierMode,
    },
    Named(&'static str),
}

impl Source {
    pub(crate) fn load(arg: &ReferenceArg) -> anyhow::Result<Self> {
        Ok(match arg {
            ReferenceArg::Model(dir) => {
                let json = read(&dir.join("model.json"))?;
                let weights = read(&dir.join("model.safetensors"))?;
                let policy = Policy::from_bytes(&json, &weights)
                    .with_context(|| format!("model {}", dir.display()))?;
                Self::Model {
                    barrier: policy.config().barrier_mode(),
                    json,
                    weights,
                }
            }
            ReferenceArg::Named(name) => Self::Named(name),
        })
    }

    /// The note to print when a model trained in one barrier mode is run in another (allowed:
    /// the rows are the runner's), or `None`.
    pub(crate) fn mode_note(&self, what: &str, safety: &Safety) -> Option<String> {
        match self {
            Self::Model { barrier, .. } if *barrier != safety.barrier => Some(format!(
                "note: {what} was trained with the {} barrier; running it with --barrier {} (the rows are this run's)",
                barrier.name(),
                safety.barrier.name()
            )),
            _ => None,
        }
    }

    fn spec(&self) -> anyhow::Result<ReferenceSpec> {
        Ok(match self {
            Self::Model { json, weights, .. } => {
                ReferenceSpec::Policy(Box::new(Policy::from_bytes(json, weights)?))
            }
            Self::Named(name) => ReferenceSpec::named(name)
                .ok_or_else(|| anyhow::anyhow!("no built-in reference {name:?}"))?,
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
    let mut diverged = None;
    let clock = Instant::now();
    while !sim.done() {
        match sim.advance_timed(&mut || clock.elapsed().as_secs_f64()) {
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
    let mut metrics = sim.metrics();
    metrics.diverged = diverged;
    let times = sim.step_times().to_vec();
    Ok((to_csv(sim.samples(), cfg.safety.barrier), metrics, times))
}

/// `episodes/<controller>/NNNN.csv` under `out`.
pub fn episode_path(out: &Path, controller: &str, index: usize) -> PathBuf {
    out.join("episodes")
        .join(controller)
        .join(format!("{index:04}.csv"))
}

/// Runs `trainer simulate`, its notes (a skipped entry, a model of the other barrier mode) on
/// stderr.
pub fn run(args: &SimulateArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    args.run(out, &mut std::io::stderr())
}

impl SimulateArgs {
    /// Runs `trainer simulate`, writing the report to `out` and one-line notes to `notes`.
    pub fn run(&self, out: &mut dyn Write, notes: &mut dyn Write) -> anyhow::Result<()> {
        run_with_notes(self, out, notes)
    }
}

fn run_with_notes(
    args: &SimulateArgs,
    out: &mut dyn Write,
    notes: &mut dyn Write,
) -> anyhow::Result<()> {
    if !(args.noise.is_finite() && (0.0..=1.0).contains(&args.noise)) {
        bail!("--noise must be in [0, 1], got {}", args.noise);
    }
    let case = CaseStudy::default();
    let safety = args.safety.safety();
    let file = || args.scenarios.display().to_string();
    let entries =
        parse_scenario_entries(&read(&args.scenarios)?, &case, &safety).with_context(file)?;
    let total = entries.len();
    // (index in the file, scenario): an episode's CSV is named by its entry's index.
    let mut scenarios: Vec<(usize, Scenario)> = Vec::with_capacity(total);
    let mut skipped = Vec::new();
    let mut first_reason = None;
    for (i, entry) in entries.into_iter().enumerate() {
        match entry {
            Ok(s) => scenarios.push((i, s)),
            Err(e) if args.skip_invalid => {
                skipped.push(i);
                first_reason.get_or_insert(e);
            }
            Err(e) => return Err(anyhow::Error::new(e).context(file())),
        }
    }
    if let Some(first) = &first_reason {
        if scenarios.is_empty() {
            bail!(
                "{}: every one of its {total} entries is invalid or outside the start set (first: {first})",
                file()
            );
        }
        writeln!(
            notes,
            "simulate: skipped {} of {total} entries of {} (invalid or outside the {} start set; their indices are in metrics.json), first: {first}",
            skipped.len(),
            file(),
            safety.barrier.name(),
        )?;
    }
    let source = Source::load(&args.reference)?;
    if let (ControllerKind::Dcbf, ReferenceArg::Model(dir)) = (args.controller, &args.reference) {
        if let Some(note) = source.mode_note(&format!("the model in {}", dir.display()), &safety) {
            writeln!(notes, "{note}")?;
        }
    }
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
        safety: safety.clone(),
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
        .map(|(i, scenario)| {
            let (csv, metrics, times) =
                run_one(&cfg, scenario, &source).with_context(|| format!("scenario {i}"))?;
            write_atomic(&episode_path(&args.out, name, *i), csv.as_bytes())?;
            bar.inc(1);
            Ok((metrics, times))
        })
        .collect();
    bar.finish_and_clear();
    let mut episodes = Vec::with_capacity(results.len());
    let mut all_times = Vec::new();
    for ((i, scenario), r) in scenarios.iter().zip(results) {
        let (metrics, times) = r?;
        all_times.extend(times);
        episodes.push(EpisodeEntry {
            index: *i,
            seed: scenario.seed,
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
        barrier: safety.barrier.name(),
        feasibility: feasibility_name(&safety),
        skipped: skipped.clone(),
        summary: summary.clone(),
        episodes,
    };
    write_atomic(
        &args.out.join("metrics.json"),
        serde_json::to_string_pretty(&file)?.as_bytes(),
    )?;
    let footprint = match safety.barrier {
        BarrierMode::Disk => String::new(),
        BarrierMode::Footprint => format!(
            ", min b_footprint = {:.4e}",
            per.iter()
                .map(|m| m.min_b_items)
                .fold(f64::INFINITY, f64::min)
        ),
    };
    writeln!(
        out,
        "{name}: {} episodes{}, min b = {:.4e} (mean {:.3} ± {:.3}){footprint}, collisions {}, relaxed {}, bound violations {}, overtakes {}, diverged {}, step median {:.1} µs, p99 {:.1} µs -> {}",
        summary.episodes,
        if skipped.is_empty() {
            String::new()
        } else {
            format!(" ({} skipped)", skipped.len())
        },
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

#[cfg(test)]
#[test]
fn the_cli_spells_the_references_as_core_does() {
    for name in dcbf_core::simulator::ReferenceSpec::NAMED {
        let arg: ReferenceArg = name.parse().unwrap();
        assert_eq!(arg.to_string(), name);
    }
}
