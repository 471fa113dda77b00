//! The driver: validation, reusable buffers and dispatch to the methods.

use super::error::IntegrateError;
use super::method::Method;
use super::rhs::OdeRhs;
use super::sampling::Sampler;
use super::stats::Stats;
use super::tableau::Tableau;
use super::{adams, dopri5, fixed};

/// Scratch buffers of one method, each `slots · dim` values, resized only
/// when the dimension changes.
#[derive(Debug, Clone)]
pub(crate) struct Workspace {
    dim: usize,
    k_slots: usize,
    dense_slots: usize,
    hist_slots: usize,
    /// `f(t, y)` at the start of the current step.
    pub(crate) f0: Vec<f64>,
    /// Runge–Kutta stages 2…s.
    pub(crate) k: Vec<f64>,
    /// Stage argument / predictor.
    pub(crate) ytmp: Vec<f64>,
    /// State at the end of the current step.
    pub(crate) y_new: Vec<f64>,
    /// `f` at the end of the current step (fixed-step methods).
    pub(crate) f_new: Vec<f64>,
    /// An interpolated sample.
    pub(crate) y_out: Vec<f64>,
    /// DOPRI5 continuous-extension coefficients `r1 … r5`.
    pub(crate) dense: Vec<f64>,
    /// Adams history `f_i, f_{i−1}, f_{i−2}, f_{i−3}` (ring of four slots).
    pub(crate) hist: Vec<f64>,
}

impl Workspace {
    pub(crate) fn new(k_slots: usize, dense_slots: usize, hist_slots: usize) -> Self {
        Self {
            dim: 0,
            k_slots,
            dense_slots,
            hist_slots,
            f0: Vec::new(),
            k: Vec::new(),
            ytmp: Vec::new(),
            y_new: Vec::new(),
            f_new: Vec::new(),
            y_out: Vec::new(),
            dense: Vec::new(),
            hist: Vec::new(),
        }
    }

    /// Sizes the buffers for dimension `dim` (no-op when unchanged).
    pub(crate) fn ensure(&mut self, dim: usize) {
        if self.dim == dim {
            return;
        }
        self.dim = dim;
        for v in [
            &mut self.f0,
            &mut self.ytmp,
            &mut self.y_new,
            &mut self.f_new,
            &mut self.y_out,
        ] {
            v.resize(dim, 0.0);
        }
        self.k.resize(self.k_slots * dim, 0.0);
        self.dense.resize(self.dense_slots * dim, 0.0);
        self.hist.resize(self.hist_slots * dim, 0.0);
    }
}

/// Checks the arguments of one integration call.
pub(crate) fn validate_call(
    dim: usize,
    t0: f64,
    t1: f64,
    y: &[f64],
    sample_dt: Option<f64>,
) -> Result<(), IntegrateError> {
    if dim == 0 {
        return Err(IntegrateError::invalid("the system dimension must be >= 1"));
    }
    if y.len() != dim {
        return Err(IntegrateError::invalid(format!(
            "state has length {} but the right-hand side has dimension {dim}",
            y.len()
        )));
    }
    if !(t0.is_finite() && t1.is_finite()) {
        return Err(IntegrateError::invalid("t0 and t1 must be finite"));
    }
    if t1 < t0 {
        return Err(IntegrateError::invalid(format!(
            "t1 = {t1} is before t0 = {t0}; only forward integration is supported"
        )));
    }
    if !y.iter().all(|v| v.is_finite()) {
        return Err(IntegrateError::invalid("initial state is not finite"));
    }
    if let Some(dt) = sample_dt {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(IntegrateError::invalid("sample_dt must be finite and > 0"));
        }
    }
    Ok(())
}

/// An ODE integrator: a [`Method`] plus scratch buffers reused across calls.
#[derive(Debug, Clone)]
pub struct Integrator {
    method: Method,
    ws: Workspace,
    /// Largest factor by which a fixed-step call is refined (1: never).
    refine: usize,
    /// The state at `t0`, restored before a refined attempt.
    y_start: Vec<f64>,
    /// The samples of the attempt in progress, `(t, y…)` flat, replayed once it is kept.
    replay: Vec<f64>,
}

impl Integrator {
    /// Validates `method` and prepares (empty) buffers; they are sized on
    /// the first call of [`Integrator::integrate`] for a given dimension.
    pub fn new(method: Method) -> Result<Self, IntegrateError> {
        method.validate()?;
        let ws = match method {
            Method::Dopri5(_) => Workspace::new(Tableau::dopri5().stages() - 1, 5, 0),
            Method::Rk4 { .. } => Workspace::new(Tableau::rk4().stages() - 1, 0, 0),
            Method::Rk38 { .. } => Workspace::new(Tableau::rk38().stages() - 1, 0, 0),
            Method::Euler { .. } => Workspace::new(Tableau::euler().stages() - 1, 0, 0),
            Method::AdamsBashforthMoulton { .. } => {
                Workspace::new(Tableau::rk4().stages() - 1, 0, 4)
            }
        };
        Ok(Self {
            method,
            ws,
            refine: 1,
            y_start: Vec::new(),
            replay: Vec::new(),
        })
    }

    /// Fixed-step methods redo a call whose steps had an inadmissible evaluation (see
    /// [`OdeRhs::take_admissible`]) from its start with twice the sub-steps, then four times, …
    /// up to `max_factor` times (a power of two at most `max_factor`; 1 turns it off, the
    /// default), keeping the first attempt without one, else the finest. Only from an admissible
    /// start: where the state at `t0` is already outside the right-hand side's domain, shorter
    /// steps cannot help. The adaptive method retries steps on its own and ignores this.
    ///
    /// The cost stays that of the nominal grid except in the calls that need more; the samples
    /// and the end state are those of the kept attempt, and [`Stats`] counts every evaluation,
    /// the kept attempt's steps as accepted and the discarded attempts' as rejected.
    pub fn refine_inadmissible(mut self, max_factor: usize) -> Self {
        self.refine = max_factor.max(1);
        self
    }

    /// The method this integrator runs.
    pub fn method(&self) -> &Method {
        &self.method
    }

    /// Integrate y from t0 to t1 in place. `sample_dt`: if Some(dt), call
    /// `sample(t, y)` at t0, t0+dt, t0+2dt, ... up to and including t1 (the
    /// last sample exactly at t1; grid points are `t0 + k·dt`, not
    /// accumulated sums; grid points within `1e-9·dt` of t1 are merged into
    /// the t1 sample) with the state at those times computed by dense output
    /// (DOPRI5: Hairer's continuous extension; RK4 and Adams: cubic Hermite;
    /// Euler: linear). Grid points that coincide with step ends get the
    /// exact step values. If None, no samples.
    ///
    /// `t1 == t0` is allowed: nothing is evaluated and, if sampling, one
    /// sample is emitted at t0. On [`IntegrateError::InvalidOptions`] `y` is
    /// untouched and nothing is sampled.
    pub fn integrate<R: OdeRhs + ?Sized>(
        &mut self,
        rhs: &mut R,
        t0: f64,
        t1: f64,
        y: &mut [f64],
        sample_dt: Option<f64>,
        sample: &mut dyn FnMut(f64, &[f64]),
    ) -> Result<Stats, IntegrateError> {
        validate_call(rhs.dim(), t0, t1, y, sample_dt)?;
        self.ws.ensure(y.len());
        let mut sampler = Sampler::new(t0, t1, sample_dt);
        sampler.start(y, sample);
        let stats = if t1 > t0 {
            match &self.method {
                Method::Dopri5(options) => {
                    dopri5::integrate(options, &mut self.ws, rhs, t0, t1, y, &mut sampler, sample)?
                }
                _ => self.fixed(rhs, t0, t1, y, &mut sampler, sample)?,
            }
        } else {
            Stats::default()
        };
        sampler.finish(y, sample);
        Ok(stats)
    }

    /// A fixed-step method over `[t0, t1]`, refined as [`Integrator::refine_inadmissible`] says.
    fn fixed<R: OdeRhs + ?Sized>(
        &mut self,
        rhs: &mut R,
        t0: f64,
        t1: f64,
        y: &mut [f64],
        sampler: &mut Sampler,
        sample: &mut dyn FnMut(f64, &[f64]),
    ) -> Result<Stats, IntegrateError> {
        if self.refine == 1 {
            return Ok(self.attempt(1, rhs, t0, t1, y, sampler, sample)?.0);
        }
        let n = y.len();
        self.y_start.clear();
        self.y_start.extend_from_slice(y);
        let mut replay = std::mem::take(&mut self.replay);
        let sampler_start = sampler.clone();
        let mut total = Stats::default();
        let mut factor = 1;
        loop {
            replay.clear();
            let mut buffer = |t: f64, z: &[f64]| {
                replay.push(t);
                replay.extend_from_slice(z);
            };
            let attempt = self.attempt(factor, rhs, t0, t1, y, sampler, &mut buffer);
            let (stats, start_admissible) = match attempt {
                Ok(a) => a,
                Err(e) => {
                    self.replay = replay;
                    return Err(e);
                }
            };
            total.rhs_evals += stats.rhs_evals;
            if stats.inadmissible == 0 || !start_admissible || 2 * factor > self.refine {
                total.accepted += stats.accepted;
                total.inadmissible += stats.inadmissible;
                break;
            }
            total.rejected += stats.accepted;
            y.copy_from_slice(&self.y_start);
            *sampler = sampler_start.clone();
            factor *= 2;
        }
        for s in replay.chunks_exact(n + 1) {
            sample(s[0], &s[1..]);
        }
        self.replay = replay;
        Ok(total)
    }

    /// One fixed-step pass with `factor` times the method's sub-steps.
    #[allow(clippy::too_many_arguments)]
    fn attempt<R: OdeRhs + ?Sized>(
        &mut self,
        factor: usize,
        rhs: &mut R,
        t0: f64,
        t1: f64,
        y: &mut [f64],
        sampler: &mut Sampler,
        sample: &mut dyn FnMut(f64, &[f64]),
    ) -> Result<(Stats, bool), IntegrateError> {
        let ws = &mut self.ws;
        let (tab, interpolation, substeps) = match self.method {
            Method::Rk4 { substeps } => (Tableau::rk4(), fixed::Interpolation::Hermite, substeps),
            Method::Rk38 { substeps } => (Tableau::rk38(), fixed::Interpolation::Hermite, substeps),
            Method::Euler { substeps } => {
                (Tableau::euler(), fixed::Interpolation::Linear, substeps)
            }
            Method::AdamsBashforthMoulton { substeps } => {
                return adams::integrate(substeps * factor, ws, rhs, t0, t1, y, sampler, sample)
            }
            Method::Dopri5(_) => {
                return Err(IntegrateError::invalid(
                    "the adaptive method has no fixed-step pass",
                ))
            }
        };
        fixed::integrate(
            &tab,
            interpolation,
            substeps * factor,
            ws,
            rhs,
            t0,
            t1,
            y,
            sampler,
            sample,
        )
    }
}
