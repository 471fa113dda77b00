use super::ControlSystem;
use crate::real::Real;

/// The kinematic bicycle of the case study (paper, eq. (19)), state `x = (px, py, θ, v)`,
/// control `u = (δ, a)`:
///
/// `ṗx = v cos θ`, `ṗy = v sin θ`, `θ̇ = (v / l) tan δ`, `v̇ = a`.
///
/// Not affine in the steering angle `δ` (through `tan δ`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bicycle {
    /// Wheelbase `l` in m (typically 2.5).
    pub wheelbase: f64,
}

impl Default for Bicycle {
    fn default() -> Self {
        Self { wheelbase: 2.5 }
    }
}

impl ControlSystem for Bicycle {
    fn nx(&self) -> usize {
        4
    }

    fn nu(&self) -> usize {
        2
    }

    #[inline]
    fn h<S: Real>(&self, x: &[S], u: &[S], xdot: &mut [S]) {
        let (theta, v) = (&x[2], &x[3]);
        xdot[0] = v.clone() * theta.cos();
        xdot[1] = v.clone() * theta.sin();
        xdot[2] = v.clone() * u[0].tan() / self.wheelbase;
        xdot[3] = u[1].clone();
    }
}
