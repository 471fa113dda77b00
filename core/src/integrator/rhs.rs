//! The system trait.

/// The right-hand side of an ODE system `y' = f(t, y)`.
///
/// `y' = f(t, y)`. `&mut self` so that a right-hand side can keep scratch
/// buffers and record what it did.
pub trait OdeRhs {
    /// Dimension of the state `y`; `y` and `dydt` passed to [`OdeRhs::rhs`]
    /// always have this length.
    fn dim(&self) -> usize;

    /// Writes `f(t, y)` into `dydt`.
    fn rhs(&mut self, t: f64, y: &[f64], dydt: &mut [f64]);
}
