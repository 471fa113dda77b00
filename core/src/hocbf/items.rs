//! The case study's safety items: points of the ego kept outside the obstacles' disks, in the
//! paper's disk mode (the ego's centre) or the footprint mode (the ego's four corners).
//!
//! An item is a point `p_q = p + R(θ) ℓ` of the ego (body-frame offset `ℓ`) and an obstacle's
//! off-centre disk of radius `R_q`: `b_q = |p_q − C(t)|² − R_q²`, `C(t) = (x_o(t), y_o(t) − y_off)`.
//!
//! * The centre (`ℓ = 0`) has relative degree 2 in `u` (the paper's chain, [`super::BicycleDisk`]):
//!   `ψ1 = ḃ + p1 b`, `ψ2 = b̈ + (p1 + p2) ḃ + p1 p2 b`, row `ψ3 = ψ̇2 + ϑ ψ2`.
//! * Any other point has relative degree 1 in `δ` (its velocity holds `θ̇ = v tan δ / l`): with
//!   `A = ℓx sin θ + ℓy cos θ`, `B = ℓx cos θ − ℓy sin θ`, `ω = v tan δ / l`,
//!   `ṗ_q = (v cos θ − ω A, v sin θ + ω B)` and
//!   `p̈_q = (a cos θ − v ω sin θ − ω̇ A − ω² B, a sin θ + v ω cos θ + ω̇ B − ω² A)`,
//!   `ω̇ = (a tan δ + v sec²δ δ̇) / l`. So `ψ1 = ḃ + p1 b` already depends on `δ`, and the dCBF row
//!   is `ψ2 = ψ̇1 + ϑ ψ1 = b̈ + p1 ḃ + ϑ ψ1`, linear in `δ̇` (its `ȧ` coefficient is zero: the
//!   acceleration reaches the point one derivative later).
//!
//! **Footprint margin.** The corners are kept outside a disk of radius
//! `R' = √(r² + (L/2)²)`, `L` the ego's longest edge. For a point `P = (1−λ)A + λB` of an edge
//! of length `s` between corners `A`, `B`:
//! `|P − C|² = (1−λ)|A − C|² + λ|B − C|² − λ(1−λ)s² ≥ R'² − s²/4 ≥ r²`,
//! so the whole boundary of the ego's rectangle stays outside the paper's disk of radius `r`;
//! the rectangle cannot hold the disk (it is smaller) nor lie inside it (its boundary would), so
//! the rectangle and the disk are disjoint, and the disk covers the obstacle's rectangle: no
//! contact.

use super::error::HocbfError;
use super::params::HocbfParams;
use super::row::{DcbfRow, DcbfRowGrad, RowSource};
use crate::config::CaseStudy;
use crate::obstacle::Obstacle;
use crate::real::Real;
use crate::system::{Bicycle, ControlSystem};
use num_dual::DualSVec64;

/// Which part of the ego the safety rows keep out of the obstacles' disks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BarrierMode {
    /// The paper's: the ego's centre outside the disk of radius `r` (one row per obstacle).
    #[default]
    Disk,
    /// The ego's true rectangle: its four corners outside the disk of radius `√(r² + (L/2)²)`
    /// (four rows per obstacle), which keeps every point of the rectangle outside the paper's disk.
    Footprint,
}

impl BarrierMode {
    /// The mode's name on the command line and in files: `disk` or `footprint`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Disk => "disk",
            Self::Footprint => "footprint",
        }
    }

    /// Parses [`Self::name`].
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "disk" => Some(Self::Disk),
            "footprint" => Some(Self::Footprint),
            _ => None,
        }
    }

    /// Safety items per obstacle.
    pub fn items_per_obstacle(self) -> usize {
        match self {
            Self::Disk => 1,
            Self::Footprint => 4,
        }
    }

    /// The items of `obstacles` for the case study, obstacle by obstacle (for the footprint: the
    /// front-left, front-right, rear-left, rear-right corners).
    pub fn items(self, cs: &CaseStudy, obstacles: &[Obstacle]) -> Vec<Item> {
        let mut out = Vec::with_capacity(obstacles.len() * self.items_per_obstacle());
        for &obstacle in obstacles {
            match self {
                Self::Disk => out.push(Item {
                    obstacle,
                    offset: [0.0, 0.0],
                    radius: cs.radius,
                    y_offset: cs.y_offset,
                }),
                Self::Footprint => {
                    let (hl, hw) = (0.5 * cs.ego_length, 0.5 * cs.ego_width);
                    let radius = footprint_radius(cs);
                    for offset in [[hl, hw], [hl, -hw], [-hl, hw], [-hl, -hw]] {
                        out.push(Item {
                            obstacle,
                            offset,
                            radius,
                            y_offset: cs.y_offset,
                        });
                    }
                }
            }
        }
        out
    }
}

/// The corners' disk radius `√(r² + (L/2)²)` (`L` the ego's longest edge): 15.70 m for the case
/// study.
pub fn footprint_radius(cs: &CaseStudy) -> f64 {
    let longest = cs.ego_length.max(cs.ego_width);
    (cs.radius * cs.radius + 0.25 * longest * longest).sqrt()
}

/// One safety item: a point of the ego kept outside one obstacle's disk.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Item {
    /// The obstacle.
    pub obstacle: Obstacle,
    /// The point's offset from the ego's centre in the ego's frame `(ahead, left)`, m.
    pub offset: [f64; 2],
    /// The disk's radius, m.
    pub radius: f64,
    /// The disk centre's offset below the obstacle's centre, m.
    pub y_offset: f64,
}

impl Item {
    /// The relative degree of `b_q` in `u`: 2 for the centre, 1 for any other point.
    pub fn order(&self) -> usize {
        if self.offset == [0.0, 0.0] {
            2
        } else {
            1
        }
    }

    /// `b_q(x, t)`.
    pub fn b(&self, x: &[f64], t: f64) -> f64 {
        let (c, s) = (libm::cos(x[2]), libm::sin(x[2]));
        let [lx, ly] = self.offset;
        let (xo, yo) = self.obstacle.centre_at(t);
        let dx = x[0] + lx * c - ly * s - xo;
        let dy = x[1] + lx * s + ly * c - (yo - self.y_offset);
        dx * dx + dy * dy - self.radius * self.radius
    }
}

/// The chain of one item at a point: `ψ0 … ψm` (`m` = [`Item::order`]; unused entries zero) and
/// the dCBF row `a · u̇ + c ≥ 0`.
#[derive(Clone, Debug)]
pub struct ItemChain<S> {
    /// `ψ0 = b`, `ψ1`, and `ψ2` for the centre.
    pub psi: [S; 3],
    /// `a = ∂ψm/∂u`.
    pub a: [S; 2],
    /// `c`.
    pub c: S,
}

/// The chain of `item` for the bicycle of wheelbase `l` at `(x, u, t)` with gains `p1, p2`
/// (`p2` unused by an order-1 item) and `ϑ`; generic so that dual numbers give its derivatives
/// with respect to any of its inputs, time included.
#[allow(clippy::too_many_arguments)]
pub fn item_chain<S: Real>(
    l: f64,
    item: &Item,
    x: &[S],
    u: &[S],
    t: &S,
    p1: &S,
    p2: &S,
    theta: &S,
) -> ItemChain<S> {
    let (s, c) = x[2].sin_cos();
    let trig = EgoTrig {
        cos: c,
        sin: s,
        tan_delta: u[0].tan(),
    };
    item_chain_with(l, item, x, u, &trig, t, p1, p2, theta)
}

/// `cos θ`, `sin θ` and `tan δ` of an ego state, computed once for every item.
#[derive(Clone, Debug)]
pub struct EgoTrig<S> {
    /// `cos θ`.
    pub cos: S,
    /// `sin θ`.
    pub sin: S,
    /// `tan δ`.
    pub tan_delta: S,
}

/// [`item_chain`] with the ego's trigonometric values given.
#[allow(clippy::too_many_arguments)]
pub fn item_chain_with<S: Real>(
    l: f64,
    item: &Item,
    x: &[S],
    u: &[S],
    trig: &EgoTrig<S>,
    t: &S,
    p1: &S,
    p2: &S,
    theta: &S,
) -> ItemChain<S> {
    let o = &item.obstacle;
    let (xo, yo) = o.centre(t);
    let (co, s) = (trig.cos.clone(), trig.sin.clone());
    let v = x[3].clone();
    let (tan_d, acc) = (trig.tan_delta.clone(), u[1].clone());
    let sec2 = tan_d.square() + 1.0;
    let omega = v.clone() * tan_d.clone() / l;
    let [lx, ly] = item.offset;
    if item.order() == 2 {
        // The centre: the paper's relative-degree-2 chain (as `BicycleDisk`).
        let dx = x[0].clone() - xo;
        let dy = x[1].clone() - (yo - item.y_offset);
        let wx = v.clone() * co.clone() - o.vx;
        let wy = v.clone() * s.clone() - o.vy;
        let p = dx.clone() * co.clone() + dy.clone() * s.clone();
        let q = dy.clone() * co.clone() - dx.clone() * s.clone();
        let aa = wx.clone() * co.clone() + wy.clone() * s.clone();
        let bb = wy.clone() * co - wx.clone() * s;
        let vw = v.clone() * omega.clone();
        let b0 = dx.square() + dy.square() - item.radius * item.radius;
        let b1 = (dx * wx.clone() + dy * wy.clone()) * 2.0;
        let b2 =
            (wx.square() + wy.square() + acc.clone() * p.clone() + vw.clone() * q.clone()) * 2.0;
        let b3 = (acc.clone() * aa + vw.clone() * bb + acc * omega.clone() * q.clone()) * 6.0
            - vw * omega * p.clone() * 2.0;
        let (sum, prod) = (p1.clone() + p2.clone(), p1.clone() * p2.clone());
        let psi1 = b1.clone() + p1.clone() * b0.clone();
        let psi2 = b2.clone() + sum.clone() * b1.clone() + prod.clone() * b0.clone();
        let c = b3 + sum * b2 + prod * b1 + theta.clone() * psi2.clone();
        let a = [v.square() * sec2 * q * (2.0 / l), p * 2.0];
        return ItemChain {
            psi: [b0, psi1, psi2],
            a,
            c,
        };
    }
    // An offset point: relative degree 1 in δ.
    let big_a = s.clone() * lx + co.clone() * ly;
    let big_b = co.clone() * lx - s.clone() * ly;
    let dx = x[0].clone() + big_b.clone() - xo;
    let dy = x[1].clone() + big_a.clone() - (yo - item.y_offset);
    let vx = v.clone() * co.clone() - omega.clone() * big_a.clone();
    let vy = v.clone() * s.clone() + omega.clone() * big_b.clone();
    let (wx, wy) = (vx - o.vx, vy - o.vy);
    let b0 = dx.square() + dy.square() - item.radius * item.radius;
    let b1 = (dx.clone() * wx.clone() + dy.clone() * wy.clone()) * 2.0;
    // p̈ with δ̇ = 0: ω̇0 = a tan δ / l.
    let omega_dot0 = acc.clone() * tan_d / l;
    let om2 = omega.square();
    let ax = acc.clone() * co.clone()
        - v.clone() * s.clone() * omega.clone()
        - omega_dot0.clone() * big_a.clone()
        - om2.clone() * big_b.clone();
    let ay = acc * s + v.clone() * co * omega + omega_dot0 * big_b.clone() - om2 * big_a.clone();
    let b2 = (wx.square() + wy.square() + dx.clone() * ax + dy.clone() * ay) * 2.0;
    let psi1 = b1.clone() + p1.clone() * b0.clone();
    let c = b2 + p1.clone() * b1 + theta.clone() * psi1.clone();
    // ∂b̈/∂δ̇ = 2 d · (−A, B) · v sec²δ / l.
    let a_delta = (dy * big_b - dx * big_a) * v * sec2 * (2.0 / l);
    ItemChain {
        psi: [b0, psi1, S::cst(0.0)],
        a: [a_delta, S::cst(0.0)],
        c,
    }
}

/// The bicycle's safety rows for a set of items (disk or footprint mode): a [`RowSource`] with
/// one row per item, gains `(p1, p2, ϑ)` (an order-1 item uses `p1` and `ϑ`).
#[derive(Clone, Debug)]
pub struct BicycleItems {
    /// The ego's dynamics.
    pub bicycle: Bicycle,
    /// The items, one row each.
    pub items: Vec<Item>,
}

impl BicycleItems {
    /// The rows of `mode` for `obstacles`.
    pub fn new(cs: &CaseStudy, mode: BarrierMode, obstacles: &[Obstacle]) -> Self {
        Self {
            bicycle: cs.bicycle(),
            items: mode.items(cs, obstacles),
        }
    }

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

impl RowSource for BicycleItems {
    fn nx(&self) -> usize {
        self.bicycle.nx()
    }

    fn nu(&self) -> usize {
        self.bicycle.nu()
    }

    fn n_rows(&self) -> usize {
        self.items.len()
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
        let item = &self.items[k];
        let ch = item_chain(
            self.bicycle.wheelbase,
            item,
            x,
            u,
            &t,
            &params.p[0],
            &params.p[1],
            &params.theta_p,
        );
        out.psi.clear();
        out.psi.extend_from_slice(&ch.psi[..=item.order()]);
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
        let item = &self.items[k];
        type D9 = DualSVec64<9>;
        let var = |v: f64, i: usize| D9::from_re(v).derivative(i);
        let xd = [var(x[0], 0), var(x[1], 1), var(x[2], 2), var(x[3], 3)];
        let ud = [var(u[0], 4), var(u[1], 5)];
        let ch = item_chain(
            self.bicycle.wheelbase,
            item,
            &xd,
            &ud,
            &D9::from_re(t),
            &var(params.p[0], 6),
            &var(params.p[1], 7),
            &var(params.theta_p, 8),
        );
        out.psi.clear();
        out.psi.extend(ch.psi[..=item.order()].iter().map(|d| d.re));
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

/// A point of the ego outside an obstacle's disk as a [`crate::barrier::Barrier`], for the generic
/// chain (which the hand-written [`item_chain`] is tested against).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ItemBarrier(pub Item);

impl crate::barrier::Barrier for ItemBarrier {
    fn b<S: Real>(&self, x: &[S], t: &S) -> S {
        let it = &self.0;
        let (c, s) = (x[2].cos(), x[2].sin());
        let [lx, ly] = it.offset;
        let (xo, yo) = it.obstacle.centre(t);
        let dx = x[0].clone() + c.clone() * lx - s.clone() * ly - xo;
        let dy = x[1].clone() + s * lx + c * ly - (yo - it.y_offset);
        dx.square() + dy.square() - it.radius * it.radius
    }
}
