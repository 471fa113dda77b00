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
