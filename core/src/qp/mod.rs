//! Differentiable QP layer ("BarrierNet").
//!
//! Solves, for `ŷ ∈ ℝⁿ`,
//!
//! ```text
//! minimise ½ (ŷ − y)ᵀ H (ŷ − y)   subject to   G ŷ ≤ h,        H = diag(weights) ≻ 0,
//! ```
//!
//! with KKT conditions `H(ŷ − y) + Gᵀλ = 0`, `Gŷ ≤ h`, `λ ≥ 0`, `λᵢ (Gŷ − h)ᵢ = 0`.
//!
//! Every row is normalised internally (`G_i, h_i` divided by the row norm), because
//! dCBF safety rows have norms `10²–10³` against unit control-bound rows; multipliers
//! are returned in the original scaling. A zero row is ignored if `hᵢ ≥ 0` and
//! unsatisfiable otherwise.
//!
//! **Relaxation.** If the rows are jointly infeasible the answer is lexicographic:
//!
//! 1. `s* = min s  s.t.  G_i ŷ ≤ h_i + s (Safety rows),  G_i ŷ ≤ h_i (Hard rows),  s ≥ 0`;
//! 2. `ŷ = argmin ½(ŷ − y)ᵀH(ŷ − y)` with the Safety rows loosened by
//!    [`loosened_slack`]`(s*) = s*(1 + 1e-6) + 1e-9` (a margin that keeps phase 2
//!    strictly feasible), reported as [`QpStatus::Relaxed`]` { slack: s* }`.
//!
//! If the Hard rows alone are infeasible the result is [`QpError::HardRowsInfeasible`].
//!
//! Solvers: [`DenseQp`] (exact Goldfarb–Idnani dual active set, `n ≤ 8`, allocation-free
//! once warm) and [`ClarabelQp`] (interior point, any `n`). [`backward`] differentiates
//! the solution (OptNet).

mod backward;
mod clarabel;
mod dense;
mod error;
mod linalg;
mod problem;
mod solution;

pub use backward::{backward, QpGrad, BACKWARD_ACTIVE_REL};
pub use clarabel::ClarabelQp;
pub use dense::{DenseQp, DENSE_MAX_N};
pub use error::QpError;
pub use problem::{loosened_slack, QpProblem, QpSolver, RowKind};
pub use solution::{QpSolution, QpStatus};
