//! The closed-loop simulator of the synthesized model `z = (x, u)` with a LiDAR observation.
//!
//! Each 0.1 s period: cast the LiDAR (with the seeded noise) at the period's start and hold it;
//! integrate `ẋ = h(x, u)`, `u̇ = y` (neural ODE) or `u̇ = BarrierNet(x, u, y)` (dCBF) over the
//! period, the obstacles moving continuously inside the integrator; record every 0.01 s the
//! state, `b`, and the filter's QP status, slack and active rows at that state. Time per step is
//! the caller's to measure (core has no clock).

use crate::barrier::{Barrier, DiskBarrier};
use crate::closed_loop::{EpisodeError, Synthesized};
use crate::config::{CaseStudy, ConfigError};
use crate::filter::{DcbfFilter, QpView};
use crate::geometry::Rect;
use crate::hocbf::BicycleItems;
use crate::integrator::{Integrator, Method, Stats};
use crate::lidar::{Lidar, LidarConfig, LidarError};
use crate::metrics::{EgoShape, EpisodeMetrics, Sample};
use crate::nmpc::{Nmpc, NmpcConfig, NmpcError, NmpcStatus};
use crate::obstacle::Obstacle;
use crate::policy::{Policy, PolicyError};
use crate::qp::QpStatus;
use crate::reference::{
    AdversarialReference, DriverReference, RandomReference, Reference, SaturatingReference,
    ZeroReference,
};
use crate::rng::SimRng;
use crate::safety::Safety;
use crate::scenario::Scenario;
use std::collections::VecDeque;
use thiserror::Error;

/// Why a simulation could not be built or stepped.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    /// Inconsistent configuration.
    #[error("configuration: {0}")]
    Config(String),
    /// A case-study number out of range.
    #[error("{0}")]
    Case(#[from] ConfigError),
    /// Bad LiDAR configuration or scene.
    #[error("LiDAR: {0}")]
    Lidar(#[from] LidarError),
    /// The policy rejected its input.
    #[error("policy: {0}")]
    Policy(#[from] PolicyError),
    /// The episode failed.
    #[error("{0}")]
    Episode(#[from] EpisodeError),
    /// The NMPC expert rejected its input.
    #[error("NMPC: {0}")]
    Nmpc(#[from] NmpcError),
    /// The episode already ran all its periods.
    #[error("the episode is over ({0} periods)")]
    Finished(usize),
}

/// What drives the controls.
#[derive(Clone, Debug, PartialEq)]
pub enum Controller {
    /// The plain neural ODE `u̇ = y` (no QP).
    NeuralOde,
    /// The dCBF model `u̇ = BarrierNet(x, u, y)`.
    Dcbf,
    /// The NMPC expert: `u` piecewise constant, solved at the start of each period (`u̇ = 0`
    /// inside it); the reference is ignored.
    Nmpc(NmpcConfig),
}

/// What produces the reference `y`.
#[derive(Debug)]
pub enum ReferenceSpec {
    /// A trained policy `y = πθ(I, u, θ, v)` (and `ϑp` from its head, if it has one).
    Policy(Box<Policy>),
    /// Full authority toward the obstacle.
    Adversarial,
    /// Seeded noise, held over each period (the scenario's seed).
    Random,
    /// Full steering to one side (`+1` left, `−1` right) and full throttle.
    Saturating(f64),
    /// `y = 0`.
    Zero,
    /// A person's commands, changed between periods with [`Simulation::drive`] (see
    /// [`DriverReference`]); nothing commanded at the start.
    Driver,
    /// An outside controller's rate `y`, set between periods with [`Simulation::drive`] and held
    /// over the period (a zero-order hold: `0` is `y = 0`, not a return toward rest); `y = 0`
    /// at the start.
    Held,
}

/// The simulation's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// The case study's numbers.
    pub case: CaseStudy,
    /// The LiDAR, with its noise level.
    pub lidar: LidarConfig,
    /// The integrator.
    pub method: Method,
    /// Neural ODE or dCBF.
    pub controller: Controller,
    /// The dCBF's barrier mode and feasibility layer.
    pub safety: Safety,
}

/// A trained policy as a reference: the LiDAR block of its input is held over the period.
#[derive(Clone, Debug)]
struct PolicyReference {
    policy: Box<Policy>,
    theta_p: Option<f64>,
    /// A `ϑp` that replaces the head's (see [`Simulation::set_theta_p`]).
    fixed_theta_p: Option<f64>,
    error: Option<PolicyError>,
}

#[derive(Clone, Debug)]
enum SimReference {
    Policy(PolicyReference),
    Adversarial(AdversarialReference),
    Random(Box<RandomReference>),
    Saturating(SaturatingReference),
    Zero(ZeroReference),
    Driver(DriverReference),
}

impl Reference for SimReference {
    fn begin_period(&mut self, t: f64, x: &[f64], u: &[f64]) {
        match self {
            Self::Policy(_) => {}
            Self::Adversarial(r) => r.begin_period(t, x, u),
            Self::Random(r) => r.begin_period(t, x, u),
            Self::Saturating(r) => r.begin_period(t, x, u),
            Self::Zero(r) => r.begin_period(t, x, u),
            Self::Driver(r) => r.begin_period(t, x, u),
        }
    }

    fn y(&mut self, t: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        match self {
            Self::Policy(p) => {
                let rest = [u[0] as f32, u[1] as f32, x[2] as f32, x[3] as f32];
                match p.policy.forward_with_prefix(&rest) {
                    Ok(o) => {
                        out[0] = f64::from(o.y[0]);
                        out[1] = f64::from(o.y[1]);
                        p.theta_p = Some(f64::from(o.theta_p));
                    }
                    Err(e) => {
                        p.error.get_or_insert(e);
                        out.fill(f64::NAN);
                    }
                }
            }
            Self::Adversarial(r) => r.y(t, x, u, out),
            Self::Random(r) => r.y(t, x, u, out),
            Self::Saturating(r) => r.y(t, x, u, out),
            Self::Zero(r) => r.y(t, x, u, out),
            Self::Driver(r) => r.y(t, x, u, out),
        }
    }

    fn theta_p(&self) -> Option<f64> {
        match self {
            Self::Policy(p) => p.fixed_theta_p.or(p.theta_p),
            _ => None,
        }
    }
}

/// One closed-loop episode, stepped period by period.
#[derive(Debug)]
pub struct Simulation {
    cfg: SimConfig,
    obstacles: Vec<Obstacle>,
    filter: DcbfFilter<BicycleItems>,
    integrator: Integrator,
    lidar: Lidar,
    reference: SimReference,
    noise: SimRng,
    z: Vec<f64>,
    period: usize,
    scan: Vec<f64>,
    prefix: Vec<f32>,
    samples: Vec<Sample>,
    raw: Vec<(f64, [f64; 6])>,
    relaxed_evals: usize,
    stats: Stats,
    observed: bool,
    nmpc: Option<Box<Nmpc>>,
    fallbacks: usize,
    /// The filter's QP at the last audited samples, with their times (see
    /// [`Simulation::keep_qp_views`]).
    views: VecDeque<(f64, QpView)>,
    views_kept: usize,
}

/// Offsets the reference's stream from the noise's, so both come from the scenario's one seed.
const REFERENCE_STREAM: u64 = 0x9E37_79B9_7F4A_7C15;

impl Simulation {
    /// An episode from `scenario` (its obstacle, initial state and seed).
    pub fn new(
        cfg: SimConfig,
        scenario: &Scenario,
        reference: ReferenceSpec,
    ) -> Result<Self, SimError> {
        cfg.case.validate()?;
        let lidar = Lidar::new(cfg.lidar.clone())?;
        let integrator = cfg
            .safety
            .integrator(cfg.method)
            .map_err(EpisodeError::from)?;
        let obstacles = scenario.obstacles();
        let cs = &cfg.case;
        let mut filter = cs.safety_filter(&cfg.safety, &obstacles);
        let reference = match reference {
            ReferenceSpec::Policy(policy) => {
                let want = cfg.lidar.rays + 4;
                if policy.input_dim() != want {
                    return Err(SimError::Config(format!(
                        "the policy takes {} inputs but the LiDAR gives {} rays + 4 state inputs = {want}",
                        policy.input_dim(),
                        cfg.lidar.rays
                    )));
                }
                filter.params.p = policy.config().gains.p.to_vec();
                SimReference::Policy(PolicyReference {
                    policy,
                    theta_p: None,
                    fixed_theta_p: None,
                    error: None,
                })
            }
            ReferenceSpec::Adversarial => SimReference::Adversarial(AdversarialReference::new(
                scenario.start.obstacle,
                [cs.delta_max, cs.accel_max],
            )),
            ReferenceSpec::Random => SimReference::Random(Box::new(RandomReference::new(
                scenario.seed ^ REFERENCE_STREAM,
                vec![2.0, 10.0],
            ))),
            ReferenceSpec::Saturating(side) => SimReference::Saturating(SaturatingReference::new(
                side,
                [cs.delta_max, cs.accel_max],
            )),
            ReferenceSpec::Zero => SimReference::Zero(ZeroReference),
            ReferenceSpec::Driver => SimReference::Driver(DriverReference::default()),
            ReferenceSpec::Held => SimReference::Driver(DriverReference {
                centring: 0.0,
                ..DriverReference::default()
            }),
        };
        let nmpc = match &cfg.controller {
            Controller::Nmpc(c) => Some(Box::new(Nmpc::new(c.clone(), cfg.case.clone())?)),
            _ => None,
        };
        let reference = if nmpc.is_some() {
            SimReference::Zero(ZeroReference)
        } else {
            reference
        };
        let z = scenario
            .start
            .x
            .iter()
            .chain(&scenario.start.u)
            .copied()
            .collect();
        let mut sim = Self {
            scan: vec![0.0; cfg.lidar.rays],
            prefix: Vec::with_capacity(cfg.lidar.rays),
            cfg,
            obstacles,
            filter,
            integrator,
            lidar,
            reference,
            noise: SimRng::new(scenario.seed),
            z,
            period: 0,
            samples: Vec::new(),
            raw: Vec::new(),
            relaxed_evals: 0,
            stats: Stats::default(),
            observed: false,
            nmpc,
            fallbacks: 0,
            views: VecDeque::new(),
            views_kept: 0,
        };
        sim.observe()?;
        let z0: [f64; 6] = std::array::from_fn(|i| sim.z[i]);
        sim.raw.push((0.0, z0));
        sim.record()?;
        Ok(sim)
    }

    /// The obstacles' rectangles at time `t`.
    pub fn obstacle_rects(&self, t: f64) -> Vec<Rect> {
        rects_at(&self.obstacles, t)
    }

    /// Casts the LiDAR at the current state and hands it to the policy.
    fn observe(&mut self) -> Result<(), SimError> {
        let t = self.time();
        let pose = [self.z[0], self.z[1], self.z[2]];
        let rects = self.obstacle_rects(t);
        self.lidar
            .scan_noisy(pose, &rects, &mut self.noise, &mut self.scan)?;
        if let SimReference::Policy(p) = &mut self.reference {
            self.prefix.clear();
            self.prefix.extend(self.scan.iter().map(|&d| d as f32));
            p.policy.set_prefix(&self.prefix)?;
        }
        self.observed = true;
        Ok(())
    }

    /// Current time, s.
    pub fn time(&self) -> f64 {
        self.period as f64 * self.cfg.case.dt
    }

    /// Periods run so far.
    pub fn period(&self) -> usize {
        self.period
    }

    /// Whether every period of the episode has run.
    pub fn done(&self) -> bool {
        self.period >= self.cfg.case.periods
    }

    /// `z = (px, py, θ, v, δ, a)`.
    pub fn state(&self) -> &[f64] {
        &self.z
    }

    /// The LiDAR scan held over the current period.
    pub fn scan(&self) -> &[f64] {
        &self.scan
    }

    /// The samples recorded so far (every `sample_dt`, from `t = 0`).
    pub fn samples(&self) -> &[Sample] {
        &self.samples
    }

    /// Integrator statistics so far.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Runs one control period and records its samples: [`Self::advance`] then
    /// [`Self::record`].
    pub fn step(&mut self) -> Result<(), SimError> {
        self.advance()?;
        self.record()
    }

    /// The control work of one period, which is what a time per step measures: the observation
    /// (LiDAR cast, held) and the integration over the period. Its samples stay pending until
    /// [`Self::record`].
    pub fn advance(&mut self) -> Result<(), SimError> {
        if self.done() {
            return Err(SimError::Finished(self.cfg.case.periods));
        }
        if !self.observed {
            self.observe()?;
        }
        let (t0, t1) = (self.time(), (self.period + 1) as f64 * self.cfg.case.dt);
        {
            let (x, u) = self.z.split_at(4);
            self.reference.begin_period(t0, x, u);
            if self.cfg.controller == Controller::Dcbf {
                self.filter
                    .begin_period(x, u, t0)
                    .map_err(|error| SimError::Episode(EpisodeError::Filter { t: t0, error }))?;
            }
        }
        if let Some(nmpc) = self.nmpc.as_deref_mut() {
            let x = [self.z[0], self.z[1], self.z[2], self.z[3]];
            let step = nmpc.solve(x, [self.z[4], self.z[5]], &self.obstacles, t0)?;
            self.fallbacks += usize::from(matches!(step.status, NmpcStatus::Fallback { .. }));
            self.z[4] = step.u[0];
            self.z[5] = step.u[1];
        }
        let bicycle = self.cfg.case.bicycle();
        let filter = match self.cfg.controller {
            Controller::Dcbf => Some(&mut self.filter),
            _ => None,
        };
        let mut model = Synthesized::new(&bicycle, filter, &mut self.reference);
        let raw = &mut self.raw;
        let result = self.integrator.integrate(
            &mut model,
            t0,
            t1,
            &mut self.z,
            Some(self.cfg.case.sample_dt),
            &mut |t, z| {
                if t > t0 {
                    raw.push((t, std::array::from_fn(|i| z[i])));
                }
            },
        );
        let relaxed = model.relaxed_evals;
        let model_error = model.error.take();
        self.relaxed_evals += relaxed;
        if let Some((t, error)) = model_error {
            return Err(SimError::Episode(EpisodeError::Filter { t, error }));
        }
        if let SimReference::Policy(p) = &mut self.reference {
            if let Some(e) = p.error.take() {
                return Err(e.into());
            }
        }
        self.stats += result.map_err(EpisodeError::from)?;
        self.period += 1;
        self.observed = false;
        Ok(())
    }

    /// Audits the pending samples of the last period (`b`, and the filter's status, slack and
    /// active rows at each sampled state, with the period's observation).
    pub fn record(&mut self) -> Result<(), SimError> {
        let raw = std::mem::take(&mut self.raw);
        let disks = self.disks();
        for (t, z) in &raw {
            let sample = self.audit(&disks, *t, z)?;
            self.samples.push(sample);
        }
        Ok(())
    }

    /// The audit of the current state at the current time against the scene as it is now, with
    /// the coming period's observation (cast now if it was not yet, as [`Self::sense`]): what
    /// the filter answers right after a live change, before the next period runs. Changes
    /// nothing that the trajectory depends on (the QP is solved from scratch at every call).
    pub fn audit_now(&mut self) -> Result<Sample, SimError> {
        self.sense()?;
        let disks = self.disks();
        let z: [f64; 6] = std::array::from_fn(|i| self.z[i]);
        self.audit(&disks, self.time(), &z)
    }

    fn disks(&self) -> Vec<DiskBarrier> {
        self.obstacles
            .iter()
            .map(|o| self.cfg.case.disk(*o))
            .collect()
    }

    /// `b`, and for the dCBF the filter's status, slack and active rows, at `z` and `t`.
    fn audit(&mut self, disks: &[DiskBarrier], t: f64, z: &[f64; 6]) -> Result<Sample, SimError> {
        let mut y = [0.0; 2];
        let (x, u) = z.split_at(4);
        let b = disks
            .iter()
            .map(|d| d.b(x, &t))
            .fold(f64::INFINITY, f64::min);
        let (mut relaxed, mut slack, mut active) = (false, 0.0, 0u32);
        if self.cfg.controller == Controller::Dcbf {
            self.reference.y(t, x, u, &mut y);
            if let Some(tp) = self.reference.theta_p() {
                self.filter.params.theta_p = tp;
            }
            self.filter
                .filter(x, u, t, &y)
                .map_err(|error| SimError::Episode(EpisodeError::Filter { t, error }))?;
            let s = &self.filter.solution;
            if let QpStatus::Relaxed { slack: sl } = s.status {
                relaxed = true;
                slack = sl;
            }
            active = s
                .active
                .iter()
                .enumerate()
                .filter(|(_, &a)| a)
                .fold(0, |m, (i, _)| m | (1u32 << i.min(31)));
            if self.views_kept > 0 {
                if self.views.len() == self.views_kept {
                    self.views.pop_front();
                }
                self.views.push_back((t, self.filter.view()));
            }
        }
        let (ox, oy) = self.obstacles[0].centre_at(t);
        let b_items = self
            .filter
            .rows
            .items
            .iter()
            .map(|it| it.b(x, t))
            .fold(f64::INFINITY, f64::min);
        Ok(Sample {
            t,
            x: [x[0], x[1], x[2], x[3]],
            u: [u[0], u[1]],
            obstacle: [ox, oy],
            b,
            b_items,
            relaxed,
            slack,
            active,
        })
    }

    /// The person's commands `(δ̇, ȧ)` for the coming periods, with the
    /// [`ReferenceSpec::Driver`] reference (`0` lets a control return toward rest), or the held
    /// rate of [`ReferenceSpec::Held`]. Not finite, or another reference: an error, and nothing
    /// changes.
    pub fn drive(&mut self, command: [f64; 2]) -> Result<(), SimError> {
        if command.iter().any(|c| !c.is_finite()) {
            return Err(SimError::Config(format!(
                "driver command {command:?}: must be finite"
            )));
        }
        match &mut self.reference {
            SimReference::Driver(r) => {
                r.command = command;
                Ok(())
            }
            _ => Err(SimError::Config(
                "drive: the episode's reference is neither the driver's nor a held one".into(),
            )),
        }
    }

    /// The dCBF gain `ϑp` of the filter from now on: `Some(v)` fixes it (`v > 0`, finite),
    /// replacing a policy head's; `None` gives it back to the head (a policy with one), else to
    /// the case study's. A bad value is an error, and nothing changes.
    pub fn set_theta_p(&mut self, theta_p: Option<f64>) -> Result<(), SimError> {
        if let Some(v) = theta_p {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::Config(format!(
                    "theta_p = {v}: must be a finite number > 0"
                )));
            }
        }
        match &mut self.reference {
            SimReference::Policy(p) => p.fixed_theta_p = theta_p,
            _ => self.filter.params.theta_p = theta_p.unwrap_or(self.cfg.case.theta_p),
        }
        Ok(())
    }

    /// The class-K gains `(p1, p2)` of the filter's chains from now on (each finite and `> 0`).
    /// The guarantee's start set depends on them: a caller that changes them mid-episode leaves
    /// it (the page restarts its round). A bad value is an error, and nothing changes.
    pub fn set_gains(&mut self, p: [f64; 2]) -> Result<(), SimError> {
        if p.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(SimError::Config(format!(
                "gains p = {p:?}: must be finite numbers > 0"
            )));
        }
        self.filter.params.p = p.to_vec();
        Ok(())
    }

    /// The filter's class-K gains `(p1, p2)` and `ϑp` as last used.
    pub fn gains(&self) -> ([f64; 2], f64) {
        let p = &self.filter.params.p;
        (
            [
                p.first().copied().unwrap_or(0.0),
                p.get(1).copied().unwrap_or(0.0),
            ],
            self.filter.params.theta_p,
        )
    }

    /// Keeps the filter's whole QP ([`QpView`]) at each of the last `n` audited samples (the
    /// recorded ones and [`Self::audit_now`]'s), for a caller that shows it; `0` (the default)
    /// keeps none. Only the dCBF controller has a QP.
    pub fn keep_qp_views(&mut self, n: usize) {
        self.views_kept = n;
        while self.views.len() > n {
            self.views.pop_front();
        }
    }

    /// The kept QP of the last audited sample at or before `t` (see [`Self::keep_qp_views`]),
    /// with its time.
    pub fn qp_view_at(&self, t: f64) -> Option<(f64, &QpView)> {
        self.views
            .iter()
            .rev()
            .find(|(ts, _)| *ts <= t + 1e-9)
            .map(|(ts, v)| (*ts, v))
    }

    /// The dCBF's safety filter (its rows, last QP and feasibility layer).
    pub fn filter(&self) -> &DcbfFilter<BicycleItems> {
        &self.filter
    }

    /// NMPC steps that fell back to the shifted previous plan.
    pub fn fallbacks(&self) -> usize {
        self.fallbacks
    }

    /// The episode's metrics so far; `step_times` are the caller's measurements (s).
    pub fn metrics(&self, step_times: &[f64]) -> EpisodeMetrics {
        let cs = &self.cfg.case;
        let bounds = cs.bounds();
        let mut m = EpisodeMetrics::from_samples(
            &self.samples,
            EgoShape {
                length: cs.ego_length,
                width: cs.ego_width,
            },
            |t| rects_at(&self.obstacles, t),
            cs.obstacle_length,
            |u| bounds.violation(u),
            self.relaxed_evals,
            step_times,
        );
        m.fallbacks = self.fallbacks;
        m.relaxed_steps = self.stats.inadmissible;
        m.uncertified_periods = self
            .filter
            .feasibility
            .as_ref()
            .map_or(0, |f| f.uncertified_periods);
        m.min_certificate = self
            .filter
            .feasibility
            .as_ref()
            .map(|f| f.lowest_score)
            .filter(|s| s.is_finite());
        m
    }

    /// Runs every remaining period.
    pub fn run(&mut self) -> Result<(), SimError> {
        while !self.done() {
            self.step()?;
        }
        Ok(())
    }

    // Live changes, for an interactive caller (the browser demo). Each takes effect from the
    // next period on: the samples already recorded keep the scene they were audited with.

    /// The preceding vehicles (the scenario's first one first), as they move now.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// The LiDAR (its configuration and ray directions, e.g. for [`Lidar::endpoint`]).
    pub fn lidar(&self) -> &Lidar {
        &self.lidar
    }

    /// `min_k b_k(x, t)` over the disks of the current obstacles: the barrier of a state at a
    /// time against the scene as it is now (after a [`Self::move_obstacle`] it differs from the
    /// recorded samples' `b`).
    pub fn barrier_at(&self, x: &[f64], t: f64) -> f64 {
        self.obstacles
            .iter()
            .map(|o| self.cfg.case.disk(*o).b(x, &t))
            .fold(f64::INFINITY, f64::min)
    }

    /// Casts the LiDAR for the coming period now, if it has not been cast yet (otherwise
    /// [`Self::advance`] does it). The scan and its noise draws are the same either way, so
    /// calling this changes nothing but when [`Self::scan`] shows the new period's scan.
    pub fn sense(&mut self) -> Result<(), SimError> {
        if self.observed {
            Ok(())
        } else {
            self.observe()
        }
    }

    /// Moves obstacle `index` so that its centre is at `(x, y)` at time `t`, keeping its
    /// velocity; its disk moves with it and the LiDAR is cast again at the current state.
    pub fn move_obstacle(&mut self, index: usize, t: f64, x: f64, y: f64) -> Result<(), SimError> {
        let o = self.obstacle_mut(index, &[("t", t), ("x", x), ("y", y)])?;
        o.x0 = x - o.vx * t;
        o.y0 = y - o.vy * t;
        self.scene_changed()
    }

    /// Sets obstacle `index`'s speed along +x to `v` (m/s), keeping its centre at time `t`
    /// where it is.
    pub fn set_obstacle_speed(&mut self, index: usize, t: f64, v: f64) -> Result<(), SimError> {
        let o = self.obstacle_mut(index, &[("t", t), ("v", v)])?;
        let (cx, _) = o.centre_at(t);
        o.vx = v;
        o.x0 = cx - v * t;
        self.scene_changed()
    }

    /// Sets the LiDAR noise level `q` (checked like [`LidarConfig::noise`]) and casts the LiDAR
    /// again with it.
    pub fn set_noise(&mut self, noise: f64) -> Result<(), SimError> {
        let lidar = Lidar::new(LidarConfig {
            noise,
            ..self.cfg.lidar.clone()
        })?;
        self.cfg.lidar.noise = noise;
        self.lidar = lidar;
        self.observe()
    }

    /// Integrates the coming periods with `method` instead.
    pub fn set_method(&mut self, method: Method) -> Result<(), SimError> {
        self.integrator = self
            .cfg
            .safety
            .integrator(method)
            .map_err(EpisodeError::from)?;
        self.cfg.method = method;
        Ok(())
    }

    fn obstacle_mut(
        &mut self,
        index: usize,
        values: &[(&str, f64)],
    ) -> Result<&mut Obstacle, SimError> {
        if let Some((name, v)) = values.iter().find(|(_, v)| !v.is_finite()) {
            return Err(SimError::Config(format!(
                "{name} = {v} is not a finite number"
            )));
        }
        let n = self.obstacles.len();
        self.obstacles
            .get_mut(index)
            .ok_or_else(|| SimError::Config(format!("no obstacle {index} (there are {n})")))
    }

    /// The filter's items follow the obstacles (the feasibility layer chooses its law afresh at
    /// the next period), and the observation is cast again.
    fn scene_changed(&mut self) -> Result<(), SimError> {
        let items = self
            .cfg
            .safety
            .barrier
            .items(&self.cfg.case, &self.obstacles);
        if let Some(f) = self.filter.feasibility.as_mut() {
            f.items.clone_from(&items);
            f.reset();
        }
        self.filter.rows.items = items;
        self.observe()
    }
}

fn rects_at(obstacles: &[Obstacle], t: f64) -> Vec<Rect> {
    obstacles
        .iter()
        .map(|o| {
            let (cx, cy) = o.centre_at(t);
            Rect {
                cx,
                cy,
                heading: 0.0,
                length: o.length,
                width: o.width,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrator::Dopri5Options;
    use crate::sampler::StartSampler;

    fn sim(controller: Controller, noise: f64) -> Simulation {
        let cs = CaseStudy::default();
        let start = StartSampler::default().sample_many(&cs, 7, 1).remove(0);
        Simulation::new(
            SimConfig {
                case: cs,
                lidar: LidarConfig {
                    noise,
                    ..LidarConfig::default()
                },
                method: Method::SAFE_FIXED,
                controller,
                safety: Default::default(),
            },
            &Scenario::new(start, 7),
            ReferenceSpec::Random,
        )
        .unwrap()
    }

    #[test]
    fn sensing_early_changes_nothing() {
        let (mut a, mut b) = (sim(Controller::Dcbf, 0.4), sim(Controller::Dcbf, 0.4));
        for _ in 0..5 {
            a.step().unwrap();
            b.step().unwrap();
            b.sense().unwrap();
            let early = b.scan().to_vec();
            b.sense().unwrap();
            assert_eq!(b.scan(), early.as_slice(), "a second call casts nothing");
            assert_ne!(
                a.scan(),
                early.as_slice(),
                "a still shows the last period's scan"
            );
            a.sense().unwrap();
            assert_eq!(a.scan(), early.as_slice());
        }
        let mut c = sim(Controller::Dcbf, 0.4);
        for _ in 0..6 {
            c.step().unwrap();
        }
        b.step().unwrap();
        assert_eq!(c.samples(), b.samples());
        assert_eq!(c.scan(), b.scan());
    }

    #[test]
    fn a_moved_obstacle_moves_its_disk_the_scan_and_the_samples() {
        let mut s = sim(Controller::Dcbf, 0.0);
        s.step().unwrap();
        let (t, x) = (s.time(), s.state()[..4].to_vec());
        let before = s.scan().to_vec();
        // 8 m straight ahead of the ego: inside the disk.
        let (c, sn) = (x[2].cos(), x[2].sin());
        let (ox, oy) = (x[0] + 8.0 * c, x[1] + 8.0 * sn);
        s.move_obstacle(0, t, ox, oy).unwrap();
        assert_eq!(s.obstacles()[0].centre_at(t), (ox, oy));
        let b = s.barrier_at(&x, t);
        let want = (8.0 * c).powi(2) + (12.0 - 8.0 * sn).powi(2) - 15.5 * 15.5;
        assert!((b - want).abs() < 1e-9, "{b} vs {want}");
        assert!(b < 0.0);
        assert_ne!(before, s.scan(), "the LiDAR sees the moved vehicle at once");
        let rear = 8.0 - 2.5 / c;
        assert!(
            (s.scan()[0] - rear).abs() < 1e-9,
            "ray 0 hits its rear at {rear} m"
        );
        // Inside the unsafe set the dCBF still answers (relaxed or not) and the loop goes on.
        for _ in 0..5 {
            s.step().unwrap();
        }
        let last = s.samples().last().unwrap();
        assert!(last.b.is_finite() && last.x.iter().all(|v| v.is_finite()));
        let (ox, oy) = s.obstacles()[0].centre_at(last.t);
        assert_eq!(last.obstacle, [ox, oy]);
        assert!(s.samples().iter().any(|q| q.b < 0.0));
    }

    /// Checks a kept QP against an independent solve: the rows as they were held (a loosened
    /// row at its loosened bound), all hard, projected from `y`, give the filter's `ŷ`; every
    /// row holds at `ŷ` and the active ones are tight.
    fn check_view(v: &QpView) {
        use crate::qp::{DenseQp, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};
        let n = v.y.len();
        assert_eq!(n, 2);
        let g: Vec<f64> = v.rows.iter().flat_map(|r| r.g.clone()).collect();
        let h: Vec<f64> = v.rows.iter().map(|r| r.loosened.unwrap_or(r.h)).collect();
        let kinds = vec![RowKind::Hard; h.len()];
        let weights = [1.0, 1.0];
        let p = QpProblem {
            weights: &weights,
            y: &v.y,
            g: &g,
            h: &h,
            kinds: &kinds,
        };
        let mut sol = QpSolution::default();
        if let Err(e) = DenseQp::new().solve(&p, &mut sol) {
            panic!("{e:?}: {v:#?}");
        }
        assert_eq!(sol.status, QpStatus::Solved);
        let scale = 1.0 + v.yhat.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        for j in 0..n {
            assert!(
                (sol.yhat[j] - v.yhat[j]).abs() < 1e-6 * scale,
                "{:?} vs {:?}",
                sol.yhat,
                v.yhat
            );
        }
        for (r, &hi) in v.rows.iter().zip(&h) {
            let lhs = r.g[0] * v.yhat[0] + r.g[1] * v.yhat[1];
            let tol = 1e-7 * (1.0 + hi.abs() + r.g[0].abs() * scale + r.g[1].abs() * scale);
            assert!(lhs <= hi + tol, "{r:?}: {lhs} > {hi}");
            if r.active {
                assert!(lhs >= hi - tol, "active {r:?} not tight: {lhs} < {hi}");
            }
        }
    }

    #[test]
    fn kept_qp_views_are_the_qps_the_filter_solved() {
        use crate::filter::RowRole;
        let mut s = sim(Controller::Dcbf, 0.4);
        assert!(
            s.qp_view_at(f64::INFINITY).is_none(),
            "none kept by default"
        );
        s.keep_qp_views(25);
        for _ in 0..6 {
            s.step().unwrap();
        }
        assert_eq!(s.views.len(), 25);
        let samples = s.samples();
        for (t, v) in &s.views {
            let sample = samples.iter().find(|q| (q.t - t).abs() < 1e-12).unwrap();
            assert_eq!(sample.relaxed, v.slack.is_some());
            let mask = v
                .rows
                .iter()
                .enumerate()
                .filter(|(_, r)| r.active)
                .fold(0u32, |m, (i, _)| m | (1 << i.min(31)));
            assert_eq!(mask, sample.active);
            check_view(v);
        }
        assert!(s.views.iter().any(|(_, v)| v
            .rows
            .iter()
            .any(|r| matches!(r.role, RowRole::Feasibility { .. }))));
        // The rows in the filter's order: the items' dCBF rows, the four bounds, the rest the
        // certificate's.
        let (_, v) = s.qp_view_at(f64::INFINITY).unwrap();
        let items = s.filter().rows.items.len();
        assert_eq!(v.rows[0].role, RowRole::Barrier { item: 0 });
        assert_eq!(
            v.rows[items].role,
            RowRole::Bound {
                control: 0,
                upper: true
            }
        );
        assert_eq!(
            v.rows[items + 3].role,
            RowRole::Bound {
                control: 1,
                upper: false
            }
        );
        assert_eq!(v.rows.len(), items + 4 + s.filter().feasibility_rows);
        // A vehicle dropped onto the car: the answer is relaxed, and the kept QP says by how
        // much each loosened row was held.
        let (t, x) = (s.time(), s.state()[..4].to_vec());
        let mut now = None;
        'drops: for dx in [0.0, 3.0, 6.0, -3.0, 10.0] {
            for dy in [12.0, 9.0, 6.0, 3.0, 0.0] {
                s.move_obstacle(0, t, x[0] + dx, x[1] + dy).unwrap();
                let a = s.audit_now().unwrap();
                if a.relaxed {
                    now = Some(a);
                    break 'drops;
                }
            }
        }
        let now = now.expect("some drop onto the car relaxes its QP");
        let (tv, v) = s.qp_view_at(t).unwrap();
        assert_eq!(tv, t);
        assert_eq!(v.slack, Some(now.slack));
        assert!(v.rows.iter().any(|r| r.loosened.is_some_and(|l| l > r.h)));
        assert!(v
            .rows
            .iter()
            .all(|r| r.loosened.is_none() || !matches!(r.role, RowRole::Bound { .. })));
        check_view(v);
        s.keep_qp_views(3);
        assert_eq!(s.views.len(), 3);
    }

    #[test]
    fn the_driver_and_held_references_follow_their_commands() {
        let cs = CaseStudy::default();
        let start = StartSampler::default().sample_many(&cs, 7, 1).remove(0);
        let cfg = |controller| SimConfig {
            case: cs.clone(),
            lidar: LidarConfig::default(),
            method: Method::Rk4 { substeps: 10 },
            controller,
            safety: Default::default(),
        };
        let scenario = Scenario::new(start, 7);
        let mut s =
            Simulation::new(cfg(Controller::NeuralOde), &scenario, ReferenceSpec::Driver).unwrap();
        let (d0, a0) = (s.state()[4], s.state()[5]);
        s.drive([0.3, -1.0]).unwrap();
        s.step().unwrap();
        // u̇ = y: the commanded rates for the whole period.
        assert!(
            (s.state()[4] - (d0 + 0.03)).abs() < 1e-12,
            "{:?}",
            s.state()
        );
        assert!((s.state()[5] - (a0 - 0.1)).abs() < 1e-12, "{:?}", s.state());
        // Let go of the steering: δ decays as e^{−2t} (RK4, 10 steps: to 1e-9).
        s.drive([0.0, -1.0]).unwrap();
        let d1 = s.state()[4];
        s.step().unwrap();
        assert!((s.state()[4] - d1 * (-0.2_f64).exp()).abs() < 1e-9);
        // Bad commands, and commands to a policy's episode, are errors that change nothing.
        let before = s.state().to_vec();
        assert!(s.drive([f64::NAN, 0.0]).is_err());
        let mut z =
            Simulation::new(cfg(Controller::NeuralOde), &scenario, ReferenceSpec::Zero).unwrap();
        let err = z.drive([0.1, 0.0]).unwrap_err().to_string();
        assert!(err.contains("neither the driver's"), "{err}");
        assert_eq!(s.state(), &before[..]);
        // A held rate: `0` is `y = 0` (δ stays where the driver left it), not a return to rest.
        let mut h =
            Simulation::new(cfg(Controller::NeuralOde), &scenario, ReferenceSpec::Held).unwrap();
        h.drive([0.3, 0.0]).unwrap();
        h.step().unwrap();
        let held = h.state()[4];
        assert!((held - (d0 + 0.03)).abs() < 1e-12, "{:?}", h.state());
        h.drive([0.0, 0.5]).unwrap();
        h.step().unwrap();
        assert_eq!(h.state()[4], held);
        assert!(
            (h.state()[5] - (a0 + 0.05)).abs() < 1e-12,
            "{:?}",
            h.state()
        );
        // Through the filter the same command is kept inside the bounds' rates.
        let mut f =
            Simulation::new(cfg(Controller::Dcbf), &scenario, ReferenceSpec::Driver).unwrap();
        f.drive([50.0, 0.0]).unwrap();
        for _ in 0..10 {
            f.step().unwrap();
            assert!(f.state()[4] <= cs.delta_max + 1e-9, "{:?}", f.state());
        }
    }

    #[test]
    fn theta_p_and_the_gains_can_be_set_and_given_back() {
        use crate::policy::{Kind, ModelConfig, Policy};
        let cs = CaseStudy::default();
        let start = StartSampler::default().sample_many(&cs, 7, 1).remove(0);
        let policy = Policy::random(ModelConfig::default_shape(Kind::Dcbf), 3).unwrap();
        let mut s = Simulation::new(
            SimConfig {
                case: cs.clone(),
                lidar: LidarConfig::default(),
                method: Method::Rk4 { substeps: 1 },
                controller: Controller::Dcbf,
                safety: Default::default(),
            },
            &Scenario::new(start, 7),
            ReferenceSpec::Policy(Box::new(policy)),
        )
        .unwrap();
        s.step().unwrap();
        let head = s.gains().1;
        s.set_theta_p(Some(head + 1.5)).unwrap();
        s.step().unwrap();
        assert_eq!(
            s.gains().1,
            head + 1.5,
            "the fixed value replaces the head's"
        );
        s.set_theta_p(None).unwrap();
        s.step().unwrap();
        assert_ne!(s.gains().1, head + 1.5, "the head's again");
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(s.set_theta_p(Some(bad)).is_err());
            assert!(s.set_gains([bad, 2.0]).is_err());
        }
        s.set_gains([1.0, 3.0]).unwrap();
        s.step().unwrap();
        assert_eq!(s.gains().0, [1.0, 3.0]);
        // Without a head: the case study's ϑp unless fixed.
        let mut r = sim(Controller::Dcbf, 0.0);
        r.set_theta_p(Some(4.0)).unwrap();
        r.step().unwrap();
        assert_eq!(r.gains().1, 4.0);
        r.set_theta_p(None).unwrap();
        assert_eq!(r.gains().1, cs.theta_p);
    }

    #[test]
    fn the_audit_now_changes_nothing_and_sees_a_drop_at_once() {
        let (mut a, mut b) = (sim(Controller::Dcbf, 0.4), sim(Controller::Dcbf, 0.4));
        for _ in 0..4 {
            a.step().unwrap();
            b.step().unwrap();
            let now = b.audit_now().unwrap();
            assert_eq!((now.t, now.x.to_vec()), (b.time(), b.state()[..4].to_vec()));
            b.audit_now().unwrap();
        }
        a.step().unwrap();
        b.step().unwrap();
        assert_eq!(a.samples(), b.samples());
        let (t, x) = (b.time(), b.state()[..4].to_vec());
        b.move_obstacle(0, t, x[0] + 6.0, x[1]).unwrap();
        let now = b.audit_now().unwrap();
        assert!(now.b < 0.0 && now.b == b.barrier_at(&x, t));
        assert_eq!(now.obstacle, [x[0] + 6.0, x[1]]);
    }

    #[test]
    fn a_new_speed_keeps_the_centre() {
        let mut s = sim(Controller::NeuralOde, 0.0);
        s.step().unwrap();
        let t = s.time();
        let c = s.obstacles()[0].centre_at(t);
        s.set_obstacle_speed(0, t, 3.0).unwrap();
        assert_eq!(s.obstacles()[0].centre_at(t), c);
        assert_eq!(s.obstacles()[0].vx, 3.0);
        s.step().unwrap();
        let (x1, _) = s.obstacles()[0].centre_at(s.time());
        assert!((x1 - c.0 - 0.3).abs() < 1e-12);
    }

    #[test]
    fn bad_live_changes_are_errors_and_change_nothing() {
        let mut s = sim(Controller::Dcbf, 0.1);
        let o = s.obstacles().to_vec();
        let scan = s.scan().to_vec();
        assert!(s.move_obstacle(0, 0.0, f64::NAN, 0.0).is_err());
        assert!(s.move_obstacle(0, f64::INFINITY, 0.0, 0.0).is_err());
        assert!(s.move_obstacle(1, 0.0, 0.0, 0.0).is_err());
        assert!(s.set_obstacle_speed(0, 0.0, f64::NEG_INFINITY).is_err());
        assert!(s.set_noise(1.5).is_err());
        assert!(s.set_noise(f64::NAN).is_err());
        assert!(s.set_method(Method::Rk4 { substeps: 0 }).is_err());
        assert_eq!(s.obstacles(), o.as_slice());
        assert_eq!(s.scan(), scan.as_slice());
        assert_eq!(s.lidar().config().noise, 0.1);
        assert_eq!(s.cfg.method, Method::SAFE_FIXED);
        s.step().unwrap();
    }

    #[test]
    fn noise_and_method_change_live() {
        let mut s = sim(Controller::Dcbf, 0.0);
        let clean = s.scan().to_vec();
        s.set_noise(0.4).unwrap();
        assert_eq!(s.lidar().config().noise, 0.4);
        assert!(s.scan().iter().zip(&clean).all(|(n, c)| n <= c));
        assert_ne!(s.scan(), clean.as_slice());
        s.set_method(Method::Dopri5(Dopri5Options::default()))
            .unwrap();
        s.step().unwrap();
        s.set_noise(0.0).unwrap();
        s.set_method(Method::SAFE_FIXED).unwrap();
        s.step().unwrap();
        assert_eq!(s.samples().len(), 21);
    }
}
