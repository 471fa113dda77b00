//! `trainer eval`: NMPC, the neural ODE and the dCBF model in closed loop on the same
//! scenarios, with the adaptive and the fixed-step solver; the paper's Table I (and more) as
//! `table.md`, `metrics.json`, the episode CSVs and plots.
//!
//! Honest numbers: `table.md` is computed from the CSVs this command wrote (min `b`, collisions
//! of the true rectangles, overtakes, deviation from the NMPC trajectory) plus, for what a CSV
//! does not hold (time per step, QP relaxations), `metrics.json`; [`table_from_dir`] recomputes
//! it from the folder alone, and a test checks the two agree.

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

/// Arguments of `trainer eval`.
#[derive(Clone, Debug, Args)]
pub struct EvalArgs {
    /// Folder holding the trained models `dcbf/` and `node/` (each model.json +
    /// model.safetensors).
    #[arg(long)]
    pub models: PathBuf,
    /// Scenario file (instead of --count/--seed).
    #[arg(long)]
    pub scenarios: Option<PathBuf>,
    /// Number of scenarios from the default sampler.
    #[arg(long, default_value_t = 100)]
    pub count: usize,
    /// Seed of the sampler (the default dataset's starts are seed 0's: test on others).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// LiDAR noise level q in [0, 1] (the paper's 40 %).
    #[arg(long, default_value_t = 0.4)]
    pub noise: f64,
    /// The controllers, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "nmpc,node,dcbf"
    )]
    pub controllers: Vec<ControllerKind>,
    /// The fixed-step integrators the learned controllers also run with, comma-separated:
    /// `safe` (`SAFE_FIXED`: ABM, 20 steps per period, the fixed-step mode that keeps the
    /// guarantee), `fixed_adams` (what torchdiffeq's `fixed_adams` does when called once per
    /// period, as the paper ran it: one 3/8-rule RK4 step), or `<rk4|rk38|abm|euler>x<N>` (N
    /// steps per period, e.g. `rk4x1`); `none` for the adaptive solver alone.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "safe,fixed_adams,rk4x1",
        value_parser = FixedSolver::parse
    )]
    pub fixed: Vec<FixedSolver>,
    /// The dCBF's barrier mode and feasibility rows (the neural ODE and the NMPC do not use
    /// them); the scenarios are checked against, or sampled inside, its start set, and in
    /// footprint mode every CSV gets a b_footprint column.
    #[command(flatten)]
    pub safety: SafetyArgs,
    /// The scenario shown in the profile and road plots (0-based index).
    #[arg(long, default_value_t = 0)]
    pub plot_scenario: usize,
    /// The expert dataset the models were trained on: also plot the paper's Fig. 2b, both
    /// models' controls in open loop against the expert's on its validation episode (the
    /// last), into open_loop.{svg,png} with open_loop.json (the RMSE per control).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Write into an output folder that already holds data.
    #[arg(long)]
    pub force: bool,
}

/// A fixed-step integrator of the table (see [`EvalArgs::fixed`]).
#[derive(Clone, Debug, PartialEq)]
pub struct FixedSolver {
    /// Its name: the suffix of the run's folder under `episodes/` (`dcbf-safe`).
    pub name: String,
    /// The method (`None` for `none`: no fixed-step run).
    pub method: Option<Method>,
}

impl FixedSolver {
    /// Parses `safe`, `fixed_adams`, `none` or `<rk4|rk38|abm|euler>x<N>` (core's
    /// [`Method::parse`]; dopri5 is the table's adaptive row, not a fixed one).
    pub fn parse(s: &str) -> Result<Self, String> {
        let method = match s {
            "none" => None,
            "safe" => Some(Method::SAFE_FIXED),
            "fixed_adams" => Some(Method::Rk38 { substeps: 1 }),
            "dopri5" => {
                return Err(format!(
                    "{s:?}: dopri5 is the adaptive row every table has; expected safe, fixed_adams, none or <rk4|rk38|abm|euler>x<steps>"
                ))
            }
            _ => Some(Method::parse(s).map_err(|e| {
                if e.contains("at least one step") {
                    e
                } else {
                    format!(
                        "{s:?}: expected safe, fixed_adams, none or <rk4|rk38|abm|euler>x<steps> (e.g. rk4x1)"
                    )
                }
            })?),
        };
        Ok(Self {
            name: s.to_string(),
            method,
        })
    }

    /// How the table names it.
    pub fn label(name: &str) -> String {
        match name {
            "safe" => "`SAFE_FIXED` (ABM, 20 steps)".into(),
            "fixed_adams" => "fixed_adams × 1 (one 3/8-rule RK4 step)".into(),
            other => match other.split_once('x') {
                Some((kind, n)) => format!("{} × {n}", kind.to_uppercase()),
                None => other.into(),
            },
        }
    }
}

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

fn samples_of(rows: &[Row]) -> Vec<Sample> {
    rows.iter()
        .map(|r| {
            let v = r.values;
            Sample {
                t: v[0],
                x: [v[1], v[2], v[3], v[4]],
                u: [v[5], v[6]],
                obstacle: [v[7], v[8]],
                b: v[9],
                b_items: r.b_footprint.unwrap_or(v[9]),
                relaxed: false,
                slack: 0.0,
                active: 0,
            }
        })
        .collect()
}

/// The metrics of one episode CSV (the obstacle's rectangle from its `obs_x, obs_y`).
pub fn csv_metrics(rows: &[Row], case: &CaseStudy) -> EpisodeMetrics {
    let samples = samples_of(rows);
    let by_t: Vec<(f64, [f64; 2])> = samples.iter().map(|s| (s.t, s.obstacle)).collect();
    let rect_at = |t: f64| -> Vec<Rect> {
        let i = by_t
            .partition_point(|(st, _)| *st < t - 1e-9)
            .min(by_t.len() - 1);
        let [cx, cy] = by_t[i].1;
        vec![Rect {
            cx,
            cy,
            heading: 0.0,
            length: case.obstacle_length,
            width: case.obstacle_width,
        }]
    };
    let bounds = case.bounds();
    EpisodeMetrics::from_samples(
        &samples,
        EgoShape {
            length: case.ego_length,
            width: case.ego_width,
        },
        rect_at,
        case.obstacle_length,
        |u: &[f64; 2]| bounds.violation(u),
        0,
        &[],
    )
}

fn read_run_csvs(dir: &Path, name: &str, count: usize) -> anyhow::Result<Vec<Vec<Row>>> {
    (0..count)
        .map(|i| {
            let p = episode_path(dir, name, i);
            let text = String::from_utf8(read(&p)?)
                .with_context(|| format!("{}: not UTF-8", p.display()))?;
            parse_csv(&text, &p.display().to_string())
        })
        .collect()
}

/// Mean over rows present in both of the distance between the two positions, m.
fn mean_distance(a: &[Row], b: &[Row]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return f64::NAN;
    }
    a.iter()
        .zip(b)
        .map(|(p, q)| {
            (p.values[col::PX] - q.values[col::PX]).hypot(p.values[col::PY] - q.values[col::PY])
        })
        .sum::<f64>()
        / n as f64
}

/// The table rows of an evaluation folder, from its CSVs and `metrics.json` alone.
pub fn table_rows(dir: &Path) -> anyhow::Result<(EvalFile, Vec<TableRow>)> {
    let p = dir.join("metrics.json");
    let file: EvalFile = serde_json::from_slice(&read(&p)?)
        .with_context(|| format!("{}: not an eval metrics file", p.display()))?;
    let case = CaseStudy::default();
    let nmpc = match file.runs.iter().find(|r| r.name == "nmpc") {
        Some(_) => Some(read_run_csvs(dir, "nmpc", file.count)?),
        None => None,
    };
    let mut rows = Vec::new();
    for run in &file.runs {
        let csvs = read_run_csvs(dir, &run.name, file.count)?;
        let per: Vec<EpisodeMetrics> = csvs.iter().map(|r| csv_metrics(r, &case)).collect();
        let set = SetMetrics::from_episodes(&per, &[]);
        let deviation = nmpc.as_ref().filter(|_| run.name != "nmpc").map(|n| {
            csvs.iter()
                .zip(n)
                .map(|(a, b)| mean_distance(a, b))
                .sum::<f64>()
                / file.count.max(1) as f64
        });
        rows.push(TableRow {
            name: run.name.clone(),
            conser_mean: set.conser_mean,
            conser_std: set.conser_std,
            safety: set.safety,
            collisions: set.collisions,
            relaxed: run.summary.relaxed_episodes,
            overtakes: set.overtakes,
            deviation,
            step_median: run.summary.step_time_median,
            step_p99: run.summary.step_time_p99,
            episodes: file.count,
        });
    }
    Ok((file, rows))
}

fn us(v: Option<f64>) -> String {
    match v {
        Some(s) if s >= 1e-3 => format!("{:.2} ms", s * 1e3),
        Some(s) => format!("{:.1} µs", s * 1e6),
        None => "—".into(),
    }
}

fn method_label(controller: &str) -> &'static str {
    match controller {
        "nmpc" => "NMPC (dcbf SQP + clarabel)",
        "node" => "Neural ODE (no CBF)",
        "dcbf" => "dCBF neural ODE (dcbf)",
        _ => "?",
    }
}

/// `table.md` of an evaluation folder, recomputed from its CSVs and `metrics.json`: one row per
/// controller and integrator, the dCBF's `SAFE_FIXED` row in bold (the headline fixed-step
/// time: the fixed-step mode that keeps the guarantee).
pub fn table_from_dir(dir: &Path) -> anyhow::Result<String> {
    let (file, rows) = table_rows(dir)?;
    let mut t = String::new();
    let rows_note = match (&file.barrier, &file.feasibility) {
        (Some(b), Some(f)) => format!(
            " The dCBF's rows: the {b} barrier{}, feasibility rows {f}; b is the paper's disk in every mode.",
            if b == "footprint" {
                " (the ego's corners; each CSV's b_footprint column is their minimum)"
            } else {
                ""
            }
        ),
        _ => String::new(),
    };
    let _ = writeln!(
        t,
        "Closed loop on {} scenarios ({}), LiDAR noise {:.0} %. Conser. = mean ± std of the per-episode minimum of b over every 0.01 s sample (m², ≥ 0 and ↓); Safety = the minimum over episodes (m², ≥ 0). Integrators: dopri5 (adaptive, rtol 1e-4, atol 1e-6); `SAFE_FIXED` = Adams–Bashforth–Moulton, 20 steps of 5 ms per period (with the feasibility rows, a period whose steps relaxed a QP is redone on a finer grid); fixed_adams × 1 = what torchdiffeq's fixed_adams does when called once per 0.1 s period, as the paper ran it (one Kutta 3/8-rule RK4 step); RK4 × N = classical RK4, N steps per period (× 1 is the cautionary row: one step per period lets an adversary take b below zero, see the README's audit). Times are native, per 0.1 s control step (median and p99).{rows_note}\n",
        file.count,
        file.scenarios,
        file.noise * 100.0,
    );
    t.push_str("| method | integrator | Conser. (m²) | Safety (m²) | collisions | QP relaxations (episodes) | overtakes | mean deviation from NMPC (m) | time per step | p99 step |\n");
    t.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    for base in ["nmpc", "node", "dcbf"] {
        let runs = file
            .runs
            .iter()
            .zip(&rows)
            .filter(|(r, _)| r.controller == base);
        for (run, row) in runs {
            let integrator = match (&run.fixed, base) {
                (_, "nmpc") => "SQP, N = 20".to_string(),
                (None, _) => "dopri5".to_string(),
                (Some(f), _) => FixedSolver::label(f),
            };
            let bold = base == "dcbf" && run.fixed.as_deref() == Some("safe");
            let cells = [
                method_label(base).to_string(),
                integrator,
                format!("{:.2} ± {:.2}", row.conser_mean, row.conser_std),
                format!("{:.3}", row.safety),
                row.collisions.to_string(),
                if base == "dcbf" {
                    row.relaxed.to_string()
                } else {
                    "—".into()
                },
                format!("{}/{}", row.overtakes, row.episodes),
                row.deviation.map_or("—".into(), |d| format!("{d:.2}")),
                us(row.step_median),
                us(row.step_p99),
            ];
            let cells: Vec<String> = if bold {
                cells.into_iter().map(|c| format!("**{c}**")).collect()
            } else {
                cells.into()
            };
            let _ = writeln!(t, "| {} |", cells.join(" | "));
        }
    }
    t.push_str("| *paper: NMPC (fmincon)* | | *4.8* | *4.8* | | | | | *1.235 s* | |\n");
    t.push_str("| *paper: Neural ODE* | *dopri5 / fixed_adams × 1* | *−42.4 ± 4.0* | *−51.6* | | | | | *0.007 / 0.001 s* | |\n");
    t.push_str("| *paper: dCBF neural ODE* | *dopri5 / fixed_adams × 1* | *1.3 ± 0.2* | *0.7* | | | | | *0.038 / 0.006 s* | |\n");
    Ok(t)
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

/// The fig. 3 / fig. 4 plots of one scenario and the histogram of the minima.
fn plots(dir: &Path, runs: &[RunRecord], count: usize, k: usize) -> anyhow::Result<()> {
    let case = CaseStudy::default();
    let adaptive: Vec<&RunRecord> = runs.iter().filter(|r| r.fixed.is_none()).collect();
    let csvs: Vec<(String, Vec<Row>)> = adaptive
        .iter()
        .map(|r| {
            let p = episode_path(dir, &r.name, k);
            let text = String::from_utf8(read(&p)?)?;
            Ok((r.name.clone(), parse_csv(&text, &p.display().to_string())?))
        })
        .collect::<anyhow::Result<_>>()?;
    let label = |n: &str| match n {
        "nmpc" => "NMPC",
        "node" => "neural ODE",
        _ => "dCBF",
    };
    let series = |column: usize| -> Vec<Curve> {
        csvs.iter()
            .map(|(n, rows)| Curve {
                label: label(n).into(),
                points: rows
                    .iter()
                    .map(|r| (r.values[col::T], r.values[column]))
                    .collect(),
            })
            .collect()
    };
    let panel = |title: &str, y: &str, column: usize, hlines: Vec<(f64, String)>| LinePlot {
        title: title.into(),
        x_label: "t (s)".into(),
        y_label: y.into(),
        curves: series(column),
        log_y: false,
        hlines,
        y_range: None,
    };
    // b(t) is in the thousands far from the obstacle: show the part near the boundary.
    let b_min = csvs
        .iter()
        .flat_map(|(_, rows)| rows.iter().map(|r| r.values[col::B]))
        .fold(f64::INFINITY, f64::min);
    let mut b_panel = panel(
        "safety b(t), near the boundary",
        "b (m²)",
        col::B,
        vec![(0.0, "b = 0".into())],
    );
    b_panel.y_range = Some((b_min.min(0.0) - 5.0, 100.0));
    save(
        &Stacked {
            panels: vec![
                panel(
                    &format!("scenario {k}: steering angle"),
                    "δ (rad)",
                    col::DELTA,
                    vec![
                        (case.delta_max, "bounds".into()),
                        (-case.delta_max, String::new()),
                    ],
                ),
                panel(
                    "acceleration",
                    "a (m/s²)",
                    col::A,
                    vec![
                        (case.accel_max, "bounds".into()),
                        (-case.accel_max, String::new()),
                    ],
                ),
                b_panel,
            ],
        },
        &dir.join("profiles"),
    )?;
    // Road view: the paths, the obstacle's, and the disk where the dCBF came closest.
    let obstacle_path = csvs.first().map(|(_, rows)| Curve {
        label: "preceding vehicle".into(),
        points: rows
            .iter()
            .map(|r| (r.values[col::OBS_X], r.values[col::OBS_Y]))
            .collect(),
    });
    let mut paths: Vec<Curve> = csvs
        .iter()
        .map(|(n, rows)| Curve {
            label: label(n).into(),
            points: rows
                .iter()
                .map(|r| (r.values[col::PX], r.values[col::PY]))
                .collect(),
        })
        .collect();
    let xs = || {
        csvs.iter()
            .flat_map(|(_, rows)| rows.iter().map(|r| r.values[col::PX]))
    };
    let (x0, x1) = crate::plots::range(xs(), 0.02);
    let closest = csvs
        .iter()
        .find(|(n, _)| n == "dcbf")
        .or(csvs.first())
        .and_then(|(_, rows)| {
            rows.iter()
                .min_by(|a, b| a.values[col::B].total_cmp(&b.values[col::B]))
                .copied()
        });
    let circles: Vec<(f64, f64, f64)> = closest
        .map(|r| {
            vec![(
                r.values[col::OBS_X],
                r.values[col::OBS_Y] - case.y_offset,
                case.radius,
            )]
        })
        .unwrap_or_default();
    paths.extend(obstacle_path);
    let lanes = vec![-2.0, 2.0, 6.0];
    save(
        &RoadView {
            title: format!(
                "scenario {k}: trajectories (dashed: the safety disk where the dCBF came closest)"
            ),
            paths: paths.clone(),
            circles: circles.clone(),
            shapes: vec![],
            x_range: (x0, x1),
            y_range: (-8.0, 12.0),
            lanes: lanes.clone(),
        },
        &dir.join("trajectories"),
    )?;
    // Snapshots of the overtake: four instants, a window around the preceding vehicle.
    let len = csvs.iter().map(|(_, r)| r.len()).min().unwrap_or(0);
    if len > 0 {
        let views = [0.15, 0.35, 0.55, 0.8]
            .iter()
            .map(|&f| {
                let i = ((len - 1) as f64 * f) as usize;
                let anchor = csvs[0].1[i].values;
                let (ox, oy) = (anchor[7], anchor[8]);
                let mut shapes: Vec<Shape> = csvs
                    .iter()
                    .enumerate()
                    .map(|(c, (_, rows))| {
                        let v = rows[i].values;
                        Shape {
                            cx: v[1],
                            cy: v[2],
                            heading: v[3],
                            length: case.ego_length,
                            width: case.ego_width,
                            color: c,
                        }
                    })
                    .collect();
                shapes.push(Shape {
                    cx: ox,
                    cy: oy,
                    heading: 0.0,
                    length: case.obstacle_length,
                    width: case.obstacle_width,
                    color: usize::MAX,
                });
                RoadView {
                    title: format!("t = {:.1} s", anchor[0]),
                    paths: csvs
                        .iter()
                        .map(|(n, rows)| Curve {
                            label: if f == 0.15 {
                                label(n).into()
                            } else {
                                String::new()
                            },
                            points: rows[..=i]
                                .iter()
                                .map(|r| (r.values[col::PX], r.values[col::PY]))
                                .collect(),
                        })
                        .collect(),
                    circles: vec![(ox, oy - case.y_offset, case.radius)],
                    shapes,
                    x_range: (ox - 35.0, ox + 35.0),
                    y_range: (-6.0, 10.0),
                    lanes: lanes.clone(),
                }
            })
            .collect();
        save(&RoadGrid { views, cols: 2 }, &dir.join("snapshots"))?;
    }
    // Histogram of the per-episode minima of b, adaptive runs.
    let series = adaptive
        .iter()
        .map(|r| {
            let mins = read_run_csvs(dir, &r.name, count)?
                .iter()
                .map(|rows| {
                    rows.iter()
                        .map(|x| x.values[col::B])
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            Ok((label(&r.name).to_string(), mins))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    save(
        &Histogram {
            title: "per-episode minimum of b".into(),
            x_label: "min b (m²)".into(),
            series,
            bins: 30,
        },
        &dir.join("min_b_histogram"),
    )?;
    Ok(())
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
            ControllerKind::Nmpc => (Controller::Nmpc(NmpcConfig::default()), ReferenceArg::Zero),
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
