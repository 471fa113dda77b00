//! The HOCBF chain for any system and barrier, by Taylor-mode differentiation along the flow.

use super::error::{check_vec, HocbfError};
use super::params::HocbfParams;
use super::row::{DcbfRow, DcbfRowGrad, RowSource};
use crate::barrier::Barrier;
use crate::real::Real;
use crate::system::ControlSystem;
use crate::taylor::Taylor;
use num_dual::{Dual2DVec64, DualDVec64};

/// The HOCBF chain of a system with one row per barrier, computed without hand-written
/// derivatives.
///
/// With `u` held constant, `ψi = Π_{j≤i} (d/dτ + p_j) b` along the flow of `ẋ = h(x, u)`, so the
/// whole chain follows from the time derivatives `b, ḃ, …, b^(m+1)` along that flow. Those come
/// from one evaluation of `h` and `b` on Taylor polynomials; their coefficients are dual numbers
/// in `u` (for `a = ∂ψm/∂u`) or second-order dual numbers in `(x, u)` (for the row's gradients).
///
/// The relative degree `m` is the number of class-K gains in the [`HocbfParams`] a row is asked
/// for; find it with [`relative_degree`]. A row asked for with `m` above the barrier's degree is
/// an error ([`HocbfError::RelativeDegree`]); with `m` below it the row's `a` is zero (`u` does
/// not reach `ψm`), so always check the degree first.
///
/// ```
/// use dcbf_core::barrier::QuadrotorBarrier;
/// use dcbf_core::hocbf::{DcbfRow, GenericHocbf, HocbfParams, RowSource};
/// use dcbf_core::system::PlanarQuadrotor;
///
/// let quad = PlanarQuadrotor::default();
/// // One row per barrier: the floor pz ≥ 0 and the tilt limits |φ| ≤ 0.5 rad.
/// let chain = GenericHocbf::new(quad, QuadrotorBarrier::floor_and_tilt(0.0, 0.5));
/// let params = HocbfParams::new(vec![1.0, 2.0], 2.0); // m = 2: p1, p2; and ϑp
/// // Hovering level 1.5 m up while sinking at 0.5 m/s.
/// let (x, u) = ([0.0, 1.5, 0.0, 0.0, -0.5, 0.0], [quad.hover_speed(); 2]);
/// let mut row = DcbfRow::default();
/// chain.row(0, &params, &x, &u, 0.0, &mut row)?;
/// // ψ0 = b = 1.5, ψ1 = ḃ + p1 b = 1, ψ2 = b̈ + (p1 + p2) ḃ + p1 p2 b = 1.5
/// let expected = [1.5, 1.0, 1.5];
/// assert!(row.psi.iter().zip(expected).all(|(p, e)| (p - e).abs() < 1e-9));
/// // ψ3 = a · u̇ + c: speeding the rotors up raises it.
/// assert!(row.a.iter().all(|&a| a > 0.0));
/// # Ok::<(), dcbf_core::hocbf::HocbfError>(())
/// ```
#[derive(Clone, Debug)]
pub struct GenericHocbf<Sys, B> {
    /// The system `ẋ = h(x, u)`.
    pub system: Sys,
    /// One safety function per row.
    pub barriers: Vec<B>,
}

impl<Sys: ControlSystem, B: Barrier> GenericHocbf<Sys, B> {
    /// A chain for `system` with the given barriers.
    pub fn new(system: Sys, barriers: Vec<B>) -> Self {
        Self { system, barriers }
    }
}

/// `[b, ḃ, …, b^(order)]` along the flow of `ẋ = h(x, u)` with `u` constant, from `(x, t)`.
///
/// The flow's Taylor coefficients follow from `x_{k+1} = h_k(x_0..x_k) / (k + 1)` (the
/// coefficient `k` of `h` along the series only depends on the state's coefficients up to `k`).
pub fn flow_derivatives<D: Real, Sys: ControlSystem, B: Barrier>(
    system: &Sys,
    barrier: &B,
    x: &[D],
    u: &[D],
    t: D,
    order: usize,
) -> Vec<D> {
    let nx = x.len();
    let mut z: Vec<Taylor<D>> = x
        .iter()
        .map(|xi| {
            let mut c = vec![D::cst(0.0); order + 1];
            c[0] = xi.clone();
            Taylor { c }
        })
        .collect();
    let ut: Vec<Taylor<D>> = u.iter().cloned().map(Taylor::constant).collect();
    let mut xdot = vec![Taylor::<D>::cst(0.0); nx];
    for k in 0..order {
        system.h(&z, &ut, &mut xdot);
        for (zi, fi) in z.iter_mut().zip(&xdot) {
            zi.c[k + 1] = fi.coeff(k) / (k + 1) as f64;
        }
    }
    let b = barrier.b(&z, &Taylor::variable(t, order));
    (0..=order).map(|j| b.derivative(j)).collect()
}

/// Applies `(d/dτ + p)` for each gain to a sequence of derivatives `[f, ḟ, f̈, …]`; the result
/// is one element shorter per gain.
fn apply_gains<D: Real>(mut seq: Vec<D>, gains: impl IntoIterator<Item = f64>) -> Vec<D> {
    for p in gains {
        seq = seq
            .windows(2)
            .map(|w| w[1].clone() + w[0].clone() * p)
            .collect();
    }
    seq
}

fn dual_depends(d: &DualDVec64) -> bool {
    d.eps
        .0
        .as_ref()
        .is_some_and(|e| e.iter().any(|v| *v != 0.0))
}

fn gradient(d: &Dual2DVec64, n: usize) -> Vec<f64> {
    match &d.v1.0 {
        Some(g) => (0..n).map(|j| g[(0, j)]).collect(),
        None => vec![0.0; n],
    }
}

fn hessian_entry(d: &Dual2DVec64, i: usize, j: usize) -> f64 {
    d.v2.0.as_ref().map_or(0.0, |h| h[(i, j)])
}

/// The order of the first time derivative of `b` along the flow that depends on `u`, at this
/// point, searching up to `max_order`; `None` if none does.
///
/// This is a pointwise check: at isolated points the coefficient of `u` can vanish (the bicycle's
/// `∂b̈/∂u` is zero when the ego is at rest), and the order reported is then higher. Check it
/// where the chain will run (at the start, say); the relative degree in `u̇`, the filter's
/// variable, is one more.
///
/// ```
/// use dcbf_core::barrier::QuadrotorBarrier;
/// use dcbf_core::hocbf::relative_degree;
/// use dcbf_core::system::PlanarQuadrotor;
///
/// let quad = PlanarQuadrotor::default();
/// let floor = QuadrotorBarrier::Floor { z_min: 0.0 };
/// let x = [0.0, 1.5, 0.0, 0.0, -0.5, 0.0];
/// // The rotor speeds first appear in b̈ = v̇z: degree 2 in u (3 in u̇).
/// let u = [quad.hover_speed(); 2];
/// assert_eq!(relative_degree(&quad, &floor, &x, &u, 0.0, 6)?, Some(2));
/// // With the rotors stopped ∂(w²)/∂w = 0: no derivative depends on u at this point.
/// assert_eq!(relative_degree(&quad, &floor, &x, &[0.0, 0.0], 0.0, 6)?, None);
/// # Ok::<(), dcbf_core::hocbf::HocbfError>(())
/// ```
pub fn relative_degree<Sys: ControlSystem, B: Barrier>(
    system: &Sys,
    barrier: &B,
    x: &[f64],
    u: &[f64],
    t: f64,
    max_order: usize,
) -> Result<Option<usize>, HocbfError> {
    check_vec("x", x, system.nx())?;
    check_vec("u", u, system.nu())?;
    check_vec("t", &[t], 1)?;
    let nu = u.len();
    let xd: Vec<DualDVec64> = x.iter().map(|&v| DualDVec64::from_re(v)).collect();
    let ud: Vec<DualDVec64> = (0..nu)
        .map(|i| DualDVec64::from_re(u[i]).derivative(nu, i))
        .collect();
    let d = flow_derivatives(system, barrier, &xd, &ud, DualDVec64::from_re(t), max_order);
    Ok(d.iter().position(dual_depends))
}

impl<Sys: ControlSystem, B: Barrier> RowSource for GenericHocbf<Sys, B> {
    fn nx(&self) -> usize {
        self.system.nx()
    }

    fn nu(&self) -> usize {
        self.system.nu()
    }

    fn n_rows(&self) -> usize {
        self.barriers.len()
    }

    fn row(
        &self,
        k: usize,
        params: &HocbfParams,
        x: &[f64],
        u: &[f64],
        t: f64,
        out: &mut DcbfRow,
    ) -> Result<(), HocbfError> {
        self.check_point(k, params, x, u, t)?;
        let (m, nu) = (params.m(), u.len());
        let xd: Vec<DualDVec64> = x.iter().map(|&v| DualDVec64::from_re(v)).collect();
        let ud: Vec<DualDVec64> = (0..nu)
            .map(|i| DualDVec64::from_re(u[i]).derivative(nu, i))
            .collect();
        let mut seq = flow_derivatives(
            &self.system,
            &self.barriers[k],
            &xd,
            &ud,
            DualDVec64::from_re(t),
            m + 1,
        );
        out.psi.clear();
        for i in 0..=m {
            if i < m && dual_depends(&seq[0]) {
                return Err(HocbfError::RelativeDegree { given: m, found: i });
            }
            out.psi.push(seq[0].re);
            if i < m {
                seq = apply_gains(seq, [params.p[i]]);
            }
        }
        let (psi_m, dpsi_m) = (&seq[0], &seq[1]);
        out.a.clear();
        match &psi_m.eps.0 {
            Some(e) => out.a.extend(e.iter()),
            None => out.a.resize(nu, 0.0),
        }
        out.c = dpsi_m.re + params.theta_p * psi_m.re;
        Ok(())
    }

    fn row_with_grad(
        &self,
        k: usize,
        params: &HocbfParams,
        x: &[f64],
        u: &[f64],
        t: f64,
        out: &mut DcbfRow,
        grad: &mut DcbfRowGrad,
    ) -> Result<(), HocbfError> {
        // The values (and the relative-degree check) from the cheaper pass.
        self.row(k, params, x, u, t, out)?;
        let (m, nx, nu) = (params.m(), x.len(), u.len());
        let nw = nx + nu;
        let w: Vec<Dual2DVec64> = x
            .iter()
            .chain(u)
            .enumerate()
            .map(|(i, &v)| Dual2DVec64::from_re(v).derivative(nw, i))
            .collect();
        let d = flow_derivatives(
            &self.system,
            &self.barriers[k],
            &w[..nx],
            &w[nx..],
            Dual2DVec64::from_re(t),
            m + 1,
        );
        let full = apply_gains(d.clone(), params.p.iter().copied());
        let (psi_m, dpsi_m) = (&full[0], &full[1]);
        let n_vars = params.n_grad_vars(nx, nu);
        grad.reset(nu, n_vars);
        let g_psi = gradient(psi_m, nw);
        let g_dpsi = gradient(dpsi_m, nw);
        for j in 0..nw {
            grad.dc[j] = g_dpsi[j] + params.theta_p * g_psi[j];
            for kk in 0..nu {
                grad.da[kk * n_vars + j] = hessian_entry(psi_m, nx + kk, j);
            }
        }
        // ∂/∂p_l of Π_j (D + p_j) b is Π_{j≠l} (D + p_j) b.
        for l in 0..m {
            let others = params
                .p
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != l)
                .map(|(_, &p)| p);
            let q = apply_gains(d.clone(), others);
            let col = nw + l;
            grad.dc[col] = q[1].re + params.theta_p * q[0].re;
            let gq = gradient(&q[0], nw);
            for kk in 0..nu {
                grad.da[kk * n_vars + col] = gq[nx + kk];
            }
        }
        grad.dc[nw + m] = psi_m.re;
        Ok(())
    }
}
