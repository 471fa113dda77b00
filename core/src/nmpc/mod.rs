//! The NMPC expert of the highway overtake (paper, Sec. V): a multiple-shooting nonlinear
//! MPC of the kinematic bicycle with the case study's disk as a soft node constraint, solved
//! by Gauss–Newton SQP (module `sqp`; the QP layout in module `qp`). The QP subproblems are
//! condensed onto the control steps and solved by a dense dual active-set method (module
//! `condensed`, the default) or solved sparse by Clarabel ([`NmpcQpSolver::Clarabel`]).

mod condensed;
mod config;
mod error;
mod model;
mod qp;
mod sqp;

pub use config::{NmpcConfig, NmpcQpSolver, NmpcWeights, MAX_HORIZON, MIN_HORIZON};
pub use error::NmpcError;
pub use model::{
    cost, cost_gradient, linearise, rk4_step, safety_row, CostReference, Linearisation, NU, NX,
};
pub use sqp::{plan_objective, Nmpc, NmpcStatus, NmpcStep, Plan};
