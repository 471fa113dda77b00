//! The explicit Runge–Kutta step shared by all methods, and the counted,
//! checked evaluation of the right-hand side.

use super::error::IntegrateError;
use super::rhs::OdeRhs;
use super::stats::Stats;
use super::tableau::Tableau;

/// Evaluates `f(t, y)` into `out`, counts it, and rejects a failed evaluation and non-finite
/// states or derivatives.
pub(crate) fn eval<R: OdeRhs + ?Sized>(
    rhs: &mut R,
    stats: &mut Stats,
    t: f64,
    y: &[f64],
    out: &mut [f64],
) -> Result<(), IntegrateError> {
    stats.rhs_evals += 1;
    rhs.rhs(t, y, out)
        .map_err(|_| IntegrateError::RhsFailed { t })?;
    if y.iter().chain(out.iter()).all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(IntegrateError::NonFinite { t })
    }
}

/// `y += a·x`.
pub(crate) fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// One step of size `h` of the explicit method `tab` from `(t, y)`, with
/// `f0 = f(t, y)` already known. Stages 2…s go to `k` (stage `j` at slot
/// `j − 2`, `dim` values each), the new state to `y_new`; `ytmp` is scratch.
/// For an FSAL tableau the last stage is `f(t + h, y_new)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rk_step<R: OdeRhs + ?Sized>(
    tab: &Tableau,
    rhs: &mut R,
    stats: &mut Stats,
    t: f64,
    h: f64,
    y: &[f64],
    f0: &[f64],
    k: &mut [f64],
    ytmp: &mut [f64],
    y_new: &mut [f64],
) -> Result<(), IntegrateError> {
    let n = y.len();
    for s in 1..tab.stages() {
        let (done, rest) = k.split_at_mut((s - 1) * n);
        ytmp.copy_from_slice(y);
        for (j, &a) in tab.a[s].iter().enumerate() {
            if a != 0.0 {
                let kj = if j == 0 {
                    f0
                } else {
                    &done[(j - 1) * n..j * n]
                };
                axpy(h * a, kj, ytmp);
            }
        }
        eval(rhs, stats, t + tab.c[s] * h, ytmp, &mut rest[..n])?;
    }
    if tab.fsal {
        y_new.copy_from_slice(ytmp);
    } else {
        y_new.copy_from_slice(y);
        for (j, &b) in tab.b.iter().enumerate() {
            if b != 0.0 {
                let kj = if j == 0 { f0 } else { &k[(j - 1) * n..j * n] };
                axpy(h * b, kj, y_new);
            }
        }
    }
    Ok(())
}
