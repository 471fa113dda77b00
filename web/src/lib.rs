//! dcbf-web: JavaScript bindings of dcbf-core. A façade with no logic: every number is checked
//! and computed in `dcbf-core`; errors come back as `JsError`s, never as panics.
//!
//! - [`Models`]: the two trained policies (neural ODE and dCBF) read from their file bytes.
//! - [`Scene`]: the live demo's scene in plain Rust — two ego cars from the same start, one
//!   driven by the neural ODE and one by the dCBF model (and optionally the NMPC expert as a
//!   ghost), or both by the visitor — stepped by wall-clock time, with the preceding vehicle,
//!   the noise, the solver and the filter's gains changed live; errors are [`SceneError`]s.
//! - [`Simulation`]: its binding for JavaScript (arguments, readings as objects, `JsError`s).
//! - [`SafetyFilter`]: the dCBF filter alone.
//! - [`readings`]: what the page reads, as named structs (objects in JavaScript).
//! - [`time_control_periods`] and [`time_control_periods_in`] (one barrier mode): the in-browser
//!   time of one control period, for the benchmark.

pub mod args;
mod clock;
mod filter;
mod models;
pub mod readings;
pub mod scene;
mod simulation;

pub use args::SceneError;
pub use filter::SafetyFilter;
pub use models::Models;
pub use scene::{Scene, CAR_DCBF, CAR_NMPC, CAR_NODE};
pub use simulation::{time_control_periods, time_control_periods_in, Simulation};

use wasm_bindgen::prelude::*;

/// Installs the panic hook so that a bug shows a readable message in the console.
#[wasm_bindgen(start)]
pub fn start() {
    console_error_panic_hook::set_once();
}
