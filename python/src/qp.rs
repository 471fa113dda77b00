//! The QP layer over a batch: `minimise ½ (ŷ − y)ᵀ diag(w) (ŷ − y)  s.t.  G ŷ ≤ h`, solved by
//! core's dense active-set solver, and its implicit backward.
//!
//! Arrays arrive C-contiguous with the batch first (the Python side broadcasts and converts):
//! `y (B, n)`, `g (B, r, n)`, `h (B, r)`, `w (B, n)`, `hard (B, r)`.

use crate::error;
use dcbf_core::prelude::{DenseQp, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};
use dcbf_core::qp::{backward, QpGrad};
use numpy::{
    IntoPyArray, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use rayon::prelude::*;

/// Below this batch the problems are solved one after the other (a thread pool costs more).
const PARALLEL_BATCH: usize = 64;

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(qp_solve, m)?)?;
    m.add_function(wrap_pyfunction!(qp_backward, m)?)?;
    Ok(())
}

/// The shapes of one batch, checked against each other.
#[derive(Clone, Copy, Debug)]
struct Dims {
    b: usize,
    n: usize,
    r: usize,
}

/// Borrowed problem data of a whole batch.
struct Batch<'a> {
    dims: Dims,
    y: &'a [f64],
    g: &'a [f64],
    h: &'a [f64],
    w: &'a [f64],
    kinds: Vec<RowKind>,
}

impl<'a> Batch<'a> {
    fn new(
        y: &'a PyReadonlyArray2<'_, f64>,
        g: &'a PyReadonlyArray3<'_, f64>,
        h: &'a PyReadonlyArray2<'_, f64>,
        w: &'a PyReadonlyArray2<'_, f64>,
        hard: &'a PyReadonlyArray2<'_, bool>,
    ) -> PyResult<Self> {
        let [b, n] = shape2(y, "y")?;
        let gs = g.shape();
        let dims = Dims { b, n, r: gs[1] };
        let want = |name: &str, found: &[usize], expected: &[usize]| {
            if found == expected {
                Ok(())
            } else {
                Err(error(format!(
                    "{name} has shape {found:?}, expected {expected:?} (batch {b}, {n} variables, {} rows)",
                    dims.r
                )))
            }
        };
        want("G", gs, &[b, dims.r, n])?;
        want("h", h.shape(), &[b, dims.r])?;
        want("weights", w.shape(), &[b, n])?;
        want("hard", hard.shape(), &[b, dims.r])?;
        let kinds = slice(hard, "hard")?
            .iter()
            .map(|&hard| if hard { RowKind::Hard } else { RowKind::Safety })
            .collect();
        Ok(Self {
            dims,
            y: slice(y, "y")?,
            g: g.as_slice().map_err(|_| error("G must be C-contiguous"))?,
            h: slice(h, "h")?,
            w: slice(w, "weights")?,
            kinds,
        })
    }

    fn problem(&self, i: usize) -> QpProblem<'_> {
        let Dims { n, r, .. } = self.dims;
        QpProblem {
            weights: &self.w[i * n..(i + 1) * n],
            y: &self.y[i * n..(i + 1) * n],
            g: &self.g[i * r * n..(i + 1) * r * n],
            h: &self.h[i * r..(i + 1) * r],
            kinds: &self.kinds[i * r..(i + 1) * r],
        }
    }
}

fn shape2<T: numpy::Element>(a: &PyReadonlyArray2<'_, T>, name: &str) -> PyResult<[usize; 2]> {
    let s = a.shape();
    if s[0] == 0 {
        return Err(error(format!("{name}: the batch is empty")));
    }
    Ok([s[0], s[1]])
}

fn slice<'a, T: numpy::Element>(a: &'a PyReadonlyArray2<'_, T>, name: &str) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| error(format!("{name} must be C-contiguous")))
}

/// Runs `f` on every problem index, in parallel for a large batch; the first error (by index)
/// names its problem.
fn for_each<T: Send, E: std::fmt::Display + Send>(
    b: usize,
    f: impl Fn(usize, &mut T) -> Result<(), E> + Sync,
    out: &mut [T],
) -> PyResult<()> {
    let result: Result<(), (usize, E)> = if b < PARALLEL_BATCH {
        out.iter_mut()
            .enumerate()
            .try_for_each(|(i, o)| f(i, o).map_err(|e| (i, e)))
    } else {
        out.par_iter_mut()
            .enumerate()
            .map(|(i, o)| f(i, o).map_err(|e| (i, e)))
            .collect::<Vec<_>>()
            .into_iter()
            .collect()
    };
    result.map_err(|(i, e)| {
        if b == 1 {
            error(e)
        } else {
            error(format!("problem {i} of the batch: {e}"))
        }
    })
}

/// Solves each problem; returns `(ŷ (B, n), λ (B, r), active (B, r), relaxed (B,), slack (B,),
/// iterations (B,))`, `slack` 0 where solved as posed.
#[pyfunction]
#[allow(clippy::type_complexity)]
fn qp_solve<'py>(
    py: Python<'py>,
    y: PyReadonlyArray2<'py, f64>,
    g: PyReadonlyArray3<'py, f64>,
    h: PyReadonlyArray2<'py, f64>,
    weights: PyReadonlyArray2<'py, f64>,
    hard: PyReadonlyArray2<'py, bool>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<bool>>,
    Bound<'py, numpy::PyArray1<bool>>,
    Bound<'py, numpy::PyArray1<f64>>,
    Bound<'py, numpy::PyArray1<u64>>,
)> {
    let batch = Batch::new(&y, &g, &h, &weights, &hard)?;
    let Dims { b, n, r } = batch.dims;
    let mut sols = vec![QpSolution::new(); b];
    py.detach(|| {
        for_each(
            b,
            |i, sol: &mut QpSolution| DenseQp::new().solve(&batch.problem(i), sol),
            &mut sols,
        )
    })?;
    let mut yhat = Vec::with_capacity(b * n);
    let mut lambda = Vec::with_capacity(b * r);
    let mut active = Vec::with_capacity(b * r);
    let (mut relaxed, mut slack, mut iterations) = (vec![], vec![], vec![]);
    for s in &sols {
        yhat.extend_from_slice(&s.yhat);
        lambda.extend_from_slice(&s.lambda);
        active.extend_from_slice(&s.active);
        let sl = match s.status {
            QpStatus::Solved => None,
            QpStatus::Relaxed { slack } => Some(slack),
        };
        relaxed.push(sl.is_some());
        slack.push(sl.unwrap_or(0.0));
        iterations.push(s.iterations as u64);
    }
    Ok((
        yhat.into_pyarray(py).reshape([b, n])?,
        lambda.into_pyarray(py).reshape([b, r])?,
        active.into_pyarray(py).reshape([b, r])?,
        relaxed.into_pyarray(py),
        slack.into_pyarray(py),
        iterations.into_pyarray(py),
    ))
}

/// The backward pass at the solutions `(ŷ, λ, active, slack)` that [`qp_solve`]
/// returned, for `grad = ∂L/∂ŷ (B, n)`: `(∂L/∂y (B, n), ∂L/∂G (B, r, n), ∂L/∂h (B, r),
/// ∂L/∂w (B, n))`.
#[pyfunction]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn qp_backward<'py>(
    py: Python<'py>,
    y: PyReadonlyArray2<'py, f64>,
    g: PyReadonlyArray3<'py, f64>,
    h: PyReadonlyArray2<'py, f64>,
    weights: PyReadonlyArray2<'py, f64>,
    hard: PyReadonlyArray2<'py, bool>,
    yhat: PyReadonlyArray2<'py, f64>,
    lam: PyReadonlyArray2<'py, f64>,
    active: PyReadonlyArray2<'py, bool>,
    slack: numpy::PyReadonlyArray1<'py, f64>,
    grad: PyReadonlyArray2<'py, f64>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
)> {
    let batch = Batch::new(&y, &g, &h, &weights, &hard)?;
    let Dims { b, n, r } = batch.dims;
    for (name, found, expected) in [
        ("yhat", yhat.shape(), [b, n]),
        ("lam", lam.shape(), [b, r]),
        ("active", active.shape(), [b, r]),
        ("grad", grad.shape(), [b, n]),
    ] {
        if found != expected {
            return Err(error(format!(
                "{name} has shape {found:?}, expected {expected:?}"
            )));
        }
    }
    if slack.shape() != [b] {
        return Err(error(format!(
            "slack has shape {:?}, expected [{b}]",
            slack.shape()
        )));
    }
    let (yhat, lam, active, grad) = (
        slice(&yhat, "yhat")?,
        slice(&lam, "lam")?,
        slice(&active, "active")?,
        slice(&grad, "grad")?,
    );
    let slack = slack
        .as_slice()
        .map_err(|_| error("slack must be C-contiguous"))?;
    let mut grads = vec![QpGrad::new(); b];
    py.detach(|| {
        for_each(
            b,
            |i, out: &mut QpGrad| {
                if !(slack[i].is_finite() && slack[i] >= 0.0) {
                    return Err(format!("slack {} must be finite and >= 0", slack[i]));
                }
                let sol = QpSolution {
                    yhat: yhat[i * n..(i + 1) * n].to_vec(),
                    lambda: lam[i * r..(i + 1) * r].to_vec(),
                    active: active[i * r..(i + 1) * r].to_vec(),
                    status: if slack[i] > 0.0 {
                        QpStatus::Relaxed { slack: slack[i] }
                    } else {
                        QpStatus::Solved
                    },
                    iterations: 0,
                };
                backward(&batch.problem(i), &sol, &grad[i * n..(i + 1) * n], out)
                    .map_err(|e| e.to_string())
            },
            &mut grads,
        )
    })?;
    let mut dy = Vec::with_capacity(b * n);
    let mut dg = Vec::with_capacity(b * r * n);
    let mut dh = Vec::with_capacity(b * r);
    let mut dw = Vec::with_capacity(b * n);
    for q in &grads {
        dy.extend_from_slice(&q.dy);
        dg.extend_from_slice(&q.dg);
        dh.extend_from_slice(&q.dh);
        dw.extend_from_slice(&q.dweights);
    }
    Ok((
        dy.into_pyarray(py).reshape([b, n])?,
        dg.into_pyarray(py).reshape([b, r, n])?,
        dh.into_pyarray(py).reshape([b, r])?,
        dw.into_pyarray(py).reshape([b, n])?,
    ))
}
