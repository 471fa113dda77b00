//! The high-order CBF chain and the dCBF row that is linear in `u̇` (paper, Sec. IV-A/B).
//!
//! For a safety function `b(x, t)` of relative degree `m` with respect to `u`:
//!
//! * `ψ0 = b`, `ψi = ψ̇(i−1) + p_i ψ(i−1)` for `i = 1..m` (linear class-K gains `p_i > 0`);
//!   `ψm(x, u, t)` is nonlinear in `u`;
//! * `ψ(m+1) = ∂ψm/∂x · h(x, u) + ∂ψm/∂t + ∂ψm/∂u · u̇ + ϑp ψm = a · u̇ + c ≥ 0` (paper, eq. (9)),
//!   linear in `u̇`: the dCBF row, with `a = ∂ψm/∂u` and `c = ∂ψm/∂x · h + ∂ψm/∂t + ϑp ψm`.
//!
//! [`GenericHocbf`] computes the chain for any [`crate::system::ControlSystem`] and
//! [`crate::barrier::Barrier`], any `m`, by Taylor-mode differentiation along the flow with `u`
//! held constant (`ψi = Π_{j≤i} (d/dτ + p_j) b`), with `num-dual` coefficients for the
//! derivatives with respect to `(x, u)`. [`BicycleDisk`] is the hand-derived fast path for the case
//! study, tested equal to the generic chain.

mod bicycle;
mod error;
mod generic;
mod items;
mod params;
mod row;

pub use bicycle::BicycleDisk;
pub(crate) use error::check_vec;
pub use error::HocbfError;
pub use generic::{relative_degree, GenericHocbf};
pub use items::{
    footprint_radius, item_chain, item_chain_with, BarrierMode, BicycleItems, EgoTrig, Item,
    ItemBarrier, ItemChain,
};
pub use params::HocbfParams;
pub use row::{DcbfRow, DcbfRowGrad, RowSource};
