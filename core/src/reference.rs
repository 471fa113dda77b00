//! Built-in references `y` (the rate the policy asks for) for testing the filter alone.

use crate::obstacle::Obstacle;
use crate::rng::SimRng;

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
