//! The closed-loop simulator of the synthesized model `z = (x, u)` with a LiDAR observation.
//!
//! Each 0.1 s period: cast the LiDAR (with the seeded noise) at the period's start and hold it;
//! integrate `ẋ = h(x, u)`, `u̇ = y` (neural ODE) or `u̇ = BarrierNet(x, u, y)` (dCBF) over the
//! period, the obstacles moving continuously inside the integrator; record every 0.01 s the
//! state, `b`, and the filter's QP status, slack and active rows at that state. Time per step is
//! the caller's to measure (core has no clock).
//!
//! This module steps episodes; `reference` dispatches where `y` comes from (a [`ReferenceSpec`]),
//! `audit` audits each sample (the QP solved afresh at the sampled state, its view kept on
//! request), `live` holds the changes an interactive caller makes between periods.

use crate::barrier::{Barrier, DiskBarrier};
use crate::closed_loop::{EpisodeError, Stepper};
use crate::config::{CaseStudy, ConfigError};
use crate::filter::{DcbfFilter, QpView};
use crate::geometry::Rect;
use crate::hocbf::BicycleItems;
use crate::integrator::{Method, Stats};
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
use reference::SimReference;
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
    /// The NMPC expert's control, reached by the period's end: `y = (u* − u) / dt` with `u*`
    /// the expert's solve at the period's start (the default NMPC settings).
    Expert,
    /// A person's commands, changed between periods with [`Simulation::drive`] (see
    /// [`DriverReference`]); nothing commanded at the start.
    Driver,
    /// An outside controller's rate `y`, set between periods with [`Simulation::drive`] and held
    /// over the period (a zero-order hold: `0` is `y = 0`, not a return toward rest); `y = 0`
    /// at the start.
    Held,
}

impl ReferenceSpec {
    /// The names of the built-in references that need nothing but the scenario, as the CLI and
    /// the Python package spell them.
    pub const NAMED: [&'static str; 6] = [
        "adversarial",
        "random",
        "saturate-left",
        "saturate-right",
        "zero",
        "expert",
    ];

    /// The built-in reference called `name` (one of [`Self::NAMED`]).
    pub fn named(name: &str) -> Option<Self> {
        Some(match name {
            "adversarial" => Self::Adversarial,
            "random" => Self::Random,
            "saturate-left" => Self::Saturating(1.0),
            "saturate-right" => Self::Saturating(-1.0),
            "zero" => Self::Zero,
            "expert" => Self::Expert,
            _ => return None,
        })
    }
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

/// One closed-loop episode, stepped period by period.
#[derive(Debug)]
pub struct Simulation {
    cfg: SimConfig,
    obstacles: Vec<Obstacle>,
    filter: DcbfFilter<BicycleItems>,
    stepper: Stepper,
    lidar: Lidar,
    reference: SimReference,
    noise: SimRng,
    scan: Vec<f64>,
    prefix: Vec<f32>,
    samples: Vec<Sample>,
    raw: Vec<(f64, [f64; 6])>,
    step_times: Vec<f64>,
    observed: bool,
    nmpc: Option<Box<Nmpc>>,
    fallbacks: usize,
    /// The filter's QP at the last audited samples, with their times (see
    /// [`Simulation::keep_qp_views`]).
    views: VecDeque<(f64, QpView)>,
    views_kept: usize,
}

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
        let reference = SimReference::new(reference, &cfg, scenario, &mut filter)?;
        let nmpc = match &cfg.controller {
            Controller::Nmpc(c) => Some(Box::new(Nmpc::new(c.clone(), cfg.case.clone())?)),
            _ => None,
        };
        let reference = if nmpc.is_some() {
            SimReference::Zero(ZeroReference)
        } else {
            reference
        };
        let z0 = scenario.start.z();
        let stepper = Stepper::new(integrator, cfg.case.grid(), &z0);
        let mut sim = Self {
            scan: vec![0.0; cfg.lidar.rays],
            prefix: Vec::with_capacity(cfg.lidar.rays),
            cfg,
            obstacles,
            filter,
            stepper,
            lidar,
            reference,
            noise: SimRng::new(scenario.seed),
            samples: Vec::new(),
            raw: Vec::new(),
            step_times: Vec::new(),
            observed: false,
            nmpc,
            fallbacks: 0,
            views: VecDeque::new(),
            views_kept: 0,
        };
        sim.observe()?;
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
        let z = self.stepper.state();
        let pose = [z[0], z[1], z[2]];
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
        self.stepper.time()
    }

    /// Periods run so far.
    pub fn period(&self) -> usize {
        self.stepper.period()
    }

    /// Whether every period of the episode has run.
    pub fn done(&self) -> bool {
        self.stepper.done()
    }

    /// `z = (px, py, θ, v, δ, a)`.
    pub fn state(&self) -> &[f64] {
        self.stepper.state()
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
        self.stepper.stats()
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
            return Err(EpisodeError::Finished(self.cfg.case.periods).into());
        }
        if !self.observed {
            self.observe()?;
        }
        let bicycle = self.cfg.case.bicycle();
        let raw = &mut self.raw;
        let mut on_sample = |t: f64, z: &[f64]| raw.push((t, std::array::from_fn(|i| z[i])));
        let result = if let Some(nmpc) = self.nmpc.as_deref_mut() {
            let z = self.stepper.state();
            let step = nmpc.solve(
                [z[0], z[1], z[2], z[3]],
                [z[4], z[5]],
                &self.obstacles,
                self.stepper.time(),
            )?;
            self.fallbacks += usize::from(matches!(step.status, NmpcStatus::Fallback { .. }));
            self.stepper.hold(&bicycle, &step.u, &mut on_sample)
        } else {
            let filter = match self.cfg.controller {
                Controller::Dcbf => Some(&mut self.filter),
                _ => None,
            };
            self.stepper
                .step(&bicycle, filter, &mut self.reference, &mut on_sample)
        };
        if let Err(e @ EpisodeError::Filter { .. }) = result {
            return Err(e.into());
        }
        match &mut self.reference {
            SimReference::Policy(p) => {
                if let Some(e) = p.error.take() {
                    return Err(e.into());
                }
            }
            SimReference::Expert(r) => {
                if let Some(e) = r.error.take() {
                    return Err(e.into());
                }
            }
            _ => {}
        }
        result?;
        self.observed = false;
        Ok(())
    }

    /// [`Self::advance`], timed by `now` (a clock in seconds: `Instant`'s natively,
    /// `performance.now()` in the browser): the one way a control period is timed. The time is
    /// kept, a failed period's too, for [`Self::metrics`] and [`Self::step_times`].
    pub fn advance_timed(&mut self, now: &mut dyn FnMut() -> f64) -> Result<(), SimError> {
        let start = now();
        let result = self.advance();
        self.step_times.push(now() - start);
        result
    }

    /// The times of the periods run with [`Self::advance_timed`], s, in order.
    pub fn step_times(&self) -> &[f64] {
        &self.step_times
    }

    /// The dCBF's safety filter (its rows, last QP and feasibility layer).
    pub fn filter(&self) -> &DcbfFilter<BicycleItems> {
        &self.filter
    }

    /// NMPC steps that fell back to the shifted previous plan.
    pub fn fallbacks(&self) -> usize {
        self.fallbacks
    }

    /// The episode's metrics so far, with the step times of [`Self::advance_timed`] (none if
    /// the periods were not timed).
    pub fn metrics(&self) -> EpisodeMetrics {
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
            self.stepper.relaxed_evals(),
            &self.step_times,
        );
        m.fallbacks = self.fallbacks;
        m.relaxed_steps = self.stepper.stats().inadmissible;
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

    /// The preceding vehicles (the scenario's first one first), as they move now.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// The LiDAR (its configuration and ray directions, e.g. for [`Lidar::endpoint`]).
    pub fn lidar(&self) -> &Lidar {
        &self.lidar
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

mod audit;
mod live;
mod reference;

#[cfg(test)]
mod tests;
