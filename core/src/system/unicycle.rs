use super::ControlSystem;
use crate::real::Real;

/// A unicycle whose speed is a control and whose turn rate enters through `tan`: state
/// `x = (px, py, θ)`, control `u = (v, δ)`,
///
/// `ṗx = v cos θ`, `ṗy = v sin θ`, `θ̇ = (v / l) tan δ`.
///
/// A second non-affine system (a product of controls and `tan` of one of them) of relative degree
/// one for a position barrier, so that nothing in the HOCBF chain is bicycle-specific.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteeredUnicycle {
    /// Length scale `l` of the turn rate in m.
    pub length: f64,
}

impl Default for SteeredUnicycle {
    fn default() -> Self {
        Self { length: 2.5 }
    }
}

impl ControlSystem for SteeredUnicycle {
    fn nx(&self) -> usize {
        3
    }

    fn nu(&self) -> usize {
        2
    }

    fn h<S: Real>(&self, x: &[S], u: &[S], xdot: &mut [S]) {
        let (theta, v) = (&x[2], &u[0]);
        xdot[0] = v.clone() * theta.cos();
        xdot[1] = v.clone() * theta.sin();
        xdot[2] = v.clone() * u[1].tan() / self.length;
    }
}
