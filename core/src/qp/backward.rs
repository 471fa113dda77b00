//! Implicit differentiation of the QP solution (Amos & Kolter 2017, OptNet).
//!
//! On the active rows `A` the KKT conditions read
//! `H(ŷ − y) + G_Aᵀλ_A = 0`, `G_A ŷ = h_A`. Differentiating them and contracting with
//! `g = ∂L/∂ŷ` gives the adjoint system
//!
//! ```text
//! [ H    G_Aᵀ ] [ d_z ]   [ g ]
//! [ G_A  0    ] [ d_λ ] = [ 0 ]
//! ```
//!
//! and then `∂L/∂y = H d_z`, `∂L/∂H_jj = −d_z,j (ŷ − y)_j`, `∂L/∂h_A = d_λ`,
//! `∂L/∂G_ij = −λ_i d_z,j − d_λ,i ŷ_j` (zero for inactive rows).
//!
//! It is solved by the Schur complement in the metric of `H`: with `D = H^{1/2}`,
//! rows `ãᵢ = σᵢ G_i D⁻¹` of unit norm and `x = D⁻¹ g`,
//! `S̃ ν = Ã x` with `S̃ = Ã Ãᵀ` (unit diagonal), `d_λ,i = σᵢ νᵢ`,
//! `d_z = D⁻¹ (x − Ãᵀν)`.

use super::linalg::{dot, gauss_solve};
use super::problem::{check_finite, check_len, loosened_slack, normalise_row, RowClass};
use super::{QpError, QpProblem, QpSolution, QpStatus, RowKind};

/// A row is active when its multiplier, measured in the `H⁻¹` norm of the row
/// (`λᵢ ‖G_i‖_{H⁻¹}`), exceeds this fraction of the largest such multiplier.
/// Weakly active rows (`λ ≈ 0`) are thereby treated as inactive, which yields a valid
/// one-sided derivative.
pub const BACKWARD_ACTIVE_REL: f64 = 1e-9;
/// Cholesky pivots of `S̃` below this signal linearly dependent active rows.
const PIVOT_TOL: f64 = 1e-12;
/// Ridge added to `S̃` for dependent active rows: the regularised solution approximates
/// the minimum-norm (pseudo-inverse) solution of the consistent system, keeping the
/// gradient finite.
const RIDGE: f64 = 1e-10;

/// Gradients of a scalar loss with respect to the problem data (same layout as
/// [`QpProblem`]); reused across calls.
#[derive(Clone, Debug, Default)]
pub struct QpGrad {
    /// `∂L/∂y` (length `n`).
    pub dy: Vec<f64>,
    /// `∂L/∂G`, row-major (length `r·n`).
    pub dg: Vec<f64>,
    /// `∂L/∂h` (length `r`).
    pub dh: Vec<f64>,
    /// `∂L/∂H_jj` (length `n`).
    pub dweights: Vec<f64>,
    active: Vec<usize>,
    sigma: Vec<f64>,
    rows: Vec<f64>,
    schur: Vec<f64>,
    nu: Vec<f64>,
    inv_d: Vec<f64>,
    x: Vec<f64>,
}

impl QpGrad {
    /// Empty gradients (resized by [`backward`]).
    pub fn new() -> Self {
        Self::default()
    }

    fn reset(&mut self, n: usize, r: usize) {
        for (v, len) in [
            (&mut self.dy, n),
            (&mut self.dg, r * n),
            (&mut self.dh, r),
            (&mut self.dweights, n),
        ] {
            v.clear();
            v.resize(len, 0.0);
        }
        self.active.clear();
        self.sigma.clear();
        self.rows.clear();
    }

    fn check_finite(&self) -> Result<(), QpError> {
        let ok = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if ok(&self.dy) && ok(&self.dg) && ok(&self.dh) && ok(&self.dweights) {
            Ok(())
        } else {
            Err(QpError::Numerical { what: "gradient" })
        }
    }
}

/// Backward pass: given `grad_yhat = ∂L/∂ŷ` at the solution `sol` of `p`, writes
/// `∂L/∂y`, `∂L/∂G`, `∂L/∂h` and `∂L/∂H` (diagonal) into `out`.
///
/// For a [`Relaxed`](super::QpStatus::Relaxed) solution this differentiates the layer as it
/// computes it: phase 2 with the safety rows' right-hand sides loosened to `hᵢ + L(s*)`, and the
/// phase-1 slack `s*` itself as a function of the data (its LP sensitivity: the multipliers
/// of the tight rows at the optimum).
/// Linearly dependent active rows are handled by a ridge-regularised Schur complement
/// (approximately the least-squares / minimum-norm multiplier sensitivity).
pub fn backward(
    p: &QpProblem<'_>,
    sol: &QpSolution,
    grad_yhat: &[f64],
    out: &mut QpGrad,
) -> Result<(), QpError> {
    p.validate()?;
    let (n, r) = (p.n(), p.rows());
    check_len("sol.yhat", n, sol.yhat.len())?;
    check_len("sol.lambda", r, sol.lambda.len())?;
    check_len("grad_yhat", n, grad_yhat.len())?;
    check_finite("sol.yhat", &sol.yhat)?;
    check_finite("sol.lambda", &sol.lambda)?;
    check_finite("grad_yhat", grad_yhat)?;
    out.reset(n, r);
    out.inv_d.clear();
    out.inv_d.extend(p.weights.iter().map(|w| 1.0 / w.sqrt()));
    out.x.clear();
    out.x
        .extend(grad_yhat.iter().zip(&out.inv_d).map(|(g, d)| g * d));
    select_active(p, sol, out);
    solve_multiplier_sensitivity(out);
    let k = out.active.len();
    // d_z = D⁻¹ (x − Ãᵀν), stored in dy until scaled below.
    for j in 0..n {
        let corr: f64 = (0..k).map(|a| out.rows[a * n + j] * out.nu[a]).sum();
        out.dy[j] = out.inv_d[j] * (out.x[j] - corr);
    }
    for a in 0..k {
        let i = out.active[a];
        let d_lambda = out.sigma[a] * out.nu[a];
        out.dh[i] = d_lambda;
        for j in 0..n {
            out.dg[i * n + j] = -sol.lambda[i] * out.dy[j] - d_lambda * sol.yhat[j];
        }
    }
    for j in 0..n {
        let dz = out.dy[j];
        out.dweights[j] = -dz * (sol.yhat[j] - p.y[j]);
        out.dy[j] = p.weights[j] * dz;
    }
    if let QpStatus::Relaxed { slack } = sol.status {
        chain_slack(p, sol, slack, out);
    }
    out.check_finite()
}

/// Adds the dependence of the phase-1 slack on the data to a relaxed solution's gradient.
///
/// `s* = min s` s.t. `G_i ŷ − s ≤ h_i` (safety rows), `G_i ŷ ≤ h_i` (hard rows) is a linear
/// programme; by its sensitivity (envelope) theorem, with the multipliers `μ ≥ 0` of the rows
/// that are tight at the optimum (`Σ μ_i G_i = 0`, `Σ_{safety} μ_i = 1`),
/// `∂s*/∂h_i = −μ_i` and `∂s*/∂G_ij = μ_i ŷ_j`. Phase 2 sees `s*` through the loosened
/// right-hand sides `h_i + L(s*)` of the safety rows, whose sensitivities `∂L/∂h_i` the phase-2
/// pass has just computed, so the loss moves with `s*` at the rate
/// `T = L'(s*) Σ_{safety} ∂L/∂h_i`. The loosened polytope is a neighbourhood of the LP's optimal
/// vertex. The vertex and its multipliers come from its `n + 1` tight rows; where no such
/// vertex is found (a degenerate optimum), the slack is held constant and only phase 2 is
/// differentiated. Allocates: it runs only for relaxed solutions.
fn chain_slack(p: &QpProblem<'_>, sol: &QpSolution, slack: f64, out: &mut QpGrad) {
    let (n, r) = (p.n(), p.rows());
    let l_prime = (loosened_slack(2.0 * slack) - loosened_slack(slack)) / slack;
    let total: f64 = (0..r)
        .filter(|&i| p.kinds[i] == RowKind::Safety)
        .map(|i| out.dh[i])
        .sum::<f64>()
        * l_prime;
    if total == 0.0 {
        return;
    }
    // The LP's optimal vertex: the first n + 1 rows, in order of their scaled residual at
    // (ŷ, s*), whose columns (G_i, [safety]) are independent. ŷ lies within the loosening margin
    // of the vertex, but along an edge that can be far in ŷ, so no fixed threshold tells the
    // tight rows; the candidate vertex is accepted only if it reproduces s*, is feasible and its
    // multipliers are nonnegative.
    let m = n + 1;
    let col = |i: usize, a: usize| -> f64 {
        if a < n {
            p.row(i)[a]
        } else if p.kinds[i] == RowKind::Safety {
            1.0
        } else {
            0.0
        }
    };
    let mut order: Vec<(f64, usize)> = (0..r)
        .map(|i| {
            let shift = if p.kinds[i] == RowKind::Safety {
                slack
            } else {
                0.0
            };
            let residual = p.h[i] + shift - dot(p.row(i), &sol.yhat);
            let norm = (0..m).map(|a| col(i, a).powi(2)).sum::<f64>().sqrt();
            (residual.abs() / norm.max(f64::MIN_POSITIVE), i)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(m);
    let mut tight: Vec<usize> = Vec::with_capacity(m);
    for &(_, i) in &order {
        let mut v: Vec<f64> = (0..m).map(|a| col(i, a)).collect();
        let norm0 = dot(&v, &v).sqrt();
        for q in &basis {
            let c = dot(&v, q);
            v.iter_mut().zip(q).for_each(|(x, qk)| *x -= c * qk);
        }
        let norm = dot(&v, &v).sqrt();
        if norm > 1e-9 * norm0 {
            v.iter_mut().for_each(|x| *x /= norm);
            basis.push(v);
            tight.push(i);
            if tight.len() == m {
                break;
            }
        }
    }
    if tight.len() < m {
        return;
    }
    // The vertex: Σ_j G_ij v_j − [safety_i] s = h_i on the tight rows.
    let mut a: Vec<f64> = tight
        .iter()
        .flat_map(|&i| (0..m).map(move |c| if c < n { col(i, c) } else { -col(i, c) }))
        .collect();
    let mut vertex: Vec<f64> = tight.iter().map(|&i| p.h[i]).collect();
    if !gauss_solve(&mut a, m, &mut vertex) {
        return;
    }
    // Multipliers: Σ_tight μ_i (G_i, [safety_i]) = (0, 1).
    let mut mt: Vec<f64> = (0..m)
        .flat_map(|c| tight.iter().map(move |&i| col(i, c)))
        .collect();
    let mut mu = vec![0.0; m];
    mu[n] = 1.0;
    if !gauss_solve(&mut mt, m, &mut mu) {
        return;
    }
    let (v, s_vertex) = (&vertex[..n], vertex[n]);
    let y_norm = dot(v, v).sqrt();
    let feasible = (0..r).all(|i| {
        let shift = if p.kinds[i] == RowKind::Safety {
            s_vertex
        } else {
            0.0
        };
        let scale = p.h[i].abs() + shift.abs() + dot(p.row(i), p.row(i)).sqrt() * y_norm;
        dot(p.row(i), v) - p.h[i] - shift <= 1e-9 * scale.max(1.0)
    });
    // `μ ≥ 0` is dual feasible by construction, and its dual value `−Σ μ_i h_i` is `s_vertex`:
    // where that is `s*`, `μ` is an optimal dual (weak duality), whether or not the candidate
    // vertex itself is feasible (at a degenerate optimum a row with `μ_i = 0` can complete an
    // infeasible vertex; the sensitivity does not depend on it). `∂s*/∂G_ij = μ_i y_j` needs a
    // primal optimum: the vertex where it is feasible, else the layer's `ŷ`, which lies within
    // the loosening margin of the optimal face.
    let mu_scale = mu.iter().fold(0.0_f64, |x, m| x.max(m.abs()));
    if (s_vertex - slack).abs() > 1e-6 * (1.0 + slack) || mu.iter().any(|&m| m < -1e-9 * mu_scale) {
        return;
    }
    let y_opt = if feasible { v } else { &sol.yhat[..] };
    for (k, &i) in tight.iter().enumerate() {
        out.dh[i] -= total * mu[k];
        for j in 0..n {
            out.dg[i * n + j] += total * mu[k] * y_opt[j];
        }
    }
}

/// Collects the strongly active rows with their unit rows `ãᵢ` and scales `σᵢ`.
fn select_active(p: &QpProblem<'_>, sol: &QpSolution, out: &mut QpGrad) {
    let n = p.n();
    let mut row = std::mem::take(&mut out.rows);
    let mut mu_max = 0.0_f64;
    for i in 0..p.rows() {
        row.resize(row.len() + n, 0.0);
        let at = row.len() - n;
        let mu = match normalise_row(p.row(i), 0.0, Some(&out.inv_d), &mut row[at..]) {
            RowClass::Regular { sigma, .. } if sol.lambda[i] > 0.0 => {
                out.active.push(i);
                out.sigma.push(sigma);
                sol.lambda[i] / sigma
            }
            _ => {
                row.truncate(at);
                continue;
            }
        };
        mu_max = mu_max.max(mu);
    }
    // Keep rows whose normalised multiplier is significant (compacting in place).
    let mut kept = 0;
    for a in 0..out.active.len() {
        let i = out.active[a];
        if sol.lambda[i] / out.sigma[a] > BACKWARD_ACTIVE_REL * mu_max {
            out.active[kept] = i;
            out.sigma[kept] = out.sigma[a];
            row.copy_within(a * n..(a + 1) * n, kept * n);
            kept += 1;
        }
    }
    out.active.truncate(kept);
    out.sigma.truncate(kept);
    row.truncate(kept * n);
    out.rows = row;
}

/// Solves `S̃ ν = Ã x` (ridge-regularised if the active rows are dependent).
fn solve_multiplier_sensitivity(out: &mut QpGrad) {
    let k = out.active.len();
    let n = out.x.len();
    for ridge in [0.0, RIDGE] {
        out.schur.clear();
        out.nu.clear();
        for a in 0..k {
            let ra = &out.rows[a * n..(a + 1) * n];
            out.nu.push(dot(ra, &out.x));
            for b in 0..k {
                let rb = &out.rows[b * n..(b + 1) * n];
                out.schur
                    .push(dot(ra, rb) + if a == b { ridge } else { 0.0 });
            }
        }
        let tol = if ridge == 0.0 { PIVOT_TOL } else { 0.0 };
        if cholesky_solve(&mut out.schur, k, &mut out.nu, tol) {
            return;
        }
    }
    out.nu.iter_mut().for_each(|v| *v = 0.0);
}

/// Factors the row-major `k × k` symmetric matrix `s = L Lᵀ` in place and overwrites
/// `rhs` with `s⁻¹ rhs`. Returns `false` (leaving `rhs` unspecified) when a pivot is
/// not above `tol · s_ii` or is not finite.
pub(crate) fn cholesky_solve(s: &mut [f64], k: usize, rhs: &mut [f64], tol: f64) -> bool {
    for j in 0..k {
        let diag = s[j * k + j];
        let mut d = diag;
        for m in 0..j {
            d -= s[j * k + m] * s[j * k + m];
        }
        if d.is_nan() || d <= tol * diag || !d.is_finite() {
            return false;
        }
        let l = d.sqrt();
        s[j * k + j] = l;
        for i in j + 1..k {
            let mut v = s[i * k + j];
            for m in 0..j {
                v -= s[i * k + m] * s[j * k + m];
            }
            s[i * k + j] = v / l;
        }
    }
    for i in 0..k {
        let mut v = rhs[i];
        for m in 0..i {
            v -= s[i * k + m] * rhs[m];
        }
        rhs[i] = v / s[i * k + i];
    }
    for i in (0..k).rev() {
        let mut v = rhs[i];
        for m in i + 1..k {
            v -= s[m * k + i] * rhs[m];
        }
        rhs[i] = v / s[i * k + i];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn cholesky_solves_and_detects_singularity() {
        let mut s = [4.0, 2.0, 2.0, 3.0];
        let mut b = [2.0, 1.0];
        assert!(cholesky_solve(&mut s, 2, &mut b, 1e-12));
        assert!((b[0] - 0.5).abs() < 1e-15 && b[1].abs() < 1e-15);
        let mut s = [1.0, 1.0, 1.0, 1.0];
        let mut b = [1.0, 1.0];
        assert!(!cholesky_solve(&mut s, 2, &mut b, 1e-12));
    }
}
