//! dcbf-web: JavaScript bindings of dcbf-core. A façade with no logic: every number is checked
//! and computed in `dcbf-core`; errors come back as `JsError`s, never as panics.
//!
//! - [`Models`]: the two trained policies (neural ODE and dCBF) read from their file bytes.
//! - [`Simulation`]: the live demo's scene — two ego cars from the same start, one driven by the
//!   neural ODE and one by the dCBF model (and optionally the NMPC expert as a ghost) — stepped
//!   by wall-clock time, with the preceding vehicle, the noise and the solver changed live.
//! - [`SafetyFilter`]: the dCBF filter alone.
//! - [`readings`]: what the page reads, as named structs (objects in JavaScript).
//! - [`time_control_periods`] and [`time_control_periods_in`] (one barrier mode): the in-browser
//!   time of one control period, for the benchmark.

mod args;
mod clock;
mod filter;
mod models;
pub mod readings;
mod simulation;

pub use filter::SafetyFilter;
pub use models::Models;
pub use simulation::{
    time_control_periods, time_control_periods_in, Simulation, CAR_DCBF, CAR_NMPC, CAR_NODE,
};

use wasm_bindgen::prelude::*;

/// Installs the panic hook so that a bug shows a readable message in the console.
#[wasm_bindgen(start)]
pub fn start() {
    console_error_panic_hook::set_once();
}
