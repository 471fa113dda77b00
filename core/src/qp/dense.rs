//! Exact dense dual active-set solver (Goldfarb & Idnani 1983) for small `n`.
//!
//! With `D = diag(√(H/h_max))` and `w = D ŷ` the scaled objective is the Euclidean
//! projection `½‖w − w₀‖²`, `w₀ = D y`, onto the normalised rows `aᵢᵀ w ≤ bᵢ`
//! (`‖aᵢ‖ = 1`). The Goldfarb–Idnani method starts at the unconstrained minimiser
//! `w₀` and repeatedly adds the most violated row `p`, keeping the current point optimal
//! for the active rows `N = [a_j]` with a QR factorisation `N = Q R` (eq. 3.6 ff. of the
//! paper with `J = Q`, since the Hessian is `I`):
//!
//! * primal direction `z = (I − N N⁺) a_p` (the part of `a_p` in the null space of `Nᵀ`),
//!   dual direction `r = R⁻¹ Q₁ᵀ a_p`;
//! * full step `t₂ = (a_pᵀw − b_p) / ‖z‖²`, partial step `t₁ = min_{r_j>0} u_j / r_j`;
//! * `w ← w − t z`, `u ← u − t r`, `u_p ← u_p + t`; a partial step drops the blocking
//!   row, a full step adds `p`;
//! * `z = 0` with no `r_j > 0` certifies that no point satisfies the active rows and `p`
//!   (the problem is infeasible).
//!
//! Rows are added and dropped with Givens rotations, so every step is `O(n²)` and the
//! method is exact up to rounding. All state lives in fixed `8 × 8` arrays and reused
//! row buffers: a warmed-up solver does not allocate.
//!
//! When the rows are infeasible the minimal slack `s*` of phase 1 is found by bisection
//! on `s` with this method as the feasibility oracle (relative tolerance `1e-13`),
//! bracketed below by `0` and above by the worst safety violation at the projection onto
//! the hard rows; phase 2 is the same projection with the safety rows loosened by
//! [`loosened_slack`]`(s*)`.

use super::linalg::dot;
use super::problem::{normalise_row, weight_scale, RowClass};
use super::{loosened_slack, QpError, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};

/// Largest number of variables the dense solver accepts.
pub const DENSE_MAX_N: usize = 8;
const M: usize = DENSE_MAX_N;

/// Row `i` counts as violated when `aᵢᵀw − bᵢ > FEAS_TOL (|bᵢ| + |aᵢᵀw|)`.
const FEAS_TOL: f64 = 1e-12;
/// A violated row whose null-space component `‖z‖` is below this (rows have unit norm)
/// is linearly dependent on the active rows.
const DEP_TOL: f64 = 1e-12;
/// Phase-1 bisection stops when `hi − lo ≤ BISECT_REL_TOL · hi`.
const BISECT_REL_TOL: f64 = 1e-13;
/// Phase-1 bisection cap (reached only when `s*` underflows towards 0).
const BISECT_MAX: usize = 200;
/// Doublings allowed when the upper bracket of phase 1 is misjudged by rounding.
const BRACKET_MAX: usize = 64;

/// Dense Goldfarb–Idnani solver for `n ≤` [`DENSE_MAX_N`] and any number of rows.
#[derive(Clone, Debug, Default)]
pub struct DenseQp {
    rows: Rows,
    gi: ActiveSet,
}

impl DenseQp {
    /// A solver with empty buffers (they grow on first use and are then reused).
    pub fn new() -> Self {
        Self::default()
    }
}

/// Normalised rows in `w`-space: `aᵢᵀ w ≤ bᵢ + cᵢ s`.
#[derive(Clone, Debug, Default)]
struct Rows {
    n: usize,
    /// Row-major normalised rows, `r × n`.
    a: Vec<f64>,
    b: Vec<f64>,
    /// Slack coefficient: `σᵢ` for safety rows, 0 for hard rows.
    c: Vec<f64>,
    /// `λᵢ = h_max σᵢ μᵢ` maps a normalised multiplier back.
    sigma: Vec<f64>,
    regular: Vec<bool>,
    hard: Vec<bool>,
    inv_d: [f64; M],
    w0: [f64; M],
    h_max: f64,
}

impl Rows {
    /// Fills the buffers from a validated problem with `n ≤ M`; returns the lower bound
    /// on the slack imposed by unsatisfiable zero safety rows (`0 ≤ hᵢ + s`).
    fn prepare(&mut self, p: &QpProblem<'_>) -> Result<f64, QpError> {
        let (n, r) = (p.n(), p.rows());
        self.n = n;
        self.h_max = weight_scale(p.weights);
        for j in 0..n {
            let scaled = p.weights[j] / self.h_max;
            if scaled <= 0.0 {
                return Err(QpError::Numerical { what: "weights" });
            }
            let d = scaled.sqrt();
            self.inv_d[j] = 1.0 / d;
            self.w0[j] = d * p.y[j];
        }
        self.a.resize(r * n, 0.0);
        for v in [&mut self.b, &mut self.c, &mut self.sigma] {
            v.clear();
            v.resize(r, 0.0);
        }
        for v in [&mut self.regular, &mut self.hard] {
            v.clear();
            v.resize(r, false);
        }
        let mut s_min = 0.0_f64;
        for i in 0..r {
            let hard = p.kinds[i] == RowKind::Hard;
            self.hard[i] = hard;
            let out = &mut self.a[i * n..(i + 1) * n];
            match normalise_row(p.row(i), p.h[i], Some(&self.inv_d[..n]), out) {
                RowClass::Regular { b, sigma } => {
                    self.regular[i] = true;
                    self.b[i] = b;
                    self.sigma[i] = sigma;
                    self.c[i] = if hard { 0.0 } else { sigma };
                }
                RowClass::Ignored => {}
                RowClass::Unsatisfiable if hard => {
                    return Err(QpError::HardRowsInfeasible { row: Some(i) })
                }
                RowClass::Unsatisfiable => s_min = s_min.max(-p.h[i]),
            }
        }
        Ok(s_min)
    }

    fn row(&self, i: usize) -> &[f64] {
        &self.a[i * self.n..(i + 1) * self.n]
    }

    fn len(&self) -> usize {
        self.b.len()
    }

    fn rhs(&self, i: usize, slack: f64) -> f64 {
        self.b[i] + self.c[i] * slack
    }

    fn included(&self, i: usize, with_safety: bool) -> bool {
        self.regular[i] && (with_safety || self.hard[i])
    }
}

/// Result of one projection.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Outcome {
    Feasible,
    /// Row `row` is violated and cannot be added (it certifies infeasibility).
    Infeasible {
        row: usize,
    },
}

/// Goldfarb–Idnani state: point `w`, active rows `act[..k]` with multipliers `u[..k]`,
/// and `N = Q[:, ..k] R` (both stored column-wise: `q[col][row]`, `r[col][row]`).
#[derive(Clone, Debug)]
struct ActiveSet {
    k: usize,
    w: [f64; M],
    q: [[f64; M]; M],
    r: [[f64; M]; M],
    act: [usize; M],
    u: [f64; M],
    /// `Qᵀ a_p` of the row being added.
    d: [f64; M],
    /// Dual direction `R⁻¹ d[..k]`.
    dual: [f64; M],
}

impl Default for ActiveSet {
    fn default() -> Self {
        Self {
            k: 0,
            w: [0.0; M],
            q: [[0.0; M]; M],
            r: [[0.0; M]; M],
            act: [0; M],
            u: [0.0; M],
            d: [0.0; M],
            dual: [0.0; M],
        }
    }
}

/// Givens rotation `(c, s)` with `c x + s y = ρ`, `−s x + c y = 0`.
fn givens(x: f64, y: f64) -> (f64, f64) {
    let rho = libm::hypot(x, y);
    if rho == 0.0 {
        (1.0, 0.0)
    } else {
        (x / rho, y / rho)
    }
}

impl ActiveSet {
    /// Projects `w₀` onto `{aᵢᵀw ≤ bᵢ + cᵢ s}` (safety rows only when `with_safety`).
    fn project(
        &mut self,
        rows: &Rows,
        slack: f64,
        with_safety: bool,
        iterations: &mut usize,
    ) -> Result<Outcome, QpError> {
        let n = rows.n;
        self.k = 0;
        self.w = rows.w0;
        for (j, col) in self.q.iter_mut().enumerate() {
            *col = [0.0; M];
            col[j] = 1.0;
        }
        let cap = 50 * (rows.len() + n + 1);
        let mut count = 0;
        while let Some(p) = self.most_violated(rows, slack, with_safety) {
            let mut u_p = 0.0;
            loop {
                count += 1;
                if count > cap {
                    return Err(QpError::IterationLimit { iterations: count });
                }
                let a_p = rows.row(p);
                let k = self.k;
                for (dj, col) in self.d.iter_mut().zip(&self.q).take(n) {
                    *dj = dot(&col[..n], a_p);
                }
                let z_norm2: f64 = self.d[k..n].iter().map(|v| v * v).sum();
                self.solve_dual(k);
                let blocking = self.blocking(k);
                if z_norm2 <= DEP_TOL * DEP_TOL {
                    let Some((t, l)) = blocking else {
                        return Ok(Outcome::Infeasible { row: p });
                    };
                    self.step(t, n, false);
                    u_p += t;
                    self.drop(l, n);
                    continue;
                }
                let violation = dot(a_p, &self.w[..n]) - rows.rhs(p, slack);
                let full = violation.max(0.0) / z_norm2;
                match blocking {
                    Some((t, l)) if t < full => {
                        self.step(t, n, true);
                        u_p += t;
                        self.drop(l, n);
                    }
                    _ => {
                        self.step(full, n, true);
                        self.add(p, u_p + full, n);
                        break;
                    }
                }
            }
            *iterations += 1;
        }
        Ok(Outcome::Feasible)
    }

    /// The most violated inactive included row, if any.
    fn most_violated(&self, rows: &Rows, slack: f64, with_safety: bool) -> Option<usize> {
        let n = rows.n;
        let mut best = None;
        let mut worst = 0.0;
        for i in 0..rows.len() {
            if !rows.included(i, with_safety) || self.act[..self.k].contains(&i) {
                continue;
            }
            let lhs = dot(rows.row(i), &self.w[..n]);
            let rhs = rows.rhs(i, slack);
            let v = lhs - rhs;
            if v > FEAS_TOL * (lhs.abs() + rhs.abs()) && v > worst {
                worst = v;
                best = Some(i);
            }
        }
        best
    }

    /// `dual = R⁻¹ d[..k]` by back substitution.
    fn solve_dual(&mut self, k: usize) {
        for i in (0..k).rev() {
            let mut s = self.d[i];
            for j in i + 1..k {
                s -= self.r[j][i] * self.dual[j];
            }
            self.dual[i] = s / self.r[i][i];
        }
    }

    /// Largest dual step `min_{r_j > 0} u_j / r_j` and the blocking position.
    fn blocking(&self, k: usize) -> Option<(f64, usize)> {
        let mut best: Option<(f64, usize)> = None;
        for j in 0..k {
            if self.dual[j] > 0.0 {
                let t = self.u[j] / self.dual[j];
                if best.is_none_or(|(b, _)| t < b) {
                    best = Some((t, j));
                }
            }
        }
        best
    }

    /// `u ← u − t r` and, when `primal`, `w ← w − t z` with `z = Σ_{j ≥ k} d_j Q_j`.
    fn step(&mut self, t: f64, n: usize, primal: bool) {
        let k = self.k;
        for j in 0..k {
            self.u[j] = (self.u[j] - t * self.dual[j]).max(0.0);
        }
        if primal {
            for j in k..n {
                let coef = t * self.d[j];
                for (wi, qi) in self.w[..n].iter_mut().zip(&self.q[j][..n]) {
                    *wi -= coef * qi;
                }
            }
        }
    }

    /// Rotates columns `i`, `j` of `Q`: `(Q_i, Q_j) ← (c Q_i + s Q_j, −s Q_i + c Q_j)`.
    fn rotate_q(&mut self, i: usize, j: usize, (c, s): (f64, f64), n: usize) {
        for row in 0..n {
            let (x, y) = (self.q[i][row], self.q[j][row]);
            self.q[i][row] = c * x + s * y;
            self.q[j][row] = -s * x + c * y;
        }
    }

    /// Appends row `p` with multiplier `u_p`: rotates `d[k..]` onto `e_k`, `R[:, k] = d[..=k]`.
    fn add(&mut self, p: usize, u_p: f64, n: usize) {
        let k = self.k;
        for j in (k + 1..n).rev() {
            let g = givens(self.d[j - 1], self.d[j]);
            self.d[j - 1] = g.0 * self.d[j - 1] + g.1 * self.d[j];
            self.d[j] = 0.0;
            self.rotate_q(j - 1, j, g, n);
        }
        self.r[k][..=k].copy_from_slice(&self.d[..=k]);
        self.act[k] = p;
        self.u[k] = u_p;
        self.k = k + 1;
    }

    /// Removes active position `l` and restores `R` to triangular form.
    fn drop(&mut self, l: usize, n: usize) {
        let k = self.k - 1;
        for j in l..k {
            self.r[j] = self.r[j + 1];
            self.act[j] = self.act[j + 1];
            self.u[j] = self.u[j + 1];
        }
        self.k = k;
        for j in l..k {
            let g = givens(self.r[j][j], self.r[j][j + 1]);
            for col in j..k {
                let (x, y) = (self.r[col][j], self.r[col][j + 1]);
                self.r[col][j] = g.0 * x + g.1 * y;
                self.r[col][j + 1] = -g.1 * x + g.0 * y;
            }
            self.r[j][j + 1] = 0.0;
            self.rotate_q(j, j + 1, g, n);
        }
    }
}

impl DenseQp {
    fn project(
        &mut self,
        slack: f64,
        with_safety: bool,
        it: &mut usize,
    ) -> Result<Outcome, QpError> {
        self.gi.project(&self.rows, slack, with_safety, it)
    }

    /// Phase 1: the minimal slack `s* ≥ s_min`, given that the rows are infeasible at
    /// `s_min` unless `s_min > 0` (then `s_min` itself is tried first).
    fn min_slack(&mut self, s_min: f64, it: &mut usize) -> Result<f64, QpError> {
        if let Outcome::Infeasible { row } = self.project(0.0, false, it)? {
            return Err(QpError::HardRowsInfeasible { row: Some(row) });
        }
        if s_min > 0.0 && self.project(s_min, true, it)? == Outcome::Feasible {
            return Ok(s_min);
        }
        let rows = &self.rows;
        let w = &self.gi.w[..rows.n];
        let mut hi = s_min;
        for i in (0..rows.len()).filter(|&i| rows.included(i, true) && !rows.hard[i]) {
            hi = hi.max((dot(rows.row(i), w) - rows.b[i]) / rows.c[i]);
        }
        if !hi.is_finite() {
            return Err(QpError::Numerical { what: "slack" });
        }
        let mut doublings = 0;
        while self.project(hi, true, it)? != Outcome::Feasible {
            doublings += 1;
            if doublings > BRACKET_MAX || !hi.is_finite() {
                return Err(QpError::Numerical { what: "slack" });
            }
            hi = 2.0 * hi + 1e-12;
        }
        let mut lo = s_min;
        for _ in 0..BISECT_MAX {
            if hi - lo <= BISECT_REL_TOL * hi {
                break;
            }
            let mid = 0.5 * (lo + hi);
            if self.project(mid, true, it)? == Outcome::Feasible {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Ok(hi)
    }

    /// Copies the current point and multipliers into `out` in original units.
    fn write(&self, out: &mut QpSolution) {
        let rows = &self.rows;
        for ((y, w), inv_d) in out.yhat.iter_mut().zip(&self.gi.w).zip(&rows.inv_d) {
            *y = w * inv_d;
        }
        for (&i, &u) in self.gi.act[..self.gi.k].iter().zip(&self.gi.u) {
            out.lambda[i] = rows.h_max * (rows.sigma[i] * u);
            out.active[i] = true;
        }
    }
}

impl QpSolver for DenseQp {
    fn solve(&mut self, p: &QpProblem<'_>, out: &mut QpSolution) -> Result<(), QpError> {
        p.validate()?;
        if p.n() > M {
            return Err(QpError::TooLarge {
                n: p.n(),
                rows: p.rows(),
            });
        }
        let s_min = self.rows.prepare(p)?;
        out.reset(p.n(), p.rows());
        let mut it = 0;
        let status = if s_min == 0.0 && self.project(0.0, true, &mut it)? == Outcome::Feasible {
            QpStatus::Solved
        } else {
            let slack = self.min_slack(s_min, &mut it)?;
            if self.project(loosened_slack(slack), true, &mut it)? != Outcome::Feasible {
                return Err(QpError::Numerical { what: "relaxation" });
            }
            QpStatus::Relaxed { slack }
        };
        self.write(out);
        out.status = status;
        out.iterations = it;
        out.check_finite()
    }
}
