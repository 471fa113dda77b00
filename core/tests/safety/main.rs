//! dcbf-core's integration tests, one module per concern. Every test runs natively and, through
//! `wasm-bindgen-test`, under wasm32 in Node.

mod closed_loop;
mod common;
mod feasibility;
mod fuzz_regressions;
mod hocbf;
mod integrator;
mod lidar;
mod nmpc;
mod policy;
mod qp;
mod quadrotor;
mod simulator;
