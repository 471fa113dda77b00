//! The NMPC expert of the highway overtake (paper, Sec. V): a multiple-shooting nonlinear
//! MPC of the kinematic bicycle with the case study's disk as a soft node constraint, solved
//! by Gauss–Newton SQP with Clarabel QP subproblems (module `sqp`; the QP layout in module `qp`).

mod config;
mod error;
mod model;
mod qp;
mod sqp;

pub use config::{NmpcConfig, NmpcWeights, MAX_HORIZON, MIN_HORIZON};
pub use error::NmpcError;
pub use model::{
    cost, cost_gradient, linearise, rk4_step, safety_row, CostReference, Linearisation, NU, NX,
};
pub use sqp::{plan_objective, Nmpc, NmpcStatus, NmpcStep, Plan};
