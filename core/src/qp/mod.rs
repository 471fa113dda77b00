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
//!
//! ```
//! use dcbf_core::qp::{backward, DenseQp, QpGrad, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};
//!
//! // Project y = (2, 1) onto ŷ₀ + ŷ₁ ≤ 1 (a safety row) inside the box |ŷᵢ| ≤ 3 (hard rows).
//! let g = [1.0, 1.0, 1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0];
//! let h = [1.0, 3.0, 3.0, 3.0, 3.0];
//! let kinds = [RowKind::Safety, RowKind::Hard, RowKind::Hard, RowKind::Hard, RowKind::Hard];
//! let p = QpProblem { weights: &[1.0, 1.0], y: &[2.0, 1.0], g: &g, h: &h, kinds: &kinds };
//! let mut sol = QpSolution::default();
//! DenseQp::new().solve(&p, &mut sol)?;
//! assert_eq!(sol.status, QpStatus::Solved);
//! assert!((sol.yhat[0] - 1.0).abs() < 1e-12 && sol.yhat[1].abs() < 1e-12);
//!
//! // ∂(ŷ₀)/∂y: moving y along the row moves ŷ, moving it across does not.
//! let mut grad = QpGrad::new();
//! backward(&p, &sol, &[1.0, 0.0], &mut grad)?;
//! assert!((grad.dy[0] - 0.5).abs() < 1e-12 && (grad.dy[1] + 0.5).abs() < 1e-12);
//! # Ok::<(), dcbf_core::qp::QpError>(())
//! ```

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
pub use problem::{loosened_slack, OwnedQp, QpProblem, QpSolver, RowKind};
pub use solution::{QpSolution, QpStatus};
