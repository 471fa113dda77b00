//! The synthesized model `z = (x, u)`: `ẋ = h(x, u)`, `u̇ = BarrierNet(x, u, y)` (dCBF) or
//! `u̇ = y` (plain neural ODE), integrated period by period and audited every `sample_dt`.

use crate::barrier::Barrier;
use crate::filter::{ControlBounds, DcbfFilter, FilterError};
use crate::hocbf::{BicycleDisk, RowSource};
use crate::integrator::{IntegrateError, Integrator, OdeRhs, RhsFailed, Stats};
use crate::qp::QpStatus;
use crate::reference::{Reference, ZeroReference};
use crate::system::ControlSystem;
use std::borrow::BorrowMut;
use thiserror::Error;

/// Why an episode stopped.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EpisodeError {
    /// The filter rejected its input.
    #[error("filter at t = {t}: {error}")]
    Filter {
        /// When.
        t: f64,
        /// Why.
        error: FilterError,
    },
    /// The integrator failed.
    #[error("integrator: {0}")]
    Integrate(IntegrateError),
    /// The episode already ran all its periods.
    #[error("the episode is over ({0} periods)")]
    Finished(usize),
}

impl From<IntegrateError> for EpisodeError {
    fn from(e: IntegrateError) -> Self {
        Self::Integrate(e)
    }
}

/// The right-hand side of the synthesized model.
#[derive(Debug)]
pub struct Synthesized<'a, Sys, R, Ref> {
    system: &'a Sys,
    filter: Option<&'a mut DcbfFilter<R>>,
    reference: &'a mut Ref,
    y: Vec<f64>,
    /// Right-hand-side evaluations whose QP had to be relaxed, trial states of rejected steps
    /// included (the integrator's [`Stats::inadmissible`] counts the accepted steps among them).
    pub relaxed_evals: usize,
    /// Largest slack of those relaxations.
    pub max_slack: f64,
    /// The first filter error, if any (the evaluation then fails and the integrator stops there).
    pub error: Option<(f64, FilterError)>,
    relaxed_since: bool,
}

impl<'a, Sys: ControlSystem, R: RowSource, Ref: Reference> Synthesized<'a, Sys, R, Ref> {
    /// The dCBF model when `filter` is given, the plain neural ODE `u̇ = y` otherwise.
    pub fn new(
        system: &'a Sys,
        filter: Option<&'a mut DcbfFilter<R>>,
        reference: &'a mut Ref,
    ) -> Self {
        let nu = system.nu();
        Self {
            system,
            filter,
            reference,
            y: vec![0.0; nu],
            relaxed_evals: 0,
            max_slack: 0.0,
            error: None,
            relaxed_since: false,
        }
    }
}

impl<Sys: ControlSystem, R: RowSource, Ref: Reference> Synthesized<'_, Sys, R, Ref> {
    /// Starts a control period at `(t, x, u)`: the reference takes its observation and the
    /// filter's feasibility layer chooses its backup law.
    pub fn begin_period(&mut self, t: f64, x: &[f64], u: &[f64]) -> Result<(), FilterError> {
        self.reference.begin_period(t, x, u);
        match self.filter.as_deref_mut() {
            Some(f) => f.begin_period(x, u, t),
            None => Ok(()),
        }
    }
}

impl<Sys: ControlSystem, R: RowSource, Ref: Reference> OdeRhs for Synthesized<'_, Sys, R, Ref> {
    fn dim(&self) -> usize {
        self.system.nx() + self.system.nu()
    }

    fn rhs(&mut self, t: f64, z: &[f64], dz: &mut [f64]) -> Result<(), RhsFailed> {
        let nx = self.system.nx();
        let (x, u) = z.split_at(nx);
        self.reference.y(t, x, u, &mut self.y);
        let (dx, du) = dz.split_at_mut(nx);
        self.system.h(x, u, dx);
        let Some(f) = self.filter.as_deref_mut() else {
            du.copy_from_slice(&self.y);
            return Ok(());
        };
        if let Some(theta_p) = self.reference.theta_p() {
            f.params.theta_p = theta_p;
        }
        match f.filter(x, u, t, &self.y) {
            Ok(()) => {
                du.copy_from_slice(&f.solution.yhat);
                if let QpStatus::Relaxed { slack } = f.solution.status {
                    self.relaxed_evals += 1;
                    self.relaxed_since = true;
                    self.max_slack = self.max_slack.max(slack);
                }
                Ok(())
            }
            Err(e) => {
                if self.error.is_none() {
                    self.error = Some((t, e));
                }
                Err(RhsFailed)
            }
        }
    }

    /// A relaxed QP is inadmissible: the adaptive integrator retries such a step shorter, so
    /// that trial states off the solution do not carry a relaxed rate into it.
    fn take_admissible(&mut self) -> bool {
        !std::mem::take(&mut self.relaxed_since)
    }
}

/// What an audited episode found.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    /// Smallest `b` over every barrier and every sample.
    pub min_b: f64,
    /// When it occurred.
    pub min_b_time: f64,
    /// Smallest `b` of each barrier over the samples, in the order the barriers were given (the
    /// barriers of one system may have different units).
    pub min_b_each: Vec<f64>,
    /// Largest distance of `u` outside its bounds over the samples (0 if always inside).
    pub max_bound_violation: f64,
    /// Right-hand-side evaluations with a relaxed QP.
    pub relaxed_evals: usize,
    /// Largest slack of those.
    pub max_slack: f64,
    /// Number of audited samples.
    pub samples: usize,
    /// Integrator statistics summed over the periods.
    pub stats: Stats,
    /// `z = (x, u)` at the end.
    pub final_state: Vec<f64>,
}

/// The timing and audit grid of an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeGrid {
    /// Start time, s.
    pub t0: f64,
    /// Control period, s (0.1).
    pub dt: f64,
    /// Number of periods (100).
    pub periods: usize,
    /// Audit spacing, s (0.01).
    pub sample_dt: f64,
}

/// One episode's period loop, the one every closed loop in the project steps (the audit, the
/// simulator behind simulate, soak, generate, eval and the page, the NMPC's plant): it holds
/// `z = (x, u)`, the period counter and the integrator, starts each period (the reference's
/// observation, the filter's backup law), integrates the synthesized model over it and hands
/// the caller every sample after the period's start.
///
/// A controller that sets `u` itself once per period (the NMPC expert) steps with
/// [`Self::hold`]: `u̇ = 0`, a zero-order hold.
///
/// `I` is the integrator, owned (the default) or borrowed (`&mut Integrator`, as
/// [`run_episode`] steps with its caller's).
#[derive(Clone, Debug)]
pub struct Stepper<I = Integrator> {
    integrator: I,
    grid: EpisodeGrid,
    z: Vec<f64>,
    period: usize,
    stats: Stats,
    relaxed_evals: usize,
    max_slack: f64,
}

impl<I: BorrowMut<Integrator>> Stepper<I> {
    /// An episode on `grid` from `z0 = (x0, u0)`.
    pub fn new(integrator: I, grid: EpisodeGrid, z0: &[f64]) -> Self {
        Self {
            integrator,
            grid,
            z: z0.to_vec(),
            period: 0,
            stats: Stats::default(),
            relaxed_evals: 0,
            max_slack: 0.0,
        }
    }

    /// The grid.
    pub fn grid(&self) -> EpisodeGrid {
        self.grid
    }

    /// The time of the next period's start, s.
    pub fn time(&self) -> f64 {
        self.grid.t0 + self.period as f64 * self.grid.dt
    }

    /// Periods run so far.
    pub fn period(&self) -> usize {
        self.period
    }

    /// Whether every period has run.
    pub fn done(&self) -> bool {
        self.period >= self.grid.periods
    }

    /// `z = (x, u)` now.
    pub fn state(&self) -> &[f64] {
        &self.z
    }

    /// Integrator statistics summed over the periods run.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Right-hand-side evaluations whose QP was relaxed (trial states included), so far.
    pub fn relaxed_evals(&self) -> usize {
        self.relaxed_evals
    }

    /// Largest slack of those relaxations.
    pub fn max_slack(&self) -> f64 {
        self.max_slack
    }

    /// Replaces the integrator from the next period on.
    pub fn set_integrator(&mut self, integrator: I) {
        self.integrator = integrator;
    }

    /// Runs the next period with `u` set to `u` and held over it (`u̇ = 0`): a controller that
    /// decides the control once per period, as the NMPC expert does. `on_sample` as in
    /// [`Self::step`].
    pub fn hold<Sys: ControlSystem>(
        &mut self,
        system: &Sys,
        u: &[f64],
        on_sample: &mut dyn FnMut(f64, &[f64]),
    ) -> Result<(), EpisodeError> {
        let nx = system.nx();
        if u.len() != self.z.len() - nx {
            return Err(IntegrateError::invalid(format!(
                "hold: {} controls for a system with {}",
                u.len(),
                self.z.len() - nx
            ))
            .into());
        }
        self.z[nx..].copy_from_slice(u);
        self.step(
            system,
            None::<&mut DcbfFilter<BicycleDisk>>,
            &mut ZeroReference,
            on_sample,
        )
    }

    /// Runs the next period of `u̇ = BarrierNet(x, u, y)` (`filter` given) or `u̇ = y`, calling
    /// `on_sample(t, z)` at every `grid.sample_dt` after the period's start (the episode's very
    /// first sample, at `grid.t0`, is the caller's: it exists before any period runs).
    ///
    /// A filter error stops the period and is returned before the integrator's.
    pub fn step<Sys, R, Ref>(
        &mut self,
        system: &Sys,
        filter: Option<&mut DcbfFilter<R>>,
        reference: &mut Ref,
        on_sample: &mut dyn FnMut(f64, &[f64]),
    ) -> Result<(), EpisodeError>
    where
        Sys: ControlSystem,
        R: RowSource,
        Ref: Reference,
    {
        if self.done() {
            return Err(EpisodeError::Finished(self.grid.periods));
        }
        let k = self.period;
        let t0 = self.time();
        let t1 = self.grid.t0 + (k + 1) as f64 * self.grid.dt;
        let mut model = Synthesized::new(system, filter, reference);
        {
            let (x, u) = self.z.split_at(system.nx());
            model
                .begin_period(t0, x, u)
                .map_err(|error| EpisodeError::Filter { t: t0, error })?;
        }
        let result = self.integrator.borrow_mut().integrate(
            &mut model,
            t0,
            t1,
            &mut self.z,
            Some(self.grid.sample_dt),
            &mut |t, z| {
                if t > t0 {
                    on_sample(t, z);
                }
            },
        );
        self.relaxed_evals += model.relaxed_evals;
        self.max_slack = self.max_slack.max(model.max_slack);
        if let Some((t, error)) = model.error.take() {
            return Err(EpisodeError::Filter { t, error });
        }
        self.stats += result?;
        self.period += 1;
        Ok(())
    }
}

/// Runs `grid.periods` periods of the synthesized model from `z0 = (x0, u0)`, auditing `b` of
/// every barrier and the control bounds at every sample.
///
/// `filter: None` runs the plain neural ODE `u̇ = y` (the reference unfiltered), for contrast.
///
/// ```
/// use dcbf_core::barrier::QuadrotorBarrier;
/// use dcbf_core::closed_loop::{run_episode, EpisodeGrid};
/// use dcbf_core::filter::{ControlBounds, DcbfFilter};
/// use dcbf_core::hocbf::{GenericHocbf, HocbfParams};
/// use dcbf_core::integrator::{Dopri5Options, Integrator, Method};
/// use dcbf_core::reference::QuadrotorDiveReference;
/// use dcbf_core::system::PlanarQuadrotor;
///
/// let quad = PlanarQuadrotor::default();
/// let barriers = QuadrotorBarrier::floor_and_tilt(0.0, 0.5);
/// let bounds = ControlBounds {
///     lower: vec![200.0; 2],
///     upper: vec![1000.0; 2],
///     gain: 10.0,
///     margin: 0.002,
/// };
/// let params = HocbfParams::new(vec![1.0, 2.0], 2.0);
/// let mut filter = DcbfFilter::new(
///     GenericHocbf::new(quad, barriers.clone()),
///     bounds.clone(),
///     params,
/// );
/// // z = (x, u): 1.5 m up, sinking at 0.5 m/s, hovering rotors; dived at the floor for 1 s.
/// let w = quad.hover_speed();
/// let z0 = [0.0, 1.5, 0.0, 0.0, -0.5, 0.0, w, w];
/// let grid = EpisodeGrid { t0: 0.0, dt: 0.1, periods: 10, sample_dt: 0.01 };
/// let mut reference = QuadrotorDiveReference::new(quad, [200.0, 1000.0]);
/// let mut integrator = Integrator::new(Method::Dopri5(Dopri5Options::default())).unwrap();
/// let e = run_episode(
///     &quad,
///     Some(&mut filter),
///     &mut reference,
///     &barriers,
///     &bounds,
///     &z0,
///     grid,
///     &mut integrator,
/// )
/// .unwrap();
/// assert_eq!(e.samples, 101);
/// assert!(e.min_b >= 0.0 && e.relaxed_evals == 0);
/// assert_eq!(e.min_b_each.len(), 3); // floor, tilt +, tilt −
/// ```
pub fn run_episode<Sys, R, Ref, B>(
    system: &Sys,
    mut filter: Option<&mut DcbfFilter<R>>,
    reference: &mut Ref,
    barriers: &[B],
    bounds: &ControlBounds,
    z0: &[f64],
    grid: EpisodeGrid,
    integrator: &mut Integrator,
) -> Result<EpisodeSummary, EpisodeError>
where
    Sys: ControlSystem,
    R: RowSource,
    Ref: Reference,
    B: Barrier,
{
    let nx = system.nx();
    let mut summary = EpisodeSummary {
        min_b: f64::INFINITY,
        min_b_time: grid.t0,
        min_b_each: vec![f64::INFINITY; barriers.len()],
        max_bound_violation: 0.0,
        relaxed_evals: 0,
        max_slack: 0.0,
        samples: 0,
        stats: Stats::default(),
        final_state: Vec::new(),
    };
    let mut audit = |t: f64, zs: &[f64]| {
        summary.samples += 1;
        for (b, min_b) in barriers.iter().zip(&mut summary.min_b_each) {
            let v = b.b(&zs[..nx], &t);
            *min_b = min_b.min(v);
            if v < summary.min_b {
                summary.min_b = v;
                summary.min_b_time = t;
            }
        }
        summary.max_bound_violation = summary.max_bound_violation.max(bounds.violation(&zs[nx..]));
    };
    audit(grid.t0, z0);
    let mut stepper = Stepper::new(integrator, grid, z0);
    while !stepper.done() {
        stepper.step(system, filter.as_deref_mut(), reference, &mut audit)?;
    }
    summary.relaxed_evals = stepper.relaxed_evals();
    summary.max_slack = stepper.max_slack();
    summary.stats = stepper.stats();
    summary.final_state = stepper.z;
    Ok(summary)
}
