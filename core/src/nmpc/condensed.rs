//! The SQP subproblem of [`super::qp`] condensed and solved by a dense dual active-set method.
//!
//! **Condensing.** With `Δx_0 = 0` the defect rows give the states as affine functions of the
//! control steps, `Δx_j = Σ_{k<j} G_{jk} Δu_k + c_j` (`G_{j+1,k} = A_j G_{jk}`,
//! `G_{j+1,j} = B_j`, `c_{j+1} = A_j c_j + d_j`, `c_0 = 0`, `d_k` the defect of period `k`).
//! Substituting leaves a QP in `y = (σ_1..σ_N, Δu_0..Δu_{N−1})`, `n = N + N·NU` variables:
//! - cost `½ Δuᵀ H Δu + gᵀ Δu + ρ Σ σ_j + ½ ε Σ σ_j²`, with
//!   `H = P_uu + Σ_j G_jᵀ Q G_j` (dense), `g = q_u + Σ_j G_jᵀ (q_{x_j} + Q c_j)`, `Q` the
//!   (diagonal) state block of `P`;
//! - safety rows `∇b_{jo}ᵀ G_j Δu + σ_j ≥ margin + β − b_{jo} − ∇b_{jo}ᵀ c_j` (dense in `Δu`;
//!   `β` = [`SAFETY_BACKOFF`]);
//! - simple bounds `σ_j ≥ 0` and `−ū − u_{k,m} ≤ Δu_{k,m} ≤ ū − u_{k,m}`.
//!
//! **The slacks' quadratic weight `ε`.** The Goldfarb–Idnani method needs a strictly convex
//! cost, and the slacks only have the linear cost `ρ σ_j`, so they get the weight
//! `½ ε σ_j²` ([`SLACK_CURVATURE`]). This changes nothing when the exact-penalty condition
//! holds: if `(Δu*, σ* = 0)` solves the original QP with multipliers `y*` (safety) and
//! `ν* = ρ − Σ_o y*_{jo} ≥ 0` (slack bounds), then the KKT conditions of the modified QP at
//! the same point are the same equations, because `∂(½ ε σ²)/∂σ = ε σ = 0` at `σ = 0`; the
//! modified QP is strictly convex, so that point is its unique solution. Only where a slack
//! is positive (the linearised hard problem is infeasible or needs multipliers above `ρ`)
//! does the solution move: there the node's safety multipliers sum to `ρ + ε σ_j` instead of
//! `ρ`, a relative change of `ε σ_j / ρ ≤ 1e-6` for `σ_j ≤ 10` m², `ρ = 1e5` (measured, the
//! converged first controls agree with Clarabel's to about 1e-8 also where slacks of 10 m²
//! are needed, `tests/safety/nmpc.rs`).
//!
//! **The solver** is the dual method of Goldfarb & Idnani (Math. Programming 27 (1983) 1–33),
//! in the form of Gaspero's QuadProg++ (`J = L⁻ᵀ Q`, stored transposed, Givens updates of `J`
//! and `R`), exact up to rounding; `J` is only formed once a row is violated (most QPs of the
//! case study have none, and need only the Cholesky factor of `H`). It starts from a dual-feasible active set that needs no iterations: all slack
//! bounds active (`σ = 0`, multipliers `ρ`) and `Δu = −H⁻¹ g`; with the slacks ordered first
//! the factor is `J = diag(I/√ε, L_u⁻ᵀ)` and `R = I/√ε`, so no large numbers appear (the
//! unconstrained slack minimiser `−ρ/ε` is never visited). Warm start: among the violated
//! rows the ones active at the previous solve (shifted by the time shift between calls) are
//! added first, which only changes the order of the exact method's steps, not its result.

use super::config::NmpcWeights;
use super::model::{Linearisation, NU, NX};
use super::qp::{Layout, QpOutcome};

/// Quadratic weight `ε` of the slacks, 1/m⁴ (see the module documentation).
pub(crate) const SLACK_CURVATURE: f64 = 1e-2;
/// Back-off added to the safety rows' right-hand side, m²: the condensed QP asks for
/// `b + ∇b·Δx ≥ margin + SAFETY_BACKOFF`.
///
/// An exact active-set solution puts an active safety row exactly on the linearised boundary,
/// so at the SQP's stopping point (steps down to `step_tolerance` = 1e-4) the nonlinear `b`
/// of an active node is below the margin by the linearisation error, `O(‖Δx‖²) ≈ 3e-9` m²
/// measured, which the exact penalty `ρ = 1e5` turns into an objective excess of `3e-4`
/// (Clarabel's interior-point solutions stay inside the boundary by about its tolerance and so
/// never showed it). `1e-7` m² (a tenth of `constraint_tolerance`'s default) absorbs that error;
/// it moves the ego's planned position by about `1e-7 / ‖∇b‖ ≈ 3e-9` m.
pub(crate) const SAFETY_BACKOFF: f64 = 1e-7;
/// Row `i` counts as violated when `n_iᵀy − b_i < −FEAS_TOL (1 + |b_i|)`.
const FEAS_TOL: f64 = 1e-10;

/// `aᵀb` of two slices of the same length, with four partial sums (the sums are not one
/// dependency chain, so they pipeline and vectorise).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = a4
        .remainder()
        .iter()
        .zip(b4.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut acc = [0.0; 4];
    for (x, y) in a4.zip(b4) {
        for i in 0..4 {
            acc[i] += x[i] * y[i];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// The Givens rotation of QuadProg++ on two columns of `J` (rows of `Jᵀ`):
/// `a ← c a + s b`, `b ← (s / (1 + c)) (a_old + a_new) − b`.
fn rotate(a: &mut [f64], b: &mut [f64], cc: f64, ss: f64, xny: f64) {
    for (x, y) in a.iter_mut().zip(b.iter_mut()) {
        let (t1, t2) = (*x, *y);
        let nv = t1 * cc + t2 * ss;
        *x = nv;
        *y = xny * (t1 + nv) - t2;
    }
}

/// A row `n_iᵀ y ≥ b_i` of the condensed QP.
#[derive(Clone, Copy, Debug)]
enum Row {
    /// `sign · y[col] ≥ b`.
    Unit { col: usize, sign: f64 },
    /// The dense safety row `s` (row `s` of [`CondensedQp::safety`]).
    Dense(usize),
}

/// Workspace of the condensed QP for one [`Layout`]: every buffer sized once.
#[derive(Debug)]
pub(crate) struct CondensedQp {
    layout: Layout,
    /// `n = N + N·NU`.
    n: usize,
    /// `G_{jk}`, `j = 1..N`, `k < j`, at `gidx(j, k)`.
    g: Vec<[[f64; NU]; NX]>,
    /// `c_j`, `j = 1..N` at `j − 1`.
    c: Vec<[f64; NX]>,
    /// The control Hessian `H` (`N·NU` square, row-major).
    h: Vec<f64>,
    /// The full gradient (slacks first).
    grad: Vec<f64>,
    /// Dense safety rows (`M·N` × `n`, row-major) and their right-hand sides.
    safety: Vec<f64>,
    rows: Vec<Row>,
    rhs: Vec<f64>,
    /// `Jᵀ` (`n × n`, row-major: row `c` is column `c` of `J`, so the Givens rotations run on
    /// contiguous memory) and `R` (`n × n`, row-major, upper triangle used).
    jt: Vec<f64>,
    r: Vec<f64>,
    /// Primal point, step buffers.
    y: Vec<f64>,
    d: Vec<f64>,
    zdir: Vec<f64>,
    rdir: Vec<f64>,
    /// Active rows and their multipliers.
    active: Vec<usize>,
    mult: Vec<f64>,
    is_active: Vec<bool>,
    /// Rows active at the previous solve (for the warm-start order).
    pub prev_active: Vec<bool>,
    slack_row: Vec<f64>,
    /// Scratch: the Cholesky factor of `H`, a column of its inverse, `J_uᵀ g_u`, the safety
    /// multipliers.
    chol: Vec<f64>,
    col: Vec<f64>,
    tmp: Vec<f64>,
    ymult: Vec<f64>,
}

impl CondensedQp {
    /// Buffers for `layout`.
    pub fn new(layout: Layout) -> Self {
        let nh = layout.n_horizon;
        let nu = NU * nh;
        let n = nh + nu;
        let n_safety = layout.n_obstacles * nh;
        let mut rows = Vec::new();
        for j in 0..nh {
            rows.push(Row::Unit { col: j, sign: 1.0 });
        }
        for s in 0..n_safety {
            rows.push(Row::Dense(s));
        }
        for i in 0..nu {
            rows.push(Row::Unit {
                col: nh + i,
                sign: 1.0,
            });
            rows.push(Row::Unit {
                col: nh + i,
                sign: -1.0,
            });
        }
        let m = rows.len();
        Self {
            layout,
            n,
            g: vec![[[0.0; NU]; NX]; nh * (nh + 1) / 2],
            c: vec![[0.0; NX]; nh],
            h: vec![0.0; nu * nu],
            grad: vec![0.0; n],
            safety: vec![0.0; n_safety * n],
            rows,
            rhs: vec![0.0; m],
            jt: vec![0.0; n * n],
            r: vec![0.0; n * n],
            y: vec![0.0; n],
            d: vec![0.0; n],
            zdir: vec![0.0; n],
            rdir: vec![0.0; n],
            active: Vec::with_capacity(n),
            mult: Vec::with_capacity(n),
            is_active: vec![false; m],
            prev_active: vec![false; m],
            slack_row: vec![0.0; m],
            chol: vec![0.0; nu * nu],
            col: vec![0.0; nu],
            tmp: vec![0.0; nu],
            ymult: vec![0.0; n_safety],
        }
    }

    /// Index of `G_{jk}` (`1 ≤ j ≤ N`, `k < j`).
    fn gidx(j: usize, k: usize) -> usize {
        (j - 1) * j / 2 + k
    }

    /// Shifts the warm-start active set by `s` periods (node `j` of the previous call is node
    /// `j − s` now); rows shifted out are forgotten.
    pub fn shift_warm_start(&mut self, s: usize) {
        if s == 0 {
            return;
        }
        let (nh, mo) = (self.layout.n_horizon, self.layout.n_obstacles);
        let old = self.prev_active.clone();
        self.prev_active.iter_mut().for_each(|a| *a = false);
        for j in s..nh {
            self.prev_active[j - s] = old[j];
            for o in 0..mo {
                self.prev_active[nh + (j - s) * mo + o] = old[nh + j * mo + o];
            }
            let base = nh + nh * mo;
            for e in 0..2 * NU {
                self.prev_active[base + 2 * NU * (j - s) + e] = old[base + 2 * NU * j + e];
            }
        }
    }

    /// `n_iᵀ v`.
    fn row_dot(&self, i: usize, v: &[f64]) -> f64 {
        match self.rows[i] {
            Row::Unit { col, sign } => sign * v[col],
            Row::Dense(s) => dot(&self.safety[s * self.n..(s + 1) * self.n], v),
        }
    }

    /// Solves the QP of `(lin, grad, q, b)` (the data of [`super::qp::QpWorkspace`], in its
    /// layout) and writes the step in that layout to `z`.
    pub fn solve(
        &mut self,
        weights: &NmpcWeights,
        lin: &[Linearisation],
        sgrad: &[[f64; NX]],
        q: &[f64],
        b: &[f64],
        z: &mut [f64],
    ) -> QpOutcome {
        let lay = self.layout;
        let (nh, mo, n) = (lay.n_horizon, lay.n_obstacles, self.n);
        let nu = NU * nh;
        // 1. Condensing: G, c.
        for j in 1..=nh {
            let k = j - 1;
            let d: [f64; NX] = std::array::from_fn(|i| b[lay.row_defect(k, i)]);
            let a = &lin[k].a;
            if j == 1 {
                self.c[0] = d;
            } else {
                let cp = self.c[j - 2];
                self.c[j - 1] =
                    std::array::from_fn(|i| d[i] + (0..NX).map(|l| a[i][l] * cp[l]).sum::<f64>());
                for kk in 0..k {
                    let gp = self.g[Self::gidx(j - 1, kk)];
                    self.g[Self::gidx(j, kk)] = std::array::from_fn(|i| {
                        std::array::from_fn(|m| (0..NX).map(|l| a[i][l] * gp[l][m]).sum())
                    });
                }
            }
            self.g[Self::gidx(j, k)] = lin[k].b;
        }
        // 2. H and g.
        let w = weights;
        let (r_u, s_u) = ([w.r_delta, w.r_a], [w.s_delta, w.s_a]);
        let qd = [0.0, 2.0 * w.q_y, 2.0 * w.q_theta, 2.0 * w.q_v];
        self.h.iter_mut().for_each(|v| *v = 0.0);
        for k in 0..nh {
            for m in 0..NU {
                let i = NU * k + m;
                let twice = if k + 1 < nh { 2.0 } else { 1.0 };
                self.h[i * nu + i] = 2.0 * (r_u[m] + s_u[m] * twice);
                if k > 0 {
                    let p = NU * (k - 1) + m;
                    self.h[i * nu + p] = -2.0 * s_u[m];
                    self.h[p * nu + i] = -2.0 * s_u[m];
                }
            }
        }
        for j in 0..nh {
            self.grad[j] = q[lay.col_s(j + 1)];
        }
        for k in 0..nh {
            for m in 0..NU {
                self.grad[nh + NU * k + m] = q[lay.col_u(k, m)];
            }
        }
        // Backward recursions (O(N²) blocks): with `A_j = lin[j].a` the map of node `j` to
        // `j + 1`, `G_{jk} = A_{j−1} G_{j−1,k}` gives
        // `H_{kl} = Σ_{j>k} G_{jk}ᵀ Q G_{jl} = B_kᵀ W_{k+1}` for `k ≥ l`, where
        // `W_j = Q G_{jl} + A_jᵀ W_{j+1}` (`W_{N+1} = 0`), and likewise `g_k = q_{u_k} + B_kᵀ v_{k+1}`,
        // `v_j = q_{x_j} + Q c_j + A_jᵀ v_{j+1}`.
        let mut v = [0.0; NX];
        for j in (1..=nh).rev() {
            let cj = self.c[j - 1];
            let mut next: [f64; NX] = std::array::from_fn(|i| q[lay.col_x(j, i)] + qd[i] * cj[i]);
            if j < nh {
                let a = &lin[j].a;
                for (i, nv) in next.iter_mut().enumerate() {
                    *nv += (0..NX).map(|r| a[r][i] * v[r]).sum::<f64>();
                }
            }
            v = next;
            let bk = &lin[j - 1].b;
            for m in 0..NU {
                self.grad[nh + NU * (j - 1) + m] += (0..NX).map(|i| bk[i][m] * v[i]).sum::<f64>();
            }
        }
        for l in 0..nh {
            let mut w = [[0.0; NU]; NX];
            for j in (l + 1..=nh).rev() {
                let gl = &self.g[Self::gidx(j, l)];
                let mut next: [[f64; NU]; NX] = std::array::from_fn(|i| gl[i].map(|x| qd[i] * x));
                if j < nh {
                    let a = &lin[j].a;
                    for (i, row) in next.iter_mut().enumerate() {
                        for (mm, e) in row.iter_mut().enumerate() {
                            *e += (0..NX).map(|r| a[r][i] * w[r][mm]).sum::<f64>();
                        }
                    }
                }
                w = next;
                // H_{k,l} for k = j − 1 ≥ l.
                let k = j - 1;
                let bk = &lin[k].b;
                for m in 0..NU {
                    for mm in 0..NU {
                        let val: f64 = (0..NX).map(|i| bk[i][m] * w[i][mm]).sum();
                        self.h[(NU * k + m) * nu + NU * l + mm] += val;
                    }
                }
            }
        }
        // Symmetrise from the lower block triangle (the l < k blocks were accumulated there).
        for k in 0..nh {
            for l in 0..k {
                for m in 0..NU {
                    for mm in 0..NU {
                        let v = self.h[(NU * k + m) * nu + NU * l + mm];
                        self.h[(NU * l + mm) * nu + NU * k + m] = v;
                    }
                }
            }
        }
        // 3. Rows.
        for j in 0..nh {
            self.rhs[j] = 0.0;
        }
        self.safety.iter_mut().for_each(|v| *v = 0.0);
        for jn in 1..=nh {
            let cj = self.c[jn - 1];
            for o in 0..mo {
                let s = (jn - 1) * mo + o;
                let gb = &sgrad[s];
                let row = &mut self.safety[s * n..(s + 1) * n];
                row[jn - 1] = 1.0;
                for k in 0..jn {
                    let gk = &self.g[Self::gidx(jn, k)];
                    for m in 0..NU {
                        row[nh + NU * k + m] = (0..NX).map(|i| gb[i] * gk[i][m]).sum();
                    }
                }
                let gc: f64 = (0..NX).map(|i| gb[i] * cj[i]).sum();
                self.rhs[nh + s] = -b[lay.row_safety(jn, o)] - gc + SAFETY_BACKOFF;
            }
        }
        let base = nh + nh * mo;
        for k in 0..nh {
            for m in 0..NU {
                let i = NU * k + m;
                self.rhs[base + 2 * i] = -b[lay.row_bound(k, m, false)];
                self.rhs[base + 2 * i + 1] = -b[lay.row_bound(k, m, true)];
            }
        }
        // 4. The dual active-set method.
        let out = self.goldfarb_idnani();
        if let QpOutcome::Failed { .. } = out {
            return out;
        }
        // 5. Expand: the step in the sparse layout, and the defect multipliers.
        let mut dx = [0.0; NX];
        for k in 0..nh {
            let du: [f64; NU] = std::array::from_fn(|m| self.y[nh + NU * k + m]);
            let (a, bb) = (&lin[k].a, &lin[k].b);
            dx = std::array::from_fn(|i| {
                b[lay.row_defect(k, i)]
                    + (0..NX).map(|l| a[i][l] * dx[l]).sum::<f64>()
                    + (0..NU).map(|m| bb[i][m] * du[m]).sum::<f64>()
            });
            for m in 0..NU {
                z[lay.col_u(k, m)] = du[m];
            }
            for i in 0..NX {
                z[lay.col_x(k + 1, i)] = dx[i];
            }
            z[lay.col_s(k + 1)] = self.y[k];
        }
        // λ_{j−1} = Q Δx_j + q_{x_j} + A_jᵀ λ_j − Σ_o y_{jo} ∇b_{jo}, λ_N = 0.
        self.ymult.iter_mut().for_each(|v| *v = 0.0);
        for (a, &row) in self.active.iter().enumerate() {
            if (nh..nh + nh * mo).contains(&row) {
                self.ymult[row - nh] = self.mult[a];
            }
        }
        let mut lam = [0.0; NX];
        let mut lam_max = 0.0_f64;
        for jn in (1..=nh).rev() {
            let dxj: [f64; NX] = std::array::from_fn(|i| z[lay.col_x(jn, i)]);
            let mut next: [f64; NX] = std::array::from_fn(|i| qd[i] * dxj[i] + q[lay.col_x(jn, i)]);
            if jn < nh {
                let a = &lin[jn].a;
                for i in 0..NX {
                    next[i] += (0..NX).map(|l| a[l][i] * lam[l]).sum::<f64>();
                }
            }
            for o in 0..mo {
                let s = (jn - 1) * mo + o;
                for i in 0..NX {
                    next[i] -= self.ymult[s] * sgrad[s][i];
                }
            }
            lam = next;
            lam_max = lam.iter().fold(lam_max, |m, v| m.max(v.abs()));
        }
        match out {
            QpOutcome::Solved { iterations, .. } => QpOutcome::Solved {
                iterations,
                eq_multiplier: lam_max,
            },
            failed => failed,
        }
    }

    /// Goldfarb–Idnani on the assembled data; the solution is left in `y`, the active set in
    /// `active` / `mult`.
    fn goldfarb_idnani(&mut self) -> QpOutcome {
        let nh = self.layout.n_horizon;
        let n = self.n;
        let nu = n - nh;
        let m_rows = self.rows.len();
        // Cholesky H = L Lᵀ (in place in a copy), then J_u = L⁻ᵀ.
        self.chol.copy_from_slice(&self.h);
        let l = &mut self.chol;
        for c in 0..nu {
            let (head, tail) = l.split_at_mut((c + 1) * nu);
            let lc = &mut head[c * nu..];
            let diag = lc[c] - dot(&lc[..c], &lc[..c]);
            if !(diag > 0.0 && diag.is_finite()) {
                return QpOutcome::Failed {
                    reason: "condensed Hessian not positive definite".into(),
                    iterations: 0,
                };
            }
            let dsq = diag.sqrt();
            lc[c] = dsq;
            let lc = &lc[..c];
            for lr in tail.chunks_exact_mut(nu) {
                lr[c] = (lr[c] - dot(&lr[..c], lc)) / dsq;
            }
        }
        // y = (0, −H⁻¹ g_u) by the two triangular solves L w = g_u, Lᵀ y_u = −w.
        let w = &mut self.tmp;
        for r in 0..nu {
            let lr = &l[r * nu..(r + 1) * nu];
            w[r] = (self.grad[nh + r] - dot(&lr[..r], &w[..r])) / lr[r];
        }
        self.y[..nh].iter_mut().for_each(|v| *v = 0.0);
        for r in (0..nu).rev() {
            let mut v = -w[r];
            for k in r + 1..nu {
                v -= l[k * nu + r] * self.y[nh + k];
            }
            self.y[nh + r] = v / l[r * nu + r];
        }
        let inv_sqrt_eps = 1.0 / SLACK_CURVATURE.sqrt();
        // J and R are built when the first violated row is met (most QPs have none).
        let mut factored = false;
        self.active.clear();
        self.mult.clear();
        self.is_active.iter_mut().for_each(|a| *a = false);
        for j in 0..nh {
            self.active.push(j);
            self.mult.push(self.grad[j]);
            self.is_active[j] = true;
        }
        let mut r_norm = inv_sqrt_eps;
        let mut iterations = 0;
        let max_iterations = 5 * (n + m_rows);
        loop {
            // Step 1: the most violated row, previously active rows first.
            for i in 0..m_rows {
                self.slack_row[i] = self.row_dot(i, &self.y) - self.rhs[i];
            }
            let mut pick: Option<(usize, bool, f64)> = None;
            for i in 0..m_rows {
                if self.is_active[i] {
                    continue;
                }
                let s = self.slack_row[i];
                if s >= -FEAS_TOL * (1.0 + self.rhs[i].abs()) {
                    continue;
                }
                let warm = self.prev_active[i];
                let better = match pick {
                    None => true,
                    Some((_, pw, ps)) => (warm && !pw) || (warm == pw && s < ps),
                };
                if better {
                    pick = Some((i, warm, s));
                }
            }
            let Some((p, _, _)) = pick else {
                self.prev_active.copy_from_slice(&self.is_active);
                return QpOutcome::Solved {
                    iterations,
                    eq_multiplier: 0.0,
                };
            };
            if !factored {
                self.build_j();
                factored = true;
            }
            let mut sp = self.slack_row[p];
            let mut up = 0.0;
            // Step 2: until p is added.
            loop {
                iterations += 1;
                if iterations > max_iterations {
                    return QpOutcome::Failed {
                        reason: format!("condensed QP: {max_iterations} active-set steps"),
                        iterations,
                    };
                }
                let iq = self.active.len();
                // d = Jᵀ n_p.
                match self.rows[p] {
                    Row::Unit { col, sign } => {
                        for (dv, jc) in self.d.iter_mut().zip(self.jt.chunks_exact(n)) {
                            *dv = sign * jc[col];
                        }
                    }
                    Row::Dense(s) => {
                        let row = &self.safety[s * n..(s + 1) * n];
                        for (dv, jc) in self.d.iter_mut().zip(self.jt.chunks_exact(n)) {
                            *dv = dot(jc, row);
                        }
                    }
                }
                // z = J₂ d₂ (a sum of columns of J, rows of Jᵀ), r = R⁻¹ d₁.
                self.zdir.iter_mut().for_each(|v| *v = 0.0);
                for (c, jc) in self.jt.chunks_exact(n).enumerate().skip(iq) {
                    let dc = self.d[c];
                    for (zk, jv) in self.zdir.iter_mut().zip(jc) {
                        *zk += dc * jv;
                    }
                }
                for i in (0..iq).rev() {
                    let mut v = self.d[i];
                    for k in i + 1..iq {
                        v -= self.r[i * n + k] * self.rdir[k];
                    }
                    self.rdir[i] = v / self.r[i * n + i];
                }
                let d2sq = dot(&self.d[iq..], &self.d[iq..]);
                let dsq = dot(&self.d, &self.d);
                // Partial step t1.
                let mut t1 = f64::INFINITY;
                let mut drop = None;
                for a in 0..iq {
                    if self.rdir[a] > 0.0 {
                        let t = self.mult[a] / self.rdir[a];
                        if t < t1 {
                            t1 = t;
                            drop = Some(a);
                        }
                    }
                }
                // Full step t2 (nᵀz = ‖d₂‖²).
                let t2 = if d2sq > 1e-24 * dsq.max(1e-300) {
                    -sp / d2sq
                } else {
                    f64::INFINITY
                };
                let t = t1.min(t2);
                if !t.is_finite() {
                    return QpOutcome::Failed {
                        reason: "condensed QP infeasible".into(),
                        iterations,
                    };
                }
                for a in 0..iq {
                    self.mult[a] -= t * self.rdir[a];
                }
                up += t;
                if t2.is_finite() {
                    for k in 0..n {
                        self.y[k] += t * self.zdir[k];
                    }
                }
                if t2 <= t1 {
                    // Full step: add p.
                    if !self.add_constraint(&mut r_norm) {
                        return QpOutcome::Failed {
                            reason: "condensed QP: dependent active row".into(),
                            iterations,
                        };
                    }
                    self.active.push(p);
                    self.mult.push(up);
                    self.is_active[p] = true;
                    break;
                }
                // Partial step: drop the blocking row, p stays the candidate.
                let Some(a) = drop else {
                    return QpOutcome::Failed {
                        reason: "condensed QP: no blocking row".into(),
                        iterations,
                    };
                };
                self.delete_constraint(a);
                sp = self.row_dot(p, &self.y) - self.rhs[p];
            }
        }
    }

    /// `J = diag(I/√ε, L⁻ᵀ)` from the Cholesky factor `L` of `H` (in `chol`) and `R = I/√ε`
    /// for the active slack bounds.
    fn build_j(&mut self) {
        let (nh, n) = (self.layout.n_horizon, self.n);
        let nu = n - nh;
        let l = &self.chol;
        self.jt.iter_mut().for_each(|v| *v = 0.0);
        self.r.iter_mut().for_each(|v| *v = 0.0);
        let inv_sqrt_eps = 1.0 / SLACK_CURVATURE.sqrt();
        for i in 0..nh {
            self.jt[i * n + i] = inv_sqrt_eps;
            self.r[i * n + i] = inv_sqrt_eps;
        }
        for c in 0..nu {
            // Column c of L⁻¹: solve L x = e_c (x[..c] = 0 is never read).
            let x = &mut self.col;
            x[c] = 1.0 / l[c * nu + c];
            for r in c + 1..nu {
                let lr = &l[r * nu..(r + 1) * nu];
                x[r] = -dot(&lr[c..r], &x[c..r]) / lr[r];
            }
            // L⁻¹[r][c] = x[r] = J[nh + c][nh + r] = Jᵀ[nh + r][nh + c].
            for r in c..nu {
                self.jt[(nh + r) * n + nh + c] = x[r];
            }
        }
    }

    /// Givens rotations that zero `d[iq+1..]`, applied to the columns of `J`; the new column
    /// of `R` is `d[..=iq]`.
    fn add_constraint(&mut self, r_norm: &mut f64) -> bool {
        let n = self.n;
        let iq = self.active.len();
        for jc in (iq + 1..n).rev() {
            let (cc, ss) = (self.d[jc - 1], self.d[jc]);
            let h = cc.hypot(ss);
            if h == 0.0 {
                continue;
            }
            self.d[jc] = 0.0;
            let (mut cc, mut ss) = (cc / h, ss / h);
            if cc < 0.0 {
                cc = -cc;
                ss = -ss;
                self.d[jc - 1] = -h;
            } else {
                self.d[jc - 1] = h;
            }
            let xny = ss / (1.0 + cc);
            let (lo, hi) = self.jt.split_at_mut(jc * n);
            rotate(&mut lo[(jc - 1) * n..], &mut hi[..n], cc, ss, xny);
        }
        for i in 0..=iq {
            self.r[i * n + iq] = self.d[i];
        }
        if self.d[iq].abs() <= f64::EPSILON * *r_norm {
            return false;
        }
        *r_norm = r_norm.max(self.d[iq].abs());
        true
    }

    /// Removes active entry `qq`, restoring `R` to upper-triangular form by Givens rotations
    /// (applied to the columns of `J`).
    fn delete_constraint(&mut self, qq: usize) {
        let n = self.n;
        let row = self.active.remove(qq);
        self.mult.remove(qq);
        self.is_active[row] = false;
        let iq = self.active.len();
        // Shift R's columns left.
        for c in qq..iq {
            for i in 0..n {
                self.r[i * n + c] = self.r[i * n + c + 1];
            }
        }
        for i in 0..n {
            self.r[i * n + iq] = 0.0;
        }
        for jr in qq..iq {
            let cc = self.r[jr * n + jr];
            let ss = self.r[(jr + 1) * n + jr];
            let h = cc.hypot(ss);
            if h == 0.0 {
                continue;
            }
            let (mut cc, mut ss) = (cc / h, ss / h);
            self.r[(jr + 1) * n + jr] = 0.0;
            if cc < 0.0 {
                self.r[jr * n + jr] = -h;
                cc = -cc;
                ss = -ss;
            } else {
                self.r[jr * n + jr] = h;
            }
            let xny = ss / (1.0 + cc);
            for k in jr + 1..iq {
                let t1 = self.r[jr * n + k];
                let t2 = self.r[(jr + 1) * n + k];
                let nv = t1 * cc + t2 * ss;
                self.r[jr * n + k] = nv;
                self.r[(jr + 1) * n + k] = xny * (t1 + nv) - t2;
            }
            let (lo, hi) = self.jt.split_at_mut((jr + 1) * n);
            rotate(&mut lo[jr * n..], &mut hi[..n], cc, ss, xny);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::ChaCha8Rng;
    use rand_core::{Rng, SeedableRng};

    /// A uniform number in `[lo, hi)`.
    fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Random QPs of the layout's shape (dynamics near the bicycle's, safety rows some of
    /// which the hard problem cannot meet): the condensed solution satisfies the KKT
    /// conditions of the condensed QP, and its expansion satisfies the defect rows.
    #[test]
    fn condensed_solutions_satisfy_kkt() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let weights = NmpcWeights::default();
        let (mut worst_stat, mut worst_feas, mut positive_slacks) = (0.0_f64, 0.0_f64, 0);
        for case in 0..40 {
            let layout = Layout {
                n_horizon: 6 + case % 7,
                n_obstacles: 1 + case % 2,
            };
            let (nh, mo) = (layout.n_horizon, layout.n_obstacles);
            let lin: Vec<Linearisation> = (0..nh)
                .map(|_| {
                    let mut l = Linearisation::default();
                    for i in 0..NX {
                        for j in 0..NX {
                            l.a[i][j] = f64::from(u8::from(i == j)) + uniform(&mut rng, -0.2, 0.2);
                        }
                        for m in 0..NU {
                            l.b[i][m] = uniform(&mut rng, -0.5, 0.5);
                        }
                    }
                    l
                })
                .collect();
            let grad: Vec<[f64; NX]> = (0..nh * mo)
                .map(|_| std::array::from_fn(|_| uniform(&mut rng, -30.0, 30.0)))
                .collect();
            let mut q = vec![0.0; layout.n()];
            let mut b = vec![0.0; layout.m()];
            for v in q.iter_mut().take(layout.n_step()) {
                *v = uniform(&mut rng, -5.0, 5.0);
            }
            for j in 1..=nh {
                q[layout.col_s(j)] = 1e5;
                for o in 0..mo {
                    // b − margin: some nodes far inside the disk (slack needed).
                    b[layout.row_safety(j, o)] = uniform(&mut rng, -40.0, 20.0);
                }
            }
            for k in 0..nh {
                for i in 0..NX {
                    b[layout.row_defect(k, i)] = uniform(&mut rng, -0.1, 0.1);
                }
                for (m, ub) in [0.5, 4.0].into_iter().enumerate() {
                    let u = uniform(&mut rng, -ub, ub);
                    b[layout.row_bound(k, m, true)] = ub - u;
                    b[layout.row_bound(k, m, false)] = ub + u;
                }
            }
            let mut qp = CondensedQp::new(layout);
            let mut z = vec![0.0; layout.n()];
            let out = qp.solve(&weights, &lin, &grad, &q, &b, &mut z);
            assert!(
                matches!(out, QpOutcome::Solved { .. }),
                "case {case}: {out:?}"
            );
            let n = qp.n;
            let nu = n - nh;
            // Stationarity: ∇f(y) = Σ_active μ_i n_i with μ ≥ 0.
            let mut resid: Vec<f64> = (0..n)
                .map(|i| {
                    if i < nh {
                        qp.grad[i] + SLACK_CURVATURE * qp.y[i]
                    } else {
                        let r = i - nh;
                        qp.grad[i]
                            + (0..nu)
                                .map(|c| qp.h[r * nu + c] * qp.y[nh + c])
                                .sum::<f64>()
                    }
                })
                .collect();
            let scale = resid.iter().fold(1.0_f64, |m, v| m.max(v.abs()));
            for (a, &row) in qp.active.iter().enumerate() {
                assert!(
                    qp.mult[a] >= -1e-9 * scale,
                    "case {case}: negative multiplier"
                );
                for (k, rk) in resid.iter_mut().enumerate() {
                    let mut e = vec![0.0; n];
                    e[k] = 1.0;
                    *rk -= qp.mult[a] * qp.row_dot(row, &e);
                }
                // Active rows are tight.
                let s = qp.row_dot(row, &qp.y) - qp.rhs[row];
                assert!(
                    s.abs() <= 1e-8 * (1.0 + qp.rhs[row].abs()),
                    "case {case}: {s}"
                );
            }
            let stat = resid.iter().fold(0.0_f64, |m, v| m.max(v.abs())) / scale;
            assert!(stat < 1e-9, "case {case}: stationarity {stat:.2e}");
            worst_stat = worst_stat.max(stat);
            // Primal feasibility of every row.
            for i in 0..qp.rows.len() {
                let s = qp.row_dot(i, &qp.y) - qp.rhs[i];
                worst_feas = worst_feas.max(-s / (1.0 + qp.rhs[i].abs()));
                assert!(
                    s >= -1e-9 * (1.0 + qp.rhs[i].abs()),
                    "case {case}: row {i}: {s}"
                );
            }
            positive_slacks += (0..nh).filter(|&j| qp.y[j] > 1e-6).count();
            // The expansion satisfies the defect rows.
            for k in 0..nh {
                for i in 0..NX {
                    let mut r = z[layout.col_x(k + 1, i)] - b[layout.row_defect(k, i)];
                    for l in 0..NX {
                        if k > 0 {
                            r -= lin[k].a[i][l] * z[layout.col_x(k, l)];
                        }
                    }
                    for m in 0..NU {
                        r -= lin[k].b[i][m] * z[layout.col_u(k, m)];
                    }
                    assert!(r.abs() < 1e-10, "case {case}: defect {r}");
                }
            }
        }
        assert!(positive_slacks > 0);
        println!(
            "condensed KKT: stationarity {worst_stat:.2e} (relative), infeasibility \
             {worst_feas:.2e}, {positive_slacks} positive slacks"
        );
    }
}
