//! Fixed-step one-step methods (classical RK4, explicit Euler).

use super::error::IntegrateError;
use super::integrator::Workspace;
use super::rhs::OdeRhs;
use super::rk::{eval, rk_step};
use super::sampling::{hermite, linear, Sampler};
use super::stats::Stats;
use super::tableau::Tableau;

/// Interpolant between step ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Interpolation {
    /// Cubic Hermite from `y` and `f` at both ends.
    Hermite,
    /// Straight line between the step ends (enough for 1st-order Euler).
    Linear,
}

/// `substeps` equal steps of `tab` from `t0` to `t1` (step ends at
/// `t0 + i·h`, the last exactly at `t1`). `f` at a step end is the next
/// step's first stage; on the last step it is evaluated only if the
/// Hermite interpolant is needed for a sample. Also returns whether the evaluation at `t0` was
/// admissible.
#[allow(clippy::too_many_arguments)]
pub(crate) fn integrate<R: OdeRhs + ?Sized>(
    tab: &Tableau,
    interpolation: Interpolation,
    substeps: usize,
    ws: &mut Workspace,
    rhs: &mut R,
    t0: f64,
    t1: f64,
    y: &mut [f64],
    sampler: &mut Sampler,
    sample: &mut dyn FnMut(f64, &[f64]),
) -> Result<(Stats, bool), IntegrateError> {
    let Workspace {
        f0,
        k,
        ytmp,
        y_new,
        f_new,
        y_out,
        ..
    } = ws;
    let mut stats = Stats::default();
    let h = (t1 - t0) / substeps as f64;
    eval(rhs, &mut stats, t0, y, f0)?;
    let start_admissible = rhs.take_admissible();
    for i in 0..substeps {
        let last = i + 1 == substeps;
        let t = t0 + i as f64 * h;
        let t_new = if last { t1 } else { t0 + (i + 1) as f64 * h };
        let hi = t_new - t;
        rk_step(tab, rhs, &mut stats, t, hi, y, f0, k, ytmp, y_new)?;
        stats.accepted += 1;
        let hermite_needed =
            interpolation == Interpolation::Hermite && sampler.needs_between(t_new);
        if !last || hermite_needed {
            eval(rhs, &mut stats, t_new, y_new, f_new)?;
        }
        if !rhs.take_admissible() {
            stats.inadmissible += 1;
        }
        match interpolation {
            Interpolation::Hermite => {
                sampler.emit_step(t, t_new, y_new, y_out, sample, |theta, out| {
                    hermite(y, f0, y_new, f_new, hi, theta, out)
                })
            }
            Interpolation::Linear => {
                sampler.emit_step(t, t_new, y_new, y_out, sample, |theta, out| {
                    linear(y, y_new, theta, out)
                })
            }
        }
        y.copy_from_slice(y_new);
        std::mem::swap(f0, f_new);
    }
    Ok((stats, start_admissible))
}
