//! Table I from an eval folder: the metrics recomputed from its episode CSVs (plus what only
//! `metrics.json` holds), as rows and as `table.md`.

use super::*;

pub(super) fn samples_of(rows: &[Row]) -> Vec<Sample> {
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

pub(super) fn read_run_csvs(dir: &Path, name: &str, count: usize) -> anyhow::Result<Vec<Vec<Row>>> {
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
pub(super) fn mean_distance(a: &[Row], b: &[Row]) -> f64 {
    let path = |rows: &[Row]| -> Vec<[f64; 2]> {
        rows.iter()
            .map(|r| [r.values[col::PX], r.values[col::PY]])
            .collect()
    };
    dcbf_core::metrics::mean_distance(&path(a), &path(b))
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

pub(super) fn us(v: Option<f64>) -> String {
    match v {
        Some(s) if s >= 1e-3 => format!("{:.2} ms", s * 1e3),
        Some(s) => format!("{:.1} µs", s * 1e6),
        None => "—".into(),
    }
}

pub(super) fn method_label(controller: &str) -> &'static str {
    match controller {
        "nmpc" => "NMPC (dcbf SQP, condensed QP)",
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
