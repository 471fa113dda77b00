//! The system trait.

/// A right-hand side could not be evaluated (a QP inside it rejected its input, a policy
/// overflowed): the integrator stops, and the right-hand side holds the reason.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RhsFailed;

/// The right-hand side of an ODE system `y' = f(t, y)`.
///
/// `y' = f(t, y)`. `&mut self` so that a right-hand side can keep scratch
/// buffers and record what it did.
pub trait OdeRhs {
    /// Dimension of the state `y`; `y` and `dydt` passed to [`OdeRhs::rhs`]
    /// always have this length.
    fn dim(&self) -> usize;

    /// Writes `f(t, y)` into `dydt`, or returns [`RhsFailed`] when `f` cannot be evaluated at
    /// `(t, y)` (the integrator then stops at once with [`IntegrateError::RhsFailed`]; the
    /// right-hand side keeps the reason for its caller).
    ///
    /// [`IntegrateError::RhsFailed`]: super::IntegrateError::RhsFailed
    fn rhs(&mut self, t: f64, y: &[f64], dydt: &mut [f64]) -> Result<(), RhsFailed>;

    /// Whether every evaluation since the last call was *admissible*, and forgets them. A
    /// right-hand side whose formula holds only on part of the state space (the closed loop's
    /// QP, which is exact only while it is feasible) says so here. The adaptive integrator asks
    /// after the stages of each step and, from an admissible start, retries a step with an
    /// inadmissible stage shorter (its stages then stay nearer the solution), down to `1e-4` of
    /// the span, where the step is judged by its error alone; fixed-step integrators only
    /// count. Accepted steps with an
    /// inadmissible evaluation are [`crate::integrator::Stats::inadmissible`]. Default: always
    /// admissible.
    fn take_admissible(&mut self) -> bool {
        true
    }
}
