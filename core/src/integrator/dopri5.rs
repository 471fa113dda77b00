//! Adaptive Dormand–Prince 5(4) (HNW I, §II.4–II.6; `dopri5.f`).

use super::error::IntegrateError;
use super::integrator::{validate_call, Workspace};
use super::options::Dopri5Options;
use super::rhs::OdeRhs;
use super::rk::{eval, rk_step};
use super::sampling::Sampler;
use super::stats::Stats;
use super::tableau::{Tableau, DOPRI5_D, DOPRI5_E};

/// `x / sk`, with `0/0 = 0` and `x/0 = ∞` (a zero scale happens only with
/// `atol = 0` and an exactly zero component).
fn scaled(x: f64, sk: f64) -> f64 {
    if sk > 0.0 {
        x / sk
    } else if x == 0.0 {
        0.0
    } else {
        f64::INFINITY
    }
}

/// Hairer's initial step (`HINIT` of `dopri5.f`, HNW I, §II.4) with
/// the RMS norm of the error test: `h0 = 0.01·‖y0‖/‖f0‖`, one explicit Euler
/// step to estimate `‖y''‖`, then `h = min(100·h0, (0.01/max(‖y''‖, ‖f0‖))^(1/5))`.
/// Costs one evaluation of `f` (at `t0 + h0`); `y1` and `f1` are scratch.
#[allow(clippy::too_many_arguments)]
fn initial_step<R: OdeRhs + ?Sized>(
    rhs: &mut R,
    stats: &mut Stats,
    options: &Dopri5Options,
    h_max: f64,
    t0: f64,
    y0: &[f64],
    f0: &[f64],
    y1: &mut [f64],
    f1: &mut [f64],
) -> Result<f64, IntegrateError> {
    let n = y0.len() as f64;
    let sk = |i: usize| options.atol + options.rtol * y0[i].abs();
    let mean_sq = |v: &dyn Fn(usize) -> f64| (0..y0.len()).map(|i| v(i) * v(i)).sum::<f64>() / n;
    let dnf = mean_sq(&|i| scaled(f0[i], sk(i)));
    let dny = mean_sq(&|i| scaled(y0[i], sk(i)));
    let fallback = 1e-6_f64.min(h_max);
    let usable = |h: f64| {
        if h > 0.0 && h.is_finite() {
            h
        } else {
            fallback
        }
    };
    let h0 = if dnf <= 1e-10 || dny <= 1e-10 {
        1e-6
    } else {
        (dny / dnf).sqrt() * 0.01
    };
    let h0 = usable(h0.min(h_max));
    for i in 0..y0.len() {
        y1[i] = y0[i] + h0 * f0[i];
    }
    eval(rhs, stats, t0 + h0, y1, f1)?;
    let der2 = mean_sq(&|i| scaled(f1[i] - f0[i], sk(i))).sqrt() / h0;
    let der12 = der2.max(dnf.sqrt());
    let h1 = if der12 <= 1e-15 {
        (h0 * 1e-3).max(1e-6)
    } else {
        libm::pow(0.01 / der12, 1.0 / 5.0)
    };
    Ok(usable((100.0 * h0).min(h1).min(h_max)))
}

/// RMS norm of the scaled local error estimate `h Σ e_i k_i`.
fn error_norm(
    options: &Dopri5Options,
    h: f64,
    y: &[f64],
    y_new: &[f64],
    f0: &[f64],
    k: &[f64],
) -> f64 {
    let n = y.len();
    let mut sum = 0.0;
    for i in 0..n {
        let mut est = DOPRI5_E[0] * f0[i];
        for (j, &e) in DOPRI5_E.iter().enumerate().skip(1) {
            est += e * k[(j - 1) * n + i];
        }
        let sk = options.atol + options.rtol * y[i].abs().max(y_new[i].abs());
        let r = scaled(h * est, sk);
        sum += r * r;
    }
    (sum / n as f64).sqrt()
}

/// Fills `dense` with the coefficients `r1 … r5` of `CONTD5` for the step
/// `y → y_new` of size `h` (`k7 = f(t + h, y_new)` is the last stage).
fn dense_coefficients(h: f64, y: &[f64], y_new: &[f64], f0: &[f64], k: &[f64], dense: &mut [f64]) {
    let n = y.len();
    let stage = |j: usize, i: usize| k[(j - 2) * n + i];
    for i in 0..n {
        let ydiff = y_new[i] - y[i];
        let bspl = h * f0[i] - ydiff;
        dense[i] = y[i];
        dense[n + i] = ydiff;
        dense[2 * n + i] = bspl;
        dense[3 * n + i] = ydiff - h * stage(7, i) - bspl;
        let mut r5 = DOPRI5_D[0] * f0[i];
        for (j, &d) in DOPRI5_D.iter().enumerate().skip(2) {
            r5 += d * stage(j + 1, i);
        }
        dense[4 * n + i] = h * r5;
    }
}

/// Evaluates the continuous extension at `θ ∈ [0, 1]` (`CONTD5`).
fn dense_eval(dense: &[f64], theta: f64, out: &mut [f64]) {
    let n = out.len();
    let theta1 = 1.0 - theta;
    for (i, o) in out.iter_mut().enumerate() {
        *o = dense[i]
            + theta
                * (dense[n + i]
                    + theta1
                        * (dense[2 * n + i]
                            + theta * (dense[3 * n + i] + theta1 * dense[4 * n + i])));
    }
}

/// The adaptive integration from `t0 < t1`; see [`Dopri5Options`] for the
/// controller. Steps are accepted when the error norm is ≤ 1; the step
/// after a rejection may not grow; the last step is clipped to end
/// exactly at `t1` (as in `dopri5.f`, when `t + 1.01·h ≥ t1`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn integrate<R: OdeRhs + ?Sized>(
    options: &Dopri5Options,
    ws: &mut Workspace,
    rhs: &mut R,
    t0: f64,
    t1: f64,
    y: &mut [f64],
    sampler: &mut Sampler,
    sample: &mut dyn FnMut(f64, &[f64]),
) -> Result<Stats, IntegrateError> {
    let Workspace {
        f0,
        k,
        ytmp,
        y_new,
        f_new,
        y_out,
        dense,
        ..
    } = ws;
    let tab = Tableau::dopri5();
    let n = y.len();
    let mut stats = Stats::default();
    eval(rhs, &mut stats, t0, y, f0)?;
    let h_max = options.h_max.min(t1 - t0);
    let mut h = match options.h_init {
        Some(h) => h,
        None => initial_step(rhs, &mut stats, options, h_max, t0, y, f0, ytmp, f_new)?,
    }
    .min(h_max)
    .max(options.h_min);
    let expo = 0.2 - 0.75 * options.beta;
    let mut err_old: f64 = 1e-4;
    let mut after_reject = false;
    let mut t = t0;
    loop {
        if stats.accepted + stats.rejected >= options.max_steps {
            return Err(IntegrateError::MaxStepsExceeded {
                t,
                max_steps: options.max_steps,
            });
        }
        if 0.1 * h <= t.abs() * f64::EPSILON {
            return Err(IntegrateError::StepSizeUnderflow { t, h });
        }
        let last = t + 1.01 * h >= t1;
        if last {
            h = t1 - t;
        }
        rk_step(&tab, rhs, &mut stats, t, h, y, f0, k, ytmp, y_new)?;
        let err = error_norm(options, h, y, y_new, f0, k);
        let fac11 = libm::pow(err, expo);
        if err <= 1.0 {
            let fac = (fac11 / libm::pow(err_old, options.beta) / options.safety)
                .clamp(1.0 / options.fac_max, 1.0 / options.fac_min);
            err_old = err.max(1e-4);
            stats.accepted += 1;
            let t_new = if last { t1 } else { t + h };
            if sampler.needs_between(t_new) {
                dense_coefficients(h, y, y_new, f0, k, dense);
            }
            sampler.emit_step(t, t_new, y_new, y_out, sample, |theta, out| {
                dense_eval(dense, theta, out)
            });
            y.copy_from_slice(y_new);
            f0.copy_from_slice(&k[5 * n..6 * n]);
            t = t_new;
            if last {
                return Ok(stats);
            }
            let mut h_new = (h / fac).min(h_max).max(options.h_min);
            if after_reject {
                h_new = h_new.min(h);
            }
            after_reject = false;
            h = h_new;
        } else {
            stats.rejected += 1;
            after_reject = true;
            let h_new = h / (1.0 / options.fac_min).min(fac11 / options.safety);
            if h_new < options.h_min {
                return Err(IntegrateError::StepSizeUnderflow { t, h: h_new });
            }
            h = h_new;
        }
    }
}

/// Runs the DOPRI5 formula (5th-order solution, FSAL) with `steps` equal
/// steps from `t0` to `t1` and no error control, overwriting `y`.
///
/// For verifying the tableau's order (the global error falls like `h⁵`);
/// it allocates its own buffers at every call. Costs `1 + 6·steps`
/// evaluations.
pub fn dopri5_fixed_steps<R: OdeRhs + ?Sized>(
    rhs: &mut R,
    t0: f64,
    t1: f64,
    y: &mut [f64],
    steps: usize,
) -> Result<Stats, IntegrateError> {
    validate_call(rhs.dim(), t0, t1, y, None)?;
    if steps == 0 {
        return Err(IntegrateError::invalid("steps must be >= 1"));
    }
    let tab = Tableau::dopri5();
    let n = y.len();
    let mut ws = Workspace::new(tab.stages() - 1, 0, 0);
    ws.ensure(n);
    let Workspace {
        f0, k, ytmp, y_new, ..
    } = &mut ws;
    let mut stats = Stats::default();
    let h = (t1 - t0) / steps as f64;
    eval(rhs, &mut stats, t0, y, f0)?;
    for i in 0..steps {
        let t = t0 + i as f64 * h;
        let t_new = if i + 1 == steps {
            t1
        } else {
            t0 + (i + 1) as f64 * h
        };
        rk_step(&tab, rhs, &mut stats, t, t_new - t, y, f0, k, ytmp, y_new)?;
        stats.accepted += 1;
        y.copy_from_slice(y_new);
        f0.copy_from_slice(&k[5 * n..6 * n]);
    }
    Ok(stats)
}
