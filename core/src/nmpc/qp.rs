//! The SQP subproblem: a convex QP in the step, in Clarabel's form
//! `min ½ zᵀPz + qᵀz  s.t.  Az + s = b,  s ∈ {0}^{4N} × ℝ₊^{MN + N + 4N}`,
//! with a sparsity pattern fixed by `(N, M)` so that one Clarabel solver is reused through
//! its data-updating API.
//!
//! Variables `z` (`n = 7N`): for `k = 0..N−1` the block `(Δδ_k, Δa_k, Δx_{k+1})` (six
//! entries, so the KKT matrix is banded in time), then the slacks `σ_1..σ_N`.
//!
//! Rows:
//! - defects (zero cone, `4N`): `Δx_{k+1} − A_k Δx_k − B_k Δu_k = F(x_k, u_k) − x_{k+1}`
//!   (no `Δx_0`: the measured state is fixed);
//! - safety (`MN`, node `j = 1..N`, obstacle `o`): `−∇b_{jo}·Δx_j − σ_j ≤ b_{jo} − margin`,
//!   one slack per node shared by the obstacles;
//! - slacks (`N`): `−σ_j ≤ 0`;
//! - control bounds (`4N`): `Δu_{k,m} ≤ ū_m − u_{k,m}` and `−Δu_{k,m} ≤ ū_m + u_{k,m}`.
//!
//! The cost is the exact second-order model of the quadratic cost `J` (constant Hessian `P`,
//! Gauss–Newton ignoring constraint curvature, so the QP is convex) plus `ρ Σ σ_j`.

use super::condensed::CondensedQp;
use super::config::{NmpcQpSolver, NmpcWeights};
use super::model::{Linearisation, NU, NX};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, SolverStatus,
    SupportedConeT::{NonnegativeConeT, ZeroConeT},
};

/// Variables per period: the control and the next state.
const BLOCK: usize = NU + NX;

/// Index arithmetic of the QP for horizon `N` and `M` obstacles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Layout {
    /// Horizon `N`.
    pub n_horizon: usize,
    /// Obstacles `M`.
    pub n_obstacles: usize,
}

impl Layout {
    /// Number of variables `7N`.
    pub fn n(&self) -> usize {
        (BLOCK + 1) * self.n_horizon
    }
    /// Number of step variables (controls and states) `6N`.
    pub fn n_step(&self) -> usize {
        BLOCK * self.n_horizon
    }
    /// Number of equality rows `4N`.
    pub fn n_eq(&self) -> usize {
        NX * self.n_horizon
    }
    /// Number of rows.
    pub fn m(&self) -> usize {
        self.n_eq() + self.n_obstacles * self.n_horizon + self.n_horizon + 2 * NU * self.n_horizon
    }
    /// Column of `Δu_{k,m}`.
    pub fn col_u(&self, k: usize, m: usize) -> usize {
        BLOCK * k + m
    }
    /// Column of `Δx_{j,i}`, `j = 1..N`.
    pub fn col_x(&self, j: usize, i: usize) -> usize {
        BLOCK * (j - 1) + NU + i
    }
    /// Column of `σ_j`, `j = 1..N`.
    pub fn col_s(&self, j: usize) -> usize {
        self.n_step() + j - 1
    }
    /// Row of defect component `i` of period `k`.
    pub fn row_defect(&self, k: usize, i: usize) -> usize {
        NX * k + i
    }
    /// Row of the safety constraint of node `j = 1..N` and obstacle `o`.
    pub fn row_safety(&self, j: usize, o: usize) -> usize {
        self.n_eq() + (j - 1) * self.n_obstacles + o
    }
    /// Row of `σ_j ≥ 0`.
    pub fn row_slack(&self, j: usize) -> usize {
        self.n_eq() + self.n_obstacles * self.n_horizon + j - 1
    }
    /// Row of the upper (`upper = true`) or lower bound of `u_{k,m}`.
    pub fn row_bound(&self, k: usize, m: usize, upper: bool) -> usize {
        self.n_eq()
            + (self.n_obstacles + 1) * self.n_horizon
            + 2 * (NU * k + m)
            + usize::from(!upper)
    }

    /// Every entry of `A` in a fixed order, with its value: the same sequence on every call,
    /// so the pattern built from the first call stays valid. `lin[k]` linearises period `k`;
    /// `grad[(j − 1)·M + o]` is `∂b_{jo}/∂x`.
    pub fn a_entries(
        &self,
        lin: &[Linearisation],
        grad: &[[f64; NX]],
        emit: &mut impl FnMut(usize, usize, f64),
    ) {
        for k in 0..self.n_horizon {
            for i in 0..NX {
                let row = self.row_defect(k, i);
                emit(row, self.col_x(k + 1, i), 1.0);
                if k > 0 {
                    for l in 0..NX {
                        emit(row, self.col_x(k, l), -lin[k].a[i][l]);
                    }
                }
                for m in 0..NU {
                    emit(row, self.col_u(k, m), -lin[k].b[i][m]);
                }
            }
        }
        for j in 1..=self.n_horizon {
            for o in 0..self.n_obstacles {
                let row = self.row_safety(j, o);
                let g = &grad[(j - 1) * self.n_obstacles + o];
                for l in 0..NX {
                    emit(row, self.col_x(j, l), -g[l]);
                }
                emit(row, self.col_s(j), -1.0);
            }
            emit(self.row_slack(j), self.col_s(j), -1.0);
        }
        for k in 0..self.n_horizon {
            for m in 0..NU {
                emit(self.row_bound(k, m, true), self.col_u(k, m), 1.0);
                emit(self.row_bound(k, m, false), self.col_u(k, m), -1.0);
            }
        }
    }

    /// The constant cost Hessian `P = ∇²J` (upper triangle, CSC): `2q` on `py, θ, v` of every
    /// state, `2(r + s(1 + [k < N−1]))` on `u_k` and `−2s` coupling `u_{k−1}` and `u_k`.
    pub fn hessian(&self, w: &NmpcWeights) -> CscMatrix<f64> {
        let (r_u, s_u) = ([w.r_delta, w.r_a], [w.s_delta, w.s_a]);
        let q_x = [0.0, w.q_y, w.q_theta, w.q_v];
        let n = self.n();
        let mut colptr = Vec::with_capacity(n + 1);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        colptr.push(0);
        for col in 0..n {
            if col < self.n_step() {
                let (k, e) = (col / BLOCK, col % BLOCK);
                if e < NU {
                    if k > 0 {
                        rowval.push(self.col_u(k - 1, e));
                        nzval.push(-2.0 * s_u[e]);
                    }
                    let twice = if k + 1 < self.n_horizon { 2.0 } else { 1.0 };
                    rowval.push(col);
                    nzval.push(2.0 * (r_u[e] + s_u[e] * twice));
                } else if q_x[e - NU] > 0.0 {
                    rowval.push(col);
                    nzval.push(2.0 * q_x[e - NU]);
                }
            }
            colptr.push(rowval.len());
        }
        CscMatrix::new(n, n, colptr, rowval, nzval)
    }
}

/// Outcome of one QP solve.
#[derive(Debug)]
pub(crate) enum QpOutcome {
    /// Solved or almost solved, with a finite primal solution (copied to [`QpWorkspace::z`]).
    Solved {
        /// Clarabel iterations, or active-set changes of the condensed solver.
        iterations: usize,
        /// `‖λ_eq‖∞`.
        eq_multiplier: f64,
    },
    /// Anything else, with a description.
    Failed {
        /// What went wrong.
        reason: String,
        /// Clarabel iterations, or active-set changes of the condensed solver, spent.
        iterations: usize,
    },
}

/// The QP data in Clarabel's form and the reused solver.
pub(crate) struct QpWorkspace {
    layout: Layout,
    settings: DefaultSettings<f64>,
    p: CscMatrix<f64>,
    /// `A` with the fixed pattern; its `nzval` is overwritten on every iteration.
    a: CscMatrix<f64>,
    /// `perm[e]`: position in `a.nzval` of the `e`-th entry emitted by [`Layout::a_entries`].
    perm: Vec<usize>,
    /// Linear cost `q`.
    pub q: Vec<f64>,
    /// Right-hand side `b`.
    pub b: Vec<f64>,
    solver: Option<DefaultSolver<f64>>,
    /// The solution `z` of the last successful solve.
    pub z: Vec<f64>,
    /// How often the solver was rebuilt because a data update was refused (never expected with
    /// presolve off and zeros kept; shown by `Debug` for diagnostics).
    pub rebuilds: usize,
    /// Which solver [`QpWorkspace::solve`] uses.
    backend: NmpcQpSolver,
    weights: NmpcWeights,
    /// The condensed solver (built for [`NmpcQpSolver::Condensed`]).
    condensed: Option<CondensedQp>,
    /// How often the condensed solver failed and Clarabel solved the QP instead (never seen on
    /// the case study; shown by `Debug`).
    pub condensed_failures: usize,
    /// Why the condensed solver last failed (shown by `Debug`).
    pub condensed_failure: Option<String>,
}

impl std::fmt::Debug for QpWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QpWorkspace")
            .field("layout", &self.layout)
            .field("n", &self.layout.n())
            .field("m", &self.layout.m())
            .field("nnz_p", &self.p.nzval.len())
            .field("nnz_a", &self.a.nzval.len())
            .field("solver_built", &self.solver.is_some())
            .field("rebuilds", &self.rebuilds)
            .field("backend", &self.backend)
            .field("condensed_failures", &self.condensed_failures)
            .field("condensed_failure", &self.condensed_failure)
            .finish_non_exhaustive()
    }
}

impl QpWorkspace {
    /// Builds the fixed patterns of `P` and `A` for `layout` (the solver itself is built on
    /// the first [`QpWorkspace::solve`]).
    pub fn new(
        layout: Layout,
        weights: &NmpcWeights,
        tolerance: f64,
        backend: NmpcQpSolver,
    ) -> Self {
        // Presolve off and structural zeros kept: the data updates are then always allowed.
        let settings = DefaultSettings {
            verbose: false,
            tol_gap_abs: tolerance,
            tol_gap_rel: tolerance,
            tol_feas: tolerance,
            max_iter: 100,
            equilibrate_enable: true,
            presolve_enable: false,
            input_sparse_dropzeros: false,
            // Iterative refinement off: it took ~20 % of the solve time (profiled) without
            // changing the iteration counts or the validation results.
            iterative_refinement_enable: false,
            ..DefaultSettings::default()
        };
        let lin = vec![Linearisation::default(); layout.n_horizon];
        let grad = vec![[0.0; NX]; layout.n_horizon * layout.n_obstacles];
        let mut triplets = Vec::new();
        layout.a_entries(&lin, &grad, &mut |r, c, _| triplets.push((c, r)));
        let mut order: Vec<usize> = (0..triplets.len()).collect();
        order.sort_unstable_by_key(|&e| triplets[e]);
        let mut perm = vec![0; triplets.len()];
        let mut colptr = vec![0; layout.n() + 1];
        let mut rowval = Vec::with_capacity(triplets.len());
        for (pos, &e) in order.iter().enumerate() {
            perm[e] = pos;
            let (c, r) = triplets[e];
            rowval.push(r);
            colptr[c + 1] += 1;
        }
        for c in 0..layout.n() {
            colptr[c + 1] += colptr[c];
        }
        let a = CscMatrix::new(
            layout.m(),
            layout.n(),
            colptr,
            rowval,
            vec![0.0; triplets.len()],
        );
        Self {
            layout,
            settings,
            p: layout.hessian(weights),
            a,
            perm,
            q: vec![0.0; layout.n()],
            b: vec![0.0; layout.m()],
            solver: None,
            z: vec![0.0; layout.n()],
            rebuilds: 0,
            backend,
            weights: *weights,
            condensed: (backend == NmpcQpSolver::Condensed).then(|| CondensedQp::new(layout)),
            condensed_failures: 0,
            condensed_failure: None,
        }
    }

    /// Prepares the warm start of the condensed solver for a call `s` periods after the
    /// previous one (`None`: a cold start, no warm start).
    pub fn shift_warm_start(&mut self, s: Option<usize>) {
        if let Some(c) = self.condensed.as_mut() {
            match s {
                Some(s) => c.shift_warm_start(s),
                None => c.prev_active.iter_mut().for_each(|a| *a = false),
            }
        }
    }

    /// The layout this workspace was built for.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Solves the QP of the linearisation `lin`, the safety gradients `grad` and the current
    /// [`QpWorkspace::q`], [`QpWorkspace::b`] with the configured solver; on success the primal
    /// solution is in [`QpWorkspace::z`]. A failure of the condensed solver falls back to
    /// Clarabel (counted in [`QpWorkspace::condensed_failures`]).
    pub fn solve(&mut self, lin: &[Linearisation], grad: &[[f64; NX]]) -> QpOutcome {
        let mut spent = 0;
        if let Some(c) = self.condensed.as_mut() {
            match c.solve(&self.weights, lin, grad, &self.q, &self.b, &mut self.z) {
                solved @ QpOutcome::Solved { .. } => return solved,
                QpOutcome::Failed { iterations, reason } => {
                    self.condensed_failures += 1;
                    self.condensed_failure = Some(reason);
                    spent = iterations;
                }
            }
        }
        self.set_a(lin, grad);
        match self.solve_clarabel() {
            QpOutcome::Solved {
                iterations,
                eq_multiplier,
            } => QpOutcome::Solved {
                iterations: iterations + spent,
                eq_multiplier,
            },
            QpOutcome::Failed { reason, iterations } => QpOutcome::Failed {
                reason,
                iterations: iterations + spent,
            },
        }
    }

    /// Writes the values of `A` (same order as the pattern).
    pub fn set_a(&mut self, lin: &[Linearisation], grad: &[[f64; NX]]) {
        let (perm, nz) = (&self.perm, &mut self.a.nzval);
        let mut e = 0;
        self.layout.a_entries(lin, grad, &mut |_, _, v| {
            nz[perm[e]] = v;
            e += 1;
        });
    }

    /// Loads `A`, `q`, `b` into Clarabel (data update, or a build the first time) and
    /// solves; on success the primal solution is in [`QpWorkspace::z`].
    fn solve_clarabel(&mut self) -> QpOutcome {
        let updated = match self.solver.as_mut() {
            Some(s) => s
                .update_A(&self.a.nzval)
                .and_then(|()| s.update_q(&self.q))
                .and_then(|()| s.update_b(&self.b))
                .is_ok(),
            None => false,
        };
        if !updated {
            if self.solver.is_some() {
                self.rebuilds += 1;
            }
            let cones = [
                ZeroConeT(self.layout.n_eq()),
                NonnegativeConeT(self.layout.m() - self.layout.n_eq()),
            ];
            match DefaultSolver::new(
                &self.p,
                &self.q,
                &self.a,
                &self.b,
                &cones,
                self.settings.clone(),
            ) {
                Ok(s) => self.solver = Some(s),
                Err(e) => {
                    self.solver = None;
                    return QpOutcome::Failed {
                        reason: format!("Clarabel setup: {e}"),
                        iterations: 0,
                    };
                }
            }
        }
        let Some(solver) = self.solver.as_mut() else {
            return QpOutcome::Failed {
                reason: "Clarabel solver missing".into(),
                iterations: 0,
            };
        };
        solver.solve();
        let sol = &solver.solution;
        let iterations = sol.iterations as usize;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved
                if sol.x.iter().all(|v| v.is_finite()) =>
            {
                self.z.copy_from_slice(&sol.x);
                let eq_multiplier = sol.z[..self.layout.n_eq()]
                    .iter()
                    .fold(0.0_f64, |m, v| m.max(v.abs()));
                QpOutcome::Solved {
                    iterations,
                    eq_multiplier,
                }
            }
            status => QpOutcome::Failed {
                reason: format!("QP not solved: Clarabel status {status:?}"),
                iterations,
            },
        }
    }
}
