//! Errors of the integrators.

/// Why an integration failed. The state passed to
/// [`crate::integrator::Integrator::integrate`] is unspecified after an error
/// other than [`IntegrateError::InvalidOptions`] (which leaves it untouched).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntegrateError {
    /// The adaptive controller asked for a step below `h_min`, or one too
    /// small to change `t` in floating point.
    #[error("step size underflow at t = {t}: step {h:e} is below the minimum or cannot advance t")]
    StepSizeUnderflow {
        /// Time reached when the step size collapsed.
        t: f64,
        /// The step size that was refused.
        h: f64,
    },
    /// More than `max_steps` steps (accepted plus rejected) were attempted.
    #[error("maximum number of steps ({max_steps}) exceeded at t = {t}")]
    MaxStepsExceeded {
        /// Time reached when the budget ran out.
        t: f64,
        /// The step budget.
        max_steps: usize,
    },
    /// A NaN or an infinity appeared in the state or in the derivative.
    #[error("non-finite value (NaN or infinity) in the state or derivative at t = {t}")]
    NonFinite {
        /// Time of the evaluation (or step) that produced it.
        t: f64,
    },
    /// The right-hand side could not be evaluated ([`super::RhsFailed`]); it holds the reason.
    #[error("the right-hand side failed at t = {t}")]
    RhsFailed {
        /// Time of the evaluation.
        t: f64,
    },
    /// The method, the options or the arguments are unusable.
    #[error("invalid options: {reason}")]
    InvalidOptions {
        /// What is wrong.
        reason: String,
    },
}

impl IntegrateError {
    pub(crate) fn invalid(reason: impl Into<String>) -> Self {
        Self::InvalidOptions {
            reason: reason.into(),
        }
    }
}
