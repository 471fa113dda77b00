//! The eval folder's figures: trajectories, safety and controls per method.

use super::*;

/// The fig. 3 / fig. 4 plots of one scenario and the histogram of the minima.
pub(super) fn plots(dir: &Path, runs: &[RunRecord], count: usize, k: usize) -> anyhow::Result<()> {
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
