//! The arguments of `trainer eval`: which controllers, solvers and scenarios.

use super::*;

/// Arguments of `trainer eval`.
#[derive(Clone, Debug, Args)]
pub struct EvalArgs {
    /// Folder holding the trained models `dcbf/` and `node/` (each model.json +
    /// model.safetensors).
    #[arg(long)]
    pub models: PathBuf,
    /// Scenario file (instead of --count/--seed).
    #[arg(long)]
    pub scenarios: Option<PathBuf>,
    /// Number of scenarios from the default sampler.
    #[arg(long, default_value_t = 100)]
    pub count: usize,
    /// Seed of the sampler (the default dataset's starts are seed 0's: test on others).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// LiDAR noise level q in [0, 1] (the paper's 40 %).
    #[arg(long, default_value_t = 0.4)]
    pub noise: f64,
    /// The controllers, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "nmpc,node,dcbf"
    )]
    pub controllers: Vec<ControllerKind>,
    /// The fixed-step integrators the learned controllers also run with, comma-separated:
    /// `safe` (`SAFE_FIXED`: ABM, 20 steps per period, the fixed-step mode that keeps the
    /// guarantee), `fixed_adams` (what torchdiffeq's `fixed_adams` does when called once per
    /// period, as the paper ran it: one 3/8-rule RK4 step), or `<rk4|rk38|abm|euler>x<N>` (N
    /// steps per period, e.g. `rk4x1`); `none` for the adaptive solver alone.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "safe,fixed_adams,rk4x1",
        value_parser = FixedSolver::parse
    )]
    pub fixed: Vec<FixedSolver>,
    /// The dCBF's barrier mode and feasibility rows (the neural ODE and the NMPC do not use
    /// them); the scenarios are checked against, or sampled inside, its start set, and in
    /// footprint mode every CSV gets a b_footprint column.
    #[command(flatten)]
    pub safety: SafetyArgs,
    /// The scenario shown in the profile and road plots (0-based index).
    #[arg(long, default_value_t = 0)]
    pub plot_scenario: usize,
    /// The expert dataset the models were trained on: also plot the paper's Fig. 2b, both
    /// models' controls in open loop against the expert's on its validation episode (the
    /// last), into open_loop.{svg,png} with open_loop.json (the RMSE per control).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Write into an output folder that already holds data.
    #[arg(long)]
    pub force: bool,
}

/// A fixed-step integrator of the table (see [`EvalArgs::fixed`]).
#[derive(Clone, Debug, PartialEq)]
pub struct FixedSolver {
    /// Its name: the suffix of the run's folder under `episodes/` (`dcbf-safe`).
    pub name: String,
    /// The method (`None` for `none`: no fixed-step run).
    pub method: Option<Method>,
}

impl FixedSolver {
    /// Parses `safe`, `fixed_adams`, `none` or `<rk4|rk38|abm|euler>x<N>` (core's
    /// [`Method::parse`]; dopri5 is the table's adaptive row, not a fixed one).
    pub fn parse(s: &str) -> Result<Self, String> {
        let method = match s {
            "none" => None,
            "safe" => Some(Method::SAFE_FIXED),
            "fixed_adams" => Some(Method::Rk38 { substeps: 1 }),
            "dopri5" => {
                return Err(format!(
                    "{s:?}: dopri5 is the adaptive row every table has; expected safe, fixed_adams, none or <rk4|rk38|abm|euler>x<steps>"
                ))
            }
            _ => Some(Method::parse(s).map_err(|e| {
                if e.contains("at least one step") {
                    e
                } else {
                    format!(
                        "{s:?}: expected safe, fixed_adams, none or <rk4|rk38|abm|euler>x<steps> (e.g. rk4x1)"
                    )
                }
            })?),
        };
        Ok(Self {
            name: s.to_string(),
            method,
        })
    }

    /// How the table names it.
    pub fn label(name: &str) -> String {
        match name {
            "safe" => "`SAFE_FIXED` (ABM, 20 steps)".into(),
            "fixed_adams" => "fixed_adams × 1 (one 3/8-rule RK4 step)".into(),
            other => match other.split_once('x') {
                Some((kind, n)) => format!("{} × {n}", kind.to_uppercase()),
                None => other.into(),
            },
        }
    }
}
