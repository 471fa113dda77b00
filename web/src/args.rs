//! Checks of the numbers and names a caller hands in: every one is finite and in range before it
//! reaches core, and a bad one is a [`SceneError`] that names it (a `JsError` across the
//! binding).

use thiserror::Error;

/// Why the scene refused a call: a bad argument, or dcbf-core's reason.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum SceneError {
    /// A number, name or index handed in is not one the call takes (the message names it).
    #[error("{0}")]
    Argument(String),
    /// dcbf-core refused or failed (its message, with what the scene was doing).
    #[error("{0}")]
    Core(String),
}

/// A failure of dcbf-core (or of the scene itself), with its message.
pub fn core(e: impl std::fmt::Display) -> SceneError {
    SceneError::Core(e.to_string())
}

/// `value` is finite and in `[lo, hi]`.
pub fn in_range(name: &str, value: f64, lo: f64, hi: f64) -> Result<f64, SceneError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(SceneError::Argument(format!(
            "{name} = {value}: must be a finite number in [{lo}, {hi}]"
        )))
    }
}

/// An integer in `[1, max]`.
pub fn count(name: &str, value: f64, max: usize) -> Result<usize, SceneError> {
    if value.is_finite() && value.fract() == 0.0 && (1.0..=max as f64).contains(&value) {
        Ok(value as usize)
    } else {
        Err(SceneError::Argument(format!(
            "{name} = {value}: must be an integer in [1, {max}]"
        )))
    }
}

/// An index into `len` items: an integer in `[0, len)`.
pub fn index(name: &str, value: f64, len: usize) -> Result<usize, SceneError> {
    if value.is_finite() && value.fract() == 0.0 && (0.0..len as f64).contains(&value) {
        Ok(value as usize)
    } else {
        Err(SceneError::Argument(format!(
            "{name} = {value}: must be an integer in [0, {len})"
        )))
    }
}

/// A seed: an integer in `[0, 2^53]` (exactly representable as a JavaScript number).
pub fn seed(value: f64) -> Result<u64, SceneError> {
    const MAX: f64 = 9_007_199_254_740_992.0;
    if value.is_finite() && (0.0..=MAX).contains(&value) && value.fract() == 0.0 {
        Ok(value as u64)
    } else {
        Err(SceneError::Argument(format!(
            "seed = {value}: must be an integer in [0, 2^53]"
        )))
    }
}

/// Any error as a `JsError` with its message (at the binding's edge).
pub fn js(e: impl std::fmt::Display) -> wasm_bindgen::JsError {
    wasm_bindgen::JsError::new(&e.to_string())
}
