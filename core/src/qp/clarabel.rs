//! The general path through the Clarabel interior-point solver.
//!
//! Phase 0 is the QP `min ½ŷᵀH'ŷ − (H'y)ᵀŷ  s.t.  Ã ŷ ≤ b̃` with `H' = H / h_max` and the
//! rows normalised to unit norm. On (almost) primal infeasibility, phase 1 is the LP
//! `min s  s.t.  Ãᵢŷ − σᵢ s ≤ b̃ᵢ (safety), Ãᵢŷ ≤ b̃ᵢ (hard), s ≥ s_min`, and phase 2
//! the QP with the safety rows loosened by [`loosened_slack`]`(s*)`.
//!
//! After every QP solve the result is polished: the rows with a small residual are
//! candidates, the equality-constrained QP is solved exactly (Schur complement) on each
//! subset of at most `n` of them, and the best KKT point found replaces Clarabel's.
//! When phase 0 stalls (no progress / numerical error / iteration limit) without a
//! polishable point, the rows are treated as infeasible and the relaxation decides. This makes `ŷ` and `λ` comparable to
//! [`DenseQp`](super::DenseQp)'s to rounding.

use super::linalg::{dot, gauss_solve};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT::NonnegativeConeT,
};

use super::backward::cholesky_solve;
use super::problem::{normalise_row, weight_scale, RowClass};
use super::{loosened_slack, QpError, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};

/// A row whose dual is below this fraction of the largest dual is reported inactive
/// when the unpolished Clarabel result is used.
const DUAL_REL: f64 = 1e-6;
/// Residual (unit rows) below which a row is a candidate for the polished active set
/// (Clarabel's complementarity is loose for rows with small multipliers).
const RESIDUAL_TOL: f64 = 1e-4;
/// Polishing enumerates the subsets of at most this many candidate rows.
const POLISH_MAX_CANDIDATES: usize = 10;
/// Polished points may violate a unit row by at most this, relative to `1 + |b̃ᵢ|`.
const POLISH_FEAS_TOL: f64 = 1e-9;
/// A (nearly) solved Clarabel point that polishing cannot reproduce is used as it is only if it
/// violates no unit row by more than this, relative to `1 + |b̃ᵢ| + ‖ŷ‖`.
const UNPOLISHED_FEAS_TOL: f64 = 1e-7;

/// Clarabel-backed solver for any `n`.
#[derive(Clone, Debug)]
pub struct ClarabelQp {
    /// Clarabel settings (tight tolerances, quiet by default).
    pub settings: DefaultSettings<f64>,
}

impl Default for ClarabelQp {
    fn default() -> Self {
        Self::new()
    }
}

impl ClarabelQp {
    /// Tolerances `1e-9` on gap and feasibility (tighter ones stall on nearly
    /// degenerate problems; the polishing step recovers full accuracy), verbose off.
    pub fn new() -> Self {
        Self {
            settings: DefaultSettings {
                verbose: false,
                tol_gap_abs: 1e-9,
                tol_gap_rel: 1e-9,
                tol_feas: 1e-9,
                max_iter: 200,
                ..DefaultSettings::default()
            },
        }
    }
}

/// Normalised data shared by all phases.
struct Prepared {
    n: usize,
    /// Scaled weights `H / h_max`.
    hs: Vec<f64>,
    h_max: f64,
    /// Regular (non-zero, finite) rows: original index, unit row, rhs, scale, kind.
    idx: Vec<usize>,
    a: Vec<f64>,
    b: Vec<f64>,
    sigma: Vec<f64>,
    hard: Vec<bool>,
    s_min: f64,
}

impl Prepared {
    fn new(p: &QpProblem<'_>) -> Result<Self, QpError> {
        let n = p.n();
        let h_max = weight_scale(p.weights);
        let hs: Vec<f64> = p.weights.iter().map(|w| w / h_max).collect();
        if hs.iter().any(|&w| w <= 0.0) {
            return Err(QpError::Numerical { what: "weights" });
        }
        let mut me = Self {
            n,
            hs,
            h_max,
            idx: Vec::new(),
            a: Vec::new(),
            b: Vec::new(),
            sigma: Vec::new(),
            hard: Vec::new(),
            s_min: 0.0,
        };
        let mut row = vec![0.0; n];
        for i in 0..p.rows() {
            let hard = p.kinds[i] == RowKind::Hard;
            match normalise_row(p.row(i), p.h[i], None, &mut row) {
                RowClass::Regular { b, sigma } => {
                    me.idx.push(i);
                    me.a.extend_from_slice(&row);
                    me.b.push(b);
                    me.sigma.push(sigma);
                    me.hard.push(hard);
                }
                RowClass::Ignored => {}
                RowClass::Unsatisfiable if hard => {
                    return Err(QpError::HardRowsInfeasible { row: Some(i) })
                }
                RowClass::Unsatisfiable => me.s_min = me.s_min.max(-p.h[i]),
            }
        }
        Ok(me)
    }

    fn m(&self) -> usize {
        self.b.len()
    }

    fn row(&self, e: usize) -> &[f64] {
        &self.a[e * self.n..(e + 1) * self.n]
    }

    /// Right-hand sides with the safety rows loosened by `slack` (original units).
    fn rhs(&self, slack: f64) -> Vec<f64> {
        (0..self.m())
            .map(|e| {
                if self.hard[e] {
                    self.b[e]
                } else {
                    self.b[e] + self.sigma[e] * slack
                }
            })
            .collect()
    }
}

/// Column-compressed copy of a row-major dense `m × cols` matrix (non-zeros only).
fn csc_from_rows(m: usize, cols: usize, dense: &[f64]) -> CscMatrix<f64> {
    let mut colptr = Vec::with_capacity(cols + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..cols {
        for i in 0..m {
            let v = dense[i * cols + j];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(m, cols, colptr, rowval, nzval)
}

/// Outcome of one Clarabel solve.
enum Run {
    Solved {
        x: Vec<f64>,
        z: Vec<f64>,
    },
    /// Stopped early (no progress, numerical trouble, iteration limit) with an iterate
    /// that may still identify the active set.
    Stalled {
        x: Vec<f64>,
        status: SolverStatus,
    },
    Infeasible,
}

impl ClarabelQp {
    fn run(
        &self,
        p: &CscMatrix<f64>,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        it: &mut usize,
    ) -> Result<Run, QpError> {
        let cones = [NonnegativeConeT(b.len())];
        let mut solver =
            DefaultSolver::new(p, q, a, b, &cones, self.settings.clone()).map_err(|e| {
                QpError::Solver {
                    status: e.to_string(),
                }
            })?;
        solver.solve();
        *it += solver.solution.iterations as usize;
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(Run::Solved {
                x: solver.solution.x.clone(),
                z: solver.solution.z.clone(),
            }),
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                Ok(Run::Infeasible)
            }
            status @ (SolverStatus::InsufficientProgress
            | SolverStatus::NumericalError
            | SolverStatus::MaxIterations) => Ok(Run::Stalled {
                x: solver.solution.x.clone(),
                status,
            }),
            other => Err(QpError::Solver {
                status: format!("{other:?}"),
            }),
        }
    }

    /// Solves the QP with the safety rows loosened by `slack`; `false` if infeasible.
    fn qp(
        &self,
        pre: &Prepared,
        y: &[f64],
        slack: f64,
        out: &mut QpSolution,
        it: &mut usize,
    ) -> Result<bool, QpError> {
        let (n, m) = (pre.n, pre.m());
        let b = pre.rhs(slack);
        if m == 0 {
            out.yhat.copy_from_slice(y);
            return Ok(true);
        }
        let p_mat = CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), pre.hs.clone());
        let q: Vec<f64> = pre.hs.iter().zip(y).map(|(h, y)| -h * y).collect();
        let a = csc_from_rows(m, n, &pre.a);
        let (x, mu) = match self.run(&p_mat, &q, &a, &b, it)? {
            Run::Infeasible => return Ok(false),
            Run::Solved { x, z } => match polish(pre, y, &b, &x) {
                Some(polished) => polished,
                None if satisfies_rows(pre, &b, &x) => (x, z),
                // "(Almost) solved" at a point outside the rows (it happens when contradictory
                // rows are nearly parallel): no better than a stall.
                None if slack == 0.0 => return Ok(false),
                None => {
                    return Err(QpError::Solver {
                        status: "solved at a point that violates the rows".into(),
                    })
                }
            },
            Run::Stalled { x, .. } if slack == 0.0 => match polish(pre, y, &b, &x) {
                Some(polished) => polished,
                None => return Ok(false),
            },
            Run::Stalled { x, status } => {
                polish(pre, y, &b, &x).ok_or_else(|| QpError::Solver {
                    status: format!("{status:?}"),
                })?
            }
        };
        out.yhat.copy_from_slice(&x);
        let z_max = mu.iter().fold(0.0_f64, |s, &v| s.max(v));
        for (e, &i) in pre.idx.iter().enumerate() {
            let mu_e = mu[e].max(0.0);
            out.lambda[i] = pre.h_max * (pre.sigma[e] * mu_e);
            out.active[i] = mu_e > DUAL_REL * z_max;
        }
        Ok(true)
    }

    /// Phase 1 LP: the minimal common slack of the safety rows, solved for the scaled
    /// slack `t = s / S` with `S = 1 / max σᵢ`, so that every coefficient of `t` lies in
    /// `[−1, 0)` (an unscaled `s` column stalls the interior-point method).
    fn min_slack(&self, pre: &Prepared, it: &mut usize) -> Result<f64, QpError> {
        let (n, m) = (pre.n, pre.m());
        let cols = n + 1;
        let sigma_max = (0..m)
            .filter(|&e| !pre.hard[e])
            .fold(0.0_f64, |s, e| s.max(pre.sigma[e]));
        let unit = if sigma_max > 0.0 {
            1.0 / sigma_max
        } else {
            1.0
        };
        let mut dense = vec![0.0; (m + 1) * cols];
        for e in 0..m {
            dense[e * cols..e * cols + n].copy_from_slice(pre.row(e));
            if !pre.hard[e] {
                dense[e * cols + n] = -pre.sigma[e] * unit;
            }
        }
        dense[m * cols + n] = -1.0;
        let mut b = pre.b.clone();
        b.push(-pre.s_min / unit);
        let mut q = vec![0.0; cols];
        q[n] = 1.0;
        let p_mat = CscMatrix::zeros((cols, cols));
        let a = csc_from_rows(m + 1, cols, &dense);
        match self.run(&p_mat, &q, &a, &b, it)? {
            Run::Solved { x, .. } => {
                let t = polish_vertex(m + 1, cols, &dense, &b, &x).unwrap_or(x[n]);
                Ok((t * unit).max(pre.s_min))
            }
            Run::Infeasible => Err(QpError::HardRowsInfeasible { row: None }),
            Run::Stalled { status, .. } => Err(QpError::Solver {
                status: format!("{status:?}"),
            }),
        }
    }
}

/// Whether `x` satisfies every unit row `ãᵢ x ≤ bᵢ` to [`UNPOLISHED_FEAS_TOL`].
fn satisfies_rows(pre: &Prepared, b: &[f64], x: &[f64]) -> bool {
    let x_norm = dot(x, x).sqrt();
    (0..pre.m())
        .all(|e| dot(pre.row(e), x) - b[e] <= UNPOLISHED_FEAS_TOL * (1.0 + b[e].abs() + x_norm))
}

/// Exact re-solve from Clarabel's point `x`: the rows with residual at most
/// `RESIDUAL_TOL` are candidates, and every subset of at most `n` of them (up to
/// `POLISH_MAX_CANDIDATES` candidates) is tried as the active set,
/// `(Ã_A H'⁻¹ Ã_Aᵀ) μ_A = Ã_A y − b̃_A`, `ŷ = y − H'⁻¹ Ã_Aᵀ μ_A`. The KKT point
/// (primal feasible, `μ ≥ 0`) of least objective is returned, `None` if there is none.
fn polish(pre: &Prepared, y: &[f64], b: &[f64], x: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
    let (n, m) = (pre.n, pre.m());
    let cand: Vec<usize> = (0..m)
        .filter(|&e| b[e] - dot(pre.row(e), x) <= RESIDUAL_TOL * (1.0 + b[e].abs()))
        .collect();
    if cand.len() > POLISH_MAX_CANDIDATES {
        return None;
    }
    let mut best: Option<(f64, Vec<f64>, Vec<f64>)> = None;
    for mask in 0u32..1 << cand.len() {
        let act: Vec<usize> = (0..cand.len())
            .filter(|&c| mask & (1 << c) != 0)
            .map(|c| cand[c])
            .collect();
        if act.len() > n {
            continue;
        }
        let Some((yhat, mu)) = equality_qp(pre, y, b, &act) else {
            continue;
        };
        let obj: f64 = (0..n).map(|j| pre.hs[j] * (yhat[j] - y[j]).powi(2)).sum();
        if best.as_ref().is_none_or(|(o, _, _)| obj < *o) {
            best = Some((obj, yhat, mu));
        }
    }
    best.map(|(_, yhat, mu)| (yhat, mu))
}

/// The minimiser with the rows `act` as equalities, if it is a KKT point of the QP.
fn equality_qp(
    pre: &Prepared,
    y: &[f64],
    b: &[f64],
    act: &[usize],
) -> Option<(Vec<f64>, Vec<f64>)> {
    let (n, m, k) = (pre.n, pre.m(), act.len());
    let mut s = vec![0.0; k * k];
    let mut mu_a: Vec<f64> = act.iter().map(|&e| dot(pre.row(e), y) - b[e]).collect();
    for (ia, &ea) in act.iter().enumerate() {
        for (ib, &eb) in act.iter().enumerate() {
            s[ia * k + ib] = (0..n)
                .map(|j| pre.row(ea)[j] * pre.row(eb)[j] / pre.hs[j])
                .sum();
        }
    }
    if !cholesky_solve(&mut s, k, &mut mu_a, 1e-12) || mu_a.iter().any(|&v| v.is_nan() || v < 0.0) {
        return None;
    }
    let mut yhat = y.to_vec();
    for (ia, &e) in act.iter().enumerate() {
        for ((yj, aj), hj) in yhat.iter_mut().zip(pre.row(e)).zip(&pre.hs) {
            *yj -= aj * mu_a[ia] / hj;
        }
    }
    let feasible =
        (0..m).all(|e| dot(pre.row(e), &yhat) - b[e] <= POLISH_FEAS_TOL * (1.0 + b[e].abs()));
    if !feasible {
        return None;
    }
    let mut mu = vec![0.0; m];
    for (ia, &e) in act.iter().enumerate() {
        mu[e] = mu_a[ia];
    }
    Some((yhat, mu))
}

/// Exact re-solve of the phase-1 LP `min t  s.t.  A (ŷ, t) ≤ b` (row-major `A`,
/// `m × cols`, `t` last) from Clarabel's point `x`: every `cols`-subset of the rows
/// with a small residual is solved as a square system (Gaussian elimination with
/// partial pivoting); the least `t` over the feasible vertices is returned, `None` if
/// there is none (an optimal face without a vertex keeps Clarabel's value).
fn polish_vertex(m: usize, cols: usize, a: &[f64], b: &[f64], x: &[f64]) -> Option<f64> {
    let row = |e: usize| &a[e * cols..(e + 1) * cols];
    let cand: Vec<usize> = (0..m)
        .filter(|&e| b[e] - dot(row(e), x) <= RESIDUAL_TOL * (1.0 + b[e].abs()))
        .collect();
    if cand.len() > POLISH_MAX_CANDIDATES {
        return None;
    }
    let mut best: Option<f64> = None;
    for mask in 0u32..1 << cand.len() {
        if mask.count_ones() as usize != cols {
            continue;
        }
        let set: Vec<usize> = (0..cand.len())
            .filter(|&c| mask & (1 << c) != 0)
            .map(|c| cand[c])
            .collect();
        let mut mat: Vec<f64> = set.iter().flat_map(|&e| row(e).iter().copied()).collect();
        let mut v: Vec<f64> = set.iter().map(|&e| b[e]).collect();
        if !gauss_solve(&mut mat, cols, &mut v) {
            continue;
        }
        let feasible =
            (0..m).all(|e| dot(row(e), &v) - b[e] <= POLISH_FEAS_TOL * (1.0 + b[e].abs()));
        if feasible && best.is_none_or(|t| v[cols - 1] < t) {
            best = Some(v[cols - 1]);
        }
    }
    best
}

impl QpSolver for ClarabelQp {
    fn solve(&mut self, p: &QpProblem<'_>, out: &mut QpSolution) -> Result<(), QpError> {
        p.validate()?;
        let pre = Prepared::new(p)?;
        out.reset(p.n(), p.rows());
        let mut it = 0;
        if pre.s_min == 0.0 && self.qp(&pre, p.y, 0.0, out, &mut it)? {
            out.iterations = it;
            return out.check_finite();
        }
        let slack = self.min_slack(&pre, &mut it)?;
        out.reset(p.n(), p.rows());
        if !self.qp(&pre, p.y, loosened_slack(slack), out, &mut it)? {
            return Err(QpError::Numerical { what: "relaxation" });
        }
        out.status = QpStatus::Relaxed { slack };
        out.iterations = it;
        out.check_finite()
    }
}
