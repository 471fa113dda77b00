//! Typed errors of the QP layer.

/// Everything that can go wrong when solving or differentiating a [`QpProblem`](super::QpProblem).
///
/// Every variant carries enough context to locate the offending input.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum QpError {
    /// An array has the wrong length.
    #[error("`{what}` has length {found}, expected {expected}")]
    Dimension {
        /// Name of the array (`"weights"`, `"y"`, `"g"`, `"h"`, `"kinds"`, …).
        what: &'static str,
        /// Length implied by the other arrays.
        expected: usize,
        /// Length actually passed.
        found: usize,
    },
    /// The problem has no decision variables (`weights` is empty).
    #[error("the problem has no variables (`weights` is empty)")]
    NoVariables,
    /// An entry is NaN or ±∞.
    #[error("`{what}[{index}]` is not finite")]
    NonFinite {
        /// Name of the array.
        what: &'static str,
        /// Index of the first non-finite entry.
        index: usize,
    },
    /// A diagonal entry of `H` is not strictly positive.
    #[error("weight {index} is {value}; weights must be > 0")]
    NonPositiveWeight {
        /// Index into `weights`.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The `Hard` rows alone admit no point; relaxation cannot help.
    #[error("the hard rows are infeasible (row {row:?})")]
    HardRowsInfeasible {
        /// A hard row that witnesses the infeasibility, when the solver can name one.
        row: Option<usize>,
    },
    /// The problem exceeds the limits of the dense solver.
    #[error("problem too large for the dense solver: n = {n}, rows = {rows}")]
    TooLarge {
        /// Number of variables.
        n: usize,
        /// Number of rows.
        rows: usize,
    },
    /// The dense active-set method did not terminate within its iteration budget.
    #[error("dense active-set solver hit its iteration limit ({iterations})")]
    IterationLimit {
        /// Iterations performed.
        iterations: usize,
    },
    /// Clarabel stopped with a status that is neither a solution nor primal infeasibility.
    #[error("clarabel failed: {status}")]
    Solver {
        /// Clarabel's status, formatted.
        status: String,
    },
    /// Finite inputs produced a non-finite intermediate (overflow of extreme magnitudes).
    #[error("numerical overflow in `{what}`")]
    Numerical {
        /// Which quantity overflowed.
        what: &'static str,
    },
}
