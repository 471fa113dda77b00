//! The NMPC expert: multiple-shooting Gauss–Newton SQP with QP subproblems solved condensed
//! by a dense active-set method (or by Clarabel, [`super::NmpcQpSolver`]), an ℓ1-merit
//! backtracking line search and shifted warm starts.
//!
//! Each iteration (Nocedal & Wright, *Numerical Optimization*, 2nd ed., Alg. 18.3 with the
//! Gauss–Newton Hessian of the quadratic cost):
//! 1. linearise the dynamics `x_{k+1} = F(x_k, u_k)` (exact Jacobians by dual numbers) and the
//!    safety functions at the iterate;
//! 2. solve the convex QP of [`super::qp`] for the step `(Δu, Δx, σ)`;
//! 3. raise the penalty `μ` of the ℓ1 merit
//!    `φ = J + ρ Σ_j max(0, margin − min_o b_{jo}) + μ ‖defects‖₁` to `1.1 ‖λ_eq‖∞ + 1e-3`
//!    (`ρ` is the slack penalty: `φ` is then an exact penalty function of the soft problem);
//! 4. backtrack `α = 1, ½, ¼, …` until the Armijo condition `φ(w + αΔ) ≤ φ(w) + η α D` holds
//!    (`η = 1e-4`, `D = ∇J·Δ + ρ(Σσ − Σ viol) − μ‖defects‖₁`, an upper bound of `φ`'s
//!    directional derivative along the step), accepting the step at `α_min = 2⁻¹⁰` if the
//!    condition never holds (and falling back if even that step gives a non-finite merit).

use super::config::NmpcConfig;
use super::error::NmpcError;
use super::model::{
    cost, cost_gradient, linearise, rk4_step, safety_row, CostReference, Linearisation, NU, NX,
};
use super::qp::{Layout, QpOutcome, QpWorkspace};
use crate::barrier::DiskBarrier;
use crate::config::CaseStudy;
use crate::obstacle::Obstacle;
use crate::system::Bicycle;

/// Armijo constant `η`.
const ARMIJO: f64 = 1e-4;
/// Smallest line-search step `α_min = 2⁻¹⁰`.
const ALPHA_MIN: f64 = 1.0 / 1024.0;
/// Factor by which the merit penalty `μ` exceeds the largest equality multiplier.
const MU_FACTOR: f64 = 1.1;
/// Floor added to `μ`.
const MU_FLOOR: f64 = 1e-3;

/// A plan over the horizon: the controls `u[k] = u_k` (`k = 0..N−1`, piecewise constant over
/// `[t + k·dt, t + (k+1)·dt)`) and the predicted states `x[k] = x_{k+1}`.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The time of the measured state, s.
    pub t: f64,
    /// The measured state `x_0`.
    pub x0: [f64; NX],
    /// Controls `u_0..u_{N−1}`.
    pub u: Vec<[f64; NU]>,
    /// Predicted states `x_1..x_N`.
    pub x: Vec<[f64; NX]>,
}

/// How a solve ended.
#[derive(Clone, Debug, PartialEq)]
pub enum NmpcStatus {
    /// Step and dynamics defects below their tolerances after `iterations` SQP iterations.
    Converged {
        /// SQP iterations (QPs solved).
        iterations: usize,
    },
    /// The iteration budget (1 in RTI mode) ran out first; the last iterate is returned.
    MaxIterations {
        /// SQP iterations (QPs solved).
        iterations: usize,
    },
    /// A QP failed, the line search met only non-finite merits, or the result was not
    /// finite: the returned plan is the shifted previous plan (or, without one, `u_prev` held).
    Fallback {
        /// What went wrong.
        reason: String,
    },
}

impl NmpcStatus {
    /// SQP iterations of a non-fallback solve (0 for a fallback).
    pub fn iterations(&self) -> usize {
        match self {
            Self::Converged { iterations } | Self::MaxIterations { iterations } => *iterations,
            Self::Fallback { .. } => 0,
        }
    }

    /// Whether this is a fallback.
    pub fn is_fallback(&self) -> bool {
        matches!(self, Self::Fallback { .. })
    }
}

/// The result of one control step.
#[derive(Clone, Debug, PartialEq)]
pub struct NmpcStep {
    /// The control to apply over `[t, t + dt)`, within the bounds and finite.
    pub u: [f64; NU],
    /// How the solve ended.
    pub status: NmpcStatus,
    /// `J + ρ Σ_j max(0, margin − min_o b_{jo})` at the returned plan's nodes.
    pub objective: f64,
    /// The largest safety violation `max_j max(0, margin − min_o b_{jo})` of the returned
    /// plan, m² (the slack the soft constraint needed); values up to `constraint_tolerance`
    /// count as 0, so it is 0 when the hard problem was solved.
    pub max_slack: f64,
    /// QP iterations summed over the SQP iterations: Clarabel's interior-point iterations, or
    /// the condensed solver's active-set changes (rows added plus rows dropped; 0 when the
    /// unconstrained step violates no row), plus Clarabel's when a condensed solve failed.
    pub qp_iterations: usize,
}

/// One problem instance: the model, the references and the obstacles at one call.
struct Problem<'a> {
    bicycle: Bicycle,
    dt: f64,
    config: &'a NmpcConfig,
    reference: CostReference,
    disks: &'a [DiskBarrier],
    x0: [f64; NX],
    u_prev: [f64; NU],
    t: f64,
}

/// Cost, safety violation and dynamics defects of an iterate.
#[derive(Clone, Copy, Debug)]
struct Eval {
    cost: f64,
    violation_sum: f64,
    violation_max: f64,
    defect_l1: f64,
    defect_max: f64,
}

impl Eval {
    /// The ℓ1 merit `J + ρ Σ viol + μ ‖defects‖₁`.
    fn merit(&self, rho: f64, mu: f64) -> f64 {
        self.cost + rho * self.violation_sum + mu * self.defect_l1
    }
}

impl Problem<'_> {
    /// The time of node `j`.
    fn node_time(&self, j: usize) -> f64 {
        self.t + j as f64 * self.dt
    }

    /// Node `j`'s safety violation `max(0, margin − min_o b(x_j, t_j))`.
    fn violation(&self, j: usize, xj: &[f64; NX]) -> f64 {
        let tj = self.node_time(j);
        self.disks.iter().fold(0.0_f64, |v, d| {
            let b = crate::barrier::Barrier::b(d, xj, &tj);
            v.max(self.config.margin - b)
        })
    }

    /// Cost, violation and defects of `(u, x)`.
    fn evaluate(&self, u: &[[f64; NU]], x: &[[f64; NX]]) -> Eval {
        let mut e = Eval {
            cost: cost(&self.config.weights, &self.reference, &self.u_prev, u, x),
            violation_sum: 0.0,
            violation_max: 0.0,
            defect_l1: 0.0,
            defect_max: 0.0,
        };
        let mut prev = self.x0;
        for (k, (uk, xk)) in u.iter().zip(x).enumerate() {
            let f = rk4_step(&self.bicycle, &prev, uk, self.dt);
            for i in 0..NX {
                let d = (f[i] - xk[i]).abs();
                e.defect_l1 += d;
                e.defect_max = e.defect_max.max(d);
            }
            let v = self.violation(k + 1, xk);
            e.violation_sum += v;
            e.violation_max = e.violation_max.max(v);
            prev = *xk;
        }
        e
    }

    /// The controls rolled out through `F` from `x0`.
    fn rollout(&self, u: &[[f64; NU]]) -> Vec<[f64; NX]> {
        let mut prev = self.x0;
        u.iter()
            .map(|uk| {
                prev = rk4_step(&self.bicycle, &prev, uk, self.dt);
                prev
            })
            .collect()
    }

    /// `J + ρ Σ viol` and the reported slack of a plan.
    fn summary(&self, e: &Eval) -> (f64, f64) {
        let slack = if e.violation_max <= self.config.constraint_tolerance {
            0.0
        } else {
            e.violation_max
        };
        (e.cost + self.config.slack_penalty * e.violation_sum, slack)
    }
}

/// Checks that every number of the inputs of a solve is finite.
fn check_inputs(
    x: &[f64; NX],
    u_prev: &[f64; NU],
    obstacles: &[Obstacle],
    t: f64,
) -> Result<(), NmpcError> {
    let finite = |v: &[f64]| v.iter().all(|v| v.is_finite());
    if !finite(x) {
        return Err(NmpcError::NonFinite { what: "state x" });
    }
    if !finite(u_prev) {
        return Err(NmpcError::NonFinite { what: "u_prev" });
    }
    if !t.is_finite() {
        return Err(NmpcError::NonFinite { what: "time t" });
    }
    if !obstacles.iter().all(|o| finite(&[o.x0, o.y0, o.vx, o.vy])) {
        return Err(NmpcError::NonFinite { what: "obstacle" });
    }
    Ok(())
}

/// The objective `J + ρ Σ_j max(0, margin − min_o b_{jo})` of the controls `controls`
/// (`N` of them) rolled out through `F` from `x0` at time `t`: a solver-independent score of
/// a plan, for validation.
pub fn plan_objective(
    config: &NmpcConfig,
    case: &CaseStudy,
    x0: [f64; NX],
    u_prev: [f64; NU],
    controls: &[[f64; NU]],
    obstacles: &[Obstacle],
    t: f64,
) -> Result<f64, NmpcError> {
    config.validate()?;
    let case = &config.planning_case(case);
    case.validate()?;
    check_inputs(&x0, &u_prev, obstacles, t)?;
    if controls.len() != config.horizon {
        return Err(NmpcError::WrongLength {
            what: "controls",
            expected: config.horizon,
            got: controls.len(),
        });
    }
    if !controls.iter().flatten().all(|v| v.is_finite()) {
        return Err(NmpcError::NonFinite { what: "controls" });
    }
    let disks: Vec<DiskBarrier> = obstacles.iter().map(|o| case.disk(*o)).collect();
    let problem = Problem {
        bicycle: case.bicycle(),
        dt: case.dt,
        config,
        reference: CostReference {
            v_des: case.v_des,
            y_lane: config.y_lane,
        },
        disks: &disks,
        x0,
        u_prev,
        t,
    };
    let x = problem.rollout(controls);
    Ok(problem.summary(&problem.evaluate(controls, &x)).0)
}

/// Buffers of the SQP iterations, sized by the horizon and the number of obstacles.
#[derive(Debug)]
struct Buffers {
    lin: Vec<Linearisation>,
    grad: Vec<[f64; NX]>,
    gu: Vec<[f64; NU]>,
    gx: Vec<[f64; NX]>,
}

/// The NMPC expert of the highway overtake: reuses one QP workspace (the condensed solver's
/// buffers, or one Clarabel solver with data updates on a fixed sparsity pattern) and
/// warm-starts from its previous plan (and the condensed solver from its previous active set).
#[derive(Debug)]
pub struct Nmpc {
    config: NmpcConfig,
    case: CaseStudy,
    plan: Option<Plan>,
    qp: Option<QpWorkspace>,
    buffers: Buffers,
}

impl Nmpc {
    /// Validates `config` and `case`; the QP is built on the first [`Nmpc::solve`] (its size
    /// depends on the number of obstacles, and it is rebuilt when that number changes). The
    /// expert plans with [`NmpcConfig::planning_case`] (the disks enlarged by the clearance).
    pub fn new(config: NmpcConfig, case: CaseStudy) -> Result<Self, NmpcError> {
        config.validate()?;
        let case = config.planning_case(&case);
        case.validate()?;
        let n = config.horizon;
        Ok(Self {
            buffers: Buffers {
                lin: vec![Linearisation::default(); n],
                grad: Vec::new(),
                gu: vec![[0.0; NU]; n],
                gx: vec![[0.0; NX]; n],
            },
            config,
            case,
            plan: None,
            qp: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &NmpcConfig {
        &self.config
    }

    /// Forgets the warm start and the QP solver (whose equilibration was computed from the
    /// first data it saw): the next solve starts cold (`u_prev` held, states rolled out) and
    /// gives exactly what a new expert would.
    pub fn reset(&mut self) {
        self.plan = None;
        self.qp = None;
    }

    /// How often, since the QP workspace was built (at the first solve, a change of the number
    /// of obstacles or a reset), the condensed QP solver failed and Clarabel solved the QP
    /// instead (0 with [`super::NmpcQpSolver::Clarabel`]).
    pub fn condensed_fallbacks(&self) -> usize {
        self.qp.as_ref().map_or(0, |q| q.condensed_failures)
    }

    /// The last plan (controls and predicted states), if any.
    pub fn plan(&self) -> Option<&Plan> {
        self.plan.as_ref()
    }

    /// Whether the next solve at time `t` would warm-start (a previous plan that starts at most
    /// `N − 1` periods before `t`).
    pub fn will_warm_start(&self, t: f64) -> bool {
        self.shift(t).is_some()
    }

    /// Periods between the stored plan and `t`, if it can be shifted.
    fn shift(&self, t: f64) -> Option<usize> {
        let p = self.plan.as_ref()?;
        let s = ((t - p.t) / self.case.dt).round();
        (s >= 0.0 && s < self.config.horizon as f64).then_some(s as usize)
    }

    /// The initial iterate: the stored plan shifted to `t` (controls past its end repeat its
    /// last one, states past its end are propagated by `F`), or, cold, `u_prev` (clamped to the
    /// bounds) held and rolled out from `x0`.
    fn initial_guess(&self, problem: &Problem<'_>) -> Plan {
        let n = self.config.horizon;
        let (u, x) = match (self.shift(problem.t), self.plan.as_ref()) {
            (Some(s), Some(p)) => {
                let u: Vec<[f64; NU]> = (0..n).map(|k| p.u[(k + s).min(n - 1)]).collect();
                let mut x = Vec::with_capacity(n);
                for j in 1..=n {
                    let xj = if j + s <= n {
                        p.x[j + s - 1]
                    } else {
                        let prev = if j == 1 { problem.x0 } else { x[j - 2] };
                        rk4_step(&problem.bicycle, &prev, &u[j - 1], problem.dt)
                    };
                    x.push(xj);
                }
                (u, x)
            }
            _ => {
                let held = self.clamp(problem.u_prev);
                let u = vec![held; n];
                let x = problem.rollout(&u);
                (u, x)
            }
        };
        Plan {
            t: problem.t,
            x0: problem.x0,
            u,
            x,
        }
    }

    /// `u` clamped to the case study's bounds.
    fn clamp(&self, u: [f64; NU]) -> [f64; NU] {
        let ub = [self.case.delta_max, self.case.accel_max];
        std::array::from_fn(|m| u[m].clamp(-ub[m], ub[m]))
    }

    /// One control step from the measured state `x` at time `t`, with `u_prev` the control
    /// applied over the previous period and the obstacles' constant-velocity motion known.
    ///
    /// Errors only on non-finite inputs; numerical trouble gives a
    /// [`NmpcStatus::Fallback`] with a valid control.
    pub fn solve(
        &mut self,
        x: [f64; NX],
        u_prev: [f64; NU],
        obstacles: &[Obstacle],
        t: f64,
    ) -> Result<NmpcStep, NmpcError> {
        check_inputs(&x, &u_prev, obstacles, t)?;
        let disks: Vec<DiskBarrier> = obstacles.iter().map(|o| self.case.disk(*o)).collect();
        let config = self.config.clone();
        let problem = Problem {
            bicycle: self.case.bicycle(),
            dt: self.case.dt,
            config: &config,
            reference: CostReference {
                v_des: self.case.v_des,
                y_lane: config.y_lane,
            },
            disks: &disks,
            x0: x,
            u_prev,
            t,
        };
        let layout = Layout {
            n_horizon: config.horizon,
            n_obstacles: disks.len(),
        };
        if self.qp.as_ref().map(QpWorkspace::layout) != Some(layout) {
            self.qp = Some(QpWorkspace::new(
                layout,
                &config.weights,
                config.qp_tolerance,
                config.qp_solver,
            ));
            self.buffers.grad = vec![[0.0; NX]; config.horizon * disks.len()];
        }
        let shift = self.shift(t);
        if let Some(qp) = self.qp.as_mut() {
            qp.shift_warm_start(shift);
        }
        let guess = self.initial_guess(&problem);
        let mut qp_iterations = 0;
        let outcome = self.iterate(&problem, guess.clone(), &mut qp_iterations);
        let (plan, status) = match outcome {
            Ok((plan, status)) if plan.u[0].iter().all(|v| v.is_finite()) => (plan, status),
            Ok(_) => (
                guess,
                NmpcStatus::Fallback {
                    reason: "non-finite control in the SQP result".into(),
                },
            ),
            Err(reason) => (guess, NmpcStatus::Fallback { reason }),
        };
        let (objective, max_slack) = problem.summary(&problem.evaluate(&plan.u, &plan.x));
        let u = self.clamp(plan.u[0]);
        self.plan = Some(plan);
        Ok(NmpcStep {
            u,
            status,
            objective,
            max_slack,
            qp_iterations,
        })
    }

    /// The SQP iterations from `w`; `Err` (with the reason) when a fallback is needed.
    fn iterate(
        &mut self,
        problem: &Problem<'_>,
        mut w: Plan,
        qp_iterations: &mut usize,
    ) -> Result<(Plan, NmpcStatus), String> {
        let config = problem.config;
        let (n, rho) = (config.horizon, config.slack_penalty);
        let ub = [self.case.delta_max, self.case.accel_max];
        let Some(qp) = self.qp.as_mut() else {
            return Err("QP workspace missing".into());
        };
        let layout = qp.layout();
        let buf = &mut self.buffers;
        let mut current = problem.evaluate(&w.u, &w.x);
        let mut mu = 0.0_f64;
        let mut trial = w.clone();
        for it in 1..=config.iterations_per_call() {
            // 1. Linearise dynamics and safety; assemble A, b, q.
            for k in 0..n {
                let xk = if k == 0 { problem.x0 } else { w.x[k - 1] };
                buf.lin[k] = linearise(&problem.bicycle, &xk, &w.u[k], problem.dt);
                for i in 0..NX {
                    qp.b[layout.row_defect(k, i)] = buf.lin[k].f[i] - w.x[k][i];
                }
                for m in 0..NU {
                    qp.b[layout.row_bound(k, m, true)] = ub[m] - w.u[k][m];
                    qp.b[layout.row_bound(k, m, false)] = ub[m] + w.u[k][m];
                }
            }
            for j in 1..=n {
                let tj = problem.node_time(j);
                for (o, disk) in problem.disks.iter().enumerate() {
                    let (b, g) = safety_row(disk, &w.x[j - 1], tj);
                    buf.grad[(j - 1) * layout.n_obstacles + o] = g;
                    qp.b[layout.row_safety(j, o)] = b - config.margin;
                }
                qp.b[layout.row_slack(j)] = 0.0;
            }
            cost_gradient(
                &config.weights,
                &problem.reference,
                &problem.u_prev,
                &w.u,
                &w.x,
                &mut buf.gu,
                &mut buf.gx,
            );
            for k in 0..n {
                for m in 0..NU {
                    qp.q[layout.col_u(k, m)] = buf.gu[k][m];
                }
                for i in 0..NX {
                    qp.q[layout.col_x(k + 1, i)] = buf.gx[k][i];
                }
            }
            for j in 1..=n {
                qp.q[layout.col_s(j)] = rho;
            }
            // 2. The QP.
            let eq_multiplier = match qp.solve(&buf.lin, &buf.grad) {
                QpOutcome::Solved {
                    iterations,
                    eq_multiplier,
                } => {
                    *qp_iterations += iterations;
                    eq_multiplier
                }
                QpOutcome::Failed { reason, iterations } => {
                    *qp_iterations += iterations;
                    return Err(format!("SQP iteration {it}: {reason}"));
                }
            };
            let z = &qp.z;
            // 3. Merit penalty and directional derivative.
            mu = mu.max(MU_FACTOR * eq_multiplier + MU_FLOOR);
            let grad_step: f64 = qp.q[..layout.n_step()]
                .iter()
                .zip(&z[..layout.n_step()])
                .map(|(g, d)| g * d)
                .sum();
            let slack_sum: f64 = (1..=n).map(|j| z[layout.col_s(j)].max(0.0)).sum();
            let derivative =
                grad_step + rho * (slack_sum - current.violation_sum) - mu * current.defect_l1;
            let phi0 = current.merit(rho, mu);
            let step_inf = z[..layout.n_step()]
                .iter()
                .fold(0.0_f64, |m, v| m.max(v.abs()));
            // 4. Backtracking line search.
            let mut alpha = 1.0;
            let accepted = loop {
                for k in 0..n {
                    let u: [f64; NU] =
                        std::array::from_fn(|m| w.u[k][m] + alpha * z[layout.col_u(k, m)]);
                    trial.u[k] = std::array::from_fn(|m| u[m].clamp(-ub[m], ub[m]));
                    trial.x[k] =
                        std::array::from_fn(|i| w.x[k][i] + alpha * z[layout.col_x(k + 1, i)]);
                }
                let e = problem.evaluate(&trial.u, &trial.x);
                let phi = e.merit(rho, mu);
                if phi.is_finite() && phi <= phi0 + ARMIJO * alpha * derivative.min(0.0) {
                    break Some(e);
                }
                if alpha * 0.5 < ALPHA_MIN {
                    break phi.is_finite().then_some(e);
                }
                alpha *= 0.5;
            };
            let Some(e) = accepted else {
                return Err(format!(
                    "SQP iteration {it}: line search found no finite merit down to α = {ALPHA_MIN}"
                ));
            };
            std::mem::swap(&mut w, &mut trial);
            current = e;
            if alpha * step_inf <= config.step_tolerance
                && current.defect_max <= config.constraint_tolerance
            {
                return Ok((w, NmpcStatus::Converged { iterations: it }));
            }
        }
        Ok((
            w,
            NmpcStatus::MaxIterations {
                iterations: config.iterations_per_call(),
            },
        ))
    }
}
