//! The case study's safety setting in one place: which barrier (the paper's disk or the car's
//! footprint), the feasibility layer, the filter they make, and the start set the guarantee
//! holds from.
//!
//! **The start set.** A start `(x, u)` at `t = 0` among the obstacles is in the guarantee's set
//! when, for every safety item `q` of the barrier mode (one per obstacle for the disk, four for
//! the footprint):
//!
//! 1. the chain holds: `b_q > 0` and `ψ_i,q ≥ 0` for `i = 1 … m_q` (`m_q = 2` for the centre,
//!    1 for a corner), every value finite;
//! 2. and, with the feasibility layer, some backup law of the library certifies it: every
//!    `h_q ≥ 0` ([`crate::feasibility`]).
//!
//! From such a start the filter's QP is feasible at every instant and its solution keeps every
//! `b_q ≥ 0` and the controls within their bounds, whatever the reference (in continuous time;
//! the integrator's error is measured, see the README).
//!
//! ```
//! use dcbf_core::config::CaseStudy;
//! use dcbf_core::hocbf::BarrierMode;
//! use dcbf_core::qp::QpStatus;
//! use dcbf_core::safety::Safety;
//!
//! let cs = CaseStudy::default();
//! let safety = Safety { barrier: BarrierMode::Footprint, ..Safety::default() };
//! // The ego 22 m behind a vehicle at the origin, in its lane, at 16 m/s against its 10.
//! let obstacles = [cs.obstacle(0.0, 0.0, 10.0)];
//! let (x, u) = ([-22.0, 0.0, 0.0, 16.0], [0.0, 0.0]);
//! cs.check_start(&safety, &x, &u, &obstacles, cs.p).expect("inside the start set");
//!
//! // The filter of one control period: the backup law is chosen at its start, then every
//! // evaluation filters the network's reference y = (δ̇, ȧ).
//! let mut filter = cs.safety_filter(&safety, &obstacles);
//! filter.begin_period(&x, &u, 0.0)?;
//! filter.filter(&x, &u, 0.0, &[-4.0, 0.0])?; // the network steers hard right
//! assert_eq!(filter.solution.status, QpStatus::Solved);
//! // The rows: the four corners' dCBF rows, the four bound rows, then the certificate's; here
//! // a certificate row takes the steering over (the backup manoeuvre must stay possible).
//! let certificate = 4 + 4..;
//! assert!(filter.solution.active[certificate].iter().any(|&a| a));
//! assert!(filter.solution.yhat[0] > 0.0);
//! # Ok::<(), dcbf_core::filter::FilterError>(())
//! ```

use crate::config::CaseStudy;
use crate::feasibility::{Feasibility, FeasibilityConfig, Gains};
use crate::filter::DcbfFilter;
use crate::hocbf::{BarrierMode, BicycleItems, DcbfRow, RowSource};
use crate::integrator::{IntegrateError, Integrator, Method};
use crate::obstacle::Obstacle;
use thiserror::Error;

/// The barrier mode and the feasibility layer.
#[derive(Clone, Debug, PartialEq)]
pub struct Safety {
    /// Which part of the ego the rows keep out of the disks.
    pub barrier: BarrierMode,
    /// The feasibility layer; `None` gives the paper's QP (dCBF rows and bound rows only).
    pub feasibility: Option<FeasibilityConfig>,
}

impl Default for Safety {
    /// The paper's disk, with the feasibility layer.
    fn default() -> Self {
        Self {
            barrier: BarrierMode::Disk,
            feasibility: Some(FeasibilityConfig::default()),
        }
    }
}

/// How far [`Safety::integrator`] refines a fixed-step period with an inadmissible step.
pub const REFINE_FACTOR: usize = 16;

impl Safety {
    /// The integrator of the closed loop under this setting. With the feasibility layer, a
    /// relaxed QP at a stage of a fixed-step period can only come from the step's error (its
    /// trial state left the neighbourhood of the certified set that the rows' tolerance
    /// covers), so such a period is redone on a finer grid, up to [`REFINE_FACTOR`] times the
    /// sub-steps ([`Integrator::refine_inadmissible`]); the adaptive method shortens such steps
    /// on its own. The paper's QP alone can be infeasible at the true state too, so there the
    /// integrator runs as the method says.
    pub fn integrator(&self, method: Method) -> Result<Integrator, IntegrateError> {
        let integrator = Integrator::new(method)?;
        Ok(if self.feasibility.is_some() {
            integrator.refine_inadmissible(REFINE_FACTOR)
        } else {
            integrator
        })
    }
}

/// Why a start is outside the guarantee's set.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum StartError {
    /// A value of the chain overflows.
    #[error(
        "unsafe start: {name} = {value} of {item} overflows (the state is too far out for the dCBF row)"
    )]
    NonFinite {
        /// The value's name.
        name: &'static str,
        /// Which item.
        item: String,
        /// The value.
        value: f64,
    },
    /// A chain condition fails.
    #[error("unsafe start: {name} = {value:.6} for {item} (the guarantee needs {need})")]
    Chain {
        /// `b`, `psi1` or `psi2`.
        name: &'static str,
        /// Which item.
        item: String,
        /// The value.
        value: f64,
        /// The condition.
        need: &'static str,
    },
    /// No backup law of the library certifies the start.
    #[error(
        "unsafe start: no backup manoeuvre keeps the QP feasible from here (best: \"{law}\", \
         certificate {score:.4} of the scale for {item}; the guarantee needs >= 0)"
    )]
    Uncertified {
        /// The best law's name.
        law: &'static str,
        /// Its score (the smallest `h_q / S_q`).
        score: f64,
        /// The item with that value.
        item: String,
    },
    /// The filter rejected its input.
    #[error("unsafe start: {0}")]
    Filter(String),
}

/// A human name of item `k` of `mode` (`obstacle 1, front-left corner`).
pub fn item_name(mode: BarrierMode, k: usize) -> String {
    let per = mode.items_per_obstacle();
    let (obstacle, part) = (k / per, k % per);
    let part = match mode {
        BarrierMode::Disk => "centre",
        BarrierMode::Footprint => [
            "front-left corner",
            "front-right corner",
            "rear-left corner",
            "rear-right corner",
        ][part],
    };
    format!("obstacle {obstacle}, {part}")
}

impl CaseStudy {
    /// The safety filter of `safety` for `obstacles`, with the case study's bounds and gains.
    pub fn safety_filter(
        &self,
        safety: &Safety,
        obstacles: &[Obstacle],
    ) -> DcbfFilter<BicycleItems> {
        let rows = BicycleItems::new(self, safety.barrier, obstacles);
        let items = rows.items.clone();
        let filter = DcbfFilter::new(rows, self.bounds(), self.params());
        match &safety.feasibility {
            Some(config) => filter.with_feasibility(Feasibility::new(
                config.clone(),
                items,
                self.wheelbase,
                self.bounds(),
            )),
            None => filter,
        }
    }

    /// Whether `(x, u)` at `t = 0` is in the guarantee's set for `safety` among `obstacles`
    /// (see the module docs), with the chain's gains `p` (the case study's or a model's).
    pub fn check_start(
        &self,
        safety: &Safety,
        x: &[f64; 4],
        u: &[f64; 2],
        obstacles: &[Obstacle],
        p: [f64; 2],
    ) -> Result<(), StartError> {
        let rows = BicycleItems::new(self, safety.barrier, obstacles);
        let mut params = self.params();
        params.p = p.to_vec();
        let mut row = DcbfRow::default();
        for k in 0..rows.n_rows() {
            let name = || item_name(safety.barrier, k);
            rows.row(k, &params, x, u, 0.0, &mut row)
                .map_err(|e| StartError::Filter(e.to_string()))?;
            let names = ["b", "psi1", "psi2"];
            let values = row.psi.iter().zip(names).chain([(&row.c, "c")]);
            for (v, n) in values.chain(row.a.iter().zip(["a[0]", "a[1]"])) {
                if !v.is_finite() {
                    return Err(StartError::NonFinite {
                        name: n,
                        item: name(),
                        value: *v,
                    });
                }
            }
            for (i, v) in row.psi.iter().enumerate() {
                let ok = if i == 0 { *v > 0.0 } else { *v >= 0.0 };
                if !ok {
                    let need = match (i, row.psi.len()) {
                        (0, 3) | (1, 3) | (2, _) => "b > 0, psi1 >= 0, psi2 >= 0",
                        _ => "b > 0, psi1 >= 0",
                    };
                    return Err(StartError::Chain {
                        name: names[i],
                        item: name(),
                        value: *v,
                        need,
                    });
                }
            }
        }
        if let Some(config) = &safety.feasibility {
            let f = Feasibility::new(config.clone(), rows.items, self.wheelbase, self.bounds());
            let v = f.certify(x, u, 0.0, Gains { p1: p[0], p2: p[1] });
            // A NaN score is not a certificate either.
            if v.score.is_nan() || v.score < 0.0 {
                return Err(StartError::Uncertified {
                    law: v.name,
                    score: v.score,
                    item: item_name(safety.barrier, v.item),
                });
            }
        }
        Ok(())
    }
}
