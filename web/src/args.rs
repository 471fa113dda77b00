//! Checks of the numbers JavaScript hands in: every one is finite and in range before it
//! reaches core, and a bad one is a `JsError` that names it.

use wasm_bindgen::JsError;

/// `value` is finite and in `[lo, hi]`.
pub fn in_range(name: &str, value: f64, lo: f64, hi: f64) -> Result<f64, JsError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(JsError::new(&format!(
            "{name} = {value}: must be a finite number in [{lo}, {hi}]"
        )))
    }
}

/// An integer in `[1, max]`.
pub fn count(name: &str, value: f64, max: usize) -> Result<usize, JsError> {
    if value.is_finite() && value.fract() == 0.0 && (1.0..=max as f64).contains(&value) {
        Ok(value as usize)
    } else {
        Err(JsError::new(&format!(
            "{name} = {value}: must be an integer in [1, {max}]"
        )))
    }
}

/// An index into `len` items: an integer in `[0, len)`.
pub fn index(name: &str, value: f64, len: usize) -> Result<usize, JsError> {
    if value.is_finite() && value.fract() == 0.0 && (0.0..len as f64).contains(&value) {
        Ok(value as usize)
    } else {
        Err(JsError::new(&format!(
            "{name} = {value}: must be an integer in [0, {len})"
        )))
    }
}

/// A seed: an integer in `[0, 2^53]` (exactly representable as a JavaScript number).
pub fn seed(value: f64) -> Result<u64, JsError> {
    const MAX: f64 = 9_007_199_254_740_992.0;
    if value.is_finite() && (0.0..=MAX).contains(&value) && value.fract() == 0.0 {
        Ok(value as u64)
    } else {
        Err(JsError::new(&format!(
            "seed = {value}: must be an integer in [0, 2^53]"
        )))
    }
}

/// Any core error as a `JsError` with its reason.
pub fn js(e: impl std::fmt::Display) -> JsError {
    JsError::new(&e.to_string())
}
