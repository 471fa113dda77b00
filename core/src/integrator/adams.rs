//! Fixed-step 4th-order Adams–Bashforth–Moulton (PECE).

use super::error::IntegrateError;
use super::integrator::Workspace;
use super::rhs::OdeRhs;
use super::rk::{axpy, eval, rk_step};
use super::sampling::{hermite, Sampler};
use super::stats::Stats;
use super::tableau::Tableau;

/// Adams–Bashforth 4-step weights for `f_i, f_{i−1}, f_{i−2}, f_{i−3}`
/// (times `h/24`), HNW I, §III.1.
const AB4: [f64; 4] = [55.0, -59.0, 37.0, -9.0];
/// Adams–Moulton 3-step (4th-order) weights for `f_{i+1}, f_i, f_{i−1},
/// f_{i−2}` (times `h/24`), HNW I, §III.1.
const AM4: [f64; 4] = [9.0, 19.0, -5.0, 1.0];

/// `substeps` equal steps: steps 0, 1, 2 with classical RK4 (the history
/// starts afresh at every call), then AB4 predict, evaluate, AM4 correct,
/// evaluate. The final evaluation of the last step is skipped unless a
/// sample needs the Hermite interpolant. Also returns whether the evaluation at `t0` was
/// admissible.
#[allow(clippy::too_many_arguments)]
pub(crate) fn integrate<R: OdeRhs + ?Sized>(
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
        k,
        ytmp,
        y_new,
        f_new,
        y_out,
        hist,
        ..
    } = ws;
    let rk4 = Tableau::rk4();
    let n = y.len();
    let slot = |j: usize| (j % 4) * n..(j % 4 + 1) * n;
    let mut stats = Stats::default();
    let h = (t1 - t0) / substeps as f64;
    eval(rhs, &mut stats, t0, y, &mut hist[slot(0)])?;
    let start_admissible = rhs.take_admissible();
    for i in 0..substeps {
        let last = i + 1 == substeps;
        let t = t0 + i as f64 * h;
        let t_new = if last { t1 } else { t0 + (i + 1) as f64 * h };
        let hi = t_new - t;
        if i < 3 {
            rk_step(
                &rk4,
                rhs,
                &mut stats,
                t,
                hi,
                y,
                &hist[slot(i)],
                k,
                ytmp,
                y_new,
            )?;
        } else {
            ytmp.copy_from_slice(y);
            for (m, &w) in AB4.iter().enumerate() {
                axpy(hi * w / 24.0, &hist[slot(i + 4 - m)], ytmp);
            }
            eval(rhs, &mut stats, t_new, ytmp, f_new)?;
            y_new.copy_from_slice(y);
            axpy(hi * AM4[0] / 24.0, f_new, y_new);
            for (m, &w) in AM4[1..].iter().enumerate() {
                axpy(hi * w / 24.0, &hist[slot(i + 4 - m)], y_new);
            }
        }
        stats.accepted += 1;
        let f_end_needed = !last || sampler.needs_between(t_new);
        if f_end_needed {
            eval(rhs, &mut stats, t_new, y_new, f_new)?;
        }
        if !rhs.take_admissible() {
            stats.inadmissible += 1;
        }
        let f_start = &hist[slot(i)];
        sampler.emit_step(t, t_new, y_new, y_out, sample, |theta, out| {
            hermite(y, f_start, y_new, f_new, hi, theta, out)
        });
        y.copy_from_slice(y_new);
        if f_end_needed {
            hist[slot(i + 1)].copy_from_slice(f_new);
        }
    }
    Ok((stats, start_admissible))
}
