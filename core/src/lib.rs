//! # dcbf-core: safe neural control for non-affine systems
//!
//! The safety maths of *Safe Neural Control for Non-Affine Control Systems with Differentiable
//! Control Barrier Functions* (Xiao, Allen, Rus), once, for every target (native and wasm32): no
//! I/O, no threads, no clock.
//!
//! For a system `ẋ = h(x, u)` that is not affine in `u` and a safety function `b(x, t) ≥ 0` of
//! relative degree `m`, the high-order CBF chain is `ψ0 = b`, `ψi = ψ̇(i−1) + p_i ψ(i−1)`
//! (`i = 1..m`); `ψm(x, u)` is nonlinear in `u`, but one more derivative,
//!
//! `ψ(m+1) = ∂ψm/∂x · h(x, u) + ∂ψm/∂t + ∂ψm/∂u · u̇ + ϑp ψm ≥ 0`,
//!
//! is linear in `u̇`. Making `u̇` the decision variable of the QP
//! `u̇* = argmin |ŷ − y|² s.t. ψ(m+1) ≥ 0, ±ŷ + k(bounds) ≥ 0` (BarrierNet) and integrating
//! `ẋ = h(x, u)`, `u̇ = u̇*` keeps `b(x(t)) ≥ 0` and the control bounds for all `t`, whatever the
//! reference `y` a network produces, as long as the QP stays feasible.
//!
//! Data flows one way through the modules: [`system`] → [`barrier`] → [`hocbf`] → [`qp`] →
//! [`filter`] → [`lidar`] → [`policy`] → [`integrator`] → [`closed_loop`] → [`simulator`] →
//! [`metrics`].

pub mod barrier;
pub mod closed_loop;
pub mod config;
pub mod feasibility;
pub mod filter;
pub mod geometry;
pub mod hocbf;
pub mod integrator;
pub mod lidar;
pub mod metrics;
pub mod nmpc;
pub mod obstacle;
pub mod policy;

pub mod qp;
pub mod real;
pub mod reference;
pub mod rng;
pub mod safety;
pub mod sampler;
pub mod scenario;
pub mod simulator;

pub mod system;
pub mod taylor;

/// The names most users need.
pub mod prelude {
    pub use crate::barrier::{Barrier, DiskBarrier, QuadrotorBarrier};
    pub use crate::closed_loop::{run_episode, EpisodeGrid, EpisodeSummary};
    pub use crate::config::CaseStudy;
    pub use crate::filter::{ControlBounds, DcbfFilter};
    pub use crate::hocbf::{
        BicycleDisk, DcbfRow, DcbfRowGrad, GenericHocbf, HocbfParams, RowSource,
    };
    pub use crate::integrator::{Integrator, Method};
    pub use crate::obstacle::Obstacle;
    pub use crate::qp::{ClarabelQp, DenseQp, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};
    pub use crate::real::Real;
    pub use crate::system::{Bicycle, ControlSystem, PlanarQuadrotor, SteeredUnicycle};
}
