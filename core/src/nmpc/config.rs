//! The NMPC expert's weights and solver options.

use super::error::NmpcError;

/// Weights of the quadratic stage cost (all strictly positive)
///
/// `Σₖ₌₀^{N−1} [ q_v (v_{k+1} − v_des)² + q_y (py_{k+1} − y_lane)² + q_θ θ_{k+1}² + r_δ δ_k²
/// + r_a a_k² + s_δ (δ_k − δ_{k−1})² + s_a (a_k − a_{k−1})² ]`.
///
/// The defaults (the suggested starting point, kept after the closed-loop test) make every one
/// of the default sampler's starts tested (ego 20–45 m behind a vehicle at 8–12 m/s,
/// `py ∈ [−2, 2]`, `v ∈ [15, 25]`) overtake within 10 s (at least 43 m ahead at 10 s), with
/// the steering rate kept small by `s_δ`; the disk alone forces the pass on the left.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NmpcWeights {
    /// Speed tracking `q_v`, 1/(m/s)² (1).
    pub q_v: f64,
    /// Lane keeping `q_y`, 1/m² (0.2).
    pub q_y: f64,
    /// Heading `q_θ`, 1/rad² (1).
    pub q_theta: f64,
    /// Steering effort `r_δ`, 1/rad² (1).
    pub r_delta: f64,
    /// Acceleration effort `r_a`, 1/(m/s²)² (0.1).
    pub r_a: f64,
    /// Steering change per period `s_δ`, 1/rad² (50).
    pub s_delta: f64,
    /// Acceleration change per period `s_a`, 1/(m/s²)² (1).
    pub s_a: f64,
}

impl Default for NmpcWeights {
    fn default() -> Self {
        Self {
            q_v: 1.0,
            q_y: 0.2,
            q_theta: 1.0,
            r_delta: 1.0,
            r_a: 0.1,
            s_delta: 50.0,
            s_a: 1.0,
        }
    }
}

impl NmpcWeights {
    /// The weights by name, for validation and reports.
    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("weights.q_v", self.q_v),
            ("weights.q_y", self.q_y),
            ("weights.q_theta", self.q_theta),
            ("weights.r_delta", self.r_delta),
            ("weights.r_a", self.r_a),
            ("weights.s_delta", self.s_delta),
            ("weights.s_a", self.s_a),
        ]
    }
}

/// The solver of the SQP's QP subproblems.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum NmpcQpSolver {
    /// The states eliminated with the linearised dynamics (condensing) and the dense QP in the
    /// `N·NU` control steps and the `N` slacks solved exactly by a dual active-set method
    /// (Goldfarb–Idnani), which tries the rows active at the previous solve first; exact up to
    /// rounding, so `qp_tolerance` is not used. Falls back to Clarabel for a QP it cannot solve
    /// (counted by `Nmpc::condensed_fallbacks`).
    #[default]
    Condensed,
    /// The sparse multiple-shooting QP solved by Clarabel's interior-point method to
    /// `qp_tolerance` (the independent check).
    Clarabel,
}

/// Shortest horizon accepted, periods.
pub const MIN_HORIZON: usize = 5;
/// Longest horizon accepted, periods.
pub const MAX_HORIZON: usize = 60;

/// Options of the NMPC expert.
///
/// Two modes:
/// - SQP (`rti = false`): up to `max_iterations` Gauss–Newton SQP iterations per call, stopping
///   early when the accepted step's ∞-norm is below `step_tolerance` and the largest dynamics
///   defect below `constraint_tolerance`.
/// - Real-time iteration (`rti = true`, Diehl, Bock & Schlöder, SIAM J. Control Optim. 43 (2005)
///   1714–1736; acados' `SQP_RTI`): exactly one SQP iteration (QP and line search) per call from
///   the shifted previous solution, so the iterate converges over successive calls.
#[derive(Clone, Debug, PartialEq)]
pub struct NmpcConfig {
    /// Horizon `N`, periods of the case study's `dt` (20; `5..=60`).
    pub horizon: usize,
    /// The stage-cost weights.
    pub weights: NmpcWeights,
    /// Lane centre `y_lane` that `q_y` pulls `py` to, m (0).
    pub y_lane: f64,
    /// Safety margin: the nodes must satisfy `b(x_k, t + k·dt) ≥ margin`, m² (1.5).
    ///
    /// Between two nodes the piecewise-constant-control trajectory can dip below the chord of
    /// the nodes by at most `(L/2)²`, `L` the displacement relative to the disk in one period
    /// (the chord of a circle passes `(L/2)²` inside it in `b`'s units). With a relative speed
    /// of at most `25 − 8 = 17` m/s over `0.1` s that is `0.72` m². Measured with the plant
    /// integrated at 0.01 s over 20 closed-loop episodes (`tests/nmpc.rs`), the largest dip
    /// below the lower of two consecutive samples at the nodes was 0.051 m² and the minimum of
    /// `b` over every 0.01 s sample 1.449 m². `1.5` m² is twice the analytic bound (30 times
    /// the measured dip), i.e. 5 cm of distance on the 15.5 m disk.
    pub margin: f64,
    /// Clearance added to every obstacle disk's radius, m (0: the paper's disk).
    ///
    /// The disk keeps the ego's centre out. With the clearance at least the ego's
    /// half-diagonal `√((L/2)² + (W/2)²)` (2.69 m for the case study), a centre outside the
    /// disk of radius `r + clearance` puts every point of the ego's rectangle outside the
    /// paper's disk of radius `r`, which covers the obstacle's rectangle: no contact. `trainer
    /// generate --barrier footprint` runs the expert so.
    pub clearance: f64,
    /// Exact-penalty weight `ρ` on the safety slacks, 1/m² (1e5). Larger than every safety
    /// multiplier met on the case study, so the slacks are zero whenever the hard problem is
    /// feasible.
    pub slack_penalty: f64,
    /// SQP iterations per call (10), `≥ 1`; ignored with `rti`.
    pub max_iterations: usize,
    /// Convergence threshold on the accepted step's ∞-norm (1e-4). Measured on the validation
    /// states with Clarabel: with 1e-4 and `qp_tolerance` 1e-5 the first control agrees with a
    /// solve converged to 1e-9 within 4.4e-5 and the objective within 2.2e-7 relative, at
    /// 0.98 ms median per step instead of 1.6 ms with 1e-6 / 1e-8. With the condensed QP
    /// (exact QP steps) the first control agrees within 1.7e-6 (`tests/nmpc.rs`).
    pub step_tolerance: f64,
    /// Convergence threshold on the largest dynamics defect ∞-norm, state units (1e-6).
    pub constraint_tolerance: f64,
    /// Clarabel's gap and feasibility tolerances (1e-5; see `step_tolerance`); not used by the
    /// condensed solver, which solves each QP exactly (up to rounding).
    pub qp_tolerance: f64,
    /// Real-time iteration: exactly one SQP iteration per call (false).
    pub rti: bool,
    /// The QP solver ([`NmpcQpSolver::Condensed`]).
    pub qp_solver: NmpcQpSolver,
}

impl Default for NmpcConfig {
    fn default() -> Self {
        Self {
            horizon: 20,
            weights: NmpcWeights::default(),
            y_lane: 0.0,
            margin: 1.5,
            clearance: 0.0,
            slack_penalty: 1e5,
            max_iterations: 10,
            step_tolerance: 1e-4,
            constraint_tolerance: 1e-6,
            qp_tolerance: 1e-5,
            rti: false,
            qp_solver: NmpcQpSolver::default(),
        }
    }
}

fn invalid(field: &'static str, value: f64, reason: &'static str) -> NmpcError {
    NmpcError::InvalidConfig {
        field,
        value,
        reason,
    }
}

impl NmpcConfig {
    /// Every value finite and in range.
    pub fn validate(&self) -> Result<(), NmpcError> {
        if !(MIN_HORIZON..=MAX_HORIZON).contains(&self.horizon) {
            return Err(invalid("horizon", self.horizon as f64, "must be in 5..=60"));
        }
        for (field, value) in self.weights.named() {
            if !(value.is_finite() && value > 0.0) {
                return Err(invalid(field, value, "must be finite and > 0"));
            }
        }
        if !self.y_lane.is_finite() {
            return Err(invalid("y_lane", self.y_lane, "must be finite"));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(invalid("margin", self.margin, "must be finite and >= 0"));
        }
        if !(self.clearance.is_finite() && self.clearance >= 0.0) {
            return Err(invalid(
                "clearance",
                self.clearance,
                "must be finite and >= 0",
            ));
        }
        for (field, value) in [
            ("slack_penalty", self.slack_penalty),
            ("step_tolerance", self.step_tolerance),
            ("constraint_tolerance", self.constraint_tolerance),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(invalid(field, value, "must be finite and > 0"));
            }
        }
        if !(self.qp_tolerance > 0.0 && self.qp_tolerance <= 1e-3) {
            return Err(invalid(
                "qp_tolerance",
                self.qp_tolerance,
                "must be in (0, 1e-3]",
            ));
        }
        if self.max_iterations == 0 {
            return Err(invalid("max_iterations", 0.0, "must be >= 1"));
        }
        Ok(())
    }

    /// The case study the expert plans with: `case` with every disk's radius enlarged by
    /// [`Self::clearance`].
    pub fn planning_case(&self, case: &crate::config::CaseStudy) -> crate::config::CaseStudy {
        crate::config::CaseStudy {
            radius: case.radius + self.clearance,
            ..case.clone()
        }
    }

    /// SQP iterations per call: 1 in RTI mode, else `max_iterations`.
    pub fn iterations_per_call(&self) -> usize {
        if self.rti {
            1
        } else {
            self.max_iterations
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CaseStudy;

    #[test]
    fn the_clearance_enlarges_the_planning_disk_and_is_checked() {
        let cs = CaseStudy::default();
        assert_eq!(NmpcConfig::default().planning_case(&cs), cs);
        let c = NmpcConfig {
            clearance: 2.5,
            ..NmpcConfig::default()
        };
        assert!(c.validate().is_ok());
        let p = c.planning_case(&cs);
        assert_eq!(p.radius, cs.radius + 2.5);
        assert_eq!(
            CaseStudy {
                radius: cs.radius,
                ..p
            },
            cs
        );
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            let c = NmpcConfig {
                clearance: bad,
                ..NmpcConfig::default()
            };
            assert!(matches!(
                c.validate(),
                Err(NmpcError::InvalidConfig {
                    field: "clearance",
                    ..
                })
            ));
        }
    }
}
