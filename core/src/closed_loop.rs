//! The synthesized model `z = (x, u)`: `ẋ = h(x, u)`, `u̇ = BarrierNet(x, u, y)` (dCBF) or
//! `u̇ = y` (plain neural ODE), integrated period by period and audited every `sample_dt`.

use crate::barrier::Barrier;
use crate::filter::{ControlBounds, DcbfFilter, FilterError};
use crate::hocbf::RowSource;
use crate::integrator::{IntegrateError, Integrator, OdeRhs, RhsFailed, Stats};
use crate::qp::QpStatus;
use crate::reference::Reference;
use crate::system::ControlSystem;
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
    /// The first filter error, if any (the state derivative is then NaN and the integrator stops).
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

/// The plant `z = (x, u)` with the control held over the period: `ẋ = h(x, u)`, `u̇ = 0` (a
/// zero-order hold, as a controller that sets `u` once per period applies it, e.g. the NMPC
/// expert).
#[derive(Clone, Copy, Debug)]
pub struct HeldControl<Sys>(pub Sys);

impl<Sys: ControlSystem> OdeRhs for HeldControl<Sys> {
    fn dim(&self) -> usize {
        self.0.nx() + self.0.nu()
    }

    fn rhs(&mut self, _t: f64, z: &[f64], dz: &mut [f64]) -> Result<(), RhsFailed> {
        let nx = self.0.nx();
        let (dx, du) = dz.split_at_mut(nx);
        self.0.h(&z[..nx], &z[nx..], dx);
        du.fill(0.0);
        Ok(())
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
    filter: Option<&mut DcbfFilter<R>>,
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
    let mut z = z0.to_vec();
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
    let mut model = Synthesized::new(system, filter, reference);
    for k in 0..grid.periods {
        let t0 = grid.t0 + k as f64 * grid.dt;
        let t1 = grid.t0 + (k + 1) as f64 * grid.dt;
        {
            let (x, u) = z.split_at(nx);
            model
                .begin_period(t0, x, u)
                .map_err(|error| EpisodeError::Filter { t: t0, error })?;
        }
        let mut audit = |t: f64, zs: &[f64]| {
            // The first sample of a period repeats the last of the previous one.
            if k > 0 && t == t0 {
                return;
            }
            summary.samples += 1;
            for (b, min_b) in barriers.iter().zip(&mut summary.min_b_each) {
                let v = b.b(&zs[..nx], &t);
                *min_b = min_b.min(v);
                if v < summary.min_b {
                    summary.min_b = v;
                    summary.min_b_time = t;
                }
            }
            summary.max_bound_violation =
                summary.max_bound_violation.max(bounds.violation(&zs[nx..]));
        };
        let result =
            integrator.integrate(&mut model, t0, t1, &mut z, Some(grid.sample_dt), &mut audit);
        if let Some((t, error)) = model.error.take() {
            return Err(EpisodeError::Filter { t, error });
        }
        summary.stats += result?;
    }
    summary.relaxed_evals = model.relaxed_evals;
    summary.max_slack = model.max_slack;
    summary.final_state = z;
    Ok(summary)
}
