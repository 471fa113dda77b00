//! Episode CSVs (the README's *Closed loop through the CLI*): `t,px,py,theta,v,delta,a,obs_x,obs_y,b`, one row every 0.01 s;
//! in the footprint barrier mode one more column at the end, `b_footprint`.
//!
//! `b` is the paper's disk value (the ego's centre against the disk of radius `r`) in every
//! mode; `b_footprint` is the sample's smallest `b_q` over the footprint's items (the four
//! corners against the disk of radius `√(r² + (L/2)²)`: `b_footprint ≥ 0` keeps the whole
//! rectangle out of the paper's disk). Readers find the columns by name.

use anyhow::{bail, Context};
use dcbf_core::hocbf::BarrierMode;
use dcbf_core::metrics::Sample;
use std::fmt::Write;

/// The header line of a disk-mode CSV (the ten columns every CSV has, in this order).
pub const HEADER: &str = "t,px,py,theta,v,delta,a,obs_x,obs_y,b";

/// The ten columns every CSV has, in [`Row::values`] order.
pub const COLUMNS: [&str; 10] = [
    "t", "px", "py", "theta", "v", "delta", "a", "obs_x", "obs_y", "b",
];

/// The index of each of [`COLUMNS`] in [`Row::values`], by name.
pub mod col {
    /// `t`, s.
    pub const T: usize = 0;
    /// `px`, m.
    pub const PX: usize = 1;
    /// `py`, m.
    pub const PY: usize = 2;
    /// `theta`, rad.
    pub const THETA: usize = 3;
    /// `v`, m/s.
    pub const V: usize = 4;
    /// `delta`, rad.
    pub const DELTA: usize = 5;
    /// `a`, m/s².
    pub const A: usize = 6;
    /// `obs_x`, m.
    pub const OBS_X: usize = 7;
    /// `obs_y`, m.
    pub const OBS_Y: usize = 8;
    /// `b`, the paper's disk, m².
    pub const B: usize = 9;
}

/// The column a footprint-mode CSV appends: the corners' smallest `b_q`.
pub const B_FOOTPRINT: &str = "b_footprint";

#[cfg(test)]
#[test]
fn the_column_indices_are_the_header_order() {
    let named = [
        (col::T, "t"),
        (col::PX, "px"),
        (col::PY, "py"),
        (col::THETA, "theta"),
        (col::V, "v"),
        (col::DELTA, "delta"),
        (col::A, "a"),
        (col::OBS_X, "obs_x"),
        (col::OBS_Y, "obs_y"),
        (col::B, "b"),
    ];
    for (i, name) in named {
        assert_eq!(COLUMNS[i], name);
    }
    // The CSV's columns are the first of a sample's row (Row::from_sample takes them).
    assert_eq!(COLUMNS[..], Sample::COLUMNS[..COLUMNS.len()]);
}

/// The header line of a CSV of `barrier` mode.
pub fn header(barrier: BarrierMode) -> String {
    match barrier {
        BarrierMode::Disk => HEADER.to_string(),
        BarrierMode::Footprint => format!("{HEADER},{B_FOOTPRINT}"),
    }
}

/// One row of an episode CSV.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// The ten columns of [`COLUMNS`], in that order (indexed by [`col`]).
    pub values: [f64; 10],
    /// `b_footprint`, in a footprint-mode CSV.
    pub b_footprint: Option<f64>,
}

impl Row {
    /// The row of a sample in a CSV of `barrier` mode.
    pub fn from_sample(s: &Sample, barrier: BarrierMode) -> Self {
        Self {
            values: std::array::from_fn(|i| s.row()[i]),
            b_footprint: (barrier == BarrierMode::Footprint).then_some(s.b_items),
        }
    }
}

/// The CSV text of samples of a run in `barrier` mode. Numbers are printed in Rust's shortest
/// round-trip form, so reading them back gives the same `f64`s.
pub fn to_csv(samples: &[Sample], barrier: BarrierMode) -> String {
    let mut out = String::with_capacity(samples.len() * 180);
    out.push_str(&header(barrier));
    out.push('\n');
    for s in samples {
        let row = Row::from_sample(s, barrier);
        for (i, v) in row.values.iter().chain(&row.b_footprint).enumerate() {
            if i > 0 {
                out.push(',');
            }
            let _ = write!(out, "{v}");
        }
        out.push('\n');
    }
    out
}

/// Parses an episode CSV of either mode, finding the columns by name; `what` names it in
/// errors. Every column of [`COLUMNS`] is required, [`B_FOOTPRINT`] is optional, and any other
/// or repeated column is an error.
pub fn parse_csv(text: &str, what: &str) -> anyhow::Result<Vec<Row>> {
    let mut lines = text.lines();
    let h = match lines.next() {
        Some(h) => h,
        None => bail!("{what}: empty file"),
    };
    let names: Vec<&str> = h.split(',').collect();
    let bad_header = |why: String| {
        anyhow::anyhow!("{what}: header is '{h}' ({why}), expected '{HEADER}' [+ ',{B_FOOTPRINT}']")
    };
    for (i, n) in names.iter().enumerate() {
        if !(COLUMNS.contains(n) || *n == B_FOOTPRINT) {
            return Err(bad_header(format!("unknown column '{n}'")));
        }
        if names[..i].contains(n) {
            return Err(bad_header(format!("column '{n}' repeated")));
        }
    }
    let mut index = [0usize; 10];
    for (slot, c) in index.iter_mut().zip(COLUMNS) {
        *slot = names
            .iter()
            .position(|n| *n == c)
            .ok_or_else(|| bad_header(format!("no column '{c}'")))?;
    }
    let footprint = names.iter().position(|n| *n == B_FOOTPRINT);
    let width = names.len();
    lines
        .enumerate()
        .map(|(i, line)| {
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != width {
                bail!(
                    "{what}: line {} has {} fields, expected {width}",
                    i + 2,
                    fields.len()
                );
            }
            let number = |k: usize| -> anyhow::Result<f64> {
                let f = fields[k];
                f.parse()
                    .with_context(|| format!("{what}: line {}: '{f}' is not a number", i + 2))
            };
            let mut values = [0.0; 10];
            for (v, &k) in values.iter_mut().zip(&index) {
                *v = number(k)?;
            }
            Ok(Row {
                values,
                b_footprint: footprint.map(number).transpose()?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use dcbf_core::lidar::LidarConfig;
    use dcbf_core::prelude::{CaseStudy, Method};
    use dcbf_core::safety::Safety;
    use dcbf_core::sampler::StartSampler;
    use dcbf_core::scenario::Scenario;
    use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};

    fn episode(safety: Safety) -> Simulation {
        let cs = CaseStudy::default();
        let start = StartSampler {
            safety: safety.clone(),
            ..StartSampler::default()
        }
        .sample_many(&cs, 9, 1)
        .remove(0);
        let cfg = SimConfig {
            case: cs,
            lidar: LidarConfig {
                noise: 0.4,
                ..LidarConfig::default()
            },
            method: Method::SAFE_FIXED,
            controller: Controller::Dcbf,
            safety,
        };
        let mut sim =
            Simulation::new(cfg, &Scenario::new(start, 9), ReferenceSpec::Random).unwrap();
        sim.run().unwrap();
        sim
    }

    #[test]
    fn what_is_written_parses_back_to_the_same_trajectory() {
        for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
            let sim = episode(Safety {
                barrier: mode,
                ..Safety::default()
            });
            let text = to_csv(sim.samples(), mode);
            assert_eq!(text.lines().next().unwrap(), header(mode));
            let rows = parse_csv(&text, "episode").unwrap();
            assert_eq!(rows.len(), sim.samples().len());
            for (row, sample) in rows.iter().zip(sim.samples()) {
                let expected = Row::from_sample(sample, mode);
                for (a, b) in row.values.iter().zip(&expected.values) {
                    assert_eq!(a.to_bits(), b.to_bits());
                }
                assert_eq!(row.values[col::B], sample.b);
                match mode {
                    BarrierMode::Disk => assert_eq!(row.b_footprint, None),
                    BarrierMode::Footprint => {
                        assert_eq!(
                            row.b_footprint.map(f64::to_bits),
                            Some(sample.b_items.to_bits())
                        );
                        // The corners' disk is larger and the corners are not the centre.
                        assert_ne!(sample.b_items, sample.b);
                    }
                }
            }
        }
    }

    #[test]
    fn a_disk_csv_is_the_ten_columns_exactly_as_before() {
        let sim = episode(Safety::default());
        // The format before the footprint column existed, written out independently.
        let mut want = String::from("t,px,py,theta,v,delta,a,obs_x,obs_y,b\n");
        for s in sim.samples() {
            let v = [
                s.t,
                s.x[0],
                s.x[1],
                s.x[2],
                s.x[3],
                s.u[0],
                s.u[1],
                s.obstacle[0],
                s.obstacle[1],
                s.b,
            ];
            let line: Vec<String> = v.iter().map(|x| format!("{x}")).collect();
            want.push_str(&line.join(","));
            want.push('\n');
        }
        assert_eq!(to_csv(sim.samples(), BarrierMode::Disk), want);
    }

    #[test]
    fn columns_are_read_by_name() {
        let text = "b_footprint,b,obs_y,obs_x,a,delta,v,theta,py,px,t\n-1,-2,3,4,5,6,7,8,9,10,11\n";
        let rows = parse_csv(text, "e").unwrap();
        assert_eq!(
            rows[0].values,
            [11.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, -2.0]
        );
        assert_eq!(rows[0].b_footprint, Some(-1.0));
        for (text, what) in [
            (format!("{HEADER},b_corner\n"), "unknown column 'b_corner'"),
            (format!("{HEADER},b\n"), "column 'b' repeated"),
            (
                "t,px,py,theta,v,delta,a,obs_x,obs_y\n".to_string(),
                "no column 'b'",
            ),
            (
                format!("{HEADER},{B_FOOTPRINT}\n0,0,0,0,0,0,0,0,0,0\n"),
                "line 2 has 10 fields, expected 11",
            ),
            (
                format!("{HEADER},{B_FOOTPRINT}\n0,0,0,0,0,0,0,0,0,0,x\n"),
                "'x' is not a number",
            ),
        ] {
            let e = parse_csv(&text, "e").unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        }
    }

    #[test]
    fn malformed_csvs_are_errors_naming_the_line() {
        assert!(parse_csv("", "e")
            .unwrap_err()
            .to_string()
            .contains("empty"));
        assert!(parse_csv("t,x\n", "e")
            .unwrap_err()
            .to_string()
            .contains("header"));
        let short = format!("{HEADER}\n1,2,3\n");
        assert!(parse_csv(&short, "e")
            .unwrap_err()
            .to_string()
            .contains("line 2"));
        let bad = format!("{HEADER}\n0,0,0,0,0,0,0,0,0,zz\n");
        assert!(parse_csv(&bad, "e")
            .unwrap_err()
            .to_string()
            .contains("'zz'"));
    }
}
