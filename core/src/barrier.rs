//! Safety functions `b(x, t) ≥ 0`.

use crate::obstacle::Obstacle;
use crate::real::Real;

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
