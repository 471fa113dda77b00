//! Work statistics of one or more integrations.

use std::fmt;
use std::ops::AddAssign;

/// What an integration cost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Number of calls of [`crate::integrator::OdeRhs::rhs`], including those
    /// of the automatic initial step selection and of rejected steps.
    pub rhs_evals: usize,
    /// Number of accepted steps (for fixed-step methods: the number of steps).
    pub accepted: usize,
    /// Number of rejected steps (always 0 for fixed-step methods), including those retried
    /// because a stage was inadmissible.
    pub rejected: usize,
    /// Number of accepted steps with an inadmissible evaluation (see
    /// [`crate::integrator::OdeRhs::take_admissible`]).
    pub inadmissible: usize,
}

impl fmt::Display for Stats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} rhs evaluations, {} accepted steps ({} with an inadmissible evaluation), {} rejected steps",
            self.rhs_evals, self.accepted, self.inadmissible, self.rejected
        )
    }
}

impl AddAssign for Stats {
    fn add_assign(&mut self, other: Self) {
        self.rhs_evals += other.rhs_evals;
        self.accepted += other.accepted;
        self.rejected += other.rejected;
        self.inadmissible += other.inadmissible;
    }
}
