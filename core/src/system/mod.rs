//! Control systems `ẋ = h(x, u)`, not assumed affine in `u`.
//!
//! A system is written once, generic over [`Real`], so that the same code gives the simulation
//! (`f64`), every derivative the HOCBF chain needs (dual numbers) and time derivatives along the
//! flow (Taylor polynomials).

mod bicycle;
mod quadrotor;
mod unicycle;

pub use bicycle::Bicycle;
pub use quadrotor::PlanarQuadrotor;
pub use unicycle::SteeredUnicycle;

use crate::real::Real;

/// A continuous-time control system `ẋ = h(x, u)`.
pub trait ControlSystem {
    /// State dimension `n`.
    fn nx(&self) -> usize;
    /// Control dimension `q`.
    fn nu(&self) -> usize;
    /// Writes `ẋ = h(x, u)` into `xdot` (`x.len() == nx`, `u.len() == nu`, `xdot.len() == nx`).
    fn h<S: Real>(&self, x: &[S], u: &[S], xdot: &mut [S]);
}
