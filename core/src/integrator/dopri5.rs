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

/// The step-size control of the adaptive DOPRI5 integration, apart from the stages.
///
/// [`Method::Dopri5`](crate::integrator::Method::Dopri5) drives it with `f64` stages; the
/// trainer drives the same controller with autograd tensors as stages, so that both take the
/// same decisions from the same numbers. The protocol for one call `t0 → t1`:
///
/// 1. [`Dopri5Control::new`]; if [`Dopri5Control::needs_initial_step`], evaluate `f1 = f(t0 +
///    h0, y0 + h0·f0)` at `h0 = `[`Dopri5Control::initial_probe`]`(y0, f0)` and call
///    [`Dopri5Control::set_initial_step`].
/// 2. Loop: `(t, h) = `[`Dopri5Control::next_step`]`()?`; compute the stages and `y_new`;
///    `err = `[`Dopri5Control::error_norm`]; on [`Dopri5Control::decide`]`(err)?` =
///    [`StepDecision::Accept`] take `y_new` (and stop when it says `last`), on
///    [`StepDecision::Reject`] retry from the same `(t, y)`.
#[derive(Debug, Clone)]
pub struct Dopri5Control {
    options: Dopri5Options,
    h_max: f64,
    span: f64,
    t1: f64,
    t: f64,
    h: f64,
    last: bool,
    err_old: f64,
    after_reject: bool,
    attempts: usize,
}

/// What [`Dopri5Control::decide`] concluded about the step just tried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepDecision {
    /// Take `y_new`; the integration now stands at `t`, and `last` means it reached `t1`.
    Accept {
        /// The time reached.
        t: f64,
        /// Whether `t == t1`.
        last: bool,
    },
    /// Retry from the same state with a smaller step.
    Reject,
}

impl Dopri5Control {
    /// The controller for one integration from `t0` to `t1 > t0`.
    pub fn new(options: &Dopri5Options, t0: f64, t1: f64) -> Self {
        let h_max = options.h_max.min(t1 - t0);
        let h = match options.h_init {
            Some(h) => h.min(h_max).max(options.h_min),
            None => f64::NAN,
        };
        Self {
            options: *options,
            h_max,
            span: t1 - t0,
            t1,
            t: t0,
            h,
            last: false,
            err_old: 1e-4,
            after_reject: false,
            attempts: 0,
        }
    }

    /// Whether the first step still has to be chosen by Hairer's `hinit`.
    pub fn needs_initial_step(&self) -> bool {
        self.h.is_nan()
    }

    fn sk(&self, y0: &[f64], i: usize) -> f64 {
        self.options.atol + self.options.rtol * y0[i].abs()
    }

    fn mean_sq(n: usize, v: impl Fn(usize) -> f64) -> f64 {
        (0..n).map(|i| v(i) * v(i)).sum::<f64>() / n as f64
    }

    fn usable(&self, h: f64) -> f64 {
        if h > 0.0 && h.is_finite() {
            h
        } else {
            1e-6_f64.min(self.h_max)
        }
    }

    /// Hairer's initial step (`HINIT` of `dopri5.f`, HNW I, §II.4), first half: the probe
    /// `h0 = 0.01·‖y0‖/‖f0‖` (RMS norm of the error test) at which `f1 = f(t0 + h0, y0 +
    /// h0·f0)` is to be evaluated.
    pub fn initial_probe(&self, y0: &[f64], f0: &[f64]) -> f64 {
        let n = y0.len();
        let dnf = Self::mean_sq(n, |i| scaled(f0[i], self.sk(y0, i)));
        let dny = Self::mean_sq(n, |i| scaled(y0[i], self.sk(y0, i)));
        let h0 = if dnf <= 1e-10 || dny <= 1e-10 {
            1e-6
        } else {
            (dny / dnf).sqrt() * 0.01
        };
        self.usable(h0.min(self.h_max))
    }

    /// Second half of `HINIT`: from `f1` at the probe `h0`, estimate `‖y''‖` and set the first
    /// step `h = min(100·h0, (0.01/max(‖y''‖, ‖f0‖))^(1/5))`.
    pub fn set_initial_step(&mut self, h0: f64, y0: &[f64], f0: &[f64], f1: &[f64]) {
        let n = y0.len();
        let dnf = Self::mean_sq(n, |i| scaled(f0[i], self.sk(y0, i)));
        let der2 = Self::mean_sq(n, |i| scaled(f1[i] - f0[i], self.sk(y0, i))).sqrt() / h0;
        let der12 = der2.max(dnf.sqrt());
        let h1 = if der12 <= 1e-15 {
            (h0 * 1e-3).max(1e-6)
        } else {
            libm::pow(0.01 / der12, 1.0 / 5.0)
        };
        self.h = self
            .usable((100.0 * h0).min(h1).min(self.h_max))
            .min(self.h_max)
            .max(self.options.h_min);
    }

    /// The next step to try, `(t, h)`; the last step is clipped to end exactly at `t1` (as in
    /// `dopri5.f`, when `t + 1.01·h ≥ t1`). Errors when the attempts run out or `h` underflows.
    pub fn next_step(&mut self) -> Result<(f64, f64), IntegrateError> {
        let (t, h) = (self.t, self.h);
        if self.attempts >= self.options.max_steps {
            return Err(IntegrateError::MaxStepsExceeded {
                t,
                max_steps: self.options.max_steps,
            });
        }
        if h.is_nan() || 0.1 * h <= t.abs() * f64::EPSILON {
            return Err(IntegrateError::StepSizeUnderflow { t, h });
        }
        self.last = t + 1.01 * h >= self.t1;
        if self.last {
            self.h = self.t1 - t;
        }
        self.attempts += 1;
        Ok((t, self.h))
    }

    /// RMS norm of the scaled local error estimate `h Σ e_i k_i` of the step `y → y_new` of size
    /// `h`; `f0` is the first stage and `k` the stages 2…7, `y.len()` values each.
    pub fn error_norm(&self, h: f64, y: &[f64], y_new: &[f64], f0: &[f64], k: &[f64]) -> f64 {
        let n = y.len();
        let mut sum = 0.0;
        for i in 0..n {
            let mut est = DOPRI5_E[0] * f0[i];
            for (j, &e) in DOPRI5_E.iter().enumerate().skip(1) {
                est += e * k[(j - 1) * n + i];
            }
            sum += self.scaled_error(h * est, y[i], y_new[i]).powi(2);
        }
        (sum / n as f64).sqrt()
    }

    /// `|est| / (atol + rtol·max(|y|, |y_new|))` for one component's error estimate `est`.
    pub fn scaled_error(&self, est: f64, y: f64, y_new: f64) -> f64 {
        scaled(
            est,
            self.options.atol + self.options.rtol * y.abs().max(y_new.abs()),
        )
    }

    /// Rejects the step just tried because a stage was inadmissible (see
    /// [`crate::integrator::OdeRhs::take_admissible`]) and shrinks it by `fac_min`; `false`, with
    /// nothing changed, when the shorter step would fall below `1e-4` of the span or `h_min`
    /// (the step is then judged by its error alone).
    pub fn retry_shorter(&mut self) -> bool {
        let h_new = self.h * self.options.fac_min;
        if h_new < self.options.h_min.max(1e-4 * self.span) {
            return false;
        }
        self.after_reject = true;
        self.h = h_new;
        true
    }

    /// Accepts the step just tried if `err ≤ 1` and chooses the next step size with the PI
    /// controller, or rejects it and shrinks the step.
    pub fn decide(&mut self, err: f64) -> Result<StepDecision, IntegrateError> {
        let o = &self.options;
        let expo = 0.2 - 0.75 * o.beta;
        let fac11 = libm::pow(err, expo);
        let h = self.h;
        if err <= 1.0 {
            let fac = (fac11 / libm::pow(self.err_old, o.beta) / o.safety)
                .clamp(1.0 / o.fac_max, 1.0 / o.fac_min);
            self.err_old = err.max(1e-4);
            self.t = if self.last { self.t1 } else { self.t + h };
            let mut h_new = (h / fac).min(self.h_max).max(o.h_min);
            if self.after_reject {
                h_new = h_new.min(h);
            }
            self.after_reject = false;
            self.h = h_new;
            Ok(StepDecision::Accept {
                t: self.t,
                last: self.last,
            })
        } else {
            self.after_reject = true;
            let h_new = h / (1.0 / o.fac_min).min(fac11 / o.safety);
            if h_new < o.h_min {
                return Err(IntegrateError::StepSizeUnderflow {
                    t: self.t,
                    h: h_new,
                });
            }
            self.h = h_new;
            Ok(StepDecision::Reject)
        }
    }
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
    let mut control = Dopri5Control::new(options, t0, t1);
    eval(rhs, &mut stats, t0, y, f0)?;
    // Steps with an inadmissible stage are retried shorter only from an admissible start: where
    // the solution itself has left the admissible set, shorter steps cannot help.
    let mut start_admissible = rhs.take_admissible();
    if control.needs_initial_step() {
        let h0 = control.initial_probe(y, f0);
        for i in 0..n {
            ytmp[i] = y[i] + h0 * f0[i];
        }
        eval(rhs, &mut stats, t0 + h0, ytmp, f_new)?;
        rhs.take_admissible();
        control.set_initial_step(h0, y, f0, f_new);
    }
    loop {
        let (t, h) = control.next_step()?;
        rk_step(&tab, rhs, &mut stats, t, h, y, f0, k, ytmp, y_new)?;
        let admissible = rhs.take_admissible();
        if !admissible && start_admissible && control.retry_shorter() {
            stats.rejected += 1;
            continue;
        }
        let err = control.error_norm(h, y, y_new, f0, k);
        match control.decide(err)? {
            StepDecision::Accept { t: t_new, last } => {
                stats.accepted += 1;
                if !admissible {
                    stats.inadmissible += 1;
                }
                start_admissible = admissible;
                if sampler.needs_between(t_new) {
                    dense_coefficients(h, y, y_new, f0, k, dense);
                }
                sampler.emit_step(t, t_new, y_new, y_out, sample, |theta, out| {
                    dense_eval(dense, theta, out)
                });
                y.copy_from_slice(y_new);
                f0.copy_from_slice(&k[5 * n..6 * n]);
                if last {
                    return Ok(stats);
                }
            }
            StepDecision::Reject => stats.rejected += 1,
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
