//! The feasibility certificate of a backup law and its QP rows.
//!
//! For a safety item `q` (its dCBF row `a_q · u̇ + c_q ≥ 0`, evaluated with the floor gain
//! `ϑ_F`) and a backup law `B` with rollout `z(τ)`, `u̇_B(τ)` from the state `z` at time `t`:
//!
//! `g_q(τ; z, t) = ρ_q(τ) − m_q(τ)`, `ρ_q(τ) = a_q(z(τ), t + τ) · u̇_B(τ) + c_q(z(τ), t + τ)`,
//! `m_q(τ) = S_q (ε + μ T (1 − e^{−τ/T}))`, and `h_q(z, t) = inf_{τ ≥ 0} g_q(τ; z, t)`.
//!
//! `h_q ≥ 0` says that the backup law, run from here for ever, satisfies item `q`'s dCBF row
//! with a margin at every instant. Along the backup law the future is the same motion, only
//! nearer, so every `g_q(τ; z(s), t + s) = g_q(τ + s; z, t) + m_q(τ + s) − m_q(τ)` grows with
//! `s`: the law satisfies `ḣ_q + α h_q ≥ 0` with room.
//!
//! [`Certificate`] finds the local minima of `τ ↦ g_q` that matter: `g` is continuous, smooth
//! between the times where the laws change form (the steering ramp entering its band, the
//! steering end, the coast speed entering its band), up to the horizon `τ_H` past which the
//! motion is its limit (at rest, or straight at constant speed), where `g` is a quadratic in
//! time, minimised in closed form. A
//! scan on a grid with exact slopes (a dual number in `τ`) brackets the minima and a safeguarded
//! secant refines them; between periods they are tracked by descending from where they were.
//! Each minimum near the infimum becomes a first-order CBF row in `u̇`,
//! `∂g/∂u · u̇ + (∂g/∂x · h(x, u) + ∂g/∂t + α g) ≥ 0`, with the gradient at fixed `τ` for an
//! interior minimum (the envelope theorem) and with the boundary's time moving with the state at
//! a boundary.

use super::backup::{BackupLaw, Rollout, RolloutPoint};
use super::dual::Dn;
use crate::hocbf::{item_chain, Item};
use crate::real::Real;

/// The scan's scalar: a value and its slope in `τ`.
type D1 = Dn<1>;

/// The certificate's numbers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CertificateTuning {
    /// `ϑ_F`: the dCBF gain the certificate assumes; the filter's rows use `max(ϑp, ϑ_F)`, 1/s.
    pub theta_floor: f64,
    /// `α`: the class-K gain of the certificate's own rows, 1/s.
    pub gain: f64,
    /// `ε`: the margin at `τ = 0`, a fraction of the item's scale `S_q`.
    pub margin: f64,
    /// `μ`: the margin's growth rate at `τ = 0`, a fraction of `S_q` per second.
    pub margin_rate: f64,
    /// `T`: the margin's growth time, s.
    pub margin_time: f64,
    /// The scan ends where the law's remaining motion is below this, m.
    pub residual: f64,
    /// Minima within this fraction of `S_q` of the infimum get a row.
    pub row_window: f64,
}

impl Default for CertificateTuning {
    fn default() -> Self {
        Self {
            theta_floor: 2.0,
            gain: 2.0,
            margin: 1e-3,
            margin_rate: 1e-3,
            margin_time: 5.0,
            residual: 1e-6,
            row_window: 0.05,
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

/// `(g, ∂g/∂τ)` at `τ`.
type Slope = (f64, f64);

impl<'a> Certificate<'a> {
    /// `g_q` at a rollout point at `τ` (time `t_abs = t + τ`).
    fn g_at<S: Real>(
        &self,
        item: &Item,
        p: &RolloutPoint<S>,
        t_abs: &S,
        tau: &S,
        limit: bool,
    ) -> S {
        let ch = item_chain(
            self.wheelbase,
            item,
            &p.x,
            &p.u,
            t_abs,
            &S::cst(self.gains.p1),
            &S::cst(self.gains.p2),
            &S::cst(self.tuning.theta_floor),
        );
        let rho = ch.a[0].clone() * p.nu[0].clone() + ch.a[1].clone() * p.nu[1].clone() + ch.c;
        rho - self.margin(item, tau, limit)
    }

    fn margin<S: Real>(&self, item: &Item, tau: &S, limit: bool) -> S {
        let t = &self.tuning;
        let grow = if limit {
            S::cst(1.0)
        } else {
            -(tau.clone() / -t.margin_time).exp() + 1.0
        };
        (grow * (t.margin_rate * t.margin_time) + t.margin) * item_scale(item)
    }

    /// The law's rollout for the scan: a dual number in `τ` gives exact slopes.
    pub fn rollout(&self, x: &[f64; 4], u: &[f64; 2]) -> Rollout<D1> {
        let c = |v: f64| D1::cst(v);
        Rollout::new(
            self.law,
            self.wheelbase,
            [c(x[0]), c(x[1]), c(x[2]), c(x[3])],
            [c(u[0]), c(u[1])],
        )
    }

    /// `(g, ∂g/∂τ)` at `τ`.
    fn slope(&self, r: &Rollout<D1>, item: &Item, t: f64, tau: f64) -> Slope {
        let tv = D1::var(tau, 0);
        let p = r.at(&tv);
        let g = self.g_at(item, &p, &(tv + t), &tv, false);
        (g.re, g.eps[0])
    }

    /// The minimum over `σ ≥ 0` of the limit motion from `τ_H`, and whether it lies inside
    /// (`σ* > 0`).
    fn tail_min<S: Real>(&self, r: &Rollout<S>, item: &Item, t: &S, tau_h: &S) -> (S, bool) {
        if !self.law.limit_supported() {
            return (S::cst(MINUS_INF), true);
        }
        let q: [S; 3] = std::array::from_fn(|k| {
            let sigma = S::cst(k as f64);
            let p = r.limit_at(tau_h, &sigma);
            self.g_at(
                item,
                &p,
                &(t.clone() + tau_h.clone() + k as f64),
                tau_h,
                true,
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

    fn segments(&self, r: &Rollout<D1>, tau_h: f64) -> Vec<Segment> {
        let mut cuts = vec![(0.0, Boundary::Now), (tau_h, Boundary::Horizon)];
        // The steering end is not a kink (there `δ̇` is 10⁻⁹ of its scale): the law's form
        // changes only where a rate's derivative jumps.
        for (t, b) in [
            (r.t_steer_band().re, Boundary::SteerBand),
            (r.t_speed_band().re, Boundary::SpeedBand),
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

    /// The minimum of `g` on `[a, b]` inside a segment, given `g'(a) < 0 < g'(b)`: a secant on
    /// the slope, safeguarded by bisection.
    #[allow(clippy::too_many_arguments)]
    fn bracketed(
        &self,
        r: &Rollout<D1>,
        item: &Item,
        t: f64,
        mut a: (f64, Slope),
        mut b: (f64, Slope),
    ) -> (f64, f64) {
        let mut best = if a.1 .0 < b.1 .0 {
            (a.0, a.1 .0)
        } else {
            (b.0, b.1 .0)
        };
        for _ in 0..40 {
            let (sa, sb) = (a.1 .1, b.1 .1);
            let mut tau = a.0 - sa * (b.0 - a.0) / (sb - sa);
            let w = b.0 - a.0;
            if !(tau > a.0 + 0.05 * w && tau < b.0 - 0.05 * w) {
                tau = 0.5 * (a.0 + b.0);
            }
            let s = self.slope(r, item, t, tau);
            if s.0 < best.1 {
                best = (tau, s.0);
            }
            if s.1 < 0.0 {
                a = (tau, s);
            } else {
                b = (tau, s);
            }
            if b.0 - a.0 < 1e-9 || s.1.abs() < 1e-10 * item_scale(item) {
                break;
            }
        }
        best
    }

    /// Descends from `tau` (in segment `i`) to a local minimum, across kinks where `g` keeps
    /// falling: an interior minimum, a kink, or the tail's minimum.
    #[allow(clippy::too_many_arguments)]
    fn descend(
        &self,
        r: &Rollout<D1>,
        item: &Item,
        t: f64,
        tau: f64,
        mut i: usize,
        segments: &[Segment],
        tail: (f64, bool),
        max_walk: f64,
        out: &mut Vec<Found>,
    ) {
        let origin = tau;
        let kink = |b: Boundary, tau: f64, value: f64| Found {
            candidate: Candidate::At(b),
            tau,
            value,
        };
        let mut ends = self.end_slopes(r, item, t, &segments[i]);
        let seg = segments[i];
        let tau = tau.clamp(seg.lo, seg.hi);
        let start = if tau == seg.lo {
            ends.0
        } else if tau == seg.hi {
            ends.1
        } else {
            self.slope(r, item, t, tau)
        };
        let dir = if start.1 < 0.0 { 1.0 } else { -1.0 };
        let (mut a, mut s_a) = (tau, start);
        let mut step = 0.02_f64;
        loop {
            let seg = segments[i];
            let next = a + dir * step;
            if dir > 0.0 && next >= seg.hi {
                let at_hi = ends.1;
                if at_hi.1 > 0.0 {
                    out.push(self.interior(r, item, t, (a, s_a), (seg.hi, at_hi)));
                    return;
                }
                // Still falling at the end: into the next segment, or a minimum at the kink.
                if i + 1 < segments.len() {
                    let next_ends = self.end_slopes(r, item, t, &segments[i + 1]);
                    if next_ends.0 .1 < 0.0 {
                        i += 1;
                        ends = next_ends;
                        (a, s_a) = (segments[i].lo, ends.0);
                        step = 0.02;
                        continue;
                    }
                    out.push(kink(seg.hi_b, seg.hi, at_hi.0));
                } else if tail.1 {
                    out.push(Found {
                        candidate: Candidate::Tail,
                        tau: seg.hi,
                        value: tail.0,
                    });
                } else {
                    out.push(kink(seg.hi_b, seg.hi, at_hi.0));
                }
                return;
            }
            if dir < 0.0 && next <= seg.lo {
                let at_lo = ends.0;
                if at_lo.1 < 0.0 {
                    out.push(self.interior(r, item, t, (seg.lo, at_lo), (a, s_a)));
                    return;
                }
                if i > 0 {
                    let prev_ends = self.end_slopes(r, item, t, &segments[i - 1]);
                    if prev_ends.1 .1 > 0.0 {
                        i -= 1;
                        ends = prev_ends;
                        (a, s_a) = (segments[i].hi, ends.1);
                        step = 0.02;
                        continue;
                    }
                }
                out.push(kink(seg.lo_b, seg.lo, at_lo.0));
                return;
            }
            let s_n = self.slope(r, item, t, next);
            if (dir > 0.0 && s_n.1 >= 0.0) || (dir < 0.0 && s_n.1 <= 0.0) {
                let (lo, hi) = if dir > 0.0 {
                    ((a, s_a), (next, s_n))
                } else {
                    ((next, s_n), (a, s_a))
                };
                out.push(self.interior(r, item, t, lo, hi));
                return;
            }
            a = next;
            s_a = s_n;
            if (a - origin).abs() > max_walk {
                return;
            }
            // Doubling, but never past the scan's grid spacing (a dip narrower than the step
            // could be stepped over).
            step = (2.0 * step).min(0.1);
        }
    }

    fn interior(
        &self,
        r: &Rollout<D1>,
        item: &Item,
        t: f64,
        lo: (f64, Slope),
        hi: (f64, Slope),
    ) -> Found {
        let (tau, value) = self.bracketed(r, item, t, lo, hi);
        Found {
            candidate: Candidate::Interior(tau),
            tau,
            value,
        }
    }

    /// `(g, ∂g/∂τ)` just inside each end of a segment (the one-sided slopes at the kinks).
    fn end_slopes(&self, r: &Rollout<D1>, item: &Item, t: f64, seg: &Segment) -> (Slope, Slope) {
        let eps = 1e-9 * (seg.hi - seg.lo).min(1.0);
        (
            self.slope(r, item, t, seg.lo + eps),
            self.slope(r, item, t, seg.hi - eps),
        )
    }

    /// Every local minimum of item `q`'s `g` from the rollout at time `t` (a grid with slopes
    /// brackets them), and the tail's.
    pub fn scan(&self, r: &Rollout<D1>, item: &Item, t: f64, out: &mut Vec<Found>) {
        out.clear();
        let tau_h = r.horizon(self.tuning.residual).re;
        let segments = self.segments(r, tau_h);
        let ends: Vec<(Slope, Slope)> = segments
            .iter()
            .map(|seg| self.end_slopes(r, item, t, seg))
            .collect();
        let (tail, tail_inside) = self.tail_min(r, item, &D1::cst(t), &D1::cst(tau_h));
        for (i, (seg, &(at_lo, at_hi))) in segments.iter().zip(&ends).enumerate() {
            // A kink is a minimum when `g` falls into it and rises out of it.
            let falls_in = i == 0 || ends[i - 1].1 .1 <= 0.0;
            if falls_in && at_lo.1 >= 0.0 {
                out.push(Found {
                    candidate: Candidate::At(seg.lo_b),
                    tau: seg.lo,
                    value: at_lo.0,
                });
            }
            // Grid: 0.1 s apart near the start, wider later.
            let mut prev = (seg.lo, at_lo);
            let mut tau = seg.lo;
            loop {
                tau += (0.1 + 0.05 * tau).min(0.5);
                let last = tau >= seg.hi;
                let s = if last {
                    at_hi
                } else {
                    self.slope(r, item, t, tau)
                };
                let here = if last { seg.hi } else { tau };
                if prev.1 .1 < 0.0 && s.1 >= 0.0 {
                    let (tm, value) = self.bracketed(r, item, t, prev, (here, s));
                    out.push(Found {
                        candidate: Candidate::Interior(tm),
                        tau: tm,
                        value,
                    });
                }
                if last {
                    break;
                }
                prev = (here, s);
            }
            // The horizon: a minimum when the limit motion does not fall further.
            if i + 1 == segments.len() && at_hi.1 < 0.0 && !tail_inside {
                out.push(Found {
                    candidate: Candidate::At(seg.hi_b),
                    tau: seg.hi,
                    value: at_hi.0,
                });
            }
        }
        if tail_inside {
            out.push(Found {
                candidate: Candidate::Tail,
                tau: tau_h,
                value: tail.re,
            });
        }
        if out.is_empty() {
            // No segment (the law is at its limit already) and the tail rises: the minimum is now.
            let s = self.slope(r, item, t, 0.0);
            out.push(Found {
                candidate: Candidate::At(Boundary::Now),
                tau: 0.0,
                value: s.0,
            });
        }
        out.sort_by(|a, b| a.tau.total_cmp(&b.tau));
        out.dedup_by(|a, b| a.candidate == b.candidate);
    }

    /// The minima near those found `elapsed` seconds earlier (`seeds`), at the state of the
    /// rollout `r` at time `t`: each is re-found by descending from where it was.
    pub fn track(
        &self,
        r: &Rollout<D1>,
        item: &Item,
        t: f64,
        elapsed: f64,
        seeds: &[Found],
        out: &mut Vec<Found>,
    ) {
        out.clear();
        let tau_h = r.horizon(self.tuning.residual).re;
        let segments = self.segments(r, tau_h);
        let (tail_value, tail_inside) = self.tail_min(r, item, &D1::cst(t), &D1::cst(tau_h));
        let tail = (tail_value.re, tail_inside);
        if segments.is_empty() {
            // The law is at its limit already: only now and the tail remain.
            let s = self.slope(r, item, t, 0.0);
            out.push(Found {
                candidate: Candidate::At(Boundary::Now),
                tau: 0.0,
                value: s.0,
            });
            if tail_inside {
                out.push(Found {
                    candidate: Candidate::Tail,
                    tau: tau_h,
                    value: tail.0,
                });
            }
            return;
        }
        let inside = |t: f64| Some(t).filter(|&t| t > 0.0 && t < tau_h);
        let boundary_tau = |b: Boundary| match b {
            Boundary::Now => Some(0.0),
            Boundary::SteerBand => inside(r.t_steer_band().re),
            Boundary::SpeedBand => inside(r.t_speed_band().re),
            Boundary::Horizon => Some(tau_h),
        };
        // Every seed, and now (a minimum can always appear at the current state).
        // Interior minima are sought from where they were in time and where they were along
        // the horizon (a minimum can move either way as the state changes); a minimum near now
        // within half a second.
        let mut starts: Vec<(f64, f64)> = Vec::with_capacity(2 * seeds.len() + 1);
        for s in seeds {
            match s.candidate {
                Candidate::Tail => starts.push((tau_h, f64::INFINITY)),
                Candidate::At(b) => starts.push((boundary_tau(b).unwrap_or(0.0), f64::INFINITY)),
                Candidate::Interior(tau) => {
                    let shifted = (tau - elapsed).clamp(0.0, tau_h);
                    starts.push((shifted, f64::INFINITY));
                    if (tau.min(tau_h) - shifted).abs() > 0.01 {
                        starts.push((tau.min(tau_h), f64::INFINITY));
                    }
                }
            }
        }
        starts.push((0.0, 0.5));
        for (tau, walk) in starts {
            // The segment holding `τ` (a kink is descended from both sides).
            for (k, g) in segments.iter().enumerate() {
                if tau >= g.lo && tau <= g.hi {
                    self.descend(r, item, t, tau, k, &segments, tail, walk, out);
                }
            }
        }
        out.sort_by(|a, b| a.tau.total_cmp(&b.tau));
        out.dedup_by(|a, b| match (a.candidate, b.candidate) {
            (Candidate::Interior(x), Candidate::Interior(y)) => (x - y).abs() < 1e-7,
            (x, y) => x == y,
        });
    }

    /// The CBF row of a minimum: `(a, c)` with `a · u̇ + c ≥ 0`, from the state `(x, u)` at
    /// time `t` (`xdot = h(x, u)`).
    pub fn row(
        &self,
        item: &Item,
        x: &[f64; 4],
        u: &[f64; 2],
        xdot: &[f64; 4],
        t: f64,
        found: &Found,
    ) -> ([f64; 2], f64) {
        type D3 = Dn<3>;
        let e = |v: f64, d: [f64; 3]| D3::new(v, d);
        let xd: [D3; 4] = std::array::from_fn(|i| e(x[i], [0.0, 0.0, xdot[i]]));
        let ud = [e(u[0], [1.0, 0.0, 0.0]), e(u[1], [0.0, 1.0, 0.0])];
        let td = e(t, [0.0, 0.0, 1.0]);
        let r = Rollout::new(self.law, self.wheelbase, xd, ud);
        let g = self.value_generic(&r, item, &td, found);
        ([g.eps[0], g.eps[1]], g.eps[2] + self.tuning.gain * g.re)
    }

    /// `g` at a minimum, generic: interior minima at their fixed `τ`, boundaries at their own
    /// (state-dependent) time.
    pub fn value_generic<S: Real>(&self, r: &Rollout<S>, item: &Item, t: &S, found: &Found) -> S {
        let tau_h = r.horizon(self.tuning.residual);
        let at = |tau: S| {
            let p = r.at(&tau);
            self.g_at(item, &p, &(t.clone() + tau.clone()), &tau, false)
        };
        match found.candidate {
            Candidate::Interior(tau) => at(S::cst(tau)),
            Candidate::Tail => self.tail_min(r, item, t, &tau_h).0,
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
