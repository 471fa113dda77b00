//! The closed-loop simulator of the synthesized model `z = (x, u)` with a LiDAR observation.
//!
//! Each 0.1 s period: cast the LiDAR (with the seeded noise) at the period's start and hold it;
//! integrate `ẋ = h(x, u)`, `u̇ = y` (neural ODE) or `u̇ = BarrierNet(x, u, y)` (dCBF) over the
//! period, the obstacles moving continuously inside the integrator; record every 0.01 s the
//! state, `b`, and the filter's QP status, slack and active rows at that state. Time per step is
//! the caller's to measure (core has no clock).

use crate::barrier::Barrier;
use crate::closed_loop::{EpisodeError, Synthesized};
use crate::config::CaseStudy;
use crate::filter::DcbfFilter;
use crate::geometry::Rect;
use crate::hocbf::BicycleDisk;
use crate::integrator::{IntegrateError, Integrator, Method, Stats};
use crate::lidar::{Lidar, LidarConfig, LidarError};
use crate::metrics::{EgoShape, EpisodeMetrics, Sample};
use crate::nmpc::{Nmpc, NmpcConfig, NmpcError, NmpcStatus};
use crate::obstacle::Obstacle;
use crate::policy::{Policy, PolicyError};
use crate::qp::QpStatus;
use crate::reference::{AdversarialReference, RandomReference, Reference, ZeroReference};
use crate::rng::SimRng;
use crate::scenario::Scenario;
use thiserror::Error;

/// Why a simulation could not be built or stepped.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    /// Inconsistent configuration.
    #[error("configuration: {0}")]
    Config(String),
    /// Bad LiDAR configuration or scene.
    #[error("LiDAR: {0}")]
    Lidar(LidarError),
    /// The policy rejected its input.
    #[error("policy: {0}")]
    Policy(PolicyError),
    /// The episode failed.
    #[error("{0}")]
    Episode(EpisodeError),
    /// The NMPC expert rejected its input.
    #[error("NMPC: {0}")]
    Nmpc(NmpcError),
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
    /// `y = 0`.
    Zero,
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
}

/// A trained policy as a reference: the LiDAR block of its input is held over the period.
#[derive(Clone, Debug)]
struct PolicyReference {
    policy: Box<Policy>,
    theta_p: Option<f64>,
    error: Option<PolicyError>,
}

#[derive(Clone, Debug)]
enum SimReference {
    Policy(PolicyReference),
    Adversarial(AdversarialReference),
    Random(Box<RandomReference>),
    Zero(ZeroReference),
}

impl Reference for SimReference {
    fn begin_period(&mut self, t: f64, x: &[f64], u: &[f64]) {
        match self {
            Self::Policy(_) => {}
            Self::Adversarial(r) => r.begin_period(t, x, u),
            Self::Random(r) => r.begin_period(t, x, u),
            Self::Zero(r) => r.begin_period(t, x, u),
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
            Self::Zero(r) => r.y(t, x, u, out),
        }
    }

    fn theta_p(&self) -> Option<f64> {
        match self {
            Self::Policy(p) => p.theta_p,
            _ => None,
        }
    }
}

/// One closed-loop episode, stepped period by period.
#[derive(Debug)]
pub struct Simulation {
    cfg: SimConfig,
    obstacles: Vec<Obstacle>,
    filter: DcbfFilter<BicycleDisk>,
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
        cfg.case
            .validate()
            .map_err(|e| SimError::Config(e.to_string()))?;
        let lidar = Lidar::new(cfg.lidar.clone()).map_err(SimError::Lidar)?;
        let integrator = Integrator::new(cfg.method)
            .map_err(|e| SimError::Episode(EpisodeError::Integrate(e)))?;
        let obstacles = scenario.obstacles();
        let cs = &cfg.case;
        let disks = obstacles.iter().map(|o| cs.disk(*o)).collect();
        let mut filter = DcbfFilter::new(
            BicycleDisk::new(cs.bicycle(), disks),
            cs.bounds(),
            cs.params(),
        );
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
            ReferenceSpec::Zero => SimReference::Zero(ZeroReference),
        };
        let nmpc = match &cfg.controller {
            Controller::Nmpc(c) => Some(Box::new(
                Nmpc::new(c.clone(), cfg.case.clone()).map_err(SimError::Nmpc)?,
            )),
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
            .scan_noisy(pose, &rects, &mut self.noise, &mut self.scan)
            .map_err(SimError::Lidar)?;
        if let SimReference::Policy(p) = &mut self.reference {
            self.prefix.clear();
            self.prefix.extend(self.scan.iter().map(|&d| d as f32));
            p.policy
                .set_prefix(&self.prefix)
                .map_err(SimError::Policy)?;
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
        }
        if let Some(nmpc) = self.nmpc.as_deref_mut() {
            let x = [self.z[0], self.z[1], self.z[2], self.z[3]];
            let step = nmpc
                .solve(x, [self.z[4], self.z[5]], &self.obstacles, t0)
                .map_err(SimError::Nmpc)?;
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
                return Err(SimError::Policy(e));
            }
        }
        self.stats +=
            result.map_err(|e: IntegrateError| SimError::Episode(EpisodeError::Integrate(e)))?;
        self.period += 1;
        self.observed = false;
        Ok(())
    }

    /// Audits the pending samples of the last period (`b`, and the filter's status, slack and
    /// active rows at each sampled state, with the period's observation).
    pub fn record(&mut self) -> Result<(), SimError> {
        let raw = std::mem::take(&mut self.raw);
        let disks: Vec<_> = self
            .obstacles
            .iter()
            .map(|o| self.cfg.case.disk(*o))
            .collect();
        let mut y = [0.0; 2];
        for (t, z) in &raw {
            let (x, u) = z.split_at(4);
            let b = disks
                .iter()
                .map(|d| d.b(x, t))
                .fold(f64::INFINITY, f64::min);
            let (mut relaxed, mut slack, mut active) = (false, 0.0, 0u32);
            if self.cfg.controller == Controller::Dcbf {
                self.reference.y(*t, x, u, &mut y);
                if let Some(tp) = self.reference.theta_p() {
                    self.filter.params.theta_p = tp;
                }
                self.filter
                    .filter(x, u, *t, &y)
                    .map_err(|error| SimError::Episode(EpisodeError::Filter { t: *t, error }))?;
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
            }
            let (ox, oy) = self.obstacles[0].centre_at(*t);
            self.samples.push(Sample {
                t: *t,
                x: [x[0], x[1], x[2], x[3]],
                u: [u[0], u[1]],
                obstacle: [ox, oy],
                b,
                relaxed,
                slack,
                active,
            });
        }
        Ok(())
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
        m
    }

    /// Runs every remaining period.
    pub fn run(&mut self) -> Result<(), SimError> {
        while !self.done() {
            self.step()?;
        }
        Ok(())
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
