//! The result of a QP solve.

/// How the returned point relates to the problem as posed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum QpStatus {
    /// All rows are satisfied as posed; `ŷ` is the exact minimiser.
    #[default]
    Solved,
    /// The rows were jointly infeasible. `slack` is the minimal common loosening
    /// `s*` of the `Safety` rows' right-hand sides (original units), and `ŷ`
    /// minimises the objective over the loosened rows (see [`super::loosened_slack`]).
    Relaxed {
        /// The minimal slack `s* > 0`.
        slack: f64,
    },
}

/// Solution of a [`QpProblem`](super::QpProblem); reused across solves
/// (its vectors are resized in place, so a warmed-up solution does not allocate).
#[derive(Clone, Debug, Default)]
pub struct QpSolution {
    /// The minimiser `ŷ` (length `n`).
    pub yhat: Vec<f64>,
    /// Multipliers `λ ≥ 0` in the original row scaling (length `r`, 0 for inactive rows),
    /// such that `H(ŷ − y) + Gᵀλ = 0`.
    pub lambda: Vec<f64>,
    /// Rows in the final active set (length `r`).
    pub active: Vec<bool>,
    /// Whether the problem was solved as posed or relaxed.
    pub status: QpStatus,
    /// Solver iterations (active-set changes for the dense solver, interior-point
    /// iterations for clarabel), summed over all phases.
    pub iterations: usize,
}

impl QpSolution {
    /// An empty solution, to be filled by a solver.
    pub fn new() -> Self {
        Self::default()
    }

    /// Resizes the vectors for `n` variables and `r` rows and zeroes them.
    pub(crate) fn reset(&mut self, n: usize, r: usize) {
        self.yhat.clear();
        self.yhat.resize(n, 0.0);
        self.lambda.clear();
        self.lambda.resize(r, 0.0);
        self.active.clear();
        self.active.resize(r, false);
        self.status = QpStatus::Solved;
        self.iterations = 0;
    }

    /// Rejects a solution containing a non-finite number (overflow of extreme inputs).
    pub(crate) fn check_finite(&self) -> Result<(), super::QpError> {
        if !self.yhat.iter().all(|v| v.is_finite()) {
            return Err(super::QpError::Numerical { what: "yhat" });
        }
        if !self.lambda.iter().all(|v| v.is_finite()) {
            return Err(super::QpError::Numerical { what: "lambda" });
        }
        match self.status {
            QpStatus::Relaxed { slack } if !slack.is_finite() => {
                Err(super::QpError::Numerical { what: "slack" })
            }
            _ => Ok(()),
        }
    }
}
