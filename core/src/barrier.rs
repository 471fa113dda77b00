//! Safety functions `b(x, t) ≥ 0`.

use crate::obstacle::Obstacle;
use crate::real::Real;
use crate::system::PlanarQuadrotor;

/// A (possibly time-varying) safety function `b(x, t)`: the safe set is `b ≥ 0`.
pub trait Barrier {
    /// `b(x, t)`.
    fn b<S: Real>(&self, x: &[S], t: &S) -> S;
}

/// The case study's disk covering of the preceding vehicle (paper, Sec. V):
///
/// `b(x, t) = (px − x0(t))² + (py − (y0(t) − y_off))² − r²`
///
/// The disk's centre sits `y_off` below the obstacle's centre, so the ego passes on the left (+y).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiskBarrier {
    /// The obstacle the disk covers.
    pub obstacle: Obstacle,
    /// Disk radius `r`, m (15.5).
    pub radius: f64,
    /// Offset `y_off` of the disk's centre below the obstacle's centre, m (12).
    pub y_offset: f64,
    /// Index of `px` in the state vector.
    pub px_index: usize,
    /// Index of `py` in the state vector.
    pub py_index: usize,
}

impl DiskBarrier {
    /// The case study's disk (state indices 0 and 1 for `px`, `py`).
    pub fn new(obstacle: Obstacle, radius: f64, y_offset: f64) -> Self {
        Self {
            obstacle,
            radius,
            y_offset,
            px_index: 0,
            py_index: 1,
        }
    }

    /// The disk's centre at time `t`.
    pub fn centre_at(&self, t: f64) -> (f64, f64) {
        let (x, y) = self.obstacle.centre_at(t);
        (x, y - self.y_offset)
    }
}

impl Barrier for DiskBarrier {
    #[inline]
    fn b<S: Real>(&self, x: &[S], t: &S) -> S {
        let (ox, oy) = self.obstacle.centre(t);
        let dx = x[self.px_index].clone() - ox;
        let dy = x[self.py_index].clone() - oy + self.y_offset;
        dx.square() + dy.square() - self.radius * self.radius
    }
}

/// Safety functions of the planar quadrotor ([`PlanarQuadrotor`], state
/// `(px, pz, φ, vx, vz, ω)`), each affine in the state and of relative degree 2 in the rotor
/// speeds (3 in their rates).
///
/// The floor alone is not enough to filter an adversary: its dCBF row acts only on the collective
/// thrust (`a ∝ cos φ · (w1, w2)`), so a reference that rolls the vehicle over leaves the thrust
/// no vertical authority and the QP infeasible. The two tilt limits keep `|φ| ≤ φ_max`, hence
/// `cos φ ≥ cos φ_max`, through the differential thrust; [`Self::floor_and_tilt`] gives all three.
///
/// ```
/// use dcbf_core::barrier::{Barrier, QuadrotorBarrier};
///
/// let x = [0.0, 1.5, 0.1, 0.0, -1.0, 0.0]; // 1.5 m up, rolled 0.1 rad
/// let b: Vec<f64> = QuadrotorBarrier::floor_and_tilt(0.0, 0.5)
///     .iter()
///     .map(|barrier| barrier.b(&x, &0.0))
///     .collect();
/// assert_eq!(b, [1.5, 0.4, 0.6]);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum QuadrotorBarrier {
    /// Stay above a floor: `b = pz − z_min`, m.
    Floor {
        /// Height of the floor, m.
        z_min: f64,
    },
    /// Roll at most `max` to one side: `b = max − side · φ`, rad (`side = +1`: `φ ≤ max`;
    /// `side = −1`: `φ ≥ −max`). One-sided, so that `∂b/∂φ` never vanishes (a symmetric
    /// `max² − φ²` loses its relative degree at `φ = 0`, where its dCBF row has `a = 0`).
    Tilt {
        /// The largest roll, rad, in `(0, π/2)`.
        max: f64,
        /// `+1` or `−1`.
        side: f64,
    },
}

impl QuadrotorBarrier {
    /// The floor at `z_min` and both tilt limits `|φ| ≤ tilt_max`, in that order.
    pub fn floor_and_tilt(z_min: f64, tilt_max: f64) -> Vec<Self> {
        vec![
            Self::Floor { z_min },
            Self::Tilt {
                max: tilt_max,
                side: 1.0,
            },
            Self::Tilt {
                max: tilt_max,
                side: -1.0,
            },
        ]
    }
}

impl Barrier for QuadrotorBarrier {
    #[inline]
    fn b<S: Real>(&self, x: &[S], _t: &S) -> S {
        match *self {
            Self::Floor { z_min } => x[PlanarQuadrotor::PZ].clone() - z_min,
            Self::Tilt { max, side } => -(x[PlanarQuadrotor::PHI].clone() * side) + max,
        }
    }
}
