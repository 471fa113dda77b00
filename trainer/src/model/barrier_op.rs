//! The BarrierNet layer (paper eq. (8)) as a batched, differentiable candle op.
//!
//! For each sample `b` of a batch, given the network's reference `y_b ∈ ℝ²` and a problem row
//! `P_b ∈ ℝ^PROBLEM_DIM` (layout in [`col`]), the op solves
//!
//! ```text
//! u̇* = argmin ½|ŷ − y|²   s.t.   −a_q·ŷ ≤ c_q               (dCBF rows, RowKind::Safety)
//!                               ŷ_i ≤ k (u_max,i − u_i)    (RowKind::Hard)
//!                              −ŷ_i ≤ k (u_i − u_min,i)    (RowKind::Hard), i = δ, a
//!                              −a_F·ŷ ≤ c_F               (feasibility rows, RowKind::Safety)
//! ```
//!
//! with one dCBF row per safety item of the barrier mode (the disk's centre, or the footprint's
//! four corners, [`BicycleItems`]) around the obstacle `(x0, y0, vx)`, and, when the op has a
//! feasibility layer and the sample a backup law (column [`col::LAW`], chosen by the trainer at
//! the period's start), one row per minimum of each item's certificate
//! ([`dcbf_core::feasibility`]) — the rows and their order are those of
//! [`dcbf_core::filter::DcbfFilter`]. Solved by [`DenseQp`]; the result is `u̇*` `[B, 2]`.
//!
//! Backward: [`dcbf_core::qp::backward`] gives `∂L/∂y`, `∂L/∂G`, `∂L/∂h`; these are chained
//! through [`BicycleItems::row_with_grad`] (`∂a/∂w`, `∂c/∂w` over
//! `w = (px, py, θ, v, δ, a, p1, p2, ϑp)`, columns `0..9` of the problem row), through the
//! bound rows' right-hand sides (`∂h/∂u_i = ∓k`) and through
//! [`dcbf_core::feasibility::Certificate::row_gradient`] (the certificate rows' second
//! derivatives, the minimiser's motion included). The obstacle, time and law columns are
//! constants: their gradient is zero. No maths is duplicated here: every derivative comes from
//! dcbf-core.
//!
//! Dtypes: computation is f64; f32 (or f64) tensors are accepted and each output/gradient
//! has the dtype of the tensor it belongs to. CPU only.
//!
//! Relaxed (infeasible) samples: [`dcbf_core::qp::backward`] differentiates the relaxation as
//! it is computed, the phase-1 slack included, so their gradients match central differences of
//! the op too.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};
use dcbf_core::config::CaseStudy;
use dcbf_core::feasibility::{BackupLaw, Certificate, FeasibilityConfig, Found, Gains};
use dcbf_core::filter::{append_dcbf_and_bound_rows, fall_back_keeping_barriers, FallbackRows};
use dcbf_core::hocbf::{BicycleItems, DcbfRow, DcbfRowGrad, HocbfParams, Item, RowSource};
use dcbf_core::qp::{
    backward, DenseQp, QpGrad, QpProblem, QpSolution, QpSolver, QpStatus, RowKind,
};
use dcbf_core::safety::Safety;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// Columns of the per-sample problem row.
pub mod col {
    /// Ego x position, m.
    pub const PX: usize = 0;
    /// Ego y position, m.
    pub const PY: usize = 1;
    /// Heading θ, rad.
    pub const THETA: usize = 2;
    /// Speed v, m/s.
    pub const V: usize = 3;
    /// Steering angle δ (control 0), rad.
    pub const DELTA: usize = 4;
    /// Acceleration a (control 1), m/s².
    pub const ACCEL: usize = 5;
    /// Class-K gain p1, 1/s.
    pub const P1: usize = 6;
    /// Class-K gain p2, 1/s.
    pub const P2: usize = 7;
    /// dCBF gain ϑp, 1/s.
    pub const THETA_P: usize = 8;
    /// Obstacle centre x at t = 0, m (constant: zero gradient).
    pub const OBS_X0: usize = 9;
    /// Obstacle centre y at t = 0, m (constant: zero gradient).
    pub const OBS_Y0: usize = 10;
    /// Obstacle speed along x, m/s (constant: zero gradient).
    pub const OBS_VX: usize = 11;
    /// Time t, s (constant: zero gradient).
    pub const T: usize = 12;
    /// The backup law: its index in the feasibility layer's library, or −1 for none (constant:
    /// zero gradient).
    pub const LAW: usize = 13;
    /// The backup law's target speed as resolved at the period's start, m/s (a cruising law's
    /// target is fixed when it is chosen, [`dcbf_core::feasibility::Speed::Near`]; constant:
    /// zero gradient).
    pub const LAW_SPEED: usize = 14;
}

/// Width of the problem row.
pub const PROBLEM_DIM: usize = 15;
/// Number of differentiated columns: `w = (px, py, θ, v, δ, a, p1, p2, ϑp)` = columns `0..9`,
/// in the order of [`DcbfRowGrad`].
pub const N_DIFF: usize = 9;
/// Number of controls (width of `y` and of the output).
pub const NU: usize = 2;

/// Packs one problem row from its parts (see [`col`]); `law` is the backup law's library index
/// and its target speed as resolved at the period's start.
pub fn pack_problem(
    x: [f64; 4],
    u: [f64; 2],
    p: [f64; 2],
    theta_p: f64,
    obstacle: [f64; 3],
    t: f64,
    law: Option<(usize, f64)>,
) -> [f64; PROBLEM_DIM] {
    [
        x[0],
        x[1],
        x[2],
        x[3],
        u[0],
        u[1],
        p[0],
        p[1],
        theta_p,
        obstacle[0],
        obstacle[1],
        obstacle[2],
        t,
        law.map_or(-1.0, |l| l.0 as f64),
        law.map_or(0.0, |l| l.1),
    ]
}

/// The QP of one sample, as built and solved by [`BarrierOp::solve_sample`].
#[derive(Clone, Debug, Default)]
pub struct SampleSolve {
    /// The dCBF rows, one per item.
    pub rows: Vec<DcbfRow>,
    /// The items.
    pub items: Vec<Item>,
    /// The backup law and each item's certificate minima (one feasibility row each).
    pub law: Option<BackupLaw>,
    /// Per item, the minima whose rows follow the bound rows.
    pub found: Vec<Vec<Found>>,
    /// `G`, row-major `[rows × 2]`: dCBF rows, then `+e_δ, −e_δ, +e_a, −e_a`, then the
    /// feasibility rows.
    pub g: Vec<f64>,
    /// `h`.
    pub h: Vec<f64>,
    /// The rows' kinds.
    pub kinds: Vec<RowKind>,
    /// The QP solution (`yhat` is `u̇*`).
    pub solution: QpSolution,
    /// Scratch for the fallback's solve.
    spare: QpSolution,
}

impl SampleSolve {
    /// Whether any dCBF row is active.
    pub fn dcbf_active(&self) -> bool {
        self.solution.active[..self.rows.len()].iter().any(|&a| a)
    }

    /// Whether any feasibility row is active.
    pub fn feasibility_active(&self) -> bool {
        self.solution.active[self.rows.len() + 2 * NU..]
            .iter()
            .any(|&a| a)
    }
}

/// The BarrierNet op for the case study; apply it with [`BarrierOp::apply`].
#[derive(Clone, Debug)]
pub struct BarrierOp {
    /// Case-study constants: wheelbase, disk radius and offset, control bounds and their gain.
    pub case: CaseStudy,
    /// The barrier mode and the feasibility layer.
    pub safety: Safety,
    /// What the forward passes solved (shared by clones of the op).
    pub counters: Arc<BarrierCounters>,
}

/// Counts over the samples the forward pass solved.
#[derive(Debug, Default)]
pub struct BarrierCounters {
    /// Samples solved.
    pub solved: AtomicUsize,
    /// Samples whose dCBF rows were active (the QP changed `y` through one).
    pub safety_active: AtomicUsize,
    /// Samples whose QP was infeasible and solved relaxed.
    pub relaxed: AtomicUsize,
    /// Samples whose feasibility rows were active.
    pub feasibility_active: AtomicUsize,
}

impl BarrierCounters {
    /// `(solved, safety_active, relaxed)`, and resets them (and the feasibility count) to zero.
    pub fn take(&self) -> (usize, usize, usize) {
        self.feasibility_active.swap(0, Ordering::Relaxed);
        (
            self.solved.swap(0, Ordering::Relaxed),
            self.safety_active.swap(0, Ordering::Relaxed),
            self.relaxed.swap(0, Ordering::Relaxed),
        )
    }
}

const WEIGHTS: [f64; NU] = [1.0; NU];

fn err(msg: impl std::fmt::Display) -> candle_core::Error {
    candle_core::Error::Msg(msg.to_string())
}

/// Copies a 2-D CPU tensor's elements (any layout) into a row-major f64 vector.
pub(crate) fn read_2d(s: &CpuStorage, l: &Layout, what: &str) -> Result<(usize, usize, Vec<f64>)> {
    let (rows, cols) = match l.dims() {
        [r, c] => (*r, *c),
        d => candle_core::bail!("{what}: expected a 2-D tensor, got shape {d:?}"),
    };
    let (st, off) = (l.stride(), l.start_offset());
    let idx = |r: usize, c: usize| off + r * st[0] + c * st[1];
    let mut out = Vec::with_capacity(rows * cols);
    match s {
        CpuStorage::F64(v) => {
            for r in 0..rows {
                for c in 0..cols {
                    out.push(v[idx(r, c)]);
                }
            }
        }
        CpuStorage::F32(v) => {
            for r in 0..rows {
                for c in 0..cols {
                    out.push(f64::from(v[idx(r, c)]));
                }
            }
        }
        other => candle_core::bail!(
            "{what}: dtype {:?} not supported (f32 or f64)",
            other.dtype()
        ),
    }
    Ok((rows, cols, out))
}

/// A tensor's values as a row-major f64 vector with its 2-D shape.
pub(crate) fn tensor_2d(t: &Tensor, what: &str) -> Result<(usize, usize, Vec<f64>)> {
    let (r, c) = t.dims2().map_err(|e| err(format!("{what}: {e}")))?;
    let v = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    Ok((r, c, v))
}

/// One sample's problem, unpacked.
struct Unpacked {
    source: BicycleItems,
    params: HocbfParams,
    /// Whether ϑp was raised to the feasibility layer's floor (then its gradient is zero).
    floored: bool,
    x: [f64; 4],
    u: [f64; 2],
    t: f64,
    law: Option<BackupLaw>,
}

impl BarrierOp {
    /// The op for `case` with the paper's disk and no feasibility layer (use
    /// `CaseStudy::default()` for the paper's numbers).
    pub fn new(case: CaseStudy) -> Self {
        Self::with_safety(
            case,
            Safety {
                feasibility: None,
                ..Safety::default()
            },
        )
    }

    /// The op for `case` with the barrier mode and feasibility layer of `safety`.
    pub fn with_safety(case: CaseStudy, safety: Safety) -> Self {
        Self {
            case,
            safety,
            counters: Arc::default(),
        }
    }

    /// `u̇*` `[B, 2]` for references `y` `[B, 2]` and problem rows `problem` `[B, PROBLEM_DIM]`,
    /// differentiable with respect to both (candle autograd).
    pub fn apply(&self, y: &Tensor, problem: &Tensor) -> Result<Tensor> {
        y.apply_op2(
            problem,
            BarrierUse {
                op: self.clone(),
                solves: Mutex::new(None),
            },
        )
    }

    fn feasibility(&self) -> Option<&FeasibilityConfig> {
        self.safety.feasibility.as_ref()
    }

    fn unpack(&self, problem: &[f64]) -> Result<Unpacked> {
        let obs = self.case.obstacle(
            problem[col::OBS_X0],
            problem[col::OBS_Y0],
            problem[col::OBS_VX],
        );
        let source = BicycleItems::new(&self.case, self.safety.barrier, &[obs]);
        let mut theta = problem[col::THETA_P];
        let mut floored = false;
        if let Some(f) = self.feasibility() {
            let floor = f.certificate.theta_floor;
            if theta < floor {
                theta = floor;
                floored = true;
            }
        }
        let params = HocbfParams::new(vec![problem[col::P1], problem[col::P2]], theta);
        let x = [
            problem[col::PX],
            problem[col::PY],
            problem[col::THETA],
            problem[col::V],
        ];
        let u = [problem[col::DELTA], problem[col::ACCEL]];
        let law = match (self.feasibility(), problem[col::LAW]) {
            (Some(f), l) if l >= 0.0 => {
                let spec = f.library.get(l as usize).ok_or_else(|| {
                    err(format!(
                        "barrier op: law {l} is not in the library ({} laws)",
                        f.library.len()
                    ))
                })?;
                let mut law = spec.resolve(&f.laws, &self.case.bounds(), x[3], u, &[obs]);
                // The target as the filter fixed it when the period began.
                law.v_target = problem[col::LAW_SPEED];
                Some(law)
            }
            _ => None,
        };
        Ok(Unpacked {
            source,
            params,
            floored,
            x,
            u,
            t: problem[col::T],
            law,
        })
    }

    fn certificate<'a>(
        &self,
        law: BackupLaw,
        items: &'a [Item],
        p: &HocbfParams,
    ) -> Certificate<'a> {
        let tuning = self
            .feasibility()
            .map(|f| f.certificate)
            .unwrap_or_default();
        Certificate {
            law,
            wheelbase: self.case.wheelbase,
            items,
            gains: Gains {
                p1: p.p[0],
                p2: p.p[1],
            },
            tuning,
        }
    }

    /// Builds and solves the QP of one sample (`y` of length 2, `problem` of length
    /// [`PROBLEM_DIM`]), reusing `qp`. This is what the forward pass runs per sample.
    pub fn solve_sample_with(
        &self,
        qp: &mut DenseQp,
        y: &[f64],
        problem: &[f64],
        out: &mut SampleSolve,
    ) -> Result<()> {
        if y.len() != NU || problem.len() != PROBLEM_DIM {
            candle_core::bail!(
                "barrier op: y has {} entries (need {NU}), problem has {} (need {PROBLEM_DIM})",
                y.len(),
                problem.len()
            );
        }
        let s = self.unpack(problem)?;
        let n = s.source.n_rows();
        out.g.clear();
        out.h.clear();
        out.kinds.clear();
        // The deployed filter's rows, assembled by the same code.
        append_dcbf_and_bound_rows(
            &s.source,
            &s.params,
            &self.case.bounds(),
            &s.x,
            &s.u,
            s.t,
            &mut out.rows,
            &mut out.g,
            &mut out.h,
            &mut out.kinds,
        )
        .map_err(|e| err(format!("barrier op: HOCBF chain: {e}")))?;
        out.items.clone_from(&s.source.items);
        out.law = s.law;
        out.found.clear();
        if let Some(law) = s.law {
            let cert = self.certificate(law, &out.items, &s.params);
            let r = cert.rollout(&s.x, &s.u);
            let mut found = vec![Vec::new(); out.items.len()];
            // Every minimum refined and polished: its row is then a differentiable function of
            // the problem, which the backward pass differentiates.
            cert.minima_refined(&r, &out.items, s.t, &mut found, f64::INFINITY);
            cert.polish(&s.x, &s.u, s.t, &out.items, &mut found);
            let mut xdot = [0.0; 4];
            dcbf_core::system::ControlSystem::h(&self.case.bicycle(), &s.x, &s.u, &mut xdot);
            let mut rows = Vec::new();
            cert.rows_items(&out.items, &s.x, &s.u, &xdot, s.t, &found, &mut rows);
            for (a, c) in rows {
                out.g.extend([-a[0], -a[1]]);
                out.h.push(c);
                out.kinds.push(RowKind::Safety);
            }
            out.found = found;
        }
        let p = QpProblem {
            weights: &WEIGHTS,
            y,
            g: &out.g,
            h: &out.h,
            kinds: &out.kinds,
        };
        qp.solve(&p, &mut out.solution)
            .map_err(|e| err(format!("barrier op: QP: {e}")))?;
        // The filter's fallback, so that the kinds say which rows the slack loosened (for the
        // backward pass) and training sees the deployed filter's answer.
        let certificate_rows = out.h.len() - n - 2 * NU;
        if certificate_rows > 0 && out.solution.status != QpStatus::Solved {
            let rows = FallbackRows {
                weights: &WEIGHTS,
                y,
                g: &out.g,
                h: &out.h,
                kinds: &mut out.kinds,
                barriers: n,
            };
            fall_back_keeping_barriers(qp, rows, &mut out.solution, &mut out.spare)
                .map_err(|e| err(format!("barrier op: QP: {e}")))?;
        }
        Ok(())
    }

    /// [`BarrierOp::solve_sample_with`] with a fresh solver.
    pub fn solve_sample(&self, y: &[f64], problem: &[f64]) -> Result<SampleSolve> {
        let mut out = SampleSolve::default();
        self.solve_sample_with(&mut DenseQp::new(), y, problem, &mut out)?;
        Ok(out)
    }

    /// Gradient of one sample: given `∂L/∂u̇*` (`grad_out`, length 2), returns `∂L/∂y` and
    /// `∂L/∂problem` (length [`PROBLEM_DIM`], zero in the constant columns).
    ///
    /// Solves the sample and evaluates the rows with their gradients, then chains
    /// `dcbf_core::qp::backward` through them (and, for a relaxed solve, through the
    /// relaxation slack).
    pub fn grad_sample(
        &self,
        y: &[f64],
        problem: &[f64],
        grad_out: &[f64],
    ) -> Result<([f64; NU], [f64; PROBLEM_DIM])> {
        let work = self.solve_sample(y, problem)?;
        let mut rg = DcbfRowGrad::default();
        let mut qg = QpGrad::new();
        self.grad_sample_with(&work, &mut rg, &mut qg, y, problem, grad_out)
    }

    /// [`BarrierOp::grad_sample`] from the sample's solve `work` (what the forward pass kept).
    fn grad_sample_with(
        &self,
        work: &SampleSolve,
        rg: &mut DcbfRowGrad,
        qg: &mut QpGrad,
        y: &[f64],
        problem: &[f64],
        grad_out: &[f64],
    ) -> Result<([f64; NU], [f64; PROBLEM_DIM])> {
        if grad_out.len() != NU {
            candle_core::bail!("barrier op: grad has {} entries, need {NU}", grad_out.len());
        }
        let s = self.unpack(problem)?;
        let p = QpProblem {
            weights: &WEIGHTS,
            y,
            g: &work.g,
            h: &work.h,
            kinds: &work.kinds,
        };
        backward(&p, &work.solution, grad_out, qg)
            .map_err(|e| err(format!("barrier op: QP backward: {e}")))?;
        let mut dy = [0.0; NU];
        dy.copy_from_slice(&qg.dy);
        let mut dp = [0.0; PROBLEM_DIM];
        // dCBF rows: G_k = −a_k, h_k = c_k.
        let n = work.rows.len();
        let mut row = DcbfRow::default();
        for k in 0..n {
            if qg.dh[k] == 0.0 && qg.dg[k * NU..(k + 1) * NU].iter().all(|&v| v == 0.0) {
                continue;
            }
            s.source
                .row_with_grad(k, &s.params, &s.x, &s.u, s.t, &mut row, rg)
                .map_err(|e| err(format!("barrier op: HOCBF chain: {e}")))?;
            debug_assert_eq!(rg.n_vars, N_DIFF);
            for j in 0..N_DIFF {
                if j == col::THETA_P && s.floored {
                    continue;
                }
                let mut v = qg.dh[k] * rg.dc[j];
                for m in 0..NU {
                    v -= qg.dg[k * NU + m] * rg.da[m * N_DIFF + j];
                }
                dp[j] += v;
            }
        }
        // Bound rows: their right-hand sides depend on u.
        self.case
            .bounds()
            .add_rhs_gradient(&qg.dh[n..n + 2 * NU], &mut dp[col::DELTA..col::DELTA + NU]);
        // Feasibility rows: G = −a_F, h = c_F, through the certificate's second derivatives.
        if let Some(law) = work.law {
            let cert = self.certificate(law, &work.items, &s.params);
            let mut xdot = [0.0; 4];
            dcbf_core::system::ControlSystem::h(&self.case.bicycle(), &s.x, &s.u, &mut xdot);
            let (st, ct) = (s.x[2].sin(), s.x[2].cos());
            let (v, td, l) = (s.x[3], s.u[0].tan(), self.case.wheelbase);
            let jac = [
                [0.0, 0.0, -v * st, ct, 0.0, 0.0],
                [0.0, 0.0, v * ct, st, 0.0, 0.0],
                [0.0, 0.0, 0.0, td / l, v * (1.0 + td * td) / l, 0.0],
                [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            ];
            let mut r = n + 2 * NU;
            for (item, fq) in work.items.iter().zip(&work.found) {
                for f in fq {
                    let dgr = &qg.dg[r * NU..(r + 1) * NU];
                    if qg.dh[r] != 0.0 || dgr.iter().any(|&v| v != 0.0) {
                        let rgf = cert.row_gradient(item, &s.x, &s.u, &xdot, &jac, s.t, f);
                        for j in 0..8 {
                            let mut v = qg.dh[r] * rgf.dc[j];
                            for m in 0..NU {
                                v -= dgr[m] * rgf.da[m][j];
                            }
                            dp[j] += v;
                        }
                    }
                    r += 1;
                }
            }
        }
        Ok((dy, dp))
    }
}

/// One application of the op (the node candle's graph holds): the forward pass keeps each
/// sample's solve for the backward pass, which would otherwise solve it again (the solver is
/// deterministic: the same solve either way).
struct BarrierUse {
    op: BarrierOp,
    solves: Mutex<Option<Vec<SampleSolve>>>,
}

impl CustomOp2 for BarrierUse {
    fn name(&self) -> &'static str {
        "dcbf-barrier"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, ny, y) = read_2d(s1, l1, "barrier op y")?;
        let (b2, np, prob) = read_2d(s2, l2, "barrier op problem")?;
        if ny != NU || np != PROBLEM_DIM || b != b2 {
            candle_core::bail!(
                "barrier op: y is [{b}, {ny}] (need [B, {NU}]), problem is [{b2}, {np}] \
                 (need [B, {PROBLEM_DIM}])"
            );
        }
        let mut qp = DenseQp::new();
        let mut work = SampleSolve::default();
        let mut out = Vec::with_capacity(b * NU);
        let mut solves = Vec::with_capacity(b);
        for i in 0..b {
            self.op
                .solve_sample_with(
                    &mut qp,
                    &y[i * NU..(i + 1) * NU],
                    &prob[i * PROBLEM_DIM..(i + 1) * PROBLEM_DIM],
                    &mut work,
                )
                .map_err(|e| err(format!("sample {i}: {e}")))?;
            out.extend_from_slice(&work.solution.yhat);
            solves.push(work.clone());
            let c = &self.op.counters;
            c.solved.fetch_add(1, Ordering::Relaxed);
            if work.dcbf_active() {
                c.safety_active.fetch_add(1, Ordering::Relaxed);
            }
            if work.feasibility_active() {
                c.feasibility_active.fetch_add(1, Ordering::Relaxed);
            }
            if work.solution.status != QpStatus::Solved {
                c.relaxed.fetch_add(1, Ordering::Relaxed);
            }
        }
        *self
            .solves
            .lock()
            .map_err(|_| err("barrier op: a forward pass panicked"))? = Some(solves);
        let storage = match s1 {
            CpuStorage::F32(_) => CpuStorage::F32(out.iter().map(|&v| v as f32).collect()),
            _ => CpuStorage::F64(out),
        };
        Ok((storage, Shape::from((b, NU))))
    }

    fn bwd(
        &self,
        y: &Tensor,
        problem: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, _, yv) = tensor_2d(y, "barrier op y")?;
        let (_, _, pv) = tensor_2d(problem, "barrier op problem")?;
        let (_, _, gv) = tensor_2d(grad_res, "barrier op gradient")?;
        let solves = self
            .solves
            .lock()
            .map_err(|_| err("barrier op: a forward pass panicked"))?
            .take()
            .ok_or_else(|| err("barrier op: this application's backward already ran"))?;
        if solves.len() != b {
            candle_core::bail!("barrier op: {} solves kept for {b} samples", solves.len());
        }
        let mut rg = DcbfRowGrad::default();
        let mut qg = QpGrad::new();
        let mut dy = Vec::with_capacity(b * NU);
        let mut dp = Vec::with_capacity(b * PROBLEM_DIM);
        for (i, work) in solves.iter().enumerate() {
            let (gy, gp) = self
                .op
                .grad_sample_with(
                    work,
                    &mut rg,
                    &mut qg,
                    &yv[i * NU..(i + 1) * NU],
                    &pv[i * PROBLEM_DIM..(i + 1) * PROBLEM_DIM],
                    &gv[i * NU..(i + 1) * NU],
                )
                .map_err(|e| err(format!("sample {i}: {e}")))?;
            dy.extend_from_slice(&gy);
            dp.extend_from_slice(&gp);
        }
        let dy = Tensor::from_vec(dy, (b, NU), y.device())?.to_dtype(y.dtype())?;
        let dp =
            Tensor::from_vec(dp, (b, PROBLEM_DIM), problem.device())?.to_dtype(problem.dtype())?;
        Ok((Some(dy), Some(dp)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use dcbf_core::filter::DcbfFilter;
    use dcbf_core::safety::Safety;

    /// splitmix64, for seeded test data.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64
        }

        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next()
        }
    }

    /// A random state behind a preceding vehicle, with gains and a reference `y`.
    fn random_sample(rng: &mut Rng) -> ([f64; 2], [f64; PROBLEM_DIM]) {
        let x0 = rng.range(15.0, 40.0);
        let y0 = rng.range(-1.0, 1.0);
        let p = pack_problem(
            [
                rng.range(0.0, 8.0),
                rng.range(-1.0, 3.0),
                rng.range(-0.2, 0.2),
                rng.range(12.0, 28.0),
            ],
            [rng.range(-0.4, 0.4), rng.range(-3.0, 3.0)],
            [rng.range(1.0, 3.0), rng.range(1.0, 3.0)],
            rng.range(0.5, 3.0),
            [x0, y0, rng.range(6.0, 12.0)],
            rng.range(0.0, 0.5),
            None,
        );
        let y = [rng.range(-0.8, 0.8), rng.range(-4.0, 4.0)];
        (y, p)
    }

    /// Moves `y` so that the dCBF row is violated by `margin` (pushes into the obstacle).
    fn push_into_obstacle(op: &BarrierOp, y: [f64; 2], p: &[f64], margin: f64) -> [f64; 2] {
        let s = op.solve_sample(&y, p).unwrap();
        let a = &s.rows[0].a;
        let n2 = a[0] * a[0] + a[1] * a[1];
        let viol = (a[0] * y[0] + a[1] * y[1] + s.rows[0].c + margin) / n2;
        [y[0] - viol * a[0], y[1] - viol * a[1]]
    }

    /// Solved as posed, every row either clearly active or clearly inactive (normalised
    /// distance / multiplier above `tol`), so a small perturbation keeps the active set.
    fn non_degenerate(s: &SampleSolve, tol: f64) -> bool {
        if s.solution.status != QpStatus::Solved {
            return false;
        }
        (0..s.h.len()).all(|i| {
            let gi = &s.g[i * NU..(i + 1) * NU];
            let norm = (gi[0] * gi[0] + gi[1] * gi[1]).sqrt();
            let slack = (s.h[i] - gi[0] * s.solution.yhat[0] - gi[1] * s.solution.yhat[1]) / norm;
            let mult = s.solution.lambda[i] * norm;
            (slack > tol && s.solution.lambda[i] == 0.0) || (mult > tol && slack.abs() < 1e-9)
        })
    }

    fn batch(rows: &[[f64; 2]], probs: &[[f64; PROBLEM_DIM]]) -> (Tensor, Tensor) {
        let dev = Device::Cpu;
        let y: Vec<f64> = rows.iter().flatten().copied().collect();
        let p: Vec<f64> = probs.iter().flatten().copied().collect();
        (
            Tensor::from_vec(y, (rows.len(), NU), &dev).unwrap(),
            Tensor::from_vec(p, (probs.len(), PROBLEM_DIM), &dev).unwrap(),
        )
    }

    /// Samples of each kind: (dCBF row active, inactive), all non-degenerate.
    fn gradcheck_samples(
        op: &BarrierOp,
        n_each: usize,
    ) -> Vec<([f64; 2], [f64; PROBLEM_DIM], bool)> {
        let mut rng = Rng(2024);
        let (mut active, mut inactive) = (Vec::new(), Vec::new());
        for _ in 0..100_000 {
            if active.len() >= n_each && inactive.len() >= n_each {
                break;
            }
            let (y, p) = random_sample(&mut rng);
            let push = rng.next() < 0.5;
            let y = if push {
                let margin = rng.range(0.5, 50.0);
                push_into_obstacle(op, y, &p, margin)
            } else {
                y
            };
            let s = op.solve_sample(&y, &p).unwrap();
            if !non_degenerate(&s, 1e-3) {
                continue;
            }
            let is_active = s.dcbf_active();
            let bucket = if is_active {
                &mut active
            } else {
                &mut inactive
            };
            if bucket.len() < n_each {
                bucket.push((y, p, is_active));
            }
        }
        assert_eq!(active.len(), n_each, "not enough active samples");
        assert_eq!(inactive.len(), n_each, "not enough inactive samples");
        active.into_iter().chain(inactive).collect()
    }

    #[test]
    fn forward_equals_dcbf_filter() {
        let cs = CaseStudy::default();
        let op = BarrierOp::new(cs.clone());
        let mut rng = Rng(7);
        let mut ys = Vec::new();
        let mut ps = Vec::new();
        for i in 0..200 {
            let (y, p) = random_sample(&mut rng);
            let y = if i % 2 == 0 {
                push_into_obstacle(&op, y, &p, 10.0)
            } else {
                y
            };
            ys.push(y);
            ps.push(p);
        }
        let (yt, pt) = batch(&ys, &ps);
        let out = op.apply(&yt, &pt).unwrap().to_vec2::<f64>().unwrap();
        let (mut n_active, mut n_relaxed, mut worst) = (0, 0, 0.0_f64);
        for (i, (y, p)) in ys.iter().zip(&ps).enumerate() {
            let obs = cs.obstacle(p[col::OBS_X0], p[col::OBS_Y0], p[col::OBS_VX]);
            let rows = dcbf_core::hocbf::BicycleDisk::new(cs.bicycle(), vec![cs.disk(obs)]);
            let params = HocbfParams::new(vec![p[col::P1], p[col::P2]], p[col::THETA_P]);
            let mut filter = DcbfFilter::new(rows, cs.bounds(), params);
            filter.filter(&p[0..4], &p[4..6], p[col::T], y).unwrap();
            let want = &filter.solution.yhat;
            for k in 0..NU {
                worst = worst.max((out[i][k] - want[k]).abs());
            }
            n_active += usize::from(filter.solution.lambda[0] > 0.0);
            n_relaxed += usize::from(matches!(filter.solution.status, QpStatus::Relaxed { .. }));
        }
        eprintln!("forward vs DcbfFilter: {n_active}/200 dCBF-active, {n_relaxed} relaxed, max |diff| {worst:e}");
        assert!(n_active >= 50, "only {n_active} active samples");
        assert_eq!(worst, 0.0, "forward differs from DcbfFilter");
    }

    #[test]
    fn f32_inputs_give_f32_outputs() {
        let op = BarrierOp::new(CaseStudy::default());
        let mut rng = Rng(3);
        let (y, p) = random_sample(&mut rng);
        let (yt, pt) = batch(&[y], &[p]);
        let out64 = op.apply(&yt, &pt).unwrap().to_vec2::<f64>().unwrap();
        let y32 = yt.to_dtype(DType::F32).unwrap();
        let p32 = pt.to_dtype(DType::F32).unwrap();
        let out32 = op.apply(&y32, &p32).unwrap();
        assert_eq!(out32.dtype(), DType::F32);
        let out32 = out32
            .to_dtype(DType::F64)
            .unwrap()
            .to_vec2::<f64>()
            .unwrap();
        for k in 0..NU {
            assert!((out32[0][k] - out64[0][k]).abs() < 1e-3 * (1.0 + out64[0][k].abs()));
        }
    }

    /// `Σ_b Σ_k w[b,k] u̇*[b,k]` per sample, for given inputs.
    fn losses(op: &BarrierOp, y: &Tensor, p: &Tensor, w: &Tensor) -> Vec<f64> {
        let out = op.apply(y, p).unwrap();
        (out * w).unwrap().sum(1).unwrap().to_vec1::<f64>().unwrap()
    }

    /// A relaxed solve with certificate rows falls back as the filter does: the dCBF and bound
    /// rows hard, only the certificate's loosened, whenever the dCBF and bound rows are feasible
    /// on their own; the solution then satisfies every dCBF row exactly.
    #[test]
    fn relaxed_solves_keep_the_dcbf_rows_hard_like_the_filter() {
        use dcbf_core::feasibility::Feasibility;
        let cs = CaseStudy::default();
        let op = BarrierOp::with_safety(cs.clone(), Safety::default());
        let cfg = op.safety.feasibility.clone().unwrap();
        let mut rng = Rng(5);
        let (mut fell_back, mut common) = (0, 0);
        for _ in 0..4000 {
            let (y, mut p) = random_sample(&mut rng);
            p[col::THETA_P] = rng.range(2.0, 4.0);
            let obs = cs.obstacle(p[col::OBS_X0], p[col::OBS_Y0], p[col::OBS_VX]);
            let f = Feasibility::new(
                cfg.clone(),
                op.safety.barrier.items(&cs, &[obs]),
                cs.wheelbase,
                cs.bounds(),
            );
            let x = [p[0], p[1], p[2], p[3]];
            let gains = dcbf_core::feasibility::Gains {
                p1: p[col::P1],
                p2: p[col::P2],
            };
            let v = f.certify(&x, &[p[4], p[5]], p[col::T], gains);
            p[col::LAW] = v.best as f64;
            p[col::LAW_SPEED] = v.law.map_or(0.0, |l| l.v_target);
            // A reference far past every row, so that the certificate's rows conflict.
            let y = [y[0] * 20.0, y[1] * 20.0];
            let s = op.solve_sample(&y, &p).unwrap();
            if s.solution.status == QpStatus::Solved || s.h.len() == s.rows.len() + 2 * NU {
                continue;
            }
            let n = s.rows.len();
            if s.kinds[..n].iter().all(|&k| k == RowKind::Hard) {
                fell_back += 1;
                for i in 0..n {
                    let gy: f64 = (0..NU).map(|j| s.g[i * NU + j] * s.solution.yhat[j]).sum();
                    assert!(
                        gy <= s.h[i] + 1e-9 * (1.0 + s.h[i].abs()),
                        "dCBF row {i} broken by the fallback"
                    );
                }
            } else {
                common += 1;
            }
        }
        eprintln!(
            "relaxed with certificate rows: {fell_back} fell back, {common} kept the common slack"
        );
        assert!(
            fell_back >= 5,
            "only {fell_back} samples fell back: the test must exercise it"
        );
    }

    /// The gradient through a relaxed solve at a degenerate optimum of the slack's LP. The
    /// sample is one of the sequence check's stage evaluations
    /// (`dcbf_sequence_gradient_with_footprint_and_feasibility_rows`): the footprint's corners
    /// 19 m behind the vehicle, closing at 6.6 m/s, with a law that does not certify the state,
    /// so the QP relaxes (slack 49.6). The slack is set by a corner's dCBF row and a bound row;
    /// the LP's third tight row has a zero multiplier and completes a vertex that violates
    /// another row. `qp::backward` used to reject that vertex and hold the slack constant
    /// (autograd −26.8 for `p1` against central differences' −1.0); an optimal dual does not
    /// need a feasible vertex.
    #[test]
    fn relaxed_certificate_sample_gradient_matches_central_differences() {
        use dcbf_core::hocbf::BarrierMode;
        let op = BarrierOp::with_safety(
            CaseStudy::default(),
            Safety {
                barrier: BarrierMode::Footprint,
                ..Safety::default()
            },
        );
        let y = [-4.274832623212136e-1, -3.9148291648729394e0];
        let p: [f64; PROBLEM_DIM] = [
            2.035497973561287e1,
            -3.4268510341644287e-1,
            -4.476809501647951e-3,
            1.7574322640895844e1,
            1.8538491027980122e-2,
            3.008717068701062e-1,
            2.0,
            2.0,
            2.704324393695466e0,
            3.9539530110359195e1,
            0.0,
            1.0974930047988892e1,
            0.0,
            0.0,
            0.0,
        ];
        let s = op.solve_sample(&y, &p).unwrap();
        assert!(matches!(s.solution.status, QpStatus::Relaxed { .. }));
        let mut worst = (0.0, String::new());
        for w in [[1.0, 0.0], [0.0, 1.0]] {
            let (gy, gp) = op.grad_sample(&y, &p, &w).unwrap();
            let f = |yy: [f64; 2], pp: [f64; PROBLEM_DIM]| {
                let s = op.solve_sample(&yy, &pp).unwrap();
                s.solution.yhat[0] * w[0] + s.solution.yhat[1] * w[1]
            };
            let scale = gy
                .iter()
                .chain(&gp[..N_DIFF])
                .fold(1e-9_f64, |m, v| m.max(v.abs()));
            for c in 0..NU + N_DIFF {
                let (g, fd) = if c < NU {
                    let h = 1e-6 * y[c].abs().max(1.0);
                    let (mut a, mut b) = (y, y);
                    a[c] += h;
                    b[c] -= h;
                    (gy[c], (f(a, p) - f(b, p)) / (2.0 * h))
                } else {
                    let j = c - NU;
                    let h = 1e-6 * p[j].abs().max(1.0);
                    let (mut a, mut b) = (p, p);
                    a[j] += h;
                    b[j] -= h;
                    (gp[j], (f(y, a) - f(y, b)) / (2.0 * h))
                };
                let rel = (g - fd).abs() / scale;
                if rel > worst.0 {
                    worst = (
                        rel,
                        format!("w {w:?} column {c}: autograd {g:e}, central {fd:e}"),
                    );
                }
            }
        }
        assert!(worst.0 < 1e-5, "{}", worst.1);
    }

    #[test]
    fn gradient_matches_central_differences() {
        let op = BarrierOp::new(CaseStudy::default());
        let samples = gradcheck_samples(&op, 40);
        check_gradients(&op, &samples, 1e-5, true);
    }

    /// Autograd against central differences of the op, column by column, for `samples`
    /// (`(y, problem, active)`); `theta_rule`: ϑp has a gradient exactly when a dCBF row is
    /// active.
    fn check_gradients(
        op: &BarrierOp,
        samples: &[([f64; 2], [f64; PROBLEM_DIM], bool)],
        tol: f64,
        theta_rule: bool,
    ) {
        let b = samples.len();
        let ys: Vec<[f64; 2]> = samples.iter().map(|s| s.0).collect();
        let ps: Vec<[f64; PROBLEM_DIM]> = samples.iter().map(|s| s.1).collect();
        let (yt, pt) = batch(&ys, &ps);
        let mut rng = Rng(99);
        let wv: Vec<f64> = (0..b * NU).map(|_| rng.range(-1.0, 1.0)).collect();
        let w = Tensor::from_vec(wv, (b, NU), &Device::Cpu).unwrap();

        // Analytic gradients through candle's autograd.
        let yv = Var::from_tensor(&yt).unwrap();
        let pv = Var::from_tensor(&pt).unwrap();
        let out = op.apply(yv.as_tensor(), pv.as_tensor()).unwrap();
        let loss = (out * &w).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let gy = grads.get(yv.as_tensor()).unwrap().to_vec2::<f64>().unwrap();
        let gp = grads.get(pv.as_tensor()).unwrap().to_vec2::<f64>().unwrap();

        // Central differences, one column at a time over the whole batch.
        let fd_col = |base: &Tensor, c: usize, is_y: bool| -> Vec<f64> {
            let v = base.to_vec2::<f64>().unwrap();
            let hs: Vec<f64> = v.iter().map(|r| 1e-6 * r[c].abs().max(1.0)).collect();
            let shifted = |sign: f64| -> Tensor {
                let m: Vec<f64> = v
                    .iter()
                    .zip(&hs)
                    .flat_map(|(r, h)| {
                        let mut r = r.clone();
                        r[c] += sign * h;
                        r
                    })
                    .collect();
                Tensor::from_vec(m, base.dims(), &Device::Cpu).unwrap()
            };
            let (plus, minus) = if is_y {
                (
                    losses(op, &shifted(1.0), &pt, &w),
                    losses(op, &shifted(-1.0), &pt, &w),
                )
            } else {
                (
                    losses(op, &yt, &shifted(1.0), &w),
                    losses(op, &yt, &shifted(-1.0), &w),
                )
            };
            (0..b)
                .map(|i| (plus[i] - minus[i]) / (2.0 * hs[i]))
                .collect()
        };
        let mut worst = 0.0_f64;
        let mut worst_at = String::new();
        // Pure relative error over the components that are not at FD noise level.
        let mut worst_pure = 0.0_f64;
        let mut check = |name: &str, i: usize, g: f64, fd: f64, scale: f64| {
            // Components below 1e-4 of the sample's largest gradient are judged against that
            // floor: there the central difference's rounding (|loss| ≈ 1–100 over relative
            // steps of 1e-6, ~1e-9–1e-8) is the error, not the derivative.
            let rel = (g - fd).abs() / g.abs().max(fd.abs()).max(1e-4 * scale).max(1e-12);
            if g.abs().max(fd.abs()) > 1e-6 * scale {
                worst_pure = worst_pure.max((g - fd).abs() / g.abs().max(fd.abs()));
            }
            if rel > worst {
                worst = rel;
                worst_at = format!(
                    "sample {i} ({}) {name}: autograd {g:e}, fd {fd:e}",
                    if samples[i].2 { "active" } else { "inactive" }
                );
            }
        };
        let fy: Vec<Vec<f64>> = (0..NU).map(|c| fd_col(&yt, c, true)).collect();
        let fp: Vec<Vec<f64>> = (0..N_DIFF).map(|c| fd_col(&pt, c, false)).collect();
        for i in 0..b {
            let scale = gy[i]
                .iter()
                .chain(&gp[i][..N_DIFF])
                .fold(0.0_f64, |m, v| m.max(v.abs()));
            for c in 0..NU {
                check(&format!("y[{c}]"), i, gy[i][c], fy[c][i], scale);
            }
            for c in 0..N_DIFF {
                check(&format!("problem[{c}]"), i, gp[i][c], fp[c][i], scale);
            }
            for c in N_DIFF..PROBLEM_DIM {
                assert_eq!(gp[i][c], 0.0, "constant column {c} has a gradient");
            }
            if theta_rule {
                if samples[i].2 {
                    // The gains only matter through an active dCBF row.
                    assert!(gp[i][col::THETA_P] != 0.0);
                } else {
                    assert_eq!(gp[i][col::THETA_P], 0.0);
                }
            }
        }
        eprintln!(
            "gradient check over {b} samples: max relative error {worst:e} at {worst_at}; \
                   max pure relative error (|g| > 1e-6·scale) {worst_pure:e}"
        );
        assert!(worst < tol, "max relative error {worst:e} at {worst_at}");
    }

    /// The footprint's corner rows: gradients through them against central differences.
    #[test]
    fn footprint_gradient_matches_central_differences() {
        use dcbf_core::hocbf::BarrierMode;
        let op = BarrierOp::with_safety(
            CaseStudy::default(),
            Safety {
                barrier: BarrierMode::Footprint,
                feasibility: None,
            },
        );
        let samples = gradcheck_samples(&op, 20);
        check_gradients(&op, &samples, 1e-5, true);
    }

    /// The feasibility rows (disk and footprint): samples whose QP has a certificate row
    /// active, pushed there by the reference; gradients through the certificate's second
    /// derivatives against central differences of the op.
    #[test]
    fn feasibility_gradient_matches_central_differences() {
        use dcbf_core::feasibility::{Feasibility, Gains};
        use dcbf_core::hocbf::BarrierMode;
        for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
            let cs = CaseStudy::default();
            let op = BarrierOp::with_safety(
                cs.clone(),
                Safety {
                    barrier: mode,
                    ..Safety::default()
                },
            );
            let cfg = op.safety.feasibility.clone().unwrap();
            let mut rng = Rng(31);
            let mut samples = Vec::new();
            for _ in 0..20_000 {
                if samples.len() == 12 {
                    break;
                }
                let (y, mut p) = random_sample(&mut rng);
                p[col::THETA_P] = rng.range(2.0, 4.0);
                let obs = cs.obstacle(p[col::OBS_X0], p[col::OBS_Y0], p[col::OBS_VX]);
                let f = Feasibility::new(
                    cfg.clone(),
                    mode.items(&cs, &[obs]),
                    cs.wheelbase,
                    cs.bounds(),
                );
                let x = [p[0], p[1], p[2], p[3]];
                let v = f.certify(
                    &x,
                    &[p[4], p[5]],
                    p[col::T],
                    Gains {
                        p1: p[col::P1],
                        p2: p[col::P2],
                    },
                );
                if !(v.score > 0.0 && v.score < 0.3) {
                    continue;
                }
                p[col::LAW] = v.best as f64;
                p[col::LAW_SPEED] = v.law.map_or(0.0, |l| l.v_target);
                // Push y against the first feasibility row.
                let s = op.solve_sample(&y, &p).unwrap();
                let first = s.rows.len() + 2 * NU;
                if s.h.len() <= first {
                    continue;
                }
                let ga = &s.g[first * NU..(first + 1) * NU];
                let n2 = ga[0] * ga[0] + ga[1] * ga[1];
                if n2 == 0.0 {
                    continue;
                }
                // G·ŷ = h + margin: past the row.
                let gy = ga[0] * y[0] + ga[1] * y[1];
                let over = (s.h[first] + rng.range(0.5, 5.0) - gy) / n2;
                let y = [y[0] + over * ga[0], y[1] + over * ga[1]];
                let s = op.solve_sample(&y, &p).unwrap();
                if !s.feasibility_active() || !non_degenerate(&s, 1e-3) {
                    continue;
                }
                samples.push((y, p, s.dcbf_active()));
            }
            assert!(
                samples.len() >= 6,
                "{mode:?}: only {} samples",
                samples.len()
            );
            check_gradients(&op, &samples, 1e-5, false);
        }
    }

    #[test]
    fn relaxed_samples_have_finite_gradients_matching_differences() {
        let op = BarrierOp::new(CaseStudy::default());
        // Right behind a slow obstacle, fast: the dCBF row cannot be met within the bounds.
        let mut rng = Rng(5);
        let mut found = Vec::new();
        for _ in 0..100_000 {
            if found.len() == 10 {
                break;
            }
            let x0 = rng.range(10.0, 20.0);
            let p = pack_problem(
                [
                    0.0,
                    rng.range(-1.0, 1.0),
                    rng.range(-0.3, 0.3),
                    rng.range(25.0, 40.0),
                ],
                [rng.range(-0.45, 0.45), rng.range(-3.8, 3.8)],
                [rng.range(1.0, 3.0), rng.range(1.0, 3.0)],
                rng.range(0.5, 3.0),
                [x0, 0.0, rng.range(0.0, 4.0)],
                0.0,
                None,
            );
            let y = [rng.range(-1.0, 1.0), rng.range(-4.0, 4.0)];
            let s = op.solve_sample(&y, &p).unwrap();
            if let QpStatus::Relaxed { slack } = s.solution.status {
                // Non-degenerate: a clear slack and a unique box corner in phase 1.
                if slack > 1e-3 && s.g[0].abs() > 1e-3 && s.g[1].abs() > 1e-3 {
                    found.push((y, p));
                }
            }
        }
        assert_eq!(found.len(), 10, "not enough relaxed samples");
        let ys: Vec<[f64; 2]> = found.iter().map(|s| s.0).collect();
        let ps: Vec<[f64; PROBLEM_DIM]> = found.iter().map(|s| s.1).collect();
        let (yt, pt) = batch(&ys, &ps);
        let yv = Var::from_tensor(&yt).unwrap();
        let pv = Var::from_tensor(&pt).unwrap();
        let out = op.apply(yv.as_tensor(), pv.as_tensor()).unwrap();
        let wts = [0.7, -1.3];
        let w = Tensor::from_vec(wts.repeat(found.len()), (found.len(), NU), &Device::Cpu).unwrap();
        let loss = (out * &w).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let gy = grads.get(yv.as_tensor()).unwrap().to_vec2::<f64>().unwrap();
        let gp = grads.get(pv.as_tensor()).unwrap().to_vec2::<f64>().unwrap();
        let loss_at = |yy: &[f64], pp: &[f64]| {
            let s = op.solve_sample(yy, pp).unwrap();
            wts[0] * s.solution.yhat[0] + wts[1] * s.solution.yhat[1]
        };
        let mut worst = 0.0_f64;
        for (i, (y, p)) in found.iter().enumerate() {
            assert!(gy[i].iter().chain(&gp[i]).all(|v| v.is_finite()));
            // A larger step than in the unrelaxed check: s* comes from a bisection (relative
            // tolerance 1e-13), whose staircase is FD noise of order 1e-13·s*·(∂L/∂s)/h.
            let mut fd = Vec::new();
            for j in 0..NU + N_DIFF {
                let (mut yp, mut ym, mut pp, mut pm) = (*y, *y, *p, *p);
                let h = if j < NU {
                    let h = 1e-4 * y[j].abs().max(1.0);
                    yp[j] += h;
                    ym[j] -= h;
                    h
                } else {
                    let h = 1e-4 * p[j - NU].abs().max(1.0);
                    pp[j - NU] += h;
                    pm[j - NU] -= h;
                    h
                };
                fd.push((loss_at(&yp, &pp) - loss_at(&ym, &pm)) / (2.0 * h));
            }
            let g: Vec<f64> = gy[i].iter().chain(&gp[i][..N_DIFF]).copied().collect();
            let scale = g.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            for j in 0..g.len() {
                worst = worst.max((g[j] - fd[j]).abs() / scale);
            }
        }
        eprintln!(
            "relaxed samples: max |autograd − fd| / max|grad| over {} samples: {worst:e}",
            found.len()
        );
        assert!(
            worst < 1e-6,
            "relaxed gradient off by {worst:e} of its scale"
        );
    }

    /// PolicyNet → (y, ϑp) → BarrierOp → loss: gradients reach the network's weights,
    /// including the ϑp head through the problem tensor's ϑp column.
    #[test]
    fn end_to_end_gradient_reaches_policy_weights() {
        use crate::model::policy_net::seeded_policy;
        use dcbf_core::policy::{Activation, Kind, ModelConfig, ThetaP};
        let op = BarrierOp::new(CaseStudy::default());
        let mut config = ModelConfig::default_shape(Kind::Dcbf);
        config.layers = vec![6, 16, 8, 2];
        config.activation = Activation::Tanh;
        config.input_mean = vec![0.5; 6];
        config.input_std = vec![2.0; 6];
        config.output_scale = Some(vec![0.5, 3.0]);
        config.theta_p = ThetaP::Head { min: 0.5 };
        let (varmap, net) = seeded_policy(&config, DType::F64, 11).unwrap();
        // Candidate problems (pushed towards the obstacle so that many are active).
        let mut rng = Rng(77);
        let mut probs = Vec::new();
        while probs.len() < 400 {
            let (_, p) = random_sample(&mut rng);
            probs.push(p);
        }
        let inputs = |probs: &[[f64; PROBLEM_DIM]]| -> Tensor {
            let v: Vec<f64> = probs.iter().flat_map(|p| p[..6].to_vec()).collect();
            Tensor::from_vec(v, (probs.len(), 6), &Device::Cpu).unwrap()
        };
        // Keep the problems whose QP is non-degenerate at the network's (y, ϑp).
        let (y0, th0) = net.forward(&inputs(&probs)).unwrap();
        let (y0, th0) = (
            y0.to_vec2::<f64>().unwrap(),
            th0.unwrap().to_vec2::<f64>().unwrap(),
        );
        let mut kept = Vec::new();
        let mut n_active = 0;
        for (i, p) in probs.iter().enumerate() {
            let mut p = *p;
            p[col::THETA_P] = th0[i][0];
            let s = op.solve_sample(&y0[i], &p).unwrap();
            if non_degenerate(&s, 1e-3) {
                n_active += usize::from(s.solution.lambda[0] > 0.0);
                kept.push(probs[i]);
            }
        }
        assert!(
            n_active >= 5 && kept.len() >= 40,
            "{n_active} active of {}",
            kept.len()
        );
        let x = inputs(&kept);
        let b = kept.len();
        let base: Vec<f64> = kept.iter().flatten().copied().collect();
        let base = Tensor::from_vec(base, (b, PROBLEM_DIM), &Device::Cpu).unwrap();
        let loss_fn = || -> Tensor {
            let (y, theta) = net.forward(&x).unwrap();
            let theta = theta.unwrap();
            let problem = Tensor::cat(
                &[
                    base.narrow(1, 0, col::THETA_P).unwrap(),
                    theta,
                    base.narrow(1, col::THETA_P + 1, PROBLEM_DIM - col::THETA_P - 1)
                        .unwrap(),
                ],
                1,
            )
            .unwrap();
            let u = op.apply(&y, &problem).unwrap();
            let w = Tensor::from_vec(vec![1.0, -0.5], (1, NU), &Device::Cpu).unwrap();
            u.broadcast_mul(&w).unwrap().sum_all().unwrap()
        };
        let grads = loss_fn().backward().unwrap();
        let mut worst = 0.0_f64;
        for name in ["theta_head.bias", "l2.bias", "l0.weight"] {
            let var = varmap.data().lock().unwrap().get(name).unwrap().clone();
            let g = grads.get(var.as_tensor()).unwrap();
            let g = g.flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let orig = var
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f64>()
                .unwrap();
            let shape = var.as_tensor().dims().to_vec();
            let gmax = g.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            assert!(gmax > 0.0, "no gradient reached {name}");
            for k in 0..orig.len().min(4) {
                let h = 1e-6;
                let eval = |sign: f64| -> f64 {
                    let mut v = orig.clone();
                    v[k] += sign * h;
                    var.set(&Tensor::from_vec(v, shape.clone(), &Device::Cpu).unwrap())
                        .unwrap();
                    loss_fn().to_scalar::<f64>().unwrap()
                };
                let fd = (eval(1.0) - eval(-1.0)) / (2.0 * h);
                var.set(&Tensor::from_vec(orig.clone(), shape.clone(), &Device::Cpu).unwrap())
                    .unwrap();
                let rel = (g[k] - fd).abs() / g[k].abs().max(fd.abs()).max(1e-6 * gmax);
                worst = worst.max(rel);
            }
        }
        eprintln!("end to end ({b} samples, {n_active} dCBF-active): max relative error {worst:e}");
        assert!(worst < 1e-5, "end-to-end gradient off by {worst:e}");
    }
}
