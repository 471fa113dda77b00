//! Backup manoeuvres: feedback laws for `u̇` that never leave the control-bound rows' box, and
//! their closed-loop motion in closed form (the steering transient by Chebyshev series).
//!
//! A backup law is a pair of Lipschitz feedbacks strictly inside the box
//! `−k(u − u_lo) ≤ u̇ ≤ k(u_hi − u)`:
//!
//! * **steering** toward a target `δ_s`: with `e = δ − δ_s`, `δ̇ = −c_δ sat(e / w_δ)` — a ramp at
//!   the rate `c_δ` far from the target, then `e` decays as `e^{−(c_δ / w_δ) τ}` inside the band
//!   `|e| < w_δ`; `c_δ < k · min(δ_hi − δ_s, δ_s − δ_lo)` keeps it inside the box. Once `|e|` is
//!   below `10⁻⁶` rad the path is taken as the circle of `δ_s` (the *steering end*; the angle
//!   and its rate themselves follow the law exactly);
//! * **speed** toward a target `v_T`: with the coast speed `w = v + a / k_b` and `e_w = w − v_T`,
//!   `ȧ = k_b (a_T − a)`, `a_T = −a_b sat(e_w / W)`, for which `ẇ = a_T`: `w` moves to `v_T` at
//!   the rate `a_b`, then within `W` of it decays exponentially, and `a → 0`, `v → v_T`
//!   (`v_T = 0`: a stop). `a_b < a_hi`, `k_b < k` keep it inside the box.
//!
//! Both rates are continuous functions of the state, so the motion, and every quantity along
//! it, is continuous in the state and in time. `δ(τ)`, `a(τ)`, `v(τ)` and the arc length `s(τ)`
//! are closed-form (sums of exponentials); after the steering end the path is a circle or a line
//! of curvature `tan δ_s / l`, so the pose is closed-form too; before it the heading and position
//! are integrated as Chebyshev series on pieces of at most 0.5 s, cut where the laws change
//! form (so that every piece is smooth).

use super::cheb;
use crate::filter::ControlBounds;
use crate::hocbf::EgoTrig;
use crate::obstacle::Obstacle;
use crate::real::Real;

/// Where a backup steers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Steer {
    /// To this angle, rad.
    To(f64),
    /// Holds the angle: `δ̇ = 0` (the path is the circle of the current angle).
    Hold,
}

/// What speed a backup settles to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Speed {
    /// Come to rest.
    Stop,
    /// This much faster than the fastest obstacle, m/s.
    AboveObstacles(f64),
    /// The coast speed `w = v + a / k_b` when the law is chosen, moved (up when `faster`, else
    /// down, but not below rest) until it is at least `margin` m/s from every obstacle's speed.
    ///
    /// The target is fixed when the law is resolved, not re-read from the state: a law that
    /// kept the *current* coast speed would have a certificate discontinuous at a matched speed
    /// (a vehicle behind at the ego's limit speed catches up after an arbitrarily long time when
    /// the ego is a hair slower, never when it is a hair faster), and no row can follow a jump.
    /// With the margin, the limit relative velocity to every obstacle is at least `margin` (or
    /// exactly zero for a stop beside an obstacle at rest, whatever the state), so the tail's
    /// minimum moves continuously with the state.
    Near {
        /// The least difference from each obstacle's speed, m/s.
        margin: f64,
        /// Which way the coast speed is moved out of an obstacle's band.
        faster: bool,
    },
}

/// One entry of the backup library, resolved into a [`BackupLaw`] when chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackupSpec {
    /// Its name in reports.
    pub name: &'static str,
    /// Steering.
    pub steer: Steer,
    /// Speed.
    pub speed: Speed,
}

/// The least difference between a cruising law's target speed and any obstacle's, m/s.
pub const NEAR_MARGIN: f64 = 0.5;

/// The default library: stop while veering gently or firmly to the left (the side the
/// case study's disk leaves open), stop holding the current steering, and drive straight on at
/// a speed above the obstacles', or near the current one but clear of every obstacle's (just
/// faster or just slower).
pub fn default_library() -> Vec<BackupSpec> {
    vec![
        BackupSpec {
            name: "stop, veer left 0.1",
            steer: Steer::To(0.1),
            speed: Speed::Stop,
        },
        BackupSpec {
            name: "stop, veer left 0.25",
            steer: Steer::To(0.25),
            speed: Speed::Stop,
        },
        BackupSpec {
            name: "stop, hold steering",
            steer: Steer::Hold,
            speed: Speed::Stop,
        },
        BackupSpec {
            name: "straight on, faster than the obstacles",
            steer: Steer::To(0.0),
            speed: Speed::AboveObstacles(6.0),
        },
        BackupSpec {
            name: "straight on, this speed or just faster",
            steer: Steer::To(0.0),
            speed: Speed::Near {
                margin: NEAR_MARGIN,
                faster: true,
            },
        },
        BackupSpec {
            name: "straight on, this speed or just slower",
            steer: Steer::To(0.0),
            speed: Speed::Near {
                margin: NEAR_MARGIN,
                faster: false,
            },
        },
    ]
}

/// The tuning of the laws, relative to the control-bound box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LawTuning {
    /// `c_δ` as a fraction of its largest in-box value `k · min(δ_hi − δ_s, δ_s − δ_lo)` (0.9).
    pub steer_rate: f64,
    /// The steering band `w_δ`, rad (0.1).
    pub steer_band: f64,
    /// `a_b` as a fraction of the enforced acceleration bound (0.98).
    pub accel: f64,
    /// The speed band `W`, m/s (1).
    pub speed_band: f64,
    /// `k_b` as a fraction of the bound rows' gain `k` (0.95).
    pub lag: f64,
}

impl Default for LawTuning {
    fn default() -> Self {
        Self {
            steer_rate: 0.9,
            steer_band: 0.1,
            accel: 0.98,
            speed_band: 1.0,
            lag: 0.95,
        }
    }
}

/// A resolved backup law (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackupLaw {
    /// Holds the steering angle (`δ̇ = 0`); then [`Self::delta_s`] is only the angle it had when
    /// chosen.
    pub hold_steer: bool,
    /// Steering target `δ_s`, rad.
    pub delta_s: f64,
    /// Ramp rate `c_δ > 0`, rad/s.
    pub steer_rate: f64,
    /// Steering band `w_δ > 0`, rad.
    pub steer_band: f64,
    /// Target speed `v_T`, m/s.
    pub v_target: f64,
    /// Acceleration magnitude `a_b > 0` far from the target speed, m/s².
    pub accel: f64,
    /// Speed band `W > 0`, m/s.
    pub speed_band: f64,
    /// Lag `k_b > 0`, 1/s.
    pub lag: f64,
}

impl BackupLaw {
    /// The decay rate `c_δ / w_δ` of the steering error inside its band, 1/s.
    pub fn steer_decay(&self) -> f64 {
        self.steer_rate / self.steer_band
    }

    /// The decay rate `a_b / W` of the coast-speed error inside its band, 1/s.
    pub fn speed_decay(&self) -> f64 {
        self.accel / self.speed_band
    }

    /// The law's `u̇` at `(v, δ, a)` (the feedback the rollout integrates).
    pub fn rate(&self, v: f64, u: [f64; 2]) -> [f64; 2] {
        let sat = |x: f64| x.clamp(-1.0, 1.0);
        let steer = if self.hold_steer {
            0.0
        } else {
            -self.steer_rate * sat((u[0] - self.delta_s) / self.steer_band)
        };
        let ew = v + u[1] / self.lag - self.v_target;
        let a_t = -self.accel * sat(ew / self.speed_band);
        [steer, self.lag * (a_t - u[1])]
    }

    /// Whether the law has no steering transient (it holds the angle): its rollout is
    /// closed-form throughout, the cheapest to certify.
    pub fn transient_free(&self) -> bool {
        self.hold_steer
    }

    /// Whether its limit motion is one the certificate's tail handles: at rest, or straight.
    pub fn limit_supported(&self) -> bool {
        self.v_target == 0.0 || (!self.hold_steer && self.delta_s == 0.0)
    }
}

impl BackupSpec {
    /// The law for an ego at `(v, δ, a)` among `obstacles`, inside `bounds`.
    pub fn resolve(
        &self,
        tuning: &LawTuning,
        bounds: &ControlBounds,
        v: f64,
        u: [f64; 2],
        obstacles: &[Obstacle],
    ) -> BackupLaw {
        let (dlo, dhi) = bounds.enforced(0);
        let (alo, ahi) = bounds.enforced(1);
        // Keep the steering target strictly inside the box so that the ramp has a rate.
        let inner = 0.05 * (dhi - dlo);
        let delta_s = match self.steer {
            Steer::To(d) => d,
            Steer::Hold => u[0],
        }
        .clamp(dlo + inner, dhi - inner);
        // Holding an angle near a bound leaves the bound row no room (`δ̇ = 0 = k (δ_hi − δ)` at
        // the bound; an integrator's trial state a hair past it makes the row infeasible for the
        // law): there the law steers back into the inner box instead. Within one period `δ`
        // cannot cross from the inner box to the bound (the bound row lets it approach only as
        // `e^{−k t}`), so a law that holds keeps room `≥ 0.9 k · inner` for its whole period.
        let hold_steer = self.steer == Steer::Hold && delta_s == u[0];
        let k = bounds.gain;
        let steer_rate = tuning.steer_rate * k * (dhi - delta_s).min(delta_s - dlo);
        let accel = tuning.accel * ahi.min(-alo);
        let lag = tuning.lag * k;
        let v_target = match self.speed {
            Speed::Stop => 0.0,
            Speed::AboveObstacles(dv) => {
                obstacles.iter().map(|o| o.vx).fold(0.0_f64, f64::max) + dv
            }
            Speed::Near { margin, faster } => near_speed(v + u[1] / lag, obstacles, margin, faster),
        };
        BackupLaw {
            hold_steer,
            delta_s,
            steer_rate,
            steer_band: tuning.steer_band,
            v_target,
            accel,
            speed_band: tuning.speed_band,
            lag,
        }
    }
}

/// `w` moved up (`faster`) or down (not below 0) until it is at least `margin` from every
/// obstacle's speed: the nearest such speed on that side. (The ego's limit velocity differs
/// from an obstacle's velocity `c` by at least `|v_T − |c||`.)
fn near_speed(w: f64, obstacles: &[Obstacle], margin: f64, faster: bool) -> f64 {
    let mut v = w.max(0.0);
    // Each pass moves `v` monotonically past one band; `obstacles.len()` passes suffice.
    for _ in 0..=obstacles.len() {
        let mut speeds = obstacles.iter().map(|o| o.vx.hypot(o.vy));
        let Some(c) = speeds.find(|c| (v - c).abs() < margin) else {
            break;
        };
        v = if faster {
            c + margin
        } else {
            (c - margin).max(0.0)
        };
        if !faster && v == 0.0 {
            // At rest the limit relative velocity to each obstacle is its own, whatever the
            // state: the tail is continuous there even inside a band.
            break;
        }
    }
    v
}

fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The speed law's state at a time.
#[derive(Clone, Debug)]
struct SpeedPoint<S> {
    v: S,
    a: S,
    adot: S,
    s: S,
    /// The coast-speed error `e_w`.
    ew: S,
}

/// One Chebyshev piece of the steering transient: heading and position as series.
#[derive(Clone, Debug)]
struct Piece<S> {
    t0: S,
    t1: S,
    theta: [S; cheb::N + 1],
    px: [S; cheb::N + 1],
    py: [S; cheb::N + 1],
}

/// The ego's state along a backup law from `(x0, u0)`: [`Rollout::at`] gives `(x, u, u̇)` at
/// any `τ ≥ 0`.
#[derive(Clone, Debug)]
pub struct Rollout<S> {
    law: BackupLaw,
    l: f64,
    x0: [S; 4],
    u0: [S; 2],
    /// The steering and speed targets (the current angle for a law that holds it).
    delta_s: S,
    v_target: S,
    /// Steering: sign of the initial error, end of the ramp (band entry), error there, end.
    steer_sign: f64,
    t_band: S,
    e_band: S,
    t_steer: S,
    /// Speed: sign of the initial error, band entry, the state there.
    speed_sign: f64,
    t_speed: S,
    at_band: SpeedPoint<S>,
    pieces: Vec<Piece<S>>,
    /// Pose and arc length at the steering end, `sin`/`cos` of its heading, `tan δ_s`.
    pose_end: [S; 3],
    s_end: S,
    kappa: S,
    end_trig: (S, S),
    tan_s: S,
}

/// `(x, u, u̇)` at a point of a rollout.
#[derive(Clone, Debug)]
pub struct RolloutPoint<S> {
    /// `(px, py, θ, v)`.
    pub x: [S; 4],
    /// `(δ, a)`.
    pub u: [S; 2],
    /// `u̇` of the backup law.
    pub nu: [S; 2],
    /// `cos θ`, `sin θ`, `tan δ` (for the items' chains).
    pub trig: EgoTrig<S>,
}

/// The steering error below which the angle is taken as its target, rad.
const STEER_RESIDUAL: f64 = 1e-6;
/// The longest Chebyshev piece, s.
const PIECE: f64 = 0.5;

impl<S: Real> Rollout<S> {
    /// The motion of `law` for the bicycle of wheelbase `l` from `(x0, u0)`.
    pub fn new(law: BackupLaw, l: f64, x0: [S; 4], u0: [S; 2]) -> Self {
        let delta_s = if law.hold_steer {
            u0[0].clone()
        } else {
            S::cst(law.delta_s)
        };
        let w0 = x0[3].clone() + u0[1].clone() / law.lag;
        let v_target = S::cst(law.v_target);
        let e0 = u0[0].clone() - delta_s.clone();
        let steer_sign = if law.hold_steer {
            0.0
        } else {
            sign(e0.value())
        };
        let mag = e0.clone() * steer_sign;
        let (t_band, e_band) = if mag.value() > law.steer_band {
            (
                (mag - law.steer_band) / law.steer_rate,
                S::cst(steer_sign * law.steer_band),
            )
        } else {
            (S::cst(0.0), e0.clone())
        };
        let eb = e_band.value().abs();
        let t_steer = if eb > STEER_RESIDUAL {
            t_band.clone() + (e_band.clone() * steer_sign / STEER_RESIDUAL).ln() / law.steer_decay()
        } else {
            t_band.clone()
        };
        let ew0 = w0 - v_target.clone();
        let speed_sign = sign(ew0.value());
        let emag = ew0.clone() * speed_sign;
        let t_speed = if emag.value() > law.speed_band {
            (emag - law.speed_band) / law.accel
        } else {
            S::cst(0.0)
        };
        let zero = || S::cst(0.0);
        let tan_s = delta_s.tan();
        let kappa = tan_s.clone() / l;
        let mut r = Self {
            law,
            l,
            x0: x0.clone(),
            u0,
            delta_s,
            v_target,
            steer_sign,
            t_band,
            e_band,
            t_steer: t_steer.clone(),
            speed_sign,
            t_speed: t_speed.clone(),
            at_band: SpeedPoint {
                v: zero(),
                a: zero(),
                adot: zero(),
                s: zero(),
                ew: zero(),
            },
            pieces: Vec::new(),
            pose_end: [x0[0].clone(), x0[1].clone(), x0[2].clone()],
            s_end: zero(),
            kappa,
            end_trig: x0[2].sin_cos(),
            tan_s,
        };
        r.at_band = r.speed_saturated(&t_speed);
        if t_steer.value() > 0.0 {
            let mut cuts = vec![S::cst(0.0)];
            for c in [r.t_band.clone(), t_speed] {
                if c.value() > 0.0 && c.value() < t_steer.value() {
                    cuts.push(c);
                }
            }
            cuts.push(t_steer.clone());
            cuts.sort_by(|a, b| a.value().total_cmp(&b.value()));
            let mut pose = [x0[0].clone(), x0[1].clone(), x0[2].clone()];
            for w in cuts.windows(2) {
                let len = w[1].value() - w[0].value();
                let n = ((len / PIECE).ceil() as usize).max(1);
                for i in 0..n {
                    let f0 = i as f64 / n as f64;
                    let f1 = (i + 1) as f64 / n as f64;
                    let a = w[0].clone() * (1.0 - f0) + w[1].clone() * f0;
                    let b = w[0].clone() * (1.0 - f1) + w[1].clone() * f1;
                    let piece = r.piece(&a, &b, &pose);
                    let one = S::cst(1.0);
                    pose = [
                        cheb::eval(&piece.px, &one),
                        cheb::eval(&piece.py, &one),
                        cheb::eval(&piece.theta, &one),
                    ];
                    r.pieces.push(piece);
                }
            }
            r.end_trig = pose[2].sin_cos();
            r.pose_end = pose;
            r.s_end = r.speed_at(&t_steer).s;
        }
        r
    }

    /// The law being followed.
    pub fn law(&self) -> &BackupLaw {
        &self.law
    }

    /// When the steering ramp reaches the band around its target (0 if it starts inside).
    pub fn t_steer_band(&self) -> &S {
        &self.t_band
    }

    /// The steering end: from here on `δ = δ_s`.
    pub fn t_steer_end(&self) -> &S {
        &self.t_steer
    }

    /// When the coast speed reaches the band around its target (0 if it starts inside).
    pub fn t_speed_band(&self) -> &S {
        &self.t_speed
    }

    /// The saturated speed phase (`a_T = −sign(e_w) a_b`), valid for `τ ≤ t_speed`.
    fn speed_saturated(&self, tau: &S) -> SpeedPoint<S> {
        let k = self.law.lag;
        let at = -self.speed_sign * self.law.accel;
        let (v0, a0) = (self.x0[3].clone(), self.u0[1].clone());
        let e = (tau.clone() * -k).exp();
        let da = a0 - at;
        let one_minus = -e.clone() + 1.0;
        let v = v0.clone() + tau.clone() * at + da.clone() * one_minus.clone() / k;
        let a = da.clone() * e.clone() + at;
        SpeedPoint {
            ew: v.clone() + a.clone() / k - self.v_target.clone(),
            v,
            a,
            adot: da.clone() * e * -k,
            s: v0 * tau.clone()
                + tau.square() * (0.5 * at)
                + da * (tau.clone() - one_minus / k) / k,
        }
    }

    fn speed_at(&self, tau: &S) -> SpeedPoint<S> {
        if tau.value() < self.t_speed.value() {
            return self.speed_saturated(tau);
        }
        let (k, lam, vt) = (self.law.lag, self.law.speed_decay(), self.v_target.clone());
        let b = &self.at_band;
        let sigma = tau.clone() - self.t_speed.clone();
        let el = (sigma.clone() * -lam).exp();
        let ek = (sigma.clone() * -k).exp();
        let kk = b.ew.clone() * (-lam * k / (k - lam));
        let ew = b.ew.clone() * el.clone();
        let a = b.a.clone() * ek.clone() + kk.clone() * (el.clone() - ek.clone());
        let a_t = ew.clone() * -lam;
        let int_el = (-el + 1.0) / lam;
        let int_ek = (-ek + 1.0) / k;
        let s = b.s.clone() + sigma * vt.clone() + b.ew.clone() * int_el.clone()
            - (b.a.clone() * int_ek.clone() + kk * (int_el - int_ek)) / k;
        SpeedPoint {
            v: ew.clone() + vt - a.clone() / k,
            adot: (a_t - a.clone()) * k,
            a,
            s,
            ew,
        }
    }

    /// `δ` and `δ̇` at `τ`.
    fn steer_at(&self, tau: &S) -> (S, S) {
        let tv = tau.value();
        let c = self.law.steer_rate;
        // The angle and its rate follow the law exactly for all time (so that they are smooth
        // in the state); only the pose takes the angle as its target after the steering end.
        if tv < self.t_band.value() {
            let e = self.u0[0].clone() - self.delta_s.clone() - tau.clone() * (self.steer_sign * c);
            return (e + self.delta_s.clone(), S::cst(-self.steer_sign * c));
        }
        let lam = self.law.steer_decay();
        let e = self.e_band.clone() * ((tau.clone() - self.t_band.clone()) * -lam).exp();
        (e.clone() + self.delta_s.clone(), e * -lam)
    }

    fn piece(&self, t0: &S, t1: &S, pose: &[S; 3]) -> Piece<S> {
        let nodes = cheb::nodes();
        let half = (t1.clone() - t0.clone()) * 0.5;
        let mid = (t1.clone() + t0.clone()) * 0.5;
        let taus: [S; cheb::N + 1] = std::array::from_fn(|j| mid.clone() + half.clone() * nodes[j]);
        let v: [S; cheb::N + 1] = std::array::from_fn(|j| self.speed_at(&taus[j]).v);
        let omega: [S; cheb::N + 1] =
            std::array::from_fn(|j| v[j].clone() * self.steer_at(&taus[j]).0.tan() / self.l);
        let mut theta = cheb::integral(&cheb::coefficients(&omega), &half);
        theta[0] = theta[0].clone() + pose[2].clone();
        let th: [S; cheb::N + 1] = std::array::from_fn(|j| cheb::eval(&theta, &S::cst(nodes[j])));
        let vx: [S; cheb::N + 1] = std::array::from_fn(|j| v[j].clone() * th[j].cos());
        let vy: [S; cheb::N + 1] = std::array::from_fn(|j| v[j].clone() * th[j].sin());
        let mut px = cheb::integral(&cheb::coefficients(&vx), &half);
        let mut py = cheb::integral(&cheb::coefficients(&vy), &half);
        px[0] = px[0].clone() + pose[0].clone();
        py[0] = py[0].clone() + pose[1].clone();
        Piece {
            t0: t0.clone(),
            t1: t1.clone(),
            theta,
            px,
            py,
        }
    }

    /// `(px, py, θ)` at `τ`, and `(sin θ, cos θ)`.
    fn pose_at(&self, tau: &S, speed: &SpeedPoint<S>) -> ([S; 3], (S, S)) {
        let tv = tau.value();
        if tv < self.t_steer.value() {
            let piece = self
                .pieces
                .iter()
                .find(|p| tv <= p.t1.value())
                .unwrap_or_else(|| &self.pieces[self.pieces.len() - 1]);
            let x = (tau.clone() * 2.0 - piece.t0.clone() - piece.t1.clone())
                / (piece.t1.clone() - piece.t0.clone());
            let th = cheb::eval(&piece.theta, &x);
            let trig = th.sin_cos();
            return (
                [cheb::eval(&piece.px, &x), cheb::eval(&piece.py, &x), th],
                trig,
            );
        }
        // On the circle: one rotation by half the turn gives the chord's direction, a second
        // the heading.
        let ds = speed.s.clone() - self.s_end.clone();
        let half = self.kappa.clone() * ds.clone() * 0.5;
        let (s2, c2) = half.sin_cos();
        let (se, ce) = self.end_trig.clone();
        let (sm, cm) = (
            se.clone() * c2.clone() + ce.clone() * s2.clone(),
            ce * c2.clone() - se * s2.clone(),
        );
        let sinc = if half.value().abs() < 1e-4 {
            let h2 = half.square();
            S::cst(1.0) - h2.clone() / 6.0 + h2.square() / 120.0
        } else {
            s2.clone() / half.clone()
        };
        let chord = ds * sinc;
        let [px, py, th] = &self.pose_end;
        let trig = (
            sm.clone() * c2.clone() + cm.clone() * s2.clone(),
            cm.clone() * c2 - sm.clone() * s2,
        );
        (
            [
                px.clone() + chord.clone() * cm,
                py.clone() + chord * sm,
                th.clone() + half * 2.0,
            ],
            trig,
        )
    }

    /// The state and the law's rate at `τ ≥ 0`.
    pub fn at(&self, tau: &S) -> RolloutPoint<S> {
        let speed = self.speed_at(tau);
        let (delta, ddot) = self.steer_at(tau);
        let ([px, py, th], (sin, cos)) = self.pose_at(tau, &speed);
        // After the steering end the angle is within 10⁻⁶ of its target: its tangent to first
        // order is exact to rounding.
        let tan_delta = if tau.value() >= self.t_steer.value() {
            let e = delta.clone() - self.delta_s.clone();
            self.tan_s.clone() + e * (self.tan_s.square() + 1.0)
        } else {
            delta.tan()
        };
        RolloutPoint {
            x: [px, py, th, speed.v],
            u: [delta, speed.a],
            nu: [ddot, speed.adot],
            trig: EgoTrig {
                cos,
                sin,
                tan_delta,
            },
        }
    }

    /// The horizon `τ_H` after which the law's motion is its limit motion (at rest, or at the
    /// target speed with the steering held) to within `residual` metres: past the steering end
    /// and the speed band's entry, where the remaining arc of the speed's exponentials has
    /// decayed to `residual`. Along the law it moves with time (`τ_H` of the state `s` seconds on
    /// is `τ_H − s`), so it is a smooth function of the state like the law's switches.
    pub fn horizon(&self, residual: f64) -> S {
        let end = if self.t_steer.value() > self.t_speed.value() {
            self.t_steer.clone()
        } else {
            self.t_speed.clone()
        };
        let p = self.speed_at(&end);
        let (k, lam) = (self.law.lag, self.law.speed_decay());
        let slow = k.min(lam);
        // A bound on the remaining arc ∫ |v − v_T|: both exponentials decay at least at `slow`.
        let mag = |x: &S| x.clone() * sign(x.value());
        let bound = (mag(&p.ew) * (1.0 + lam / (k - lam).abs()) + mag(&p.a) / k) / slow;
        if bound.value() > residual {
            end + (bound / residual).ln() / slow
        } else {
            end
        }
    }

    /// The limit motion `σ` after `τ_h`: the state at `τ_h` moving on at the target speed
    /// along its heading, `u = (δ_s, 0)`, `u̇ = 0` (used where the path is straight or the ego at
    /// rest).
    pub fn limit_at(&self, tau_h: &S, sigma: &S) -> RolloutPoint<S> {
        let p = self.at(tau_h);
        let [px, py, th, _] = p.x;
        let v = self.v_target.clone();
        let (cos, sin) = (p.trig.cos, p.trig.sin);
        RolloutPoint {
            x: [
                px + v.clone() * cos.clone() * sigma.clone(),
                py + v.clone() * sin.clone() * sigma.clone(),
                th,
                v,
            ],
            u: [self.delta_s.clone(), S::cst(0.0)],
            nu: [S::cst(0.0), S::cst(0.0)],
            trig: EgoTrig {
                cos,
                sin,
                tan_delta: self.tan_s.clone(),
            },
        }
    }
}
