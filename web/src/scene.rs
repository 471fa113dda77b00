//! `Scene`: the live demo's scene over `dcbf-core`'s simulator, in plain Rust (the binding,
//! [`crate::Simulation`], only converts its arguments, readings and errors for JavaScript).
//!
//! Two ego cars start from the same state: car [`CAR_NODE`] is driven by the plain neural ODE
//! (`u̇ = y`), car [`CAR_DCBF`] by the dCBF model (`u̇ = BarrierNet(x, u, y)`); with the ghost on,
//! car [`CAR_NMPC`] is driven by the NMPC expert. Each car is its own `dcbf_core` simulation of
//! the same scenario (the same seed, so the same noise stream); the preceding vehicle, the noise
//! and the solver are changed on all of them at once.
//!
//! The dCBF car's safety rows follow the barrier mode ([`Scene::set_barrier`]): the ego's
//! four corners kept outside the enlarged disk (`"footprint"`, the page's default, which keeps
//! the whole rectangle off the vehicle) or its centre outside the paper's disk (`"disk"`), with
//! the feasibility layer in both. A round's start is drawn inside both modes' start sets (with
//! the dCBF model's gains), so switching the mode restarts the same start.
//!
//! Time: the simulation runs whole 0.1 s control periods, ahead of a *display time* that
//! [`Scene::step`] moves by the wall-clock time times the speed; every reading is the
//! recorded 0.01 s sample at the display time, so the page moves smoothly at any frame rate.

use crate::args::{core, count, in_range, index, seed, SceneError};
use crate::clock::now_ms;
use crate::models::Models;
use crate::readings::{
    ActiveRows, Bounds, CarReading, Circle, ContactReading, Controls, FeasibilityReading,
    GainsReading, ItemReading, Pose, QpPanel, QpStatusReading, RowsReading, Tally, VehicleReading,
};
use dcbf_core::config::CaseStudy;
use dcbf_core::filter::ControlBounds;
use dcbf_core::filter::QpView;
use dcbf_core::geometry::{rects_overlap, Rect};
use dcbf_core::hocbf::BarrierMode;
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::{EgoShape, Sample, SampleTally};
use dcbf_core::nmpc::NmpcConfig;
use dcbf_core::policy::Policy;
use dcbf_core::safety::Safety;
use dcbf_core::sampler::StartSampler;
use dcbf_core::scenario::{parse_scenarios_with, Scenario};
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation as CoreSim};
use std::collections::VecDeque;

/// Index of the neural-ODE car.
pub const CAR_NODE: usize = 0;
/// Index of the dCBF car.
pub const CAR_DCBF: usize = 1;
/// Index of the NMPC ghost (present when the ghost is on).
pub const CAR_NMPC: usize = 2;

/// Periods of one round: 30 s, then the page starts a new one.
const ROUND_PERIODS: usize = 300;
/// Wall-clock time one [`Scene::step`] call takes into account at most, s (a tab that was
/// in the background does not make the page catch up for seconds).
const MAX_WALL_STEP: f64 = 0.25;
/// Control periods one [`Scene::step`] call runs at most.
const MAX_PERIODS_PER_CALL: usize = 20;
/// Control-period times kept per car, for the plot and the statistics.
const STEP_TIMES_KEPT: usize = 1200;
/// Largest speed-up of simulated time over wall-clock time.
const MAX_SPEED: f64 = 20.0;
/// Largest preceding-vehicle speed the page may set, m/s.
const MAX_OBSTACLE_SPEED: f64 = 40.0;
/// Largest |coordinate| of a dragged preceding vehicle, m.
const MAX_COORDINATE: f64 = 1e6;
/// The barrier mode of a new [`Scene`].
const DEFAULT_BARRIER: BarrierMode = BarrierMode::Footprint;
/// Largest |steering rate| (rad/s) and |jerk| (m/s³) a driver may command.
const MAX_COMMAND: [f64; 2] = [10.0, 100.0];
/// Range of the class-K gains and of a fixed `ϑp` the page may set.
const GAIN_RANGE: (f64, f64) = (0.1, 20.0);
/// QPs the dCBF car keeps (its audited samples): two periods' and a live change's.
const QP_VIEWS_KEPT: usize = 32;
/// Starts of the footprint's set drawn for one seed before giving up on one that is also in
/// the disk's.
const MAX_START_DRAWS: usize = 100;

/// The two solvers the page offers: adaptive Dormand–Prince 5(4) and the fixed-step mode that
/// keeps the filtered bicycle safe at every sample.
fn method(name: &str) -> Result<Method, SceneError> {
    match name {
        "dopri5" => Ok(Method::Dopri5(Dopri5Options::default())),
        "fixed" => Ok(Method::SAFE_FIXED),
        other => Err(SceneError::Argument(format!(
            "solver = {other:?}: must be \"dopri5\" or \"fixed\""
        ))),
    }
}

/// The page's two barrier modes: `"footprint"` (the ego's four corners) and `"disk"` (the
/// paper's: the ego's centre).
fn barrier_mode(name: &str) -> Result<BarrierMode, SceneError> {
    BarrierMode::parse(name).ok_or_else(|| {
        SceneError::Argument(format!(
            "barrier = {name:?}: must be \"footprint\" or \"disk\""
        ))
    })
}

/// The safety setting of `mode`: its rows and the feasibility layer.
fn safety(mode: BarrierMode) -> Safety {
    Safety {
        barrier: mode,
        ..Safety::default()
    }
}

/// One ego car: its simulation and what the page reads of it.
#[derive(Debug)]
struct Car {
    sim: CoreSim,
    /// The LiDAR scan held over the last period run (the one that contains the display time).
    held: Vec<f64>,
    /// Time of each of the last control periods (the LiDAR cast and the integration), ms.
    step_ms: VecDeque<f64>,
    /// The round's recorded samples, folded (minima, samples with `b < 0`, contacts with the
    /// vehicle as it was at each sample, relaxations).
    tally: SampleTally,
    /// The ego's length and width, m.
    ego: EgoShape,
    /// The control bounds.
    bounds: ControlBounds,
    /// The filter's answer at the current state right after a live change (a drop), until the
    /// next period runs.
    live: Option<Sample>,
    /// Why the car stopped, if it did (the others go on).
    error: Option<String>,
}

/// `tally` with `car`'s round added.
fn tally_plus(tally: Tally, car: &Car) -> Tally {
    let ran = car.sim.period() > 0;
    Tally {
        rounds: tally.rounds + usize::from(ran),
        samples: tally.samples + if ran { car.sim.samples().len() } else { 0 },
        unsafe_samples: tally.unsafe_samples + car.tally.unsafe_samples,
        contacts: tally.contacts + car.tally.contact_samples,
    }
}

/// The names of the barrier mode's items, in the order of their rows.
fn item_names(mode: BarrierMode) -> &'static [&'static str] {
    match mode {
        BarrierMode::Footprint => &["front-left", "front-right", "rear-left", "rear-right"],
        BarrierMode::Disk => &["centre"],
    }
}

impl Car {
    fn new(
        controller: Controller,
        reference: ReferenceSpec,
        shared: &Shared,
    ) -> Result<Self, SceneError> {
        let filtered = controller == Controller::Dcbf;
        let cfg = SimConfig {
            case: shared.case.clone(),
            lidar: LidarConfig {
                noise: shared.noise,
                ..LidarConfig::default()
            },
            method: shared.method,
            controller,
            safety: shared.safety.clone(),
        };
        let mut sim = CoreSim::new(cfg, &shared.scenario, reference).map_err(core)?;
        sim.keep_qp_views(QP_VIEWS_KEPT);
        // The start's QP too (its sample was recorded before the views were kept); the audit
        // changes nothing the round depends on.
        if filtered {
            sim.audit_now().map_err(core)?;
        }
        let mut car = Self {
            held: sim.scan().to_vec(),
            sim,
            step_ms: VecDeque::with_capacity(STEP_TIMES_KEPT),
            tally: SampleTally::default(),
            ego: EgoShape {
                length: shared.case.ego_length,
                width: shared.case.ego_width,
            },
            bounds: shared.case.bounds(),
            live: None,
            error: None,
        };
        car.account(0);
        Ok(car)
    }

    /// Runs one control period, timing the control work; a failure stops this car only.
    fn period(&mut self) {
        if self.error.is_some() || self.sim.done() {
            return;
        }
        let seen = self.sim.samples().len();
        self.live = None;
        let work = self.sim.advance_timed(&mut || now_ms() * 1e-3);
        // The scan the period held (cast by the period's observation, kept until the next).
        self.held.copy_from_slice(self.sim.scan());
        match work.and_then(|()| self.sim.record()) {
            Ok(()) => {
                if self.step_ms.len() == STEP_TIMES_KEPT {
                    self.step_ms.pop_front();
                }
                let elapsed = self.sim.step_times().last().copied().unwrap_or(0.0);
                self.step_ms.push_back(elapsed * 1e3);
                self.account(seen);
            }
            Err(e) => self.error = Some(e.to_string()),
        }
    }

    /// Folds the samples from `from` on into the round's minima, contacts and relaxation
    /// counts.
    fn account(&mut self, from: usize) {
        let o = self.sim.obstacles()[0];
        for s in &self.sim.samples()[from..] {
            // The vehicle where it was at the sample (a drag moves it only from then on).
            let vehicle = Rect {
                cx: s.obstacle[0],
                cy: s.obstacle[1],
                heading: 0.0,
                length: o.length,
                width: o.width,
            };
            self.tally
                .add(s, self.ego, &[vehicle], self.bounds.violation(&s.u));
        }
    }

    /// Whether the ego's rectangle at the sample of time `t` touches a preceding vehicle as
    /// it is now.
    fn contact_at(&self, t: f64) -> bool {
        let s = self.sample_at(t);
        let ego = self.ego.rect(&s.x);
        self.sim
            .obstacle_rects(s.t)
            .iter()
            .any(|r| rects_overlap(&ego, r))
    }

    /// The recorded sample at time `t` (the last one at or before it).
    fn sample_at(&self, t: f64) -> &Sample {
        let samples = self.sim.samples();
        let i = samples.partition_point(|s| s.t <= t + 1e-9);
        &samples[i.saturating_sub(1)]
    }

    /// After a live change: the new scan is shown, and the filter's answer to the new scene.
    fn changed(&mut self) {
        self.held.copy_from_slice(self.sim.scan());
        match self.sim.audit_now() {
            Ok(s) => self.live = Some(s),
            Err(e) => self.error = Some(e.to_string()),
        }
    }

    /// The QP status shown: the answer to a live change, else the sample at time `t`.
    fn qp_at(&self, t: f64) -> &Sample {
        self.live.as_ref().unwrap_or_else(|| self.sample_at(t))
    }

    /// The whole QP behind [`Self::qp_at`], with its time (`None` without a filter).
    fn qp_view_at(&self, t: f64) -> Option<(f64, &QpView)> {
        let t = if self.live.is_some() {
            f64::INFINITY
        } else {
            t
        };
        self.sim.qp_view_at(t)
    }
}

/// What every car shares.
#[derive(Clone, Debug)]
struct Shared {
    case: CaseStudy,
    scenario: Scenario,
    noise: f64,
    method: Method,
    safety: Safety,
}

/// The live demo: the neural-ODE car, the dCBF car and optionally the NMPC ghost, around one
/// preceding vehicle.
#[derive(Debug)]
pub struct Scene {
    models: Models,
    shared: Shared,
    solver: String,
    speed: f64,
    ghost: bool,
    cars: Vec<Car>,
    periods: usize,
    display: f64,
    /// Whether the visitor drives (both ego cars take the driver's commands).
    driver: bool,
    /// The class-K gains chosen on the page (`None`: the dCBF model's).
    gains: Option<[f64; 2]>,
    /// A fixed `ϑp` chosen on the page (`None`: the model's head).
    theta_p: Option<f64>,
    /// Each car's counts over the finished rounds since the mode changed.
    tally: Vec<Tally>,
}

impl Scene {
    fn build(
        models: &Models,
        scenario: Scenario,
        ghost: bool,
        mode: BarrierMode,
    ) -> Result<Self, SceneError> {
        let case = CaseStudy {
            periods: ROUND_PERIODS,
            ..CaseStudy::default()
        };
        let shared = Shared {
            case,
            scenario,
            noise: 0.0,
            method: Method::Dopri5(Dopri5Options::default()),
            safety: safety(mode),
        };
        let mut sim = Self {
            models: models.clone(),
            shared,
            solver: "dopri5".into(),
            speed: 1.0,
            ghost,
            cars: Vec::new(),
            periods: 0,
            display: 0.0,
            driver: false,
            gains: None,
            theta_p: None,
            tally: Vec::new(),
        };
        sim.check_start(mode)?;
        sim.rebuild()?;
        Ok(sim)
    }

    /// Whether the round's start is in `mode`'s start set, with the dCBF model's gains (those
    /// of its filter): the guarantee's precondition.
    fn check_start(&self, mode: BarrierMode) -> Result<(), SceneError> {
        self.check_start_with(mode, self.class_k())
    }

    /// Whether the round's start is in `mode`'s start set with the class-K gains `p`.
    fn check_start_with(&self, mode: BarrierMode, p: [f64; 2]) -> Result<(), SceneError> {
        let s = &self.shared.scenario;
        self.shared
            .case
            .check_start(&safety(mode), &s.start.x, &s.start.u, &s.obstacles(), p)
            .map_err(|e| {
                core(format!(
                    "the round's start is outside the {} mode's start set: {e}",
                    mode.name()
                ))
            })
    }

    /// The class-K gains of the dCBF car: the page's choice, else the dCBF model's.
    fn class_k(&self) -> [f64; 2] {
        self.gains.unwrap_or(self.models.dcbf.config().gains.p)
    }

    /// New cars at the start of the current scenario (the round so far counted in the
    /// tallies): the two models' cars, or with the driver on both cars on the driver's
    /// commands, the neural-ODE car taking them as they are (`u̇ = y`) and the dCBF car through
    /// the filter.
    fn rebuild(&mut self) -> Result<(), SceneError> {
        let policy = |p: &Policy| ReferenceSpec::Policy(Box::new(p.clone()));
        let reference = |p: &Policy| {
            if self.driver {
                ReferenceSpec::Driver
            } else {
                policy(p)
            }
        };
        let mut cars = vec![
            Car::new(
                Controller::NeuralOde,
                reference(&self.models.node),
                &self.shared,
            )?,
            Car::new(Controller::Dcbf, reference(&self.models.dcbf), &self.shared)?,
        ];
        if self.ghost {
            cars.push(Car::new(
                Controller::Nmpc(NmpcConfig::default()),
                ReferenceSpec::Zero,
                &self.shared,
            )?);
        }
        let dcbf = &mut cars[CAR_DCBF].sim;
        dcbf.set_gains(self.class_k()).map_err(core)?;
        dcbf.set_theta_p(self.theta_p).map_err(core)?;
        self.fold_tallies();
        self.cars = cars;
        self.periods = 0;
        self.display = 0.0;
        Ok(())
    }

    /// Adds the current cars' counts to the tallies.
    fn fold_tallies(&mut self) {
        for (i, car) in self.cars.iter().enumerate() {
            if self.tally.len() <= i {
                self.tally.resize(i + 1, Tally::default());
            }
            self.tally[i] = tally_plus(self.tally[i], car);
        }
    }

    /// A start drawn with `seed` by the case study's sampler inside both barrier modes' start
    /// sets, with the dCBF model's gains `p` (so that either mode's guarantee holds from it).
    fn sampled(case: &CaseStudy, p: [f64; 2], seed: u64) -> Result<Scenario, SceneError> {
        let cs = CaseStudy { p, ..case.clone() };
        let sampler = StartSampler {
            safety: safety(BarrierMode::Footprint),
            ..StartSampler::default()
        };
        let disk = safety(BarrierMode::Disk);
        let mut rng = dcbf_core::rng::SimRng::new(seed);
        for _ in 0..MAX_START_DRAWS {
            let Some(start) = sampler.sample(&cs, &mut rng) else {
                break;
            };
            if cs
                .check_start(&disk, &start.x, &start.u, &[start.obstacle], p)
                .is_ok()
            {
                return Ok(Scenario::new(start, seed));
            }
        }
        Err(core(format!("no safe start found for seed {seed}")))
    }

    /// The dCBF car.
    fn dcbf(&self) -> &Car {
        &self.cars[CAR_DCBF]
    }

    /// Car `car` (0 neural ODE, 1 dCBF, 2 NMPC ghost when on).
    fn car(&self, car: f64) -> Result<&Car, SceneError> {
        Ok(&self.cars[index("car", car, self.cars.len())?])
    }

    /// Applies a live change to every car and shows the new scan.
    fn each(
        &mut self,
        mut change: impl FnMut(&mut CoreSim) -> Result<(), dcbf_core::simulator::SimError>,
    ) -> Result<(), SceneError> {
        for car in &mut self.cars {
            change(&mut car.sim).map_err(core)?;
            car.changed();
        }
        Ok(())
    }

    /// A round from the first entry of the scenario file `bytes` (format in the README), in
    /// barrier mode `barrier` (`"footprint"` when `None`); its start is checked by core against
    /// that mode's start set (an error says which condition fails).
    pub fn from_scenario_bytes(
        models: &Models,
        bytes: &[u8],
        barrier: Option<&str>,
    ) -> Result<Scene, SceneError> {
        let mode = match barrier {
            Some(name) => barrier_mode(name)?,
            None => DEFAULT_BARRIER,
        };
        let scenario = parse_scenarios_with(bytes, &CaseStudy::default(), &safety(mode))
            .map_err(core)?
            .remove(0);
        Self::build(models, scenario, false, mode)
    }

    /// Every car at the display time (what `Simulation.cars()` hands to JavaScript).
    pub fn read_cars(&self) -> Vec<CarReading> {
        let t = self.display;
        self.cars
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let s = c.sample_at(t);
                let q = c.qp_at(t);
                CarReading {
                    controller: match i {
                        CAR_NODE => "node",
                        CAR_DCBF => "dcbf",
                        _ => "nmpc",
                    },
                    pose: Pose {
                        px: s.x[0],
                        py: s.x[1],
                        theta: s.x[2],
                        v: s.x[3],
                    },
                    controls: Controls {
                        delta: s.u[0],
                        a: s.u[1],
                    },
                    b: c.sim.barrier_at(&s.x, s.t),
                    min_b: c.tally.min_b,
                    min_b_items: c.tally.min_b_items,
                    qp: QpStatusReading {
                        relaxed: q.relaxed,
                        slack: q.slack,
                        relaxed_samples: c.tally.relaxed_samples,
                        max_slack: c.tally.max_slack,
                    },
                    contacts: ContactReading {
                        samples: c.tally.contact_samples,
                        touching: c.contact_at(t),
                    },
                    error: c.error.clone(),
                }
            })
            .collect()
    }

    /// The dCBF car's rows at the display time (what `Simulation.rows()` hands to JavaScript).
    pub fn read_rows(&self) -> RowsReading {
        let (car, t) = (self.dcbf(), self.display);
        let s = car.sample_at(t);
        let mask = car.qp_at(t).active;
        let filter = car.sim.filter();
        let items = &filter.rows.items;
        let mode = self.shared.safety.barrier;
        // For drawing only: the rows themselves are core's.
        let (sn, c) = s.x[2].sin_cos();
        let names = item_names(mode);
        let n = items.len().min(28) as u32;
        let first = items[0];
        let (cx, cy) = first.obstacle.centre_at(t);
        let layer = filter.feasibility.as_ref();
        RowsReading {
            mode: mode.name(),
            items: items
                .iter()
                .enumerate()
                .map(|(k, it)| {
                    let [lx, ly] = it.offset;
                    ItemReading {
                        name: names.get(k).copied().unwrap_or("item"),
                        x: s.x[0] + lx * c - ly * sn,
                        y: s.x[1] + lx * sn + ly * c,
                        b: it.b(&s.x, s.t),
                        active: k < 32 && mask & (1 << k) != 0,
                    }
                })
                .collect(),
            item_disk: Circle {
                cx,
                cy: cy - first.y_offset,
                radius: first.radius,
            },
            active: ActiveRows {
                barrier: (mask & ((1 << n) - 1)).count_ones() as usize,
                bound: ((mask >> n) & 0xf).count_ones() as usize,
                feasibility: (mask >> (n + 4)).count_ones() as usize,
            },
            feasibility: FeasibilityReading {
                law_index: layer.and_then(|l| l.law().map(|(i, _)| i)),
                law: self.law_name(),
                score: layer.and_then(|l| l.score()),
                uncertified_periods: layer.map_or(0, |l| l.uncertified_periods),
                rows: filter.feasibility_rows,
            },
        }
    }

    /// The preceding vehicle at the display time.
    pub fn read_obstacle(&self) -> VehicleReading {
        let o = self.cars[0].sim.obstacles()[0];
        let (cx, cy) = o.centre_at(self.display);
        VehicleReading {
            cx,
            cy,
            length: o.length,
            width: o.width,
            speed: o.vx,
        }
    }

    /// The paper's safety disk at the display time.
    pub fn read_disk(&self) -> Circle {
        let o = self.cars[0].sim.obstacles()[0];
        let d = self.shared.case.disk(o);
        let (cx, cy) = d.centre_at(self.display);
        Circle {
            cx,
            cy,
            radius: d.radius,
        }
    }

    /// The control bounds.
    pub fn read_bounds(&self) -> Bounds {
        Bounds {
            delta_max: self.shared.case.delta_max,
            accel_max: self.shared.case.accel_max,
        }
    }

    /// The name of the dCBF car's backup law in force (empty before the first period or
    /// without the feasibility layer).
    fn law_name(&self) -> String {
        let layer = self.dcbf().sim.filter().feasibility.as_ref();
        layer
            .and_then(|l| l.law().map(|(i, _)| l.config.library[i].name.to_string()))
            .unwrap_or_default()
    }

    /// The dCBF car's QP at the display time, whole (`None` before the first sample).
    pub fn read_qp(&self) -> Option<QpPanel> {
        let car = self.dcbf();
        let (t, qp) = car.qp_view_at(self.display)?;
        Some(QpPanel {
            t,
            live: car.live.is_some(),
            law: self.law_name(),
            qp: qp.clone(),
        })
    }

    /// Each ego car's counts across the rounds since the driver was toggled.
    pub fn read_tallies(&self) -> Vec<Tally> {
        (0..self.cars.len())
            .map(|i| {
                tally_plus(
                    self.tally.get(i).copied().unwrap_or_default(),
                    &self.cars[i],
                )
            })
            .collect()
    }

    /// The dCBF filter's gains.
    pub fn read_gains(&self) -> GainsReading {
        let (p, theta_p) = self.dcbf().sim.gains();
        GainsReading {
            p,
            model_p: self.models.dcbf.config().gains.p,
            theta_p,
            theta_p_fixed: self.theta_p,
        }
    }
}

impl Scene {
    /// A round from a start drawn by the case study's sampler with `seed` (which also seeds the
    /// LiDAR noise), in the `"footprint"` barrier mode.
    pub fn new(models: &Models, seed_value: f64) -> Result<Scene, SceneError> {
        let s = seed(seed_value)?;
        let gains = models.dcbf.config().gains.p;
        let scenario = Self::sampled(&CaseStudy::default(), gains, s)?;
        Self::build(models, scenario, false, DEFAULT_BARRIER)
    }

    /// A new round from a start drawn with `seed`; noise, solver, speed and ghost are kept.
    pub fn reset(&mut self, seed_value: f64) -> Result<(), SceneError> {
        let s = seed(seed_value)?;
        self.shared.scenario = Self::sampled(&self.shared.case, self.class_k(), s)?;
        self.rebuild()
    }

    /// The current round again from its start (same seed).
    pub fn restart(&mut self) -> Result<(), SceneError> {
        self.rebuild()
    }

    /// Moves simulated time on by `dt_wall` seconds of wall-clock time times the speed (at
    /// most 0.25 s of wall time per call), running the control periods that takes. Returns the
    /// number of periods run (0 when paused at the end of the round).
    pub fn step(&mut self, dt_wall: f64) -> Result<u32, SceneError> {
        let dt = in_range("dtWall", dt_wall, 0.0, f64::MAX)?.min(MAX_WALL_STEP) * self.speed;
        let end = self.shared.case.periods as f64 * self.shared.case.dt;
        self.display = (self.display + dt).min(end);
        let mut n = 0;
        while self.sim_time() < self.display - 1e-9 && n < MAX_PERIODS_PER_CALL {
            for car in &mut self.cars {
                car.period();
            }
            self.periods += 1;
            n += 1;
        }
        self.display = self.display.min(self.sim_time());
        Ok(n as u32)
    }

    /// Moves the preceding vehicle so that its centre is at `(x, y)` (m) at the display time,
    /// for every car; it keeps its speed. Inside a car's unsafe set (`b < 0`) the move is
    /// accepted: the dCBF then answers with its relaxed QP and the page shows it.
    pub fn set_obstacle(&mut self, x: f64, y: f64) -> Result<(), SceneError> {
        let x = in_range("x", x, -MAX_COORDINATE, MAX_COORDINATE)?;
        let y = in_range("y", y, -MAX_COORDINATE, MAX_COORDINATE)?;
        let t = self.display;
        self.each(|s| s.move_obstacle(0, t, x, y))
    }

    /// Sets the preceding vehicle's speed along +x, m/s in `[0, 40]`.
    pub fn set_obstacle_speed(&mut self, v: f64) -> Result<(), SceneError> {
        let v = in_range("speed", v, 0.0, MAX_OBSTACLE_SPEED)?;
        let t = self.display;
        self.each(|s| s.set_obstacle_speed(0, t, v))
    }

    /// Sets the LiDAR noise level `q` in `[0, 1]` (0.4 is the paper's 40 %).
    pub fn set_noise(&mut self, q: f64) -> Result<(), SceneError> {
        let q = in_range("noise", q, 0.0, 1.0)?;
        self.each(|s| s.set_noise(q))?;
        self.shared.noise = q;
        Ok(())
    }

    /// Chooses the solver: `"dopri5"` (adaptive Dormand–Prince 5(4)) or `"fixed"`
    /// (`Method::SAFE_FIXED`: 4th-order Adams–Bashforth–Moulton, 20 steps per period). The
    /// step-time record starts again.
    pub fn set_solver(&mut self, name: &str) -> Result<(), SceneError> {
        let m = method(name)?;
        self.each(|s| s.set_method(m))?;
        for car in &mut self.cars {
            car.step_ms.clear();
        }
        self.shared.method = m;
        self.solver = name.into();
        Ok(())
    }

    /// Sets how much faster than wall-clock time the simulation runs, in `(0, 20]`.
    pub fn set_speed(&mut self, factor: f64) -> Result<(), SceneError> {
        self.speed = in_range("speed", factor, f64::MIN_POSITIVE, MAX_SPEED)?;
        Ok(())
    }

    /// Turns the NMPC ghost on or off; the round starts again from its start (same seed) so
    /// that all cars share it.
    pub fn set_ghost(&mut self, on: bool) -> Result<(), SceneError> {
        if on != self.ghost {
            self.ghost = on;
            self.rebuild()?;
        }
        Ok(())
    }

    /// Chooses the dCBF car's barrier mode: `"footprint"` (its four corners outside the disk of
    /// radius √(r² + (L/2)²), which keeps its whole rectangle off the vehicle) or `"disk"` (the
    /// paper's: its centre outside the disk of radius r). A filter's guarantee needs a start in
    /// its mode's set, not the state the car is in mid-round, so a change **restarts the round
    /// from its start** (same seed, every car); choosing the current mode changes nothing. A
    /// start outside the new mode's set (possible only from a scenario file) is an error, and
    /// the mode stays.
    pub fn set_barrier(&mut self, name: &str) -> Result<(), SceneError> {
        let mode = barrier_mode(name)?;
        if mode != self.shared.safety.barrier {
            self.check_start(mode)?;
            self.shared.safety = safety(mode);
            self.rebuild()?;
        }
        Ok(())
    }

    /// `"footprint"` or `"disk"`.
    pub fn barrier(&self) -> String {
        self.shared.safety.barrier.name().into()
    }

    /// Display time, s.
    pub fn time(&self) -> f64 {
        self.display
    }

    /// Simulated time (the end of the last period run), s: at most 0.1 s ahead of `time`.
    pub fn sim_time(&self) -> f64 {
        self.periods as f64 * self.shared.case.dt
    }

    /// Length of a round, s.
    pub fn duration(&self) -> f64 {
        self.shared.case.periods as f64 * self.shared.case.dt
    }

    /// Whether the round has run to its end.
    pub fn finished(&self) -> bool {
        self.periods >= self.shared.case.periods
    }

    /// The round's seed.
    pub fn seed(&self) -> f64 {
        self.shared.scenario.seed as f64
    }

    /// The LiDAR noise level `q`.
    pub fn noise(&self) -> f64 {
        self.shared.noise
    }

    /// `"dopri5"` or `"fixed"`.
    pub fn solver(&self) -> String {
        self.solver.clone()
    }

    /// The speed-up over wall-clock time.
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// Whether the NMPC ghost runs.
    pub fn ghost(&self) -> bool {
        self.ghost
    }

    /// Number of cars (2, or 3 with the ghost).
    pub fn car_count(&self) -> usize {
        self.cars.len()
    }

    /// Rays of each car's LiDAR.
    pub fn rays(&self) -> usize {
        self.cars[0].held.len()
    }

    /// Turns the driver on or off: with it on, the visitor is the network: both ego cars take
    /// the commands of [`Self::drive`], the neural-ODE car as they are (`u̇ = y`, no filter) and
    /// the dCBF car through its filter; off, the two models drive again. The round restarts from
    /// its start and the tallies start again; choosing the current setting changes nothing.
    pub fn set_driver(&mut self, on: bool) -> Result<(), SceneError> {
        if on != self.driver {
            self.driver = on;
            self.rebuild()?;
            self.tally.clear();
        }
        Ok(())
    }

    /// Whether the visitor drives.
    pub fn driver(&self) -> bool {
        self.driver
    }

    /// The driver's commands from the next period on: steering rate `δ̇` (rad/s, in
    /// `[−10, 10]`) and jerk `ȧ` (m/s³, in `[−100, 100]`), the same for both ego cars; `0` lets
    /// that control return toward rest (the wheel to straight, the acceleration to coasting).
    /// An error without the driver on.
    pub fn drive(&mut self, steering_rate: f64, jerk: f64) -> Result<(), SceneError> {
        let c = [
            in_range(
                "steeringRate",
                steering_rate,
                -MAX_COMMAND[0],
                MAX_COMMAND[0],
            )?,
            in_range("jerk", jerk, -MAX_COMMAND[1], MAX_COMMAND[1])?,
        ];
        if !self.driver {
            return Err(SceneError::Argument(
                "drive: the driver is off (setDriver(true) first)".into(),
            ));
        }
        for car in &mut self.cars[..=CAR_DCBF] {
            car.sim.drive(c).map_err(core)?;
        }
        Ok(())
    }

    /// Fixes the dCBF filter's `ϑp` at `value` (in `[0.1, 20]`), live, or with `null` gives it
    /// back to the model's head (with the driver on, to the case study's 2). The feasibility
    /// layer's rows use at least its floor of 2 whatever the value.
    pub fn set_theta_p(&mut self, value: Option<f64>) -> Result<(), SceneError> {
        let v = match value {
            Some(v) => Some(in_range("thetaP", v, GAIN_RANGE.0, GAIN_RANGE.1)?),
            None => None,
        };
        self.cars[CAR_DCBF].sim.set_theta_p(v).map_err(core)?;
        self.theta_p = v;
        Ok(())
    }

    /// Sets the dCBF filter's class-K gains `(p1, p2)` (each in `[0.1, 20]`). The guarantee's
    /// start set depends on them, so the round restarts from its start (an error, and nothing
    /// changes, when the start is outside the set with the new gains); the next rounds' starts are
    /// drawn with them. The model's gains (`gains().modelP`) give its own back.
    pub fn set_gains(&mut self, p1: f64, p2: f64) -> Result<(), SceneError> {
        let p = [
            in_range("p1", p1, GAIN_RANGE.0, GAIN_RANGE.1)?,
            in_range("p2", p2, GAIN_RANGE.0, GAIN_RANGE.1)?,
        ];
        if p != self.class_k() {
            self.check_start_with(self.shared.safety.barrier, p)?;
            self.gains = Some(p);
            self.rebuild()?;
        }
        Ok(())
    }

    /// Car `car`'s LiDAR distances held over the current period, m.
    pub fn scan(&self, car: f64) -> Result<Vec<f64>, SceneError> {
        Ok(self.car(car)?.held.clone())
    }

    /// Car `car`'s LiDAR rays from its pose at the display time: `[x_k, y_k]` of each ray's end.
    pub fn ray_ends(&self, car: f64) -> Result<Vec<f64>, SceneError> {
        let c = self.car(car)?;
        let x = c.sample_at(self.display).x;
        let lidar = c.sim.lidar();
        Ok(c.held
            .iter()
            .enumerate()
            .flat_map(|(k, &d)| {
                let (ex, ey) = lidar.endpoint([x[0], x[1], x[2]], k, d);
                [ex, ey]
            })
            .collect())
    }

    /// Car `car`'s recorded samples of the last `window` seconds up to the display time, packed
    /// as `[t, b, δ, a, slack]` per sample (b as recorded, against the scene of that time).
    pub fn history(&self, car: f64, window: f64) -> Result<Vec<f64>, SceneError> {
        let window = in_range("window", window, 0.0, f64::MAX)?;
        let c = self.car(car)?;
        let samples = c.sim.samples();
        let (from, to) = (self.display - window, self.display + 1e-9);
        let lo = samples.partition_point(|s| s.t < from);
        let hi = samples.partition_point(|s| s.t <= to);
        Ok(samples[lo..hi]
            .iter()
            .flat_map(|s| [s.t, s.b, s.u[0], s.u[1], s.slack])
            .collect())
    }

    /// Car `car`'s time per control period (LiDAR cast and integration) for the last periods
    /// with the current solver, oldest first, ms, as measured with `performance.now()`.
    pub fn step_times(&self, car: f64) -> Result<Vec<f64>, SceneError> {
        Ok(self.car(car)?.step_ms.iter().copied().collect())
    }
}

/// Runs one round of `controller` (`"node"` or `"dcbf"`) with `solver` and LiDAR noise `noise`
/// from the start drawn with `seed`, in the page's default barrier mode (`"footprint"`), and
/// returns the time of each of its first `periods` control periods (the LiDAR cast and the
/// integration, as [`Scene`] times them), ms. The benchmark behind the page's step-time
/// figure.
pub fn time_control_periods(
    models: &Models,
    controller: &str,
    solver: &str,
    noise: f64,
    seed_value: f64,
    periods: f64,
) -> Result<Vec<f64>, SceneError> {
    time_control_periods_in(
        models,
        DEFAULT_BARRIER.name(),
        controller,
        solver,
        noise,
        seed_value,
        periods,
    )
}

/// [`time_control_periods`] in barrier mode `barrier` (`"footprint"` or `"disk"`).
pub fn time_control_periods_in(
    models: &Models,
    barrier: &str,
    controller: &str,
    solver: &str,
    noise: f64,
    seed_value: f64,
    periods: f64,
) -> Result<Vec<f64>, SceneError> {
    let mode = barrier_mode(barrier)?;
    let periods = count("periods", periods, ROUND_PERIODS)?;
    let (controller, policy) = match controller {
        "node" => (Controller::NeuralOde, &models.node),
        "dcbf" => (Controller::Dcbf, &models.dcbf),
        other => {
            return Err(SceneError::Argument(format!(
                "controller = {other:?}: must be \"node\" or \"dcbf\""
            )))
        }
    };
    let case = CaseStudy {
        periods,
        ..CaseStudy::default()
    };
    let gains = models.dcbf.config().gains.p;
    let shared = Shared {
        scenario: Scene::sampled(&case, gains, seed(seed_value)?)?,
        case,
        noise: in_range("noise", noise, 0.0, 1.0)?,
        method: method(solver)?,
        safety: safety(mode),
    };
    let mut car = Car::new(
        controller,
        ReferenceSpec::Policy(Box::new(policy.clone())),
        &shared,
    )?;
    for _ in 0..periods {
        car.period();
        if let Some(e) = &car.error {
            return Err(core(e));
        }
    }
    Ok(car.step_ms.into_iter().collect())
}
