//! Explicit ODE integrators for `y' = f(t, y)` with dense-output sampling.
//!
//! The right-hand side of the project's neural ODE contains a QP, so it is
//! only piecewise smooth; all methods here are explicit and only need `f`
//! itself, and the adaptive method copes with kinks by rejecting steps.
//!
//! Methods ([`Method`]):
//!
//! - [`Method::Dopri5`]: the Dormand–Prince 5(4) pair with FSAL, local
//!   extrapolation, Hairer's PI step-size controller, automatic initial step
//!   (`hinit`) and Hairer's 4th-order continuous extension (`contd5`).
//!   J. R. Dormand & P. J. Prince, "A family of embedded Runge–Kutta
//!   formulae", J. Comput. Appl. Math. 6 (1980) 19–26; E. Hairer,
//!   S. P. Nørsett & G. Wanner, *Solving Ordinary Differential Equations I*,
//!   2nd ed., Springer 1993, §II.4–II.6 and the Fortran code `dopri5.f`.
//! - [`Method::Rk4`]: the classical 4th-order Runge–Kutta method with a fixed
//!   number of equal steps (Kutta 1901; HNW I, §II.1), dense output
//!   by cubic Hermite interpolation (HNW I, §II.6).
//! - [`Method::Rk38`]: Kutta's 3/8-rule 4th-order method, fixed steps (Kutta
//!   1901; HNW I, §II.1): torchdiffeq's `rk4`, and its `fixed_adams` at one step per
//!   call; dense output by cubic Hermite.
//! - [`Method::Euler`]: the explicit Euler method with fixed steps, linear
//!   interpolation between steps.
//! - [`Method::AdamsBashforthMoulton`]: 4th-order Adams–Bashforth predictor
//!   with 4th-order Adams–Moulton corrector in PECE mode (HNW I, §III.1),
//!   bootstrapped with classical RK4, dense output by cubic Hermite.
//!
//! [`dopri5_fixed_steps`] runs the DOPRI5 formula with equal steps and no
//! error control; it exists to verify the order of the tableau.
//!
//! Usage: build an [`Integrator`] once from a [`Method`], then call
//! [`Integrator::integrate`] as often as needed; its scratch buffers are
//! sized on the first call for a given dimension and reused afterwards, so
//! the steps themselves never allocate.

mod adams;
mod dopri5;
mod error;
mod fixed;
#[allow(clippy::module_inception)]
mod integrator;
mod method;
mod options;
mod rhs;
mod rk;
mod sampling;
mod stats;
mod tableau;

pub use dopri5::{dopri5_fixed_steps, Dopri5Control, StepDecision};
pub use error::IntegrateError;
pub use integrator::Integrator;
pub use method::Method;
pub use options::Dopri5Options;
pub use rhs::{OdeRhs, RhsFailed};
pub use stats::Stats;
pub use tableau::Tableau;
