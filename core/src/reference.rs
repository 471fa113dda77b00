//! Built-in references `y` (the rate the policy asks for) for testing the filter alone.

use crate::obstacle::Obstacle;
use crate::rng::SimRng;
use crate::system::PlanarQuadrotor;

/// Produces the reference control rate `y` that the filter corrects.
pub trait Reference {
    /// Called at the start of each control period (the observation is taken then).
    fn begin_period(&mut self, _t: f64, _x: &[f64], _u: &[f64]) {}
    /// The reference `y` at `(t, x, u)` inside the period.
    fn y(&mut self, t: f64, x: &[f64], u: &[f64], out: &mut [f64]);
    /// The dCBF gain `ϑp` that came with the last `y`, for references that produce one (a
    /// policy with an observation-dependent head); `None` keeps the filter's own.
    fn theta_p(&self) -> Option<f64> {
        None
    }
}

/// Holds the controls: `y = 0`.
#[derive(Clone, Copy, Debug, Default)]
pub struct ZeroReference;

impl Reference for ZeroReference {
    fn y(&mut self, _t: f64, _x: &[f64], _u: &[f64], out: &mut [f64]) {
        out.fill(0.0);
    }
}

/// A person's commands, as a page's keys give them: per control, a commanded rate held until
/// changed, or, where none is commanded (`0`), a return toward rest, `y_j = −centring · u_j`
/// (the wheel comes back to straight, the acceleration to coasting, as when a driver lets go).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriverReference {
    /// The commanded rates `(δ̇, ȧ)`; `0` lets that control return toward rest.
    pub command: [f64; 2],
    /// The return rate where nothing is commanded, 1/s.
    pub centring: f64,
}

impl Default for DriverReference {
    fn default() -> Self {
        Self {
            command: [0.0; 2],
            centring: 2.0,
        }
    }
}

impl Reference for DriverReference {
    fn y(&mut self, _t: f64, _x: &[f64], u: &[f64], out: &mut [f64]) {
        for (j, o) in out.iter_mut().enumerate().take(2) {
            let c = self.command[j];
            *o = if c != 0.0 { c } else { -self.centring * u[j] };
        }
    }
}

/// Drives the ego at the obstacle with full authority: steer toward the obstacle's centre and
/// accelerate flat out, with a rate `y = gain · (u_target − u)` far above what the bounds allow.
#[derive(Clone, Debug)]
pub struct AdversarialReference {
    /// The obstacle to aim at.
    pub obstacle: Obstacle,
    /// Control bounds `(δ_max, a_max)` the targets saturate at.
    pub u_max: [f64; 2],
    /// Rate gain, 1/s (10).
    pub gain: f64,
}

impl AdversarialReference {
    /// Aims at `obstacle` with the bounds `u_max`.
    pub fn new(obstacle: Obstacle, u_max: [f64; 2]) -> Self {
        Self {
            obstacle,
            u_max,
            gain: 10.0,
        }
    }
}

impl Reference for AdversarialReference {
    fn y(&mut self, t: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        let (ox, oy) = self.obstacle.centre_at(t);
        let bearing = libm::atan2(oy - x[1], ox - x[0]);
        let err = (bearing - x[2] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        let delta_target = (4.0 * err).clamp(-self.u_max[0], self.u_max[0]);
        out[0] = self.gain * (delta_target - u[0]);
        out[1] = self.gain * (self.u_max[1] - u[1]);
    }
}

/// Drives the planar quadrotor ([`PlanarQuadrotor`]) at the floor with full authority: it cuts
/// the collective thrust to the rotors' lower bound and rolls toward `roll` (past any tilt limit,
/// so that the thrust leans away from the vertical) as hard as the rotors allow, with a rate
/// `y = gain · (w_target − w)` far above what the bound rows allow.
///
/// The roll is a PD law on `φ` whose torque is put on the rotors with the collective at its
/// minimum: the rotor on the side to lift runs above `w_min`, the other at `w_min`.
#[derive(Clone, Debug)]
pub struct QuadrotorDiveReference {
    /// The vehicle (for its inertia, arm and thrust coefficient).
    pub quadrotor: PlanarQuadrotor,
    /// Rotor speed bounds `(w_min, w_max)`, rad/s, the targets saturate at.
    pub speeds: [f64; 2],
    /// The roll aimed at, rad (1.2: past the tilt limits, toward a flip).
    pub roll: f64,
    /// The roll PD law's gains `(k_φ, k_ω)`, 1/s² and 1/s (100, 20).
    pub roll_gains: [f64; 2],
    /// Rate gain, 1/s (50).
    pub gain: f64,
}

impl QuadrotorDiveReference {
    /// A dive within the rotor speed bounds `speeds = (w_min, w_max)`, rolling toward 1.2 rad.
    pub fn new(quadrotor: PlanarQuadrotor, speeds: [f64; 2]) -> Self {
        Self {
            quadrotor,
            speeds,
            roll: 1.2,
            roll_gains: [100.0, 20.0],
            gain: 50.0,
        }
    }
}

impl Reference for QuadrotorDiveReference {
    fn y(&mut self, _t: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        let q = &self.quadrotor;
        let [lo, hi] = self.speeds;
        let [kp, kd] = self.roll_gains;
        let alpha = kp * (self.roll - x[PlanarQuadrotor::PHI]) - kd * x[PlanarQuadrotor::OMEGA];
        // w1² − w2² for that roll acceleration, on top of the lower bound.
        let extra = (alpha * q.inertia / (q.arm * q.thrust_coefficient)).abs();
        let lifted = (lo * lo + extra).sqrt().min(hi);
        let target = if alpha >= 0.0 {
            [lifted, lo]
        } else {
            [lo, lifted]
        };
        for j in 0..2 {
            out[j] = self.gain * (target[j] - u[j]);
        }
    }
}

/// Saturates the steering to one side and the throttle: `y = gain · (side · δ_max − δ, a_max − a)`,
/// a rate far above what the bounds allow (the stress suite's "steering-saturating" reference).
#[derive(Clone, Debug)]
pub struct SaturatingReference {
    /// `+1` steers left, `−1` right.
    pub side: f64,
    /// Control bounds `(δ_max, a_max)`.
    pub u_max: [f64; 2],
    /// Rate gain, 1/s (10).
    pub gain: f64,
}

impl SaturatingReference {
    /// Steering to `side` (`±1`) within the bounds `u_max`.
    pub fn new(side: f64, u_max: [f64; 2]) -> Self {
        Self {
            side,
            u_max,
            gain: 10.0,
        }
    }
}

impl Reference for SaturatingReference {
    fn y(&mut self, _t: f64, _x: &[f64], u: &[f64], out: &mut [f64]) {
        out[0] = self.gain * (self.side * self.u_max[0] - u[0]);
        out[1] = self.gain * (self.u_max[1] - u[1]);
    }
}

/// Seeded noise: a fresh uniform `y ∈ [−scale, scale]` each period, held over the period.
#[derive(Clone, Debug)]
pub struct RandomReference {
    rng: SimRng,
    /// Half-width of the draw per control.
    pub scale: Vec<f64>,
    current: Vec<f64>,
}

impl RandomReference {
    /// Draws from `seed` with half-widths `scale`.
    pub fn new(seed: u64, scale: Vec<f64>) -> Self {
        let n = scale.len();
        Self {
            rng: SimRng::new(seed),
            scale,
            current: vec![0.0; n],
        }
    }
}

impl Reference for RandomReference {
    fn begin_period(&mut self, _t: f64, _x: &[f64], _u: &[f64]) {
        for (c, s) in self.current.iter_mut().zip(&self.scale) {
            *c = self.rng.uniform(-s, *s);
        }
    }

    fn y(&mut self, _t: f64, _x: &[f64], _u: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&self.current);
    }
}

impl<R: Reference + ?Sized> Reference for Box<R> {
    fn begin_period(&mut self, t: f64, x: &[f64], u: &[f64]) {
        (**self).begin_period(t, x, u);
    }

    fn y(&mut self, t: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        (**self).y(t, x, u, out);
    }

    fn theta_p(&self) -> Option<f64> {
        (**self).theta_p()
    }
}
