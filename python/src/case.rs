//! The case study from Python: its safety filter, its closed-loop simulation, and model files
//! (read, evaluated, written).

use crate::error;
use dcbf_core::filter::DcbfFilter;
use dcbf_core::hocbf::{BarrierMode, BicycleItems};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::Sample;
use dcbf_core::nmpc::NmpcConfig;
use dcbf_core::policy::{Kind, ModelConfig, Policy};
use dcbf_core::prelude::{CaseStudy, Method};
use dcbf_core::safety::Safety;
use dcbf_core::scenario::{sample_scenarios, scenarios_to_json, ScenarioSpec};
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1};
use pyo3::prelude::*;
use std::path::{Path, PathBuf};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Filter>()?;
    m.add_class::<Simulation>()?;
    m.add_class::<Model>()?;
    m.add_function(wrap_pyfunction!(write_model, m)?)?;
    m.add_function(wrap_pyfunction!(scenarios, m)?)?;
    m.add("SAMPLE_COLUMNS", SAMPLE_COLUMNS.to_vec())?;
    Ok(())
}

/// The core's serde structs reach Python as JSON text (the Python side parses it).
fn to_json(value: &impl serde::Serialize) -> PyResult<String> {
    serde_json::to_string(value).map_err(error)
}

fn finite<const N: usize>(name: &str, v: &[f64]) -> PyResult<[f64; N]> {
    if v.len() != N || v.iter().any(|x| !x.is_finite()) {
        return Err(error(format!(
            "{name}: expected {N} finite numbers, got {v:?}"
        )));
    }
    Ok(std::array::from_fn(|i| v[i]))
}

/// The safety setting: barrier mode by name and the feasibility layer on or off.
fn safety(barrier: &str, feasibility: bool) -> PyResult<Safety> {
    let mode = BarrierMode::parse(barrier).ok_or_else(|| {
        error(format!(
            "barrier '{barrier}': expected 'disk' or 'footprint'"
        ))
    })?;
    let default = Safety::default();
    Ok(Safety {
        barrier: mode,
        feasibility: if feasibility {
            default.feasibility
        } else {
            None
        },
    })
}

/// The case study with the chain's gains `p` and dCBF gain `theta_p`, checked.
fn case(p: Option<[f64; 2]>, theta_p: Option<f64>) -> PyResult<CaseStudy> {
    let default = CaseStudy::default();
    let cs = CaseStudy {
        p: p.unwrap_or(default.p),
        theta_p: theta_p.unwrap_or(default.theta_p),
        ..default
    };
    cs.validate().map_err(error)?;
    Ok(cs)
}

/// The case study's dCBF safety filter (the one the simulator deploys) around preceding
/// vehicles, each `(x, y, speed)` at `t = 0` moving along +x.
#[pyclass(module = "dcbf._dcbf")]
#[derive(Debug)]
pub struct Filter {
    inner: DcbfFilter<BicycleItems>,
}

#[pymethods]
impl Filter {
    #[new]
    #[pyo3(signature = (obstacles, *, p=None, theta_p=None, barrier="disk", feasibility=true))]
    fn new(
        obstacles: Vec<(f64, f64, f64)>,
        p: Option<[f64; 2]>,
        theta_p: Option<f64>,
        barrier: &str,
        feasibility: bool,
    ) -> PyResult<Self> {
        if obstacles.is_empty() {
            return Err(error("obstacles: give at least one (x, y, speed)"));
        }
        let cs = case(p, theta_p)?;
        let obstacles = obstacles
            .iter()
            .enumerate()
            .map(|(i, &(x, y, v))| {
                finite::<3>(&format!("obstacles[{i}]"), &[x, y, v])
                    .map(|[x, y, v]| cs.obstacle(x, y, v))
            })
            .collect::<PyResult<Vec<_>>>()?;
        Ok(Self {
            inner: cs.safety_filter(&safety(barrier, feasibility)?, &obstacles),
        })
    }

    /// Starts a control period at `(x, u, t)` (the feasibility layer chooses its backup law).
    fn begin_period(&mut self, x: Vec<f64>, u: Vec<f64>, t: f64) -> PyResult<()> {
        self.inner.begin_period(&x, &u, t).map_err(error)
    }

    /// Filters `y` at `(x, u, t)`; returns the QP as solved as JSON (`y`, `yhat`, `rows`, `slack`)
    /// and each dCBF row's `ψ` chain.
    fn filter(
        &mut self,
        x: Vec<f64>,
        u: Vec<f64>,
        t: f64,
        y: Vec<f64>,
    ) -> PyResult<(String, String)> {
        if !t.is_finite() {
            return Err(error(format!("t = {t} is not a finite number")));
        }
        self.inner.filter(&x, &u, t, &y).map_err(error)?;
        let psi: Vec<&[f64]> = self
            .inner
            .last_rows
            .iter()
            .map(|r| r.psi.as_slice())
            .collect();
        Ok((to_json(&self.inner.view())?, to_json(&psi)?))
    }
}

/// `count` seeded scenarios from the default sampler inside the start set of `barrier` and
/// `feasibility` (the same as `trainer scenarios --count --seed`), as a scenario file's JSON.
#[pyfunction]
#[pyo3(signature = (count, seed, *, barrier="disk", feasibility=true))]
fn scenarios(count: usize, seed: u64, barrier: &str, feasibility: bool) -> PyResult<String> {
    if count == 0 {
        return Err(error("count must be at least 1"));
    }
    let found = sample_scenarios(
        &CaseStudy::default(),
        &safety(barrier, feasibility)?,
        count,
        seed,
    );
    if found.len() < count {
        return Err(error(format!(
            "the sampler found only {} safe starts",
            found.len()
        )));
    }
    Ok(scenarios_to_json(&found))
}

/// Columns of [`Simulation::samples`]: the core's sample row.
const SAMPLE_COLUMNS: [&str; 13] = Sample::COLUMNS;

/// One closed-loop episode of the case study.
#[pyclass(module = "dcbf._dcbf", unsendable)]
#[derive(Debug)]
pub struct Simulation {
    inner: dcbf_core::simulator::Simulation,
}

#[pymethods]
impl Simulation {
    /// `scenario`: one scenario entry as JSON text; `reference`: one of `ReferenceSpec::NAMED`
    /// ("adversarial", "random", "saturate-left", "saturate-right", "zero", "expert"), "held" (set by
    /// `drive`), or a [`Model`];
    /// `controller`: "dcbf", "node" or "nmpc".
    #[new]
    #[pyo3(signature = (scenario, reference, *, controller="dcbf", method="dopri5", noise=0.0, barrier="disk", feasibility=true))]
    fn new(
        scenario: &str,
        reference: &Bound<'_, PyAny>,
        controller: &str,
        method: &str,
        noise: f64,
        barrier: &str,
        feasibility: bool,
    ) -> PyResult<Self> {
        let safety = safety(barrier, feasibility)?;
        let spec: ScenarioSpec =
            serde_json::from_str(scenario).map_err(|e| error(format!("scenario: {e}")))?;
        let reference = if let Ok(model) = reference.cast::<Model>() {
            ReferenceSpec::Policy(Box::new(model.borrow().policy.clone()))
        } else {
            let name: String = reference
                .extract()
                .map_err(|_| error("reference: expected a name or a Model (dcbf.load_model)"))?;
            match name.as_str() {
                "held" => ReferenceSpec::Held,
                other => ReferenceSpec::named(other).ok_or_else(|| {
                    error(format!(
                        "reference '{other}': expected one of {}, held, or a Model",
                        ReferenceSpec::NAMED.join(", ")
                    ))
                })?,
            }
        };
        // A model's gains define its start set; the case study's otherwise.
        let mut cs = CaseStudy::default();
        if let ReferenceSpec::Policy(policy) = &reference {
            cs.p = policy.config().gains.p;
        }
        let scenario = spec.resolve_with(&cs, &safety, 0).map_err(error)?;
        let controller = match controller {
            "dcbf" => Controller::Dcbf,
            "node" => Controller::NeuralOde,
            "nmpc" => Controller::Nmpc(NmpcConfig::default()),
            other => {
                return Err(error(format!(
                    "controller '{other}': expected dcbf, node or nmpc"
                )))
            }
        };
        let cfg = SimConfig {
            case: CaseStudy::default(),
            lidar: LidarConfig {
                noise,
                ..LidarConfig::default()
            },
            method: Method::parse(method).map_err(error)?,
            controller,
            safety,
        };
        cfg.lidar.validate().map_err(error)?;
        let inner =
            dcbf_core::simulator::Simulation::new(cfg, &scenario, reference).map_err(error)?;
        Ok(Self { inner })
    }

    /// Runs one control period (0.1 s) and audits its samples.
    fn step(&mut self) -> PyResult<()> {
        self.inner.step().map_err(error)
    }

    /// Runs the episode to its end.
    fn run(&mut self) -> PyResult<()> {
        self.inner.run().map_err(error)
    }

    /// The held rate `y` (reference "held") or the driver's command for the coming periods.
    fn drive(&mut self, y: Vec<f64>) -> PyResult<()> {
        let y = finite::<2>("y", &y)?;
        self.inner.drive(y).map_err(error)
    }

    #[getter]
    fn done(&self) -> bool {
        self.inner.done()
    }

    #[getter]
    fn time(&self) -> f64 {
        self.inner.time()
    }

    #[getter]
    fn period(&self) -> usize {
        self.inner.period()
    }

    /// `(px, py, θ, v, δ, a)` now.
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.state().to_vec().into_pyarray(py)
    }

    /// The LiDAR scan the coming period's policy sees (cast at the period's start).
    fn scan<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.inner.sense().map_err(error)?;
        Ok(self.inner.scan().to_vec().into_pyarray(py))
    }

    /// Every audited 0.01 s sample so far, one row each, columns `SAMPLE_COLUMNS`.
    fn samples<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let s = self.inner.samples();
        let rows: Vec<f64> = s.iter().flat_map(|s| s.row()).collect();
        rows.into_pyarray(py)
            .reshape([s.len(), SAMPLE_COLUMNS.len()])
    }

    /// The episode's metrics so far, as JSON.
    fn metrics(&self) -> PyResult<String> {
        to_json(&self.inner.metrics())
    }
}

/// A model folder's network (`model.json` + `model.safetensors`).
#[pyclass(module = "dcbf._dcbf", unsendable)]
#[derive(Debug)]
pub struct Model {
    policy: Policy,
}

fn read(path: &Path) -> PyResult<Vec<u8>> {
    std::fs::read(path).map_err(|e| error(format!("{}: {e}", path.display())))
}

#[pymethods]
impl Model {
    /// Reads the model in folder `dir`; a bad file is an error that names it.
    #[staticmethod]
    fn load(dir: PathBuf) -> PyResult<Self> {
        let json = read(&dir.join("model.json"))?;
        let weights = read(&dir.join("model.safetensors"))?;
        let policy = Policy::from_bytes(&json, &weights)
            .map_err(|e| error(format!("{}: {e}", dir.display())))?;
        Ok(Self { policy })
    }

    /// `model.json` as JSON text.
    fn config(&self) -> String {
        self.policy.config().to_json()
    }

    /// The kind, "dcbf" or "node".
    #[getter]
    fn kind(&self) -> &'static str {
        match self.policy.config().kind {
            Kind::Dcbf => "dcbf",
            Kind::Node => "node",
        }
    }

    #[getter]
    fn input_dim(&self) -> usize {
        self.policy.input_dim()
    }

    /// `(y, ϑp)` for one raw input (the LiDAR's rays, then `δ, a, θ, v`), in f32 as deployed.
    fn forward(&mut self, input: PyReadonlyArray1<'_, f32>) -> PyResult<([f32; 2], f32)> {
        let input = input
            .as_slice()
            .map_err(|_| error("input must be C-contiguous"))?;
        let out = self.policy.forward(input).map_err(error)?;
        Ok((out.y, out.theta_p))
    }
}

/// Writes a model folder from `model.json`'s text and the tensors `(name, shape, f32 values)`:
/// checked by reading it back (the same checks as every reader), then written atomically;
/// an existing model is replaced only with `force`.
#[pyfunction]
#[pyo3(signature = (dir, config, tensors, force=false))]
fn write_model(
    dir: PathBuf,
    config: &str,
    tensors: Vec<(String, Vec<usize>, PyReadonlyArray1<'_, f32>)>,
    force: bool,
) -> PyResult<()> {
    let config = ModelConfig::from_json(config.as_bytes()).map_err(error)?;
    let mut bytes = Vec::with_capacity(tensors.len());
    for (name, shape, values) in &tensors {
        let values = values
            .as_slice()
            .map_err(|_| error(format!("{name} must be C-contiguous")))?;
        bytes.push((
            name.as_str(),
            shape.clone(),
            values
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect::<Vec<u8>>(),
        ));
    }
    let views = bytes
        .iter()
        .map(|(name, shape, b)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                .map(|v| (*name, v))
                .map_err(|e| error(format!("{name}: {e}")))
        })
        .collect::<PyResult<Vec<_>>>()?;
    let weights = safetensors::serialize(views, None).map_err(error)?;
    let json = config.to_json();
    Policy::from_bytes(json.as_bytes(), &weights).map_err(error)?;
    write_folder(
        &dir,
        &[
            ("model.json", json.as_bytes()),
            ("model.safetensors", &weights),
        ],
        force,
    )
}

/// Writes `files` into `dir` (created if missing): each to a temporary name first, then renamed,
/// so a reader never sees half a file; existing files are kept unless `force`.
fn write_folder(dir: &Path, files: &[(&str, &[u8])], force: bool) -> PyResult<()> {
    let io = |e: std::io::Error, p: &Path| error(format!("{}: {e}", p.display()));
    if !force {
        if let Some((name, _)) = files.iter().find(|(name, _)| dir.join(name).exists()) {
            return Err(error(format!(
                "{} exists: pass force=True to replace it",
                dir.join(name).display()
            )));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| io(e, dir))?;
    for (name, bytes) in files {
        let tmp = dir.join(format!(".{name}.tmp"));
        std::fs::write(&tmp, bytes).map_err(|e| io(e, &tmp))?;
        let path = dir.join(name);
        std::fs::rename(&tmp, &path).map_err(|e| io(e, &path))?;
    }
    Ok(())
}
