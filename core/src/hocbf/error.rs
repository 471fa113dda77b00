use thiserror::Error;

/// Bad input to the HOCBF chain.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum HocbfError {
    /// An input vector has the wrong length.
    #[error("{what} has length {found}, expected {expected}")]
    Dimension {
        /// Which input.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// A NaN or infinite input.
    #[error("{what}[{index}] is not finite")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Index of the offending entry.
        index: usize,
    },
    /// A class-K gain that is not strictly positive.
    #[error("gain {name} = {value} must be finite and > 0")]
    NonPositiveGain {
        /// The gain's name (`p1`, …, `theta_p`).
        name: String,
        /// Its value.
        value: f64,
    },
    /// The relative degree given is not the barrier's: `u` appears in `ψ(found)` with `found < given`.
    #[error("relative degree {given} was given but u already appears in psi{found}")]
    RelativeDegree {
        /// The relative degree the chain was built for.
        given: usize,
        /// The order of the first `ψ` that depends on `u`.
        found: usize,
    },
    /// A relative degree of zero (the barrier must not depend on `u`).
    #[error("relative degree must be at least 1")]
    ZeroRelativeDegree,
    /// A barrier index past the number of barriers.
    #[error("barrier {index} requested but only {count} exist")]
    NoSuchBarrier {
        /// The index asked for.
        index: usize,
        /// How many barriers there are.
        count: usize,
    },
}

/// Checks a vector's length and finiteness.
pub(crate) fn check_vec(what: &'static str, v: &[f64], expected: usize) -> Result<(), HocbfError> {
    if v.len() != expected {
        return Err(HocbfError::Dimension {
            what,
            expected,
            found: v.len(),
        });
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(HocbfError::NonFinite { what, index }),
        None => Ok(()),
    }
}
