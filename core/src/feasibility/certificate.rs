//! The feasibility certificate of a backup law and its QP rows.
//!
//! For a safety item `q` (its dCBF row `a_q · u̇ + c_q ≥ 0`, evaluated with the floor gain
//! `ϑ_F`) and a backup law `B` with rollout `z(τ)`, `u̇_B(τ)` from the state `z` at time `t`:
//!
//! `g_q(τ; z, t) = ρ_q(τ) − m_q(τ)`, `ρ_q(τ) = a_q(z(τ), t + τ) · u̇_B(τ) + c_q(z(τ), t + τ)`,
//! `m_q(τ) = S_q (ε + μ T τ / (τ + T))`, and `h_q(z, t) = inf_{τ ≥ 0} g_q(τ; z, t)`.
//!
//! `h_q ≥ 0` says that the backup law, run from here for ever, satisfies item `q`'s dCBF row
//! with a margin at every instant. Along the backup law the future is the same motion, only
//! nearer, so every `g_q(τ; z(s), t + s) = g_q(τ + s; z, t) + m_q(τ + s) − m_q(τ)` grows with
//! `s`: the law satisfies `ḣ_q + α h_q ≥ 0` with room.
//!
//! [`Certificate::minima`] finds the local minima of `τ ↦ g_q`: `g` is continuous, smooth
//! between the times where the laws change form (the steering ramp entering its band, the coast
//! speed entering its band), up to the horizon `τ_H` past which the motion is its limit (at rest,
//! or straight at constant speed), where `g` is a quadratic in time, minimised in closed form.
//! Before it, a grid (0.1 s apart near now, up to 1 s apart far out) brackets the minima, and
//! those near zero are refined by Brent's method (there the row's gradient must be the
//! envelope's). The search is stateless — done afresh at every evaluation of the filter — because
//! a minimum far in the future can move fast: holding the steering, the stop point of a car at
//! speed swings by metres per degree. Each minimum becomes a first-order CBF row in `u̇`,
//! `∂g/∂u · u̇ + (∂g/∂x · h(x, u) + ∂g/∂t + α g) ≥ 0`, with the gradient at fixed `τ` for an
//! interior minimum (the envelope theorem) and with the boundary's time moving with the state at
//! a boundary.

use super::backup::{BackupLaw, Rollout, RolloutPoint};
use super::dual::Dn;
use crate::hocbf::{item_chain_with, Item};
use crate::real::Real;

/// The certificate's numbers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CertificateTuning {
    /// `ϑ_F`: the dCBF gain the certificate assumes; the filter's rows use `max(ϑp, ϑ_F)`, 1/s.
    pub theta_floor: f64,
    /// `α`: the class-K gain of the certificate's own rows, 1/s.
    pub gain: f64,
    /// `ε`: the margin at `τ = 0`, a fraction of the item's scale `S_q`.
    pub margin: f64,
    /// `η < ε`: the certificate's rows keep `h_q ≥ −η S_q` rather than `h_q ≥ 0`: the QP stays
    /// feasible (the law still satisfies every row, the dCBF rows with room `ε − η`) a little
    /// outside the certified set too, where an integrator's trial states land.
    pub tolerance: f64,
    /// `μ`: the margin's growth rate at `τ = 0`, a fraction of `S_q` per second.
    pub margin_rate: f64,
    /// `T`: the margin's growth time, s.
    pub margin_time: f64,
    /// The scan ends where the law's remaining motion is below this, m.
    pub residual: f64,
}

impl Default for CertificateTuning {
    fn default() -> Self {
        Self {
            theta_floor: 2.0,
            gain: 2.0,
            margin: 2e-2,
            tolerance: 1e-2,
            margin_rate: 1e-2,
            margin_time: 5.0,
            residual: 1e-4,
        }
    }
}

/// The scale `S_q` of an item's row: `R² p1 p2 ϑ` (centre) or `R² p1 ϑ` (a corner), with the
/// case study's gains 2, 2, 2 (units of the row: m²/s³ and m²/s²).
pub fn item_scale(item: &Item) -> f64 {
    let r2 = item.radius * item.radius;
    if item.order() == 2 {
        8.0 * r2
    } else {
        4.0 * r2
    }
}

/// A time of the law where `g` has a kink, so it may have a minimum there.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Boundary {
    /// `τ = 0`: the current state.
    Now,
    /// The steering ramp enters its band.
    SteerBand,
    /// The coast speed enters its band.
    SpeedBand,
    /// The horizon `τ_H`.
    Horizon,
}

/// Where a minimum of `τ ↦ g` lies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Candidate {
    /// At a kink.
    At(Boundary),
    /// Inside a smooth segment, at this `τ`.
    Interior(f64),
    /// The minimum of the limit motion after `τ_H`, inside it.
    Tail,
}

/// One minimum and its value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Found {
    /// Where.
    pub candidate: Candidate,
    /// Its `τ` (for the tail: `τ_H`).
    pub tau: f64,
    /// `g_q` there.
    pub value: f64,
}

/// The gains the items' rows use, as the filter has them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    /// `p1`.
    pub p1: f64,
    /// `p2`.
    pub p2: f64,
}

/// The certificate of one law for a set of items.
#[derive(Clone, Debug)]
pub struct Certificate<'a> {
    /// The law.
    pub law: BackupLaw,
    /// The wheelbase `l`.
    pub wheelbase: f64,
    /// The items.
    pub items: &'a [Item],
    /// The gains.
    pub gains: Gains,
    /// The tuning.
    pub tuning: CertificateTuning,
}

/// A value far below any certificate, for a limit motion that is unbounded below.
pub const MINUS_INF: f64 = -1e300;

/// A smooth segment `[lo, hi]` of `τ ↦ g` and the boundaries at its ends.
#[derive(Clone, Copy, Debug)]
struct Segment {
    lo: f64,
    hi: f64,
    lo_b: Boundary,
    hi_b: Boundary,
}

/// Minima whose value is below this fraction of `S_q` are refined to the exact minimiser.
const REFINE_BELOW: f64 = 0.25;

/// Where, as a fraction of the first grid step, `g` is probed to tell a minimum at now from one
/// just after it.
const NOW_PROBE: f64 = 1e-3;

/// The largest change of heading between two grid nodes, rad.
const MAX_TURN: f64 = 0.3;

impl<'a> Certificate<'a> {
    /// `g_q` at a rollout point at `τ` (time `t_abs = t + τ`).
    #[allow(clippy::too_many_arguments)]
    fn g_at_with<S: Real>(
        &self,
        item: &Item,
        p: &RolloutPoint<S>,
        t_abs: &S,
        tau: &S,
        limit: bool,
        gains: &[S; 2],
    ) -> S {
        let ch = item_chain_with(
            self.wheelbase,
            item,
            &p.x,
            &p.u,
            &p.trig,
            t_abs,
            &gains[0],
            &gains[1],
            &S::cst(self.tuning.theta_floor),
        );
        let rho = ch.a[0].clone() * p.nu[0].clone() + ch.a[1].clone() * p.nu[1].clone() + ch.c;
        rho - self.margin(item, tau, limit)
    }

    fn gains<S: Real>(&self) -> [S; 2] {
        [S::cst(self.gains.p1), S::cst(self.gains.p2)]
    }

    fn g_at<S: Real>(
        &self,
        item: &Item,
        p: &RolloutPoint<S>,
        t_abs: &S,
        tau: &S,
        limit: bool,
    ) -> S {
        self.g_at_with(item, p, t_abs, tau, limit, &self.gains())
    }

    /// `m_q(τ) = S_q (ε + μ T τ / (τ + T))`: `S_q ε` now, rising at `S_q μ`, bounded by
    /// `S_q (ε + μ T)` (its value in the limit).
    fn margin<S: Real>(&self, item: &Item, tau: &S, limit: bool) -> S {
        let t = &self.tuning;
        let grow = if limit {
            S::cst(1.0)
        } else {
            tau.clone() / (tau.clone() + t.margin_time)
        };
        (grow * (t.margin_rate * t.margin_time) + t.margin) * item_scale(item)
    }

    /// The law's rollout from `(x, u)`.
    pub fn rollout(&self, x: &[f64; 4], u: &[f64; 2]) -> Rollout<f64> {
        Rollout::new(self.law, self.wheelbase, *x, *u)
    }

    /// `g` at `τ` of an `f64` rollout.
    fn value(&self, r: &Rollout<f64>, item: &Item, t: f64, tau: f64) -> f64 {
        self.g_at(item, &r.at(&tau), &(t + tau), &tau, false)
    }

    /// The minimum over `σ ≥ 0` of the limit motion from `τ_H`, and whether it lies inside
    /// (`σ* > 0`).
    fn tail_min<S: Real>(&self, r: &Rollout<S>, item: &Item, t: &S, tau_h: &S) -> (S, bool) {
        self.tail_min_with(r, item, t, tau_h, &self.gains())
    }

    fn tail_min_with<S: Real>(
        &self,
        r: &Rollout<S>,
        item: &Item,
        t: &S,
        tau_h: &S,
        gains: &[S; 2],
    ) -> (S, bool) {
        if !self.law.limit_supported() {
            return (S::cst(MINUS_INF), true);
        }
        let q: [S; 3] = std::array::from_fn(|k| {
            let sigma = S::cst(k as f64);
            let p = r.limit_at(tau_h, &sigma);
            self.g_at_with(
                item,
                &p,
                &(t.clone() + tau_h.clone() + k as f64),
                tau_h,
                true,
                gains,
            )
        });
        let [q0, q1, q2] = q;
        // q(σ) = A σ² + B σ + C.
        let a = (q2 - q1.clone() * 2.0 + q0.clone()) * 0.5;
        let b = q1 - q0.clone() - a.clone();
        let scale = q0.value().abs().max(1.0);
        if a.value() > 1e-12 * scale {
            if b.value() < 0.0 {
                (q0 - b.square() / (a * 4.0), true)
            } else {
                (q0, false)
            }
        } else if b.value() >= -1e-12 * scale {
            (q0, false)
        } else {
            (S::cst(MINUS_INF), true)
        }
    }

    fn segments(&self, r: &Rollout<f64>, tau_h: f64) -> Vec<Segment> {
        let mut cuts = vec![(0.0, Boundary::Now), (tau_h, Boundary::Horizon)];
        // The steering end is not a kink (there `δ̇` is 10⁻⁶ of its scale): the law's form
        // changes only where a rate's derivative jumps.
        for (t, b) in [
            (*r.t_steer_band(), Boundary::SteerBand),
            (*r.t_speed_band(), Boundary::SpeedBand),
        ] {
            if t > 0.0 && t < tau_h {
                cuts.push((t, b));
            }
        }
        cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
        cuts.dedup_by(|a, b| a.0 == b.0);
        cuts.windows(2)
            .map(|w| Segment {
                lo: w[0].0,
                hi: w[1].0,
                lo_b: w[0].1,
                hi_b: w[1].1,
            })
            .collect()
    }

    /// The minimiser of `g` on `[a, c]` around `b` (`g(b) ≤ g(a), g(c)`), by Brent's method.
    fn brent(
        &self,
        r: &Rollout<f64>,
        item: &Item,
        t: f64,
        (mut a, mut c): (f64, f64),
        (b, fb): (f64, f64),
    ) -> (f64, f64) {
        const GOLD: f64 = 0.381_966_011_250_105;
        let g = |tau: f64| self.value(r, item, t, tau);
        let (mut x, mut w, mut v) = (b, b, b);
        let (mut fx, mut fw, mut fv) = (fb, fb, fb);
        let (mut d, mut e) = (0.0_f64, 0.0_f64);
        for _ in 0..60 {
            let m = 0.5 * (a + c);
            let tol = 1e-11 * x.abs() + 1e-11;
            if (x - m).abs() <= 2.0 * tol - 0.5 * (c - a) {
                break;
            }
            let mut golden = true;
            if e.abs() > tol {
                // A parabola through x, w, v.
                let r1 = (x - w) * (fx - fv);
                let q1 = (x - v) * (fx - fw);
                let mut p = (x - v) * q1 - (x - w) * r1;
                let mut q = 2.0 * (q1 - r1);
                if q > 0.0 {
                    p = -p;
                }
                q = q.abs();
                if p.abs() < (0.5 * q * e).abs() && p > q * (a - x) && p < q * (c - x) {
                    e = d;
                    d = p / q;
                    golden = false;
                }
            }
            if golden {
                e = if x < m { c - x } else { a - x };
                d = GOLD * e;
            }
            let u = if d.abs() >= tol {
                x + d
            } else {
                x + tol.copysign(d)
            };
            let fu = g(u);
            if fu <= fx {
                if u < x {
                    c = x;
                } else {
                    a = x;
                }
                (v, fv, w, fw, x, fx) = (w, fw, x, fx, u, fu);
            } else {
                if u < x {
                    a = u;
                } else {
                    c = u;
                }
                if fu <= fw || w == x {
                    (v, fv, w, fw) = (w, fw, u, fu);
                } else if fu <= fv || v == x || v == w {
                    (v, fv) = (u, fu);
                }
            }
        }
        (x, fx)
    }

    /// Every local minimum of each item's `g` from the rollout at time `t` (`outs[q]` for
    /// `items[q]`): on a grid, at the kinks, and the tail's; those below a quarter of the item's
    /// scale refined to the exact minimiser.
    pub fn minima(&self, r: &Rollout<f64>, items: &[Item], t: f64, outs: &mut [Vec<Found>]) {
        self.minima_refined(r, items, t, outs, REFINE_BELOW);
    }

    /// [`Self::minima`] refining every interior minimum whose value is below `refine_below`
    /// times the item's scale (`f64::INFINITY`: all of them, so that each is the exact minimiser
    /// and its row a differentiable function of the state — what training needs).
    pub fn minima_refined(
        &self,
        r: &Rollout<f64>,
        items: &[Item],
        t: f64,
        outs: &mut [Vec<Found>],
        refine_below: f64,
    ) {
        let tau_h = r.horizon(self.tuning.residual);
        let segments = self.segments(r, tau_h);
        // The grid: every segment's ends and points 0.1 s apart near now, wider later, and never
        // more than `MAX_TURN` of heading apart (the items' rows oscillate with the heading, with
        // amplitudes of up to 10² S when the car spins at speed: a coarser grid aliases their
        // troughs); each node knows its segment (a kink's node closes one segment and opens the
        // next).
        let mut taus: Vec<(f64, usize)> = Vec::with_capacity(64);
        let mut points: Vec<RolloutPoint<f64>> = Vec::with_capacity(64);
        let mut node = |tau: f64, k: usize| {
            let p = r.at(&tau);
            let turn = (p.x[3] * p.trig.tan_delta / self.wheelbase).abs();
            taus.push((tau, k));
            points.push(p);
            (0.1 + 0.12 * tau).min(1.5).min(MAX_TURN / turn)
        };
        for (k, seg) in segments.iter().enumerate() {
            let mut tau = seg.lo;
            let mut step = node(tau, k);
            // Right after a kink the laws' fast exponentials act (the steering band's decays in
            // a few hundredths of a second): finer there.
            for dt in [0.005, 0.02, 0.05] {
                if seg.lo + dt < seg.hi.min(seg.lo + 0.1).min(seg.lo + step) {
                    node(seg.lo + dt, k);
                }
            }
            loop {
                tau += step;
                if tau >= seg.hi {
                    break;
                }
                step = node(tau, k);
            }
        }
        if let Some(last) = segments.last() {
            node(last.hi, segments.len() - 1);
        }
        if segments.is_empty() {
            node(0.0, 0);
        }
        // A point just after now, where `g` is probed when the grid finds a minimum at now (once,
        // for all items).
        let mut probe: Option<(f64, RolloutPoint<f64>)> = None;
        for (item, out) in items.iter().zip(outs.iter_mut()) {
            out.clear();
            let vals: Vec<f64> = taus
                .iter()
                .zip(&points)
                .map(|(&(tau, _), p)| self.g_at(item, p, &(t + tau), &tau, false))
                .collect();
            let (tail, tail_inside) = self.tail_min(r, item, &t, &tau_h);
            let n = vals.len();
            let scale = item_scale(item);
            for j in 0..n {
                let left = j == 0 || vals[j] <= vals[j - 1];
                let right = if j + 1 == n {
                    !tail_inside
                } else {
                    vals[j] <= vals[j + 1]
                };
                if !(left && right) {
                    continue;
                }
                let (tau, k) = taus[j];
                // A node on a segment's end is a kink (or now, or the horizon).
                let boundary = segments.get(k).and_then(|seg| {
                    if tau == seg.lo {
                        Some(seg.lo_b)
                    } else if tau == seg.hi {
                        Some(seg.hi_b)
                    } else {
                        None
                    }
                });
                // The grid cannot tell a minimum at now from one between now and the next node (a
                // fast transient can put it a few milliseconds ahead), and their rows differ: now's
                // is held at `τ = 0`, so it follows `g`'s slope there, which the law itself breaks
                // when `g` falls. Where it falls, the minimum lies inside `(0, τ_1)`.
                let falls_after_now = (j == 0 && n > 1 && boundary == Some(Boundary::Now))
                    .then(|| {
                        let (tp, p) = probe.get_or_insert_with(|| {
                            let tau = NOW_PROBE * taus[1].0;
                            (tau, r.at(&tau))
                        });
                        (*tp, self.g_at(item, p, &(t + *tp), tp, false))
                    })
                    .filter(|&(_, gp)| gp < vals[0]);
                let found = match (boundary, falls_after_now) {
                    _ if segments.is_empty() => Found {
                        candidate: Candidate::At(Boundary::Now),
                        tau,
                        value: vals[j],
                    },
                    (_, Some(start)) => {
                        let (tm, value) = self.brent(r, item, t, (0.0, taus[1].0), start);
                        Found {
                            candidate: Candidate::Interior(tm),
                            tau: tm,
                            value,
                        }
                    }
                    (Some(b), None) => Found {
                        candidate: Candidate::At(b),
                        tau,
                        value: vals[j],
                    },
                    (None, _) if vals[j] < refine_below * scale => {
                        let (tm, value) =
                            self.brent(r, item, t, (taus[j - 1].0, taus[j + 1].0), (tau, vals[j]));
                        Found {
                            candidate: Candidate::Interior(tm),
                            tau: tm,
                            value,
                        }
                    }
                    (None, _) => {
                        // Far from zero one parabolic step is enough: the row's slope error is
                        // then small against its `α g`.
                        let (t0, t1, t2) = (taus[j - 1].0, tau, taus[j + 1].0);
                        let (f0, f1, f2) = (vals[j - 1], vals[j], vals[j + 1]);
                        let num = (t1 - t0).powi(2) * (f1 - f2) - (t1 - t2).powi(2) * (f1 - f0);
                        let den = (t1 - t0) * (f1 - f2) - (t1 - t2) * (f1 - f0);
                        let tp = if den != 0.0 { t1 - 0.5 * num / den } else { t1 };
                        let (tm, value) = if tp > t0 && tp < t2 {
                            let fp = self.value(r, item, t, tp);
                            if fp < f1 {
                                (tp, fp)
                            } else {
                                (t1, f1)
                            }
                        } else {
                            (t1, f1)
                        };
                        // The step found a deeper trough than the grid saw: refine it too.
                        let (tm, value) = if value < refine_below * scale {
                            self.brent(r, item, t, (t0, t2), (tm, value))
                        } else {
                            (tm, value)
                        };
                        Found {
                            candidate: Candidate::Interior(tm),
                            tau: tm,
                            value,
                        }
                    }
                };
                out.push(found);
            }
            if tail_inside {
                out.push(Found {
                    candidate: Candidate::Tail,
                    tau: tau_h,
                    value: tail,
                });
            }
            out.dedup_by(|a, b| a.candidate == b.candidate);
        }
    }

    /// The CBF rows of the items' minima (`found[q]` for `items[q]`): `(a, c)` with
    /// `a · u̇ + c ≥ 0`, from the state `(x, u)` at time `t` (`xdot = h(x, u)`), appended to
    /// `out` item by item. One dual-number rollout serves them all.
    #[allow(clippy::too_many_arguments)]
    pub fn rows_items(
        &self,
        items: &[Item],
        x: &[f64; 4],
        u: &[f64; 2],
        xdot: &[f64; 4],
        t: f64,
        found: &[Vec<Found>],
        out: &mut Vec<([f64; 2], f64)>,
    ) {
        if found.iter().all(|f| f.is_empty()) {
            return;
        }
        type D3 = Dn<3>;
        let xd: [D3; 4] = std::array::from_fn(|i| D3::new(x[i], [0.0, 0.0, xdot[i]]));
        let ud = [
            D3::new(u[0], [1.0, 0.0, 0.0]),
            D3::new(u[1], [0.0, 1.0, 0.0]),
        ];
        let td = D3::new(t, [0.0, 0.0, 1.0]);
        let r = Rollout::new(self.law, self.wheelbase, xd, ud);
        for (item, fq) in items.iter().zip(found) {
            let floor = self.tuning.tolerance * item_scale(item);
            for f in fq {
                let g = self.value_generic(&r, item, &td, f);
                out.push((
                    [g.eps[0], g.eps[1]],
                    g.eps[2] + self.tuning.gain * (g.re + floor),
                ));
            }
        }
    }

    /// The CBF rows of `item`'s minima `found` (see [`Self::rows_items`]).
    #[allow(clippy::too_many_arguments)]
    pub fn rows(
        &self,
        item: &Item,
        x: &[f64; 4],
        u: &[f64; 2],
        xdot: &[f64; 4],
        t: f64,
        found: &[Found],
        out: &mut Vec<([f64; 2], f64)>,
    ) {
        self.rows_items(
            std::slice::from_ref(item),
            x,
            u,
            xdot,
            t,
            &[found.to_vec()],
            out,
        );
    }

    /// The CBF row of one minimum (see [`Self::rows`]).
    pub fn row(
        &self,
        item: &Item,
        x: &[f64; 4],
        u: &[f64; 2],
        xdot: &[f64; 4],
        t: f64,
        found: &Found,
    ) -> ([f64; 2], f64) {
        let mut out = Vec::with_capacity(1);
        self.rows(item, x, u, xdot, t, std::slice::from_ref(found), &mut out);
        out[0]
    }

    /// `g` at a minimum, generic: interior minima at their fixed `τ`, boundaries at their own
    /// (state-dependent) time.
    pub fn value_generic<S: Real>(&self, r: &Rollout<S>, item: &Item, t: &S, found: &Found) -> S {
        self.value_generic_with(r, item, t, found, &self.gains(), None)
    }

    /// [`Self::value_generic`] with the gains given (for their derivatives) and, for an
    /// interior minimum, its time given (for the derivatives of the minimiser).
    pub fn value_generic_with<S: Real>(
        &self,
        r: &Rollout<S>,
        item: &Item,
        t: &S,
        found: &Found,
        gains: &[S; 2],
        interior_tau: Option<S>,
    ) -> S {
        let tau_h = r.horizon(self.tuning.residual);
        let at = |tau: S| {
            let p = r.at(&tau);
            self.g_at_with(item, &p, &(t.clone() + tau.clone()), &tau, false, gains)
        };
        match found.candidate {
            Candidate::Interior(tau) => at(interior_tau.unwrap_or_else(|| S::cst(tau))),
            Candidate::Tail => self.tail_min_with(r, item, t, &tau_h, gains).0,
            Candidate::At(b) => {
                let tb = match b {
                    Boundary::Now => S::cst(0.0),
                    Boundary::SteerBand => r.t_steer_band().clone(),
                    Boundary::SpeedBand => r.t_speed_band().clone(),
                    Boundary::Horizon => tau_h,
                };
                if tb.value() <= 0.0 {
                    at(S::cst(0.0))
                } else {
                    at(tb)
                }
            }
        }
    }
}

/// A certificate row with its derivatives with respect to `w = (px, py, θ, v, δ, a, p1, p2)`,
/// for training through it: `a · u̇ + c ≥ 0`, `∂a_k/∂w_j = da[k][j]`, `∂c/∂w_j = dc[j]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RowGradient {
    /// `a`.
    pub a: [f64; 2],
    /// `c`.
    pub c: f64,
    /// `∂a/∂w`.
    pub da: [[f64; 8]; 2],
    /// `∂c/∂w`.
    pub dc: [f64; 8],
}

impl Certificate<'_> {
    /// The row of `found` (a minimum of `item`'s certificate at `(x, u, t)`) and its derivatives
    /// with respect to the state, the controls and the gains: second derivatives of `g` by nested
    /// dual numbers, with the drift direction `h(x, u)` (`xdot`, Jacobian `jac[i][j] = ∂h_i/∂w_j`
    /// for `j < 6`) differentiated too, and, at an interior minimum, the minimiser's own
    /// sensitivity `∂τ*/∂w = −(∂²g/∂τ∂w) / (∂²g/∂τ²)`.
    #[allow(clippy::too_many_arguments)]
    pub fn row_gradient(
        &self,
        item: &Item,
        x: &[f64; 4],
        u: &[f64; 2],
        xdot: &[f64; 4],
        jac: &[[f64; 6]; 4],
        t: f64,
        found: &Found,
    ) -> RowGradient {
        use nalgebra::{Const, SVector};
        use num_dual::{Derivative, DualSVec64, DualVec};
        // Inner directions: δ, a, the drift (h(x, u), ∂/∂t), τ. Outer: w (8) and τ.
        type Inner = DualSVec64<4>;
        type Outer = DualVec<Inner, Const<9>>;
        let inner = |re: f64, eps: [f64; 4]| Inner::new(re, Derivative::some(SVector::from(eps)));
        let outer =
            |re: Inner, eps: [Inner; 9]| Outer::new(re, Derivative::some(SVector::from(eps)));
        let zero = || Inner::from(0.0);
        let xd: [Outer; 4] = std::array::from_fn(|i| {
            let eps: [Inner; 9] = std::array::from_fn(|j| {
                let jv = if j < 6 { jac[i][j] } else { 0.0 };
                inner(if j == i { 1.0 } else { 0.0 }, [0.0, 0.0, jv, 0.0])
            });
            outer(inner(x[i], [0.0, 0.0, xdot[i], 0.0]), eps)
        });
        let ud: [Outer; 2] = std::array::from_fn(|k| {
            let mut d = [0.0; 4];
            d[k] = 1.0;
            let eps: [Inner; 9] =
                std::array::from_fn(|j| Inner::from(if j == 4 + k { 1.0 } else { 0.0 }));
            outer(inner(u[k], d), eps)
        });
        let td = outer(
            inner(t, [0.0, 0.0, 1.0, 0.0]),
            std::array::from_fn(|_| zero()),
        );
        let gain = |re: f64, j: usize| {
            let eps: [Inner; 9] =
                std::array::from_fn(|i| Inner::from(if i == j { 1.0 } else { 0.0 }));
            outer(Inner::from(re), eps)
        };
        let gains = [gain(self.gains.p1, 6), gain(self.gains.p2, 7)];
        let interior = match found.candidate {
            Candidate::Interior(tau) => Some(outer(
                inner(tau, [0.0, 0.0, 0.0, 1.0]),
                std::array::from_fn(|j| Inner::from(if j == 8 { 1.0 } else { 0.0 })),
            )),
            _ => None,
        };
        let is_interior = interior.is_some();
        let r = Rollout::new(self.law, self.wheelbase, xd, ud);
        let g = self.value_generic_with(&r, item, &td, found, &gains, interior);
        let part = |d: &Inner, k: usize| d.eps.0.as_ref().map_or(0.0, |e| e[k]);
        let eps: Vec<Inner> = match &g.eps.0 {
            Some(e) => e.iter().cloned().collect(),
            None => vec![zero(); 9],
        };
        let floor = self.tuning.tolerance * item_scale(item);
        let alpha = self.tuning.gain;
        let g_re = &g.re;
        let a = [part(g_re, 0), part(g_re, 1)];
        let c = part(g_re, 2) + alpha * (g_re.re + floor);
        // ∂τ*/∂w_j at an interior minimum (zero at a kink, the horizon or now, whose times are
        // already functions of the state inside the rollout).
        let dtau: [f64; 8] = if is_interior {
            let gtt = part(&eps[8], 3);
            std::array::from_fn(|j| {
                if gtt > 0.0 {
                    -part(&eps[j], 3) / gtt
                } else {
                    0.0
                }
            })
        } else {
            [0.0; 8]
        };
        let mut da = [[0.0; 8]; 2];
        let mut dc = [0.0; 8];
        for j in 0..8 {
            for (k, dak) in da.iter_mut().enumerate() {
                dak[j] = part(&eps[j], k) + part(&eps[8], k) * dtau[j];
            }
            dc[j] = part(&eps[j], 2)
                + part(&eps[8], 2) * dtau[j]
                + alpha * (eps[j].re + part(g_re, 3) * dtau[j]);
        }
        RowGradient { a, c, da, dc }
    }
}

impl Certificate<'_> {
    /// Refines every interior minimum of `found` (from [`Self::minima_refined`] at `(x, u, t)`)
    /// to the root of `∂g/∂τ` by Newton's method on an exact slope (a dual number in `τ`): the
    /// value search locates a flat minimum only to `√ε` of its time, and training differentiates
    /// the rows at the minimiser, where an error in `τ` times `∂a/∂τ` would show.
    pub fn polish(
        &self,
        x: &[f64; 4],
        u: &[f64; 2],
        t: f64,
        items: &[Item],
        found: &mut [Vec<Found>],
    ) {
        type D1 = Dn<1>;
        let r = Rollout::new(self.law, self.wheelbase, x.map(D1::cst), u.map(D1::cst));
        let slope = |item: &Item, tau: f64| {
            let tv = D1::var(tau, 0);
            let g = self.g_at(item, &r.at(&tv), &(tv + t), &tv, false);
            (g.re, g.eps[0])
        };
        for (item, fq) in items.iter().zip(found.iter_mut()) {
            for f in fq.iter_mut() {
                let Candidate::Interior(mut tau) = f.candidate else {
                    continue;
                };
                for _ in 0..4 {
                    let d = 1e-5 * (1.0 + tau);
                    let (_, s0) = slope(item, tau);
                    let (_, sp) = slope(item, tau + d);
                    let (_, sm) = slope(item, (tau - d).max(0.0));
                    let g2 = (sp - sm) / (tau + d - (tau - d).max(0.0));
                    if g2.is_nan() || g2 <= 0.0 {
                        break;
                    }
                    let step = (s0 / g2).clamp(-1e-3, 1e-3);
                    tau = (tau - step).max(0.0);
                    if step.abs() < 1e-13 * (1.0 + tau) {
                        break;
                    }
                }
                let (value, _) = slope(item, tau);
                *f = Found {
                    candidate: Candidate::Interior(tau),
                    tau,
                    value,
                };
            }
        }
    }
}
