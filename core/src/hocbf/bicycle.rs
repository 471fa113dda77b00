//! The hand-derived dCBF row of the case study: the kinematic bicycle and disk barriers.
//!
//! With `dx = px − xo(t)`, `dy = py − (yo(t) − y_off)`, the relative velocity
//! `w = (v cos θ − vxo, v sin θ − vyo)`, `ω = θ̇ = v tan δ / l` and
//! `P = dx cos θ + dy sin θ`, `Q = dy cos θ − dx sin θ`,
//! `A = wx cos θ + wy sin θ`, `B = wy cos θ − wx sin θ`:
//!
//! * `b = dx² + dy² − r²`, `ḃ = 2 (dx wx + dy wy)`,
//! * `b̈ = 2|w|² + 2 a P + 2 v ω Q` (relative degree 2: `u` appears),
//! * `b⃛ = 6aA + 6vωB + 6aωQ − 2vω²P + (2 v² sec²δ Q / l) δ̇ + 2P ȧ`,
//!
//! so `ψ1 = ḃ + p1 b`, `ψ2 = b̈ + (p1 + p2) ḃ + p1 p2 b` and the dCBF row
//! `ψ3 = ψ̇2 + ϑp ψ2 = a · u̇ + c` has `a = (2 v² sec²δ Q / l, 2P)` and
//! `c = b⃛|_{u̇=0} + (p1 + p2) b̈ + p1 p2 ḃ + ϑp ψ2`. Its gradients come from one forward pass
//! with 9-direction dual numbers. Tested equal to [`super::GenericHocbf`] to 1e-10.

use super::error::HocbfError;
use super::params::HocbfParams;
use super::row::{DcbfRow, DcbfRowGrad, RowSource};
use crate::barrier::DiskBarrier;
use crate::real::Real;
use crate::system::{Bicycle, ControlSystem};
use num_dual::DualSVec64;

/// The fast path for the bicycle with disk barriers (relative degree 2).
#[derive(Clone, Debug)]
pub struct BicycleDisk {
    /// The ego's dynamics.
    pub bicycle: Bicycle,
    /// One disk per obstacle.
    pub disks: Vec<DiskBarrier>,
}

/// The chain's values at a point.
#[derive(Clone, Debug)]
struct Chain<S> {
    psi: [S; 3],
    a: [S; 2],
    c: S,
}

#[inline]
fn chain<S: Real>(
    l: f64,
    disk: &DiskBarrier,
    x: &[S],
    u: &[S],
    t: f64,
    p1: S,
    p2: S,
    theta_p: S,
) -> Chain<S> {
    let o = &disk.obstacle;
    let (xo, yo) = o.centre_at(t);
    let dx = x[0].clone() - xo;
    let dy = x[1].clone() - (yo - disk.y_offset);
    let (co, s) = (x[2].cos(), x[2].sin());
    let v = x[3].clone();
    let (tan_d, acc) = (u[0].tan(), u[1].clone());
    let sec2 = tan_d.square() + 1.0;
    let omega = v.clone() * tan_d / l;
    let wx = v.clone() * co.clone() - o.vx;
    let wy = v.clone() * s.clone() - o.vy;
    let p = dx.clone() * co.clone() + dy.clone() * s.clone();
    let q = dy.clone() * co.clone() - dx.clone() * s.clone();
    let aa = wx.clone() * co.clone() + wy.clone() * s.clone();
    let bb = wy.clone() * co - wx.clone() * s;
    let vw = v.clone() * omega.clone();
    let b0 = dx.square() + dy.square() - disk.radius * disk.radius;
    let b1 = (dx * wx.clone() + dy * wy.clone()) * 2.0;
    let b2 = (wx.square() + wy.square() + acc.clone() * p.clone() + vw.clone() * q.clone()) * 2.0;
    let b3 = (acc.clone() * aa + vw.clone() * bb + acc * omega.clone() * q.clone()) * 6.0
        - vw * omega * p.clone() * 2.0;
    let (sum, prod) = (p1.clone() + p2.clone(), p1.clone() * p2);
    let psi1 = b1.clone() + p1 * b0.clone();
    let psi2 = b2.clone() + sum.clone() * b1.clone() + prod.clone() * b0.clone();
    let c = b3 + sum * b2 + prod * b1 + theta_p * psi2.clone();
    let a = [v.square() * sec2 * q * (2.0 / l), p * 2.0];
    Chain {
        psi: [b0, psi1, psi2],
        a,
        c,
    }
}

impl BicycleDisk {
    /// The fast path for `bicycle` and one row per disk.
    pub fn new(bicycle: Bicycle, disks: Vec<DiskBarrier>) -> Self {
        Self { bicycle, disks }
    }

    /// The shared checks plus the fast path's own: it is written for relative degree 2.
    fn check(
        &self,
        k: usize,
        params: &HocbfParams,
        x: &[f64],
        u: &[f64],
        t: f64,
    ) -> Result<(), HocbfError> {
        self.check_point(k, params, x, u, t)?;
        if params.m() != 2 {
            return Err(HocbfError::RelativeDegree {
                given: params.m(),
                found: 2,
            });
        }
        Ok(())
    }
}

impl RowSource for BicycleDisk {
    fn nx(&self) -> usize {
        self.bicycle.nx()
    }

    fn nu(&self) -> usize {
        self.bicycle.nu()
    }

    fn n_rows(&self) -> usize {
        self.disks.len()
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
        self.check(k, params, x, u, t)?;
        let ch = chain(
            self.bicycle.wheelbase,
            &self.disks[k],
            x,
            u,
            t,
            params.p[0],
            params.p[1],
            params.theta_p,
        );
        out.psi.clear();
        out.psi.extend_from_slice(&ch.psi);
        out.a.clear();
        out.a.extend_from_slice(&ch.a);
        out.c = ch.c;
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
        self.check(k, params, x, u, t)?;
        type D9 = DualSVec64<9>;
        let var = |v: f64, i: usize| D9::from_re(v).derivative(i);
        let xd = [var(x[0], 0), var(x[1], 1), var(x[2], 2), var(x[3], 3)];
        let ud = [var(u[0], 4), var(u[1], 5)];
        let ch = chain(
            self.bicycle.wheelbase,
            &self.disks[k],
            &xd,
            &ud,
            t,
            var(params.p[0], 6),
            var(params.p[1], 7),
            var(params.theta_p, 8),
        );
        out.psi.clear();
        out.psi.extend(ch.psi.iter().map(|d| d.re));
        out.a.clear();
        out.a.extend(ch.a.iter().map(|d| d.re));
        out.c = ch.c.re;
        grad.reset(2, 9);
        let eps = |d: &D9, j: usize| d.eps.0.as_ref().map_or(0.0, |e| e[j]);
        for j in 0..9 {
            grad.dc[j] = eps(&ch.c, j);
            grad.da[j] = eps(&ch.a[0], j);
            grad.da[9 + j] = eps(&ch.a[1], j);
        }
        Ok(())
    }
}
