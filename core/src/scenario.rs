//! Scenario files (format in the README's *Command line* section): the initial conditions of closed-loop episodes, parsed from bytes.
//!
//! ```json
//! {"scenarios": [{"ego": {"px": -30, "py": 0, "theta": 0, "v": 20},
//!                 "obstacle": {"x": 0, "y": 0, "v": 10}, "seed": 7}]}
//! ```
//!
//! `obstacle.y` is its lane centre and `x` its centre at `t = 0`. Optional fields take the case
//! study's defaults (`theta = 0`, `v = v_des`, `delta = a = 0`, obstacle at the origin with speed
//! `v0`, `seed` = the entry's index); unknown fields are an error. Every entry is checked — finite
//! numbers, and the guarantee's start set at `t = 0` ([`crate::safety`]: the chain `b > 0`,
//! `ψ1 ≥ 0`, `ψ2 ≥ 0` of every item, and a backup manoeuvre that certifies the QP's feasibility)
//! — before anything runs, and an invalid entry is reported with its index and the reason.

use crate::config::CaseStudy;
use crate::safety::Safety;
use crate::sampler::Start;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a scenario file was rejected.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ScenarioError {
    /// Not a JSON document of the expected shape.
    #[error("scenario file: {0}")]
    Json(String),
    /// One entry is invalid.
    #[error("scenario {index}: {reason}")]
    Entry {
        /// 0-based index in the file.
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The file holds no scenario.
    #[error("scenario file holds no scenario")]
    Empty,
}

/// The ego's initial state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoSpec {
    /// x position, m.
    pub px: f64,
    /// y position, m (lane centre 0, overtaking lane +y).
    pub py: f64,
    /// Heading, rad.
    #[serde(default)]
    pub theta: Option<f64>,
    /// Speed, m/s.
    #[serde(default)]
    pub v: Option<f64>,
    /// Initial steering angle, rad.
    #[serde(default)]
    pub delta: Option<f64>,
    /// Initial acceleration, m/s².
    #[serde(default)]
    pub a: Option<f64>,
}

/// The preceding vehicle at `t = 0`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Centre x at `t = 0`, m.
    #[serde(default)]
    pub x: Option<f64>,
    /// Lane centre, m.
    #[serde(default)]
    pub y: Option<f64>,
    /// Speed along +x, m/s.
    #[serde(default)]
    pub v: Option<f64>,
}

/// One entry of a scenario file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    /// The ego.
    pub ego: EgoSpec,
    /// The preceding vehicle.
    #[serde(default)]
    pub obstacle: ObstacleSpec,
    /// Seed of the episode's random draws (LiDAR noise, random reference).
    #[serde(default)]
    pub seed: Option<u64>,
    /// More preceding vehicles (each needs its `x`); every one gets its own disk, dCBF row and
    /// LiDAR rectangle.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_obstacles: Vec<ObstacleSpec>,
}

/// A validated scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// The initial condition (with the first obstacle).
    pub start: Start,
    /// Seed of the episode's random draws.
    pub seed: u64,
    /// The other obstacles.
    pub extra_obstacles: Vec<crate::obstacle::Obstacle>,
}

impl Scenario {
    /// A scenario with one obstacle.
    pub fn new(start: Start, seed: u64) -> Self {
        Self {
            start,
            seed,
            extra_obstacles: Vec::new(),
        }
    }

    /// Every obstacle, the first one first.
    pub fn obstacles(&self) -> Vec<crate::obstacle::Obstacle> {
        std::iter::once(self.start.obstacle)
            .chain(self.extra_obstacles.iter().copied())
            .collect()
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    scenarios: Vec<serde_json::Value>,
}

#[derive(Serialize)]
struct FileOut<'a> {
    scenarios: &'a [ScenarioSpec],
}

impl ScenarioSpec {
    /// The spec of a validated scenario, every field explicit.
    pub fn from_scenario(s: &Scenario) -> Self {
        let st = &s.start;
        Self {
            ego: EgoSpec {
                px: st.x[0],
                py: st.x[1],
                theta: Some(st.x[2]),
                v: Some(st.x[3]),
                delta: Some(st.u[0]),
                a: Some(st.u[1]),
            },
            obstacle: ObstacleSpec {
                x: Some(st.obstacle.x0),
                y: Some(st.obstacle.y0),
                v: Some(st.obstacle.vx),
            },
            seed: Some(s.seed),
            extra_obstacles: s
                .extra_obstacles
                .iter()
                .map(|o| ObstacleSpec {
                    x: Some(o.x0),
                    y: Some(o.y0),
                    v: Some(o.vx),
                })
                .collect(),
        }
    }

    /// Applies the defaults and checks the entry (`index` is its place in the file) against the
    /// default [`Safety`] (the disk with the feasibility layer).
    pub fn resolve(&self, cs: &CaseStudy, index: usize) -> Result<Scenario, ScenarioError> {
        self.resolve_with(cs, &Safety::default(), index)
    }

    /// Applies the defaults and checks the entry against the start set of `safety`.
    pub fn resolve_with(
        &self,
        cs: &CaseStudy,
        safety: &Safety,
        index: usize,
    ) -> Result<Scenario, ScenarioError> {
        let entry = |reason: String| ScenarioError::Entry { index, reason };
        let e = &self.ego;
        let o = &self.obstacle;
        let fields = [
            ("ego.px", Some(e.px)),
            ("ego.py", Some(e.py)),
            ("ego.theta", e.theta),
            ("ego.v", e.v),
            ("ego.delta", e.delta),
            ("ego.a", e.a),
            ("obstacle.x", o.x),
            ("obstacle.y", o.y),
            ("obstacle.v", o.v),
        ];
        for (name, value) in fields {
            if let Some(v) = value {
                if !v.is_finite() {
                    return Err(entry(format!("{name} = {v} is not a finite number")));
                }
            }
        }
        let x = [e.px, e.py, e.theta.unwrap_or(0.0), e.v.unwrap_or(cs.v_des)];
        let u = [e.delta.unwrap_or(0.0), e.a.unwrap_or(0.0)];
        if x[3] < 0.0 {
            return Err(entry(format!("ego.v = {} must be >= 0", x[3])));
        }
        if u[0].abs() > cs.delta_max || u[1].abs() > cs.accel_max {
            return Err(entry(format!(
                "initial controls ({}, {}) outside the bounds |delta| <= {}, |a| <= {}",
                u[0], u[1], cs.delta_max, cs.accel_max
            )));
        }
        let obstacle = cs.obstacle(
            o.x.unwrap_or(0.0),
            o.y.unwrap_or(0.0),
            o.v.unwrap_or(cs.obstacle_speed),
        );
        let mut extra = Vec::with_capacity(self.extra_obstacles.len());
        for (j, e) in self.extra_obstacles.iter().enumerate() {
            let x0 =
                e.x.ok_or_else(|| entry(format!("extra_obstacles[{j}].x is required")))?;
            for (name, v) in [("x", Some(x0)), ("y", e.y), ("v", e.v)] {
                if let Some(v) = v.filter(|v| !v.is_finite()) {
                    return Err(entry(format!(
                        "extra_obstacles[{j}].{name} = {v} is not a finite number"
                    )));
                }
            }
            extra.push(cs.obstacle(x0, e.y.unwrap_or(0.0), e.v.unwrap_or(cs.obstacle_speed)));
        }
        let all: Vec<_> = std::iter::once(obstacle)
            .chain(extra.iter().copied())
            .collect();
        cs.check_start(safety, &x, &u, &all, cs.p)
            .map_err(|e| entry(e.to_string()))?;
        Ok(Scenario {
            start: Start { x, u, obstacle },
            seed: self.seed.unwrap_or(index as u64),
            extra_obstacles: extra,
        })
    }
}

/// `count` seeded scenarios from the default [`StartSampler`](crate::sampler::StartSampler)
/// inside the start set of `safety` (fewer when the sampler runs out of tries); scenario `i`
/// gets the episode seed `seed · 100000 + i`. The one convention `trainer scenarios`, `trainer
/// eval --count --seed` and the Python package share.
pub fn sample_scenarios(cs: &CaseStudy, safety: &Safety, count: usize, seed: u64) -> Vec<Scenario> {
    let sampler = crate::sampler::StartSampler {
        safety: safety.clone(),
        ..crate::sampler::StartSampler::default()
    };
    sampler
        .sample_many(cs, seed, count)
        .into_iter()
        .enumerate()
        .map(|(i, start)| Scenario::new(start, seed.wrapping_mul(100_000).wrapping_add(i as u64)))
        .collect()
}

/// Parses and validates a whole scenario file against the default [`Safety`]; the first invalid
/// entry rejects it.
pub fn parse_scenarios(bytes: &[u8], cs: &CaseStudy) -> Result<Vec<Scenario>, ScenarioError> {
    parse_scenarios_with(bytes, cs, &Safety::default())
}

/// The entries of a scenario file, each parsed and checked against `safety` on its own (so that
/// a caller can skip the invalid ones); a malformed file is an error.
pub fn parse_scenario_entries(
    bytes: &[u8],
    cs: &CaseStudy,
    safety: &Safety,
) -> Result<Vec<Result<Scenario, ScenarioError>>, ScenarioError> {
    let file: File =
        serde_json::from_slice(bytes).map_err(|e| ScenarioError::Json(e.to_string()))?;
    if file.scenarios.is_empty() {
        return Err(ScenarioError::Empty);
    }
    Ok(file
        .scenarios
        .into_iter()
        .enumerate()
        .map(|(index, value)| {
            let spec: ScenarioSpec =
                serde_json::from_value(value).map_err(|e| ScenarioError::Entry {
                    index,
                    reason: e.to_string(),
                })?;
            spec.resolve_with(cs, safety, index)
        })
        .collect())
}

/// Parses and validates a whole scenario file against `safety`; the first invalid entry
/// rejects it.
pub fn parse_scenarios_with(
    bytes: &[u8],
    cs: &CaseStudy,
    safety: &Safety,
) -> Result<Vec<Scenario>, ScenarioError> {
    parse_scenario_entries(bytes, cs, safety)?
        .into_iter()
        .collect()
}

/// Writes scenarios as a scenario file (every field explicit).
pub fn scenarios_to_json(scenarios: &[Scenario]) -> String {
    let specs: Vec<ScenarioSpec> = scenarios.iter().map(ScenarioSpec::from_scenario).collect();
    serde_json::to_string_pretty(&FileOut { scenarios: &specs }).unwrap_or_default()
}
