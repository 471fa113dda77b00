//! Inference of the policy network (an MLP) from a model directory's two files.
//!
//! A model is `model.json` (a [`ModelConfig`]) plus `model.safetensors` (f32 tensors with the
//! keys candle-nn's `linear(in, out, vb.pp("l{i}"))` writes, plus an optional `theta_head`).
//! [`Policy::from_bytes`] checks both once; [`Policy::forward`] then evaluates the network
//! without allocating. The module does no file I/O: bytes in, values out, so it runs the same
//! natively and on `wasm32-unknown-unknown`.

mod config;
mod error;
mod mlp;

pub use config::{Activation, Gains, Kind, ModelConfig, Observation, ThetaP, FORMAT, VERSION};
pub use error::PolicyError;
pub use mlp::{Kernel, Policy, PolicyOutput, OUTPUT_DIM};
