//! What the page reads of a [`crate::Scene`], with names: each reading is a plain struct that
//! [`crate::Simulation`] hands to JavaScript as an object (`serde-wasm-bindgen`), and that Rust
//! callers (the tests, natively) read through the scene's `read_*` methods. Flat typed arrays
//! remain only where volume matters: a car's history, its LiDAR scan and rays, its step times.

use dcbf_core::filter::QpView;
use serde::Serialize;
use wasm_bindgen::prelude::*;

/// A reading as a JavaScript object (`null` for `None`, plain objects for structs).
pub(crate) fn to_js(value: &impl Serialize, what: &str) -> Result<JsValue, JsError> {
    value
        .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(|e| JsError::new(&format!("{what}: {e}")))
}

/// An ego car's pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Pose {
    /// Position, m.
    pub px: f64,
    /// Position, m.
    pub py: f64,
    /// Heading, rad.
    pub theta: f64,
    /// Speed, m/s.
    pub v: f64,
}

/// An ego car's controls.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Controls {
    /// Steering angle, rad.
    pub delta: f64,
    /// Acceleration, m/s².
    pub a: f64,
}

/// A car's QP status (all zero without a filter).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct QpStatusReading {
    /// Relaxed at the shown sample (or in the answer to a live change).
    pub relaxed: bool,
    /// Its slack (0 when solved).
    pub slack: f64,
    /// Recorded samples of the round whose QP was relaxed.
    pub relaxed_samples: usize,
    /// The largest slack of the round.
    pub max_slack: f64,
}

/// A car's contacts with the preceding vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ContactReading {
    /// Recorded samples of the round at which its rectangle touched the vehicle's.
    pub samples: usize,
    /// Touching at the shown sample.
    pub touching: bool,
}

/// One car at the display time ([`crate::Scene::read_cars`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct CarReading {
    /// `"node"` (the neural ODE, or the unfiltered driver), `"dcbf"` or `"nmpc"`.
    pub controller: &'static str,
    /// Where it is.
    pub pose: Pose,
    /// Its controls.
    pub controls: Controls,
    /// `b` against the vehicle as it is now (after a drop: at once), m².
    pub b: f64,
    /// The round's smallest recorded `b`, m².
    pub min_b: f64,
    /// The round's smallest recorded `b_q` of the barrier mode's items, m².
    pub min_b_items: f64,
    /// Its QP.
    pub qp: QpStatusReading,
    /// Its contacts.
    pub contacts: ContactReading,
    /// Why it stopped, if it did.
    pub error: Option<String>,
}

/// One of the dCBF car's safety items (one dCBF row each).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ItemReading {
    /// `"front-left"`, `"front-right"`, `"rear-left"`, `"rear-right"` or `"centre"`.
    pub name: &'static str,
    /// The point, m.
    pub x: f64,
    /// The point, m.
    pub y: f64,
    /// Its barrier against the vehicle as it is now, m².
    pub b: f64,
    /// Its row was active in the shown QP.
    pub active: bool,
}

/// A disk.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Circle {
    /// Centre, m.
    pub cx: f64,
    /// Centre, m.
    pub cy: f64,
    /// Radius, m.
    pub radius: f64,
}

/// How many rows of each kind were active in the shown QP.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ActiveRows {
    /// dCBF rows.
    pub barrier: usize,
    /// Control-bound rows.
    pub bound: usize,
    /// Feasibility rows.
    pub feasibility: usize,
}

/// The dCBF car's feasibility layer.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct FeasibilityReading {
    /// The backup law in force (its index in the library), `None` before the first period.
    pub law_index: Option<usize>,
    /// Its name (empty before the first period).
    pub law: String,
    /// Its score at the last period's start (`≥ 0`: certified).
    pub score: Option<f64>,
    /// Periods of the round that started uncertified.
    pub uncertified_periods: usize,
    /// Feasibility rows in the last QP solved.
    pub rows: usize,
}

/// The dCBF car's rows at the display time ([`crate::Scene::read_rows`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct RowsReading {
    /// `"footprint"` or `"disk"`.
    pub mode: &'static str,
    /// Its items, in the order of its dCBF rows.
    pub items: Vec<ItemReading>,
    /// The disk the items are kept outside.
    pub item_disk: Circle,
    /// The active rows.
    pub active: ActiveRows,
    /// The feasibility layer.
    pub feasibility: FeasibilityReading,
}

/// The preceding vehicle at the display time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct VehicleReading {
    /// Centre, m.
    pub cx: f64,
    /// Centre, m.
    pub cy: f64,
    /// Length, m.
    pub length: f64,
    /// Width, m.
    pub width: f64,
    /// Speed along +x, m/s.
    pub speed: f64,
}

/// The control bounds `|δ| ≤ δ_max`, `|a| ≤ a_max`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct Bounds {
    /// rad.
    pub delta_max: f64,
    /// m/s².
    pub accel_max: f64,
}

/// The dCBF car's QP, whole ([`crate::Scene::read_qp`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct QpPanel {
    /// The sample's time, s.
    pub t: f64,
    /// The answer to a live change (not a recorded sample).
    pub live: bool,
    /// The backup law in force (empty without the feasibility layer).
    pub law: String,
    /// `y`, `ŷ`, the rows and the slack.
    #[serde(flatten)]
    pub qp: QpView,
}

/// One car's counts over the rounds since the driver was last toggled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct Tally {
    /// Rounds that ran at least one period (the current one included).
    pub rounds: usize,
    /// Recorded 0.01 s samples.
    pub samples: usize,
    /// Samples with `b < 0`.
    pub unsafe_samples: usize,
    /// Samples at which the car's rectangle touched the vehicle's.
    pub contacts: usize,
}

/// The dCBF filter's gains.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct GainsReading {
    /// The class-K gains in use.
    pub p: [f64; 2],
    /// The shipped dCBF model's (what it was trained with).
    pub model_p: [f64; 2],
    /// `ϑp` at the shown sample.
    pub theta_p: f64,
    /// The fixed `ϑp`, or `None` when the model's head gives it.
    pub theta_p_fixed: Option<f64>,
}

#[wasm_bindgen(typescript_custom_section)]
const READINGS_TS: &'static str = r#"
/** A car at the display time (`Simulation.cars()`). */
export interface CarReading {
  controller: "node" | "dcbf" | "nmpc";
  pose: { px: number; py: number; theta: number; v: number };
  controls: { delta: number; a: number };
  b: number;
  minB: number;
  minBItems: number;
  qp: { relaxed: boolean; slack: number; relaxedSamples: number; maxSlack: number };
  contacts: { samples: number; touching: boolean };
  error: string | null;
}
export interface Circle { cx: number; cy: number; radius: number }
/** The dCBF car's rows (`Simulation.rows()`). */
export interface RowsReading {
  mode: "footprint" | "disk";
  items: { name: string; x: number; y: number; b: number; active: boolean }[];
  itemDisk: Circle;
  active: { barrier: number; bound: number; feasibility: number };
  feasibility: { lawIndex: number | null; law: string; score: number | null; uncertifiedPeriods: number; rows: number };
}
export interface VehicleReading { cx: number; cy: number; length: number; width: number; speed: number }
export interface Bounds { deltaMax: number; accelMax: number }
export type RowRole =
  | { kind: "barrier"; item: number }
  | { kind: "bound"; control: number; upper: boolean }
  | { kind: "feasibility"; index: number };
/** One row `g · ŷ ≤ h` of the dCBF car's QP. */
export interface QpRow { g: number[]; h: number; role: RowRole; active: boolean; loosened: number | null }
/** The dCBF car's QP, whole (`Simulation.qpView()`). */
export interface QpPanel { t: number; live: boolean; law: string; y: number[]; yhat: number[]; rows: QpRow[]; slack: number | null }
export interface Tally { rounds: number; samples: number; unsafeSamples: number; contacts: number }
export interface GainsReading { p: [number, number]; modelP: [number, number]; thetaP: number; thetaPFixed: number | null }
/** The safety filter's answer (`SafetyFilter.filter()`). */
export interface FilterAnswer { yhat: [number, number]; relaxed: boolean; slack: number }
/** A scenario file's JSON shape (the README's *Command line* section), as an object. */
export interface ScenarioFile { scenarios: object[] }
"#;
