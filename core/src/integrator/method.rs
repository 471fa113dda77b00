//! The integration method as data.

use super::error::IntegrateError;
use super::options::Dopri5Options;

/// Which integrator to run. `substeps` is the number of equal fixed steps
/// per call of [`crate::integrator::Integrator::integrate`], ≥ 1.
///
/// Discretisation is part of the safety guarantee, which holds in continuous
/// time. Under an adversarial reference, one RK4 step per 0.1 s period (the
/// paper's fixed-step setting) lets the filtered bicycle dip to `b ≈ −0.8 m²`;
/// [`Method::SAFE_FIXED`] (10 sub-steps of 0.01 s) keeps `b ≥ −1e-3 m²` at
/// 2.5× the cost of one RK4 step per period (26 evaluations instead of 4, and
/// 40 for RK4 with 10 sub-steps). `trainer audit --solver rk4 --substeps N`
/// measures the trade-off for any `N`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Adaptive Dormand–Prince 5(4) with dense output (HNW I, §II.4–II.6).
    Dopri5(Dopri5Options),
    /// Classical RK4 with `substeps` equal steps; cubic Hermite dense output.
    Rk4 {
        /// Number of equal steps per call, ≥ 1.
        substeps: usize,
    },
    /// Explicit Euler with `substeps` equal steps; linear dense output.
    Euler {
        /// Number of equal steps per call, ≥ 1.
        substeps: usize,
    },
    /// 4th-order Adams–Bashforth–Moulton PECE with `substeps` equal steps,
    /// the first three of each call done with classical RK4 (the history is
    /// not carried across calls); cubic Hermite dense output.
    ///
    /// This corresponds to torchdiffeq's `fixed_adams` bootstrapping; with
    /// `substeps ≤ 3` only RK4 steps are taken, so `substeps = 1` is exactly
    /// one RK4 step, as in torchdiffeq. Unlike torchdiffeq's `fixed_adams`
    /// (which raises the order up to 12 as history accumulates and iterates
    /// the corrector to convergence) the order stays 4 and the corrector is
    /// applied once.
    AdamsBashforthMoulton {
        /// Number of equal steps per call, ≥ 1.
        substeps: usize,
    },
}

impl Method {
    /// The fixed-step mode that keeps the case study's filtered bicycle within
    /// `b ≥ −1e-3 m²`: 4th-order Adams–Bashforth–Moulton with 10 sub-steps per
    /// 0.1 s period.
    pub const SAFE_FIXED: Method = Method::AdamsBashforthMoulton { substeps: 10 };

    /// Checks the options of the method.
    pub fn validate(&self) -> Result<(), IntegrateError> {
        match self {
            Self::Dopri5(options) => options.validate(),
            Self::Rk4 { substeps }
            | Self::Euler { substeps }
            | Self::AdamsBashforthMoulton { substeps } => {
                if *substeps == 0 {
                    Err(IntegrateError::invalid("substeps must be >= 1"))
                } else {
                    Ok(())
                }
            }
        }
    }
}
