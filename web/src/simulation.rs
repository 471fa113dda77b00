//! `Simulation`: the JavaScript binding of the page's [`Scene`]. Every method converts what
//! JavaScript hands in, calls the scene and converts back: errors to `JsError`s, readings to
//! plain objects (`serde-wasm-bindgen`, with the TypeScript interfaces of
//! [`crate::readings`]). The scene's maths and bookkeeping live in [`crate::scene`], which is
//! plain Rust and tested natively.

use crate::args::js;
use crate::models::Models;
use crate::readings::to_js;
use crate::scene::{self, Scene};
use wasm_bindgen::prelude::*;

/// The live demo: the neural-ODE car, the dCBF car and optionally the NMPC ghost, around one
/// preceding vehicle (see [`Scene`]).
#[wasm_bindgen]
#[derive(Debug)]
pub struct Simulation {
    scene: Scene,
}

impl Simulation {
    /// The scene behind the binding (its `read_*` methods give the readings as Rust structs).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
}

#[wasm_bindgen]
impl Simulation {
    /// A round from a start drawn by the case study's sampler with `seed` (which also seeds the
    /// LiDAR noise), in the `"footprint"` barrier mode.
    #[wasm_bindgen(constructor)]
    pub fn new(models: &Models, seed: f64) -> Result<Simulation, JsError> {
        Ok(Self {
            scene: Scene::new(models, seed).map_err(js)?,
        })
    }

    /// A round from the first entry of a scenario file (format in the README), in barrier mode
    /// `barrier` (`"footprint"` when omitted); its start is checked by core against that
    /// mode's start set (an error says which condition fails). `scenario` is the file as bytes
    /// (a `Uint8Array`), as text, or as an object of the file's JSON shape
    /// (`{scenarios: [...]}`).
    #[wasm_bindgen(js_name = fromScenario)]
    pub fn from_scenario(
        models: &Models,
        #[wasm_bindgen(unchecked_param_type = "Uint8Array | string | ScenarioFile")]
        scenario: JsValue,
        barrier: Option<String>,
    ) -> Result<Simulation, JsError> {
        let bytes = if let Some(text) = scenario.as_string() {
            text.into_bytes()
        } else if scenario.is_instance_of::<js_sys::Uint8Array>() {
            js_sys::Uint8Array::from(scenario).to_vec()
        } else if scenario.is_object() {
            let value: serde_json::Value = serde_wasm_bindgen::from_value(scenario)
                .map_err(|e| js(format!("scenario object: {e}")))?;
            serde_json::to_vec(&value).map_err(js)?
        } else {
            return Err(js(
                "scenario: expected the file's bytes (Uint8Array), its text or an object of its shape",
            ));
        };
        Ok(Self {
            scene: Scene::from_scenario_bytes(models, &bytes, barrier.as_deref()).map_err(js)?,
        })
    }

    /// A new round from a start drawn with `seed`; noise, solver, speed and ghost are kept.
    pub fn reset(&mut self, seed: f64) -> Result<(), JsError> {
        self.scene.reset(seed).map_err(js)
    }

    /// The current round again from its start (same seed).
    pub fn restart(&mut self) -> Result<(), JsError> {
        self.scene.restart().map_err(js)
    }

    /// Moves simulated time on by `dtWall` seconds of wall-clock time times the speed (at most
    /// 0.25 s of wall time per call), running the control periods that takes; returns how many.
    pub fn step(&mut self, dt_wall: f64) -> Result<u32, JsError> {
        self.scene.step(dt_wall).map_err(js)
    }

    /// Moves the preceding vehicle's centre to `(x, y)` (m) at the display time, for every car;
    /// inside a car's unsafe set the move is accepted and the dCBF answers with its relaxed QP.
    #[wasm_bindgen(js_name = setObstacle)]
    pub fn set_obstacle(&mut self, x: f64, y: f64) -> Result<(), JsError> {
        self.scene.set_obstacle(x, y).map_err(js)
    }

    /// Sets the preceding vehicle's speed along +x, m/s in `[0, 40]`.
    #[wasm_bindgen(js_name = setObstacleSpeed)]
    pub fn set_obstacle_speed(&mut self, v: f64) -> Result<(), JsError> {
        self.scene.set_obstacle_speed(v).map_err(js)
    }

    /// Sets the LiDAR noise level `q` in `[0, 1]` (0.4 is the paper's 40 %).
    #[wasm_bindgen(js_name = setNoise)]
    pub fn set_noise(&mut self, q: f64) -> Result<(), JsError> {
        self.scene.set_noise(q).map_err(js)
    }

    /// `"dopri5"` (adaptive) or `"fixed"` (`SAFE_FIXED`); the step-time record starts again.
    #[wasm_bindgen(js_name = setSolver)]
    pub fn set_solver(&mut self, name: &str) -> Result<(), JsError> {
        self.scene.set_solver(name).map_err(js)
    }

    /// How much faster than wall-clock time the simulation runs, in `(0, 20]`.
    #[wasm_bindgen(js_name = setSpeed)]
    pub fn set_speed(&mut self, factor: f64) -> Result<(), JsError> {
        self.scene.set_speed(factor).map_err(js)
    }

    /// Turns the NMPC ghost on or off (the round restarts from its start).
    #[wasm_bindgen(js_name = setGhost)]
    pub fn set_ghost(&mut self, on: bool) -> Result<(), JsError> {
        self.scene.set_ghost(on).map_err(js)
    }

    /// `"footprint"` or `"disk"`: the dCBF car's rows; a change restarts the round from its
    /// start (a start outside the new mode's set is an error, and the mode stays).
    #[wasm_bindgen(js_name = setBarrier)]
    pub fn set_barrier(&mut self, name: &str) -> Result<(), JsError> {
        self.scene.set_barrier(name).map_err(js)
    }

    /// The visitor as the network for both ego cars (the neural-ODE car unfiltered, the dCBF
    /// car through its filter), or the models again; the round restarts.
    #[wasm_bindgen(js_name = setDriver)]
    pub fn set_driver(&mut self, on: bool) -> Result<(), JsError> {
        self.scene.set_driver(on).map_err(js)
    }

    /// The driver's commands from the next period on: steering rate (rad/s, `|δ̇| ≤ 10`) and
    /// jerk (m/s³, `|ȧ| ≤ 100`); `0` lets that control return toward rest.
    pub fn drive(&mut self, steering_rate: f64, jerk: f64) -> Result<(), JsError> {
        self.scene.drive(steering_rate, jerk).map_err(js)
    }

    /// Fixes the dCBF filter's `ϑp` (in `[0.1, 20]`, live), or with `null` gives it back to the
    /// model's head.
    #[wasm_bindgen(js_name = setThetaP)]
    pub fn set_theta_p(&mut self, value: Option<f64>) -> Result<(), JsError> {
        self.scene.set_theta_p(value).map_err(js)
    }

    /// The dCBF filter's class-K gains `(p1, p2)`, each in `[0.1, 20]`; the round restarts.
    #[wasm_bindgen(js_name = setGains)]
    pub fn set_gains(&mut self, p1: f64, p2: f64) -> Result<(), JsError> {
        self.scene.set_gains(p1, p2).map_err(js)
    }

    /// `"footprint"` or `"disk"`.
    #[wasm_bindgen(getter)]
    pub fn barrier(&self) -> String {
        self.scene.barrier()
    }

    /// Whether the visitor drives.
    #[wasm_bindgen(getter)]
    pub fn driver(&self) -> bool {
        self.scene.driver()
    }

    /// Display time, s.
    #[wasm_bindgen(getter)]
    pub fn time(&self) -> f64 {
        self.scene.time()
    }

    /// Simulated time (the end of the last period run), s: at most 0.1 s ahead of `time`.
    #[wasm_bindgen(getter, js_name = simTime)]
    pub fn sim_time(&self) -> f64 {
        self.scene.sim_time()
    }

    /// Length of a round, s.
    #[wasm_bindgen(getter)]
    pub fn duration(&self) -> f64 {
        self.scene.duration()
    }

    /// Whether the round has run to its end.
    #[wasm_bindgen(getter)]
    pub fn finished(&self) -> bool {
        self.scene.finished()
    }

    /// The round's seed.
    #[wasm_bindgen(getter)]
    pub fn seed(&self) -> f64 {
        self.scene.seed()
    }

    /// The LiDAR noise level `q`.
    #[wasm_bindgen(getter)]
    pub fn noise(&self) -> f64 {
        self.scene.noise()
    }

    /// `"dopri5"` or `"fixed"`.
    #[wasm_bindgen(getter)]
    pub fn solver(&self) -> String {
        self.scene.solver()
    }

    /// The speed-up over wall-clock time.
    #[wasm_bindgen(getter)]
    pub fn speed(&self) -> f64 {
        self.scene.speed()
    }

    /// Whether the NMPC ghost runs.
    #[wasm_bindgen(getter)]
    pub fn ghost(&self) -> bool {
        self.scene.ghost()
    }

    /// Number of cars (2, or 3 with the ghost).
    #[wasm_bindgen(getter, js_name = carCount)]
    pub fn car_count(&self) -> usize {
        self.scene.car_count()
    }

    /// Rays of each car's LiDAR.
    #[wasm_bindgen(getter)]
    pub fn rays(&self) -> usize {
        self.scene.rays()
    }

    /// Every car at the display time (`CarReading[]`): `controller` (`"node"`, `"dcbf"`,
    /// `"nmpc"`), `pose {px, py, theta, v}`, `controls {delta, a}`, `b` against the vehicle as
    /// it is now (m²), the round's `minB` and `minBItems`, `qp {relaxed, slack,
    /// relaxedSamples, maxSlack}` (at the shown sample or the answer to a live change),
    /// `contacts {samples, touching}` and `error` (why it stopped, or `null`).
    #[wasm_bindgen(unchecked_return_type = "CarReading[]")]
    pub fn cars(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_cars(), "the cars")
    }

    /// The dCBF car's rows at the display time (`RowsReading`): `mode`, `items` (`{name, x, y,
    /// b, active}` in the order of their dCBF rows), `itemDisk {cx, cy, radius}`, `active
    /// {barrier, bound, feasibility}` and `feasibility {lawIndex, law, score,
    /// uncertifiedPeriods, rows}`.
    #[wasm_bindgen(unchecked_return_type = "RowsReading")]
    pub fn rows(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_rows(), "the rows")
    }

    /// The preceding vehicle at the display time (`{cx, cy, length, width, speed}`).
    #[wasm_bindgen(unchecked_return_type = "VehicleReading")]
    pub fn obstacle(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_obstacle(), "the vehicle")
    }

    /// The paper's safety disk at the display time (`{cx, cy, radius}`); `b < 0` inside it.
    #[wasm_bindgen(unchecked_return_type = "Circle")]
    pub fn disk(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_disk(), "the disk")
    }

    /// The control bounds (`{deltaMax, accelMax}`, rad and m/s²).
    #[wasm_bindgen(unchecked_return_type = "Bounds")]
    pub fn bounds(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_bounds(), "the bounds")
    }

    /// The dCBF car's whole QP at the display time, or its answer to a live change
    /// (`QpPanel`): `{t, live, law, y, yhat, rows: [{g, h, role, active, loosened}], slack}`;
    /// each row reads `g · ŷ ≤ h`, `role` is `{kind: "barrier", item}`, `{kind: "bound",
    /// control, upper}` or `{kind: "feasibility", index}`, `loosened` the bound a relaxed row
    /// was held to; `null` before the first sample.
    #[wasm_bindgen(js_name = qpView, unchecked_return_type = "QpPanel | null")]
    pub fn qp_view(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_qp(), "the QP view")
    }

    /// Each ego car's counts across the rounds since the driver was toggled (`Tally[]`:
    /// `{rounds, samples, unsafeSamples, contacts}`).
    #[wasm_bindgen(unchecked_return_type = "Tally[]")]
    pub fn tallies(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_tallies(), "the tallies")
    }

    /// The dCBF filter's gains (`{p, modelP, thetaP, thetaPFixed}`).
    #[wasm_bindgen(unchecked_return_type = "GainsReading")]
    pub fn gains(&self) -> Result<JsValue, JsError> {
        to_js(&self.scene.read_gains(), "the gains")
    }

    /// Car `car`'s LiDAR distances held over the current period, m.
    pub fn scan(&self, car: f64) -> Result<Vec<f64>, JsError> {
        self.scene.scan(car).map_err(js)
    }

    /// Car `car`'s LiDAR rays from its pose at the display time: `[x_k, y_k]` of each ray's end.
    #[wasm_bindgen(js_name = rayEnds)]
    pub fn ray_ends(&self, car: f64) -> Result<Vec<f64>, JsError> {
        self.scene.ray_ends(car).map_err(js)
    }

    /// Car `car`'s recorded samples of the last `window` seconds, `[t, b, δ, a, slack]` each.
    pub fn history(&self, car: f64, window: f64) -> Result<Vec<f64>, JsError> {
        self.scene.history(car, window).map_err(js)
    }

    /// Car `car`'s time per control period for the last periods with the current solver, ms.
    #[wasm_bindgen(js_name = stepTimes)]
    pub fn step_times(&self, car: f64) -> Result<Vec<f64>, JsError> {
        self.scene.step_times(car).map_err(js)
    }
}

/// The time of each of the first `periods` control periods of one round of `controller`
/// (`"node"` or `"dcbf"`) with `solver` and noise `noise` from the start of `seed`, in footprint
/// mode, ms: the benchmark behind the page's step-time figure.
#[wasm_bindgen(js_name = timeControlPeriods)]
pub fn time_control_periods(
    models: &Models,
    controller: &str,
    solver: &str,
    noise: f64,
    seed: f64,
    periods: f64,
) -> Result<Vec<f64>, JsError> {
    scene::time_control_periods(models, controller, solver, noise, seed, periods).map_err(js)
}

/// [`time_control_periods`] in barrier mode `barrier` (`"footprint"` or `"disk"`).
#[wasm_bindgen(js_name = timeControlPeriodsIn)]
pub fn time_control_periods_in(
    models: &Models,
    barrier: &str,
    controller: &str,
    solver: &str,
    noise: f64,
    seed: f64,
    periods: f64,
) -> Result<Vec<f64>, JsError> {
    scene::time_control_periods_in(models, barrier, controller, solver, noise, seed, periods)
        .map_err(js)
}
