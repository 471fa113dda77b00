use super::error::HocbfError;

/// The trainable gains of the chain: `p1 … pm` (class-K gains of `ψ1 … ψm`) and `ϑp` (the dCBF's
/// gain on `ψm` in `ψ(m+1)`, paper eq. (9)).
#[derive(Clone, Debug, PartialEq)]
pub struct HocbfParams {
    /// `p1 … pm`, 1/s, each > 0 (the case study: 2, 2). Their number is the relative degree `m`.
    pub p: Vec<f64>,
    /// `ϑp`, 1/s, > 0 (the case study: about 2; trainable, possibly from the observation).
    pub theta_p: f64,
}

impl HocbfParams {
    /// Gains `p` with `ϑp`.
    pub fn new(p: Vec<f64>, theta_p: f64) -> Self {
        Self { p, theta_p }
    }

    /// The relative degree `m` these gains are for.
    pub fn m(&self) -> usize {
        self.p.len()
    }

    /// Every gain finite and strictly positive, and `m ≥ 1`.
    pub fn validate(&self) -> Result<(), HocbfError> {
        if self.p.is_empty() {
            return Err(HocbfError::ZeroRelativeDegree);
        }
        for (i, &p) in self.p.iter().enumerate() {
            if !(p.is_finite() && p > 0.0) {
                return Err(HocbfError::NonPositiveGain {
                    name: format!("p{}", i + 1),
                    value: p,
                });
            }
        }
        if !(self.theta_p.is_finite() && self.theta_p > 0.0) {
            return Err(HocbfError::NonPositiveGain {
                name: "theta_p".into(),
                value: self.theta_p,
            });
        }
        Ok(())
    }

    /// Number of variables the row's gradients are taken with respect to, for a system with
    /// `nx` states and `nu` controls: `(x, u, p1..pm, ϑp)`.
    pub fn n_grad_vars(&self, nx: usize, nu: usize) -> usize {
        nx + nu + self.m() + 1
    }
}
