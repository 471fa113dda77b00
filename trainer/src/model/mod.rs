//! The trainable model in candle: the policy network πθ (whose file `dcbf-core` reads) and the
//! BarrierNet layer as a custom op whose forward and backward call `dcbf-core`.

pub mod barrier_op;
mod fma_product;
pub mod net_op;
pub mod ode;
pub mod optim;
pub mod policy_net;
pub mod synthesized;
pub mod system_op;
