//! The Python extension module `dcbf._dcbf`: thin bindings of `dcbf-core` that the `dcbf` Python
//! package (python/dcbf/) wraps.
//!
//! - `qp`: the differentiable QP layer, batched over a leading dimension, solve and backward.
//! - `case`: the case study's filter, its simulation and model files.
//!
//! Every error is a `dcbf.DcbfError` (a `ValueError`) with the core's message; batched work runs
//! with the GIL released.

use pyo3::prelude::*;

mod case;
mod qp;

pyo3::create_exception!(
    dcbf,
    DcbfError,
    pyo3::exceptions::PyValueError,
    "A dcbf error: bad input, an infeasible or malformed problem, a bad file."
);

/// A [`DcbfError`] with `e`'s message.
pub(crate) fn error(e: impl std::fmt::Display) -> PyErr {
    DcbfError::new_err(e.to_string())
}

#[pymodule]
fn _dcbf(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("DcbfError", m.py().get_type::<DcbfError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    qp::register(m)?;
    case::register(m)?;
    Ok(())
}
