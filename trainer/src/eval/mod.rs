//! `trainer eval`: NMPC, the neural ODE and the dCBF model in closed loop on the same
//! scenarios, with the adaptive and the fixed-step solver; the paper's Table I (and more) as
//! `table.md`, `metrics.json`, the episode CSVs and plots.
//!
//! Honest numbers: `table.md` is computed from the CSVs this command wrote (min `b`, collisions
//! of the true rectangles, overtakes, deviation from the NMPC trajectory) plus, for what a CSV
//! does not hold (time per step, QP relaxations), `metrics.json`; [`table_from_dir`] recomputes
//! it from the folder alone, and a test checks the two agree.
//!
//! One job per file: `args` (the flags), `table` (Table I from a folder), `figures` (the plots);
//! this file the run: the scenarios, every method's episodes, `metrics.json`.

use crate::episode_csv::{col, parse_csv, Row};
use crate::files::{prepare_output_dir, read, write_atomic};
use crate::plots::{save, Curve, Histogram, LinePlot, RoadGrid, RoadView, Shape, Stacked};
use crate::scenarios::sample_with;
use crate::simulate::{
    episode_path, feasibility_name, run_one, ControllerKind, EpisodeEntry, ReferenceArg, Source,
};
use crate::SafetyArgs;
use anyhow::{bail, Context};
use clap::Args;
use dcbf_core::geometry::Rect;
use dcbf_core::integrator::Method;
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::{EgoShape, EpisodeMetrics, Sample, SetMetrics};
use dcbf_core::nmpc::NmpcConfig;
use dcbf_core::policy::Policy;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::safety::Safety;
use dcbf_core::scenario::{parse_scenarios_with, Scenario};
use dcbf_core::simulator::{Controller, SimConfig};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

mod args;
mod figures;
mod table;

pub use args::{EvalArgs, FixedSolver};
use figures::plots;
use table::read_run_csvs;
pub use table::{csv_metrics, table_from_dir, table_rows};

/// One run: a controller with a solver.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunRecord {
    /// Folder name under `episodes/`: `nmpc`, `node`, `dcbf` (adaptive), `node-<fixed>`,
    /// `dcbf-<fixed>` (e.g. `dcbf-safe`).
    pub name: String,
    /// The fixed-step integrator's name ([`FixedSolver::name`]); absent for the adaptive
    /// solver and the NMPC.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fixed: Option<String>,
    /// The controller.
    pub controller: String,
    /// The integrator.
    pub solver: String,
    /// The set's metrics as measured live.
    pub summary: SetMetrics,
    /// Every episode's.
    pub episodes: Vec<EpisodeEntry>,
}

/// `metrics.json`.
#[derive(Debug, Serialize, Deserialize)]
pub struct EvalFile {
    /// Where the scenarios came from.
    pub scenarios: String,
    /// How many.
    pub count: usize,
    /// LiDAR noise level.
    pub noise: f64,
    /// The dCBF's barrier mode, `disk` or `footprint` (absent in files written before it was
    /// recorded: the disk).
    #[serde(default)]
    pub barrier: Option<String>,
    /// Whether the dCBF's QP had the feasibility rows, `on` or `off`.
    #[serde(default)]
    pub feasibility: Option<String>,
    /// The runs, in table order.
    pub runs: Vec<RunRecord>,
}

/// One row of the table, computed from a run's CSVs (and its timing from `metrics.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TableRow {
    /// Run name.
    pub name: String,
    /// Conser.: mean of per-episode min `b`.
    pub conser_mean: f64,
    /// Its standard deviation.
    pub conser_std: f64,
    /// Safety: min over episodes.
    pub safety: f64,
    /// Episodes with a collision of the true rectangles.
    pub collisions: usize,
    /// Episodes with a relaxed QP.
    pub relaxed: usize,
    /// Overtakes completed.
    pub overtakes: usize,
    /// Mean distance to the NMPC's position at the same time, m.
    pub deviation: Option<f64>,
    /// Median time per control step, s.
    pub step_median: Option<f64>,
    /// 99th percentile, s.
    pub step_p99: Option<f64>,
    /// Episodes.
    pub episodes: usize,
}

fn scenarios_of(
    args: &EvalArgs,
    case: &CaseStudy,
    safety: &Safety,
) -> anyhow::Result<(Vec<Scenario>, String)> {
    let scenarios = match &args.scenarios {
        Some(p) => {
            let s = parse_scenarios_with(&read(p)?, case, safety)
                .with_context(|| p.display().to_string())?;
            (s, p.display().to_string())
        }
        None => {
            if args.count == 0 {
                bail!("--count must be at least 1");
            }
            (
                sample_with(args.count, args.seed, safety)?,
                format!("default sampler, seed {}", args.seed),
            )
        }
    };
    if let Some(i) = scenarios
        .0
        .iter()
        .position(|s| !s.extra_obstacles.is_empty())
    {
        bail!(
            "scenario {i} has more than one obstacle; eval's table is computed from the episode CSVs, which hold the first obstacle only"
        );
    }
    Ok(scenarios)
}

/// Runs `trainer eval`, its notes (a model of the other barrier mode) on stderr.
pub fn run(args: &EvalArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    run_with_notes(args, out, &mut std::io::stderr())
}

/// Runs `trainer eval`, writing the table to `out` and one-line notes to `notes`.
pub fn run_with_notes(
    args: &EvalArgs,
    out: &mut dyn Write,
    notes: &mut dyn Write,
) -> anyhow::Result<()> {
    if !(args.noise.is_finite() && (0.0..=1.0).contains(&args.noise)) {
        bail!("--noise must be in [0, 1], got {}", args.noise);
    }
    if args.controllers.is_empty() {
        bail!("--controllers must name at least one of nmpc, node, dcbf");
    }
    let case = CaseStudy::default();
    let safety = args.safety.safety();
    let (scenarios, source_name) = scenarios_of(args, &case, &safety)?;
    if args.plot_scenario >= scenarios.len() {
        bail!(
            "--plot-scenario {} is out of range ({} scenarios)",
            args.plot_scenario,
            scenarios.len()
        );
    }
    let mut fixed: Vec<(String, Method)> = Vec::new();
    for f in &args.fixed {
        match f.method {
            None if args.fixed.len() > 1 => bail!("--fixed none cannot be combined with others"),
            None => {}
            Some(m) if fixed.iter().any(|(n, _)| *n == f.name) => {
                bail!("--fixed lists {} twice ({m:?})", f.name)
            }
            Some(m) => fixed.push((f.name.clone(), m)),
        }
    }
    // The dataset too, when Fig. 2b is asked for.
    let dataset = match &args.data {
        Some(d) => {
            Some(crate::dataset::load(d).with_context(|| format!("--data {}", d.display()))?)
        }
        None => None,
    };
    // Every model is checked before anything is written.
    let mut plan: Vec<(String, Option<String>, ControllerKind, SimConfig, Source)> = Vec::new();
    let lidar = LidarConfig {
        noise: args.noise,
        ..LidarConfig::default()
    };
    let adaptive = crate::SolverKind::Dopri5.method(1)?;
    for &c in &args.controllers {
        let (controller, reference) = match c {
            ControllerKind::Nmpc => (Controller::Nmpc(NmpcConfig::default()), ReferenceArg::ZERO),
            ControllerKind::Node => (
                Controller::NeuralOde,
                ReferenceArg::Model(args.models.join("node")),
            ),
            ControllerKind::Dcbf => (
                Controller::Dcbf,
                ReferenceArg::Model(args.models.join("dcbf")),
            ),
        };
        let mut methods = vec![(c.name().to_string(), None, adaptive)];
        if c != ControllerKind::Nmpc {
            for (f, m) in &fixed {
                methods.push((format!("{}-{f}", c.name()), Some(f.clone()), *m));
            }
        }
        let source = Source::load(&reference)?;
        if let (ControllerKind::Dcbf, ReferenceArg::Model(dir)) = (c, &reference) {
            if let Some(note) =
                source.mode_note(&format!("the dCBF model in {}", dir.display()), &safety)
            {
                writeln!(notes, "{note}")?;
            }
        }
        for (name, fixed, method) in methods {
            // Every run gets the safety setting so that its CSVs have the same columns; only
            // the dCBF's controller uses the rows.
            let cfg = SimConfig {
                case: case.clone(),
                lidar: lidar.clone(),
                method,
                controller: controller.clone(),
                safety: safety.clone(),
            };
            plan.push((name, fixed, c, cfg, source.clone()));
        }
    }
    prepare_output_dir(&args.out, args.force)?;
    let total = plan.len() * scenarios.len();
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template(
            "eval [{bar:30}] {pos}/{len} episodes {elapsed} (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    // Serial on purpose: the step times are the table's, and must not share the cores.
    let mut runs = Vec::with_capacity(plan.len());
    for (name, fixed, c, cfg, src) in &plan {
        bar.set_message(name.clone());
        let mut episodes = Vec::with_capacity(scenarios.len());
        let mut times = Vec::new();
        for (i, s) in scenarios.iter().enumerate() {
            let (csv, metrics, t) =
                run_one(cfg, s, src).with_context(|| format!("{name}: scenario {i}"))?;
            write_atomic(&episode_path(&args.out, name, i), csv.as_bytes())?;
            times.extend(t);
            episodes.push(EpisodeEntry {
                index: i,
                seed: s.seed,
                metrics,
            });
            bar.inc(1);
        }
        let per: Vec<EpisodeMetrics> = episodes.iter().map(|e| e.metrics.clone()).collect();
        runs.push(RunRecord {
            name: name.clone(),
            fixed: fixed.clone(),
            controller: c.name().to_string(),
            solver: format!("{:?}", cfg.method),
            summary: SetMetrics::from_episodes(&per, &times),
            episodes,
        });
    }
    bar.finish_and_clear();
    let file = EvalFile {
        scenarios: source_name,
        count: scenarios.len(),
        noise: args.noise,
        barrier: Some(safety.barrier.name().to_string()),
        feasibility: Some(feasibility_name(&safety).to_string()),
        runs,
    };
    write_atomic(
        &args.out.join("metrics.json"),
        serde_json::to_string_pretty(&file)?.as_bytes(),
    )?;
    let table = table_from_dir(&args.out)?;
    write_atomic(&args.out.join("table.md"), table.as_bytes())?;
    plots(&args.out, &file.runs, file.count, args.plot_scenario)?;
    out.write_all(table.as_bytes())?;
    if let Some(ds) = &dataset {
        let load = |kind: &str| -> anyhow::Result<Policy> {
            let dir = args.models.join(kind);
            Policy::from_bytes(
                &read(&dir.join("model.json"))?,
                &read(&dir.join("model.safetensors"))?,
            )
            .with_context(|| format!("model {}", dir.display()))
        };
        let (node, dcbf) = (load("node")?, load("dcbf")?);
        let index = ds.episodes.len() - 1;
        let fig = crate::open_loop::figure(
            &args.out,
            index,
            &ds.episodes[index],
            &[("node", &node), ("dcbf", &dcbf)],
            &safety,
        )?;
        for r in &fig.runs {
            writeln!(
                out,
                "open loop, validation episode {index}, {}: RMSE δ {:.4} rad, a {:.4} m/s²",
                r.model, r.rmse[0], r.rmse[1]
            )?;
        }
    }
    writeln!(out, "-> {}", args.out.display())?;
    Ok(())
}
