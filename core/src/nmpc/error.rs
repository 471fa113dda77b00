//! Errors of the NMPC expert: only bad inputs are errors; numerical trouble in the solver is
//! reported as [`super::NmpcStatus::Fallback`] on a valid control instead.

use thiserror::Error;

/// A bad input to the NMPC expert.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum NmpcError {
    /// A configuration value out of range.
    #[error("NMPC configuration: {field} = {value} ({reason})")]
    InvalidConfig {
        /// The field's name.
        field: &'static str,
        /// The value given.
        value: f64,
        /// What it must satisfy.
        reason: &'static str,
    },
    /// The case study failed its own validation.
    #[error("NMPC case study: {0}")]
    InvalidCase(#[from] crate::config::ConfigError),
    /// A state, control, time or obstacle that is NaN or infinite.
    #[error("NMPC input {what} is not finite")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// A slice of the wrong length.
    #[error("NMPC input {what} has length {got}, expected {expected}")]
    WrongLength {
        /// Which input.
        what: &'static str,
        /// The length required.
        expected: usize,
        /// The length given.
        got: usize,
    },
}
