//! Seeded initial states inside the guarantee's start set (`docs/guarantee.md`, section 4).

use crate::config::CaseStudy;
use crate::hocbf::{BicycleDisk, DcbfRow, RowSource};
use crate::obstacle::Obstacle;
use crate::rng::SimRng;
use crate::safety::Safety;

/// One initial condition: the ego's state and controls and the preceding vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct Start {
    /// `(px, py, θ, v)`.
    pub x: [f64; 4],
    /// `(δ, a)`.
    pub u: [f64; 2],
    /// The preceding vehicle at `t = 0`.
    pub obstacle: Obstacle,
}

impl Start {
    /// The synthesized model's state `z = (x, u)`.
    pub fn z(&self) -> [f64; 6] {
        let (x, u) = (self.x, self.u);
        [x[0], x[1], x[2], x[3], u[0], u[1]]
    }
}

/// The default sampler: "safe positions with random heading and speed around the preceding
/// vehicle". Ranges are `[lo, hi)`.
#[derive(Clone, Debug, PartialEq)]
pub struct StartSampler {
    /// `px − x0`, m (−45, −20).
    pub gap: (f64, f64),
    /// `py`, m (−2, 2).
    pub py: (f64, f64),
    /// `θ`, rad (−0.1, 0.1).
    pub theta: (f64, f64),
    /// `v`, m/s (15, 25).
    pub v: (f64, f64),
    /// The preceding vehicle's speed `v0`, m/s (8, 12).
    pub v0: (f64, f64),
    /// Draws before giving up on finding a safe start (10 000).
    pub max_draws: usize,
    /// The start set the draws are kept in (the default: the disk with the feasibility layer).
    pub safety: Safety,
}

impl Default for StartSampler {
    fn default() -> Self {
        Self {
            gap: (-45.0, -20.0),
            py: (-2.0, 2.0),
            theta: (-0.1, 0.1),
            v: (15.0, 25.0),
            v0: (8.0, 12.0),
            max_draws: 10_000,
            safety: Safety::default(),
        }
    }
}

/// The chain's preconditions for the case study's disk around `obstacle` at `t = 0`:
/// `b > 0`, `ψ1 ≥ 0`, `ψ2(x, u) ≥ 0`; the reason names the first that fails. (The full start
/// set, with the footprint and the feasibility certificate, is [`CaseStudy::check_start`].)
///
/// The chain and the dCBF row must also be finite: finite but huge coordinates (`px = -1e300`)
/// overflow `b` to `+∞`, which would "meet" `b > 0` while every QP built from the row fails.
pub fn check_preconditions(
    cs: &CaseStudy,
    x: &[f64; 4],
    u: &[f64; 2],
    obstacle: Obstacle,
) -> Result<(), String> {
    let rows = BicycleDisk::new(cs.bicycle(), vec![cs.disk(obstacle)]);
    let mut row = DcbfRow::default();
    rows.row(0, &cs.params(), x, u, 0.0, &mut row)
        .map_err(|err| err.to_string())?;
    let names = ["b", "psi1", "psi2", "a[0]", "a[1]", "c"];
    let values = row.psi.iter().chain(&row.a).chain([&row.c]);
    if let Some((name, v)) = names.iter().zip(values).find(|(_, v)| !v.is_finite()) {
        return Err(format!(
            "unsafe start: {name} = {v} overflows (the state is too far out for the dCBF row)"
        ));
    }
    for (k, name) in ["b", "psi1", "psi2"].iter().enumerate() {
        let ok = if k == 0 {
            row.psi[0] > 0.0
        } else {
            row.psi[k] >= 0.0
        };
        if !ok {
            return Err(format!(
                "unsafe start: {name} = {:.6} (the guarantee needs b > 0, psi1 >= 0, psi2 >= 0)",
                row.psi[k]
            ));
        }
    }
    Ok(())
}

/// Whether `(x, u)` meets the preconditions of [`check_preconditions`].
pub fn meets_preconditions(cs: &CaseStudy, x: &[f64; 4], u: &[f64; 2], obstacle: Obstacle) -> bool {
    check_preconditions(cs, x, u, obstacle).is_ok()
}

impl StartSampler {
    /// Draws one start from `rng`, rejecting any outside the start set of [`Self::safety`];
    /// `None` if `max_draws` draws found none.
    pub fn sample(&self, cs: &CaseStudy, rng: &mut SimRng) -> Option<Start> {
        for _ in 0..self.max_draws {
            let gap = rng.uniform(self.gap.0, self.gap.1);
            let py = rng.uniform(self.py.0, self.py.1);
            let theta = rng.uniform(self.theta.0, self.theta.1);
            let v = rng.uniform(self.v.0, self.v.1);
            let v0 = rng.uniform(self.v0.0, self.v0.1);
            let obstacle = cs.obstacle(0.0, 0.0, v0);
            let x = [gap, py, theta, v];
            let u = [0.0, 0.0];
            if cs
                .check_start(&self.safety, &x, &u, &[obstacle], cs.p)
                .is_ok()
            {
                return Some(Start { x, u, obstacle });
            }
        }
        None
    }

    /// `count` starts from one seed.
    pub fn sample_many(&self, cs: &CaseStudy, seed: u64, count: usize) -> Vec<Start> {
        let mut rng = SimRng::new(seed);
        (0..count)
            .filter_map(|_| self.sample(cs, &mut rng))
            .collect()
    }
}
