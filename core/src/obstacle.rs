//! The preceding vehicle: a rectangle moving at constant velocity.

use crate::real::Real;

/// A rectangular obstacle (heading along +x) moving at constant velocity:
/// centre `(x0 + vx t, y0 + vy t)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// Centre x at `t = 0`, m.
    pub x0: f64,
    /// Centre y at `t = 0` (its lane centre), m.
    pub y0: f64,
    /// Velocity along x, m/s (the case study: 8–12).
    pub vx: f64,
    /// Velocity along y, m/s (the case study: 0).
    pub vy: f64,
    /// Length along x, m (5).
    pub length: f64,
    /// Width along y, m (2).
    pub width: f64,
}

impl Obstacle {
    /// An obstacle of the case study's size moving along +x at speed `v`.
    pub fn new(x0: f64, y0: f64, v: f64) -> Self {
        Self {
            x0,
            y0,
            vx: v,
            vy: 0.0,
            length: 5.0,
            width: 2.0,
        }
    }

    /// Centre at time `t`, generic so that the barrier can be differentiated in time.
    #[inline]
    pub fn centre<S: Real>(&self, t: &S) -> (S, S) {
        (t.clone() * self.vx + self.x0, t.clone() * self.vy + self.y0)
    }

    /// Centre at time `t` as numbers.
    pub fn centre_at(&self, t: f64) -> (f64, f64) {
        (self.x0 + self.vx * t, self.y0 + self.vy * t)
    }
}
