//! Episode CSVs (DESIGN.md §5): `t,px,py,theta,v,delta,a,obs_x,obs_y,b`, one row every 0.01 s.

use anyhow::{bail, Context};
use dcbf_core::metrics::Sample;
use std::fmt::Write;

/// The header line.
pub const HEADER: &str = "t,px,py,theta,v,delta,a,obs_x,obs_y,b";

/// One row of an episode CSV.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// The ten columns in header order.
    pub values: [f64; 10],
}

impl Row {
    /// The row of a sample.
    pub fn from_sample(s: &Sample) -> Self {
        Self {
            values: [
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
            ],
        }
    }
}

/// The CSV text of samples. Numbers are printed in Rust's shortest round-trip form, so reading
/// them back gives the same `f64`s.
pub fn to_csv(samples: &[Sample]) -> String {
    let mut out = String::with_capacity(samples.len() * 160);
    out.push_str(HEADER);
    out.push('\n');
    for s in samples {
        let row = Row::from_sample(s);
        for (i, v) in row.values.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            let _ = write!(out, "{v}");
        }
        out.push('\n');
    }
    out
}

/// Parses an episode CSV; `what` names it in errors.
pub fn parse_csv(text: &str, what: &str) -> anyhow::Result<Vec<Row>> {
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h == HEADER => {}
        Some(h) => bail!("{what}: header is '{h}', expected '{HEADER}'"),
        None => bail!("{what}: empty file"),
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != 10 {
                bail!(
                    "{what}: line {} has {} fields, expected 10",
                    i + 2,
                    fields.len()
                );
            }
            let mut values = [0.0; 10];
            for (v, f) in values.iter_mut().zip(&fields) {
                *v = f
                    .parse()
                    .with_context(|| format!("{what}: line {}: '{f}' is not a number", i + 2))?;
            }
            Ok(Row { values })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use dcbf_core::lidar::LidarConfig;
    use dcbf_core::prelude::{CaseStudy, Method};
    use dcbf_core::sampler::StartSampler;
    use dcbf_core::scenario::Scenario;
    use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};

    #[test]
    fn what_is_written_parses_back_to_the_same_trajectory() {
        let cs = CaseStudy::default();
        let start = StartSampler::default().sample_many(&cs, 9, 1).remove(0);
        let cfg = SimConfig {
            case: cs,
            lidar: LidarConfig {
                noise: 0.4,
                ..LidarConfig::default()
            },
            method: Method::SAFE_FIXED,
            controller: Controller::Dcbf,
            safety: Default::default(),
        };
        let mut sim =
            Simulation::new(cfg, &Scenario::new(start, 9), ReferenceSpec::Random).unwrap();
        sim.run().unwrap();
        let text = to_csv(sim.samples());
        let rows = parse_csv(&text, "episode").unwrap();
        assert_eq!(rows.len(), sim.samples().len());
        for (row, sample) in rows.iter().zip(sim.samples()) {
            let expected = Row::from_sample(sample);
            for (a, b) in row.values.iter().zip(&expected.values) {
                assert_eq!(a.to_bits(), b.to_bits());
            }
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
