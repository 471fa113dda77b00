//! The arguments of `trainer train` and their checks.

use super::*;

/// Which model to train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelArg {
    /// The neural ODE baseline, `u̇ = y`.
    Node,
    /// The dCBF model, `u̇ = BarrierNet(x, u, y)`.
    Dcbf,
}

/// The ODE solver of a training period.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrainSolver {
    /// Adaptive Dormand–Prince 5(4), dcbf-core's default tolerances (rtol 1e-4, atol 1e-6).
    Dopri5,
    /// Classical RK4 with --substeps equal steps per period.
    Rk4,
}

/// How ϑp is trained (dCBF only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ThetaArg {
    /// An output of the network: ϑp adapts to the observation.
    Head,
    /// One trainable positive constant.
    Param,
    /// The case study's constant, not trained (an ablation).
    Fixed,
}

/// `--observation`: the state inputs after the LiDAR block.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObservationArg {
    /// The paper's `(δ, a, θ, v)`.
    #[default]
    Paper,
    /// The paper's and the lateral offset `py` from the lane's centre, `(δ, a, py, θ, v)`.
    Lane,
}

impl ObservationArg {
    /// The core's observation.
    pub fn observation(self) -> dcbf_core::policy::Observation {
        match self {
            Self::Paper => dcbf_core::policy::Observation::Paper,
            Self::Lane => dcbf_core::policy::Observation::Lane,
        }
    }

    /// The argument that names `observation`.
    pub fn of(observation: dcbf_core::policy::Observation) -> Self {
        match observation {
            dcbf_core::policy::Observation::Paper => Self::Paper,
            dcbf_core::policy::Observation::Lane => Self::Lane,
        }
    }
}

/// Arguments of `trainer train`.
#[derive(Clone, Debug, Args, Serialize, Deserialize)]
pub struct TrainArgs {
    /// Dataset folder written by `trainer generate`.
    #[arg(long)]
    pub data: PathBuf,
    /// The model to train.
    #[arg(long, value_enum)]
    pub model: ModelArg,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Passes over the training sequences.
    #[arg(long, default_value_t = 30)]
    pub epochs: usize,
    /// The ODE solver of each period.
    #[arg(long, value_enum, default_value = "rk4")]
    pub solver: TrainSolver,
    /// Fixed RK4 steps per 0.1 s period (the paper trains with one; `simulate` and `audit`
    /// default to 10, their accurate setting).
    #[arg(long, default_value_t = 1)]
    pub substeps: usize,
    /// Seed of the weights, the shuffling and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sequences per batch (the paper: 20).
    #[arg(long, default_value_t = 20)]
    pub batch: usize,
    /// Periods per sequence (the paper: 10).
    #[arg(long, default_value_t = 10)]
    pub seq: usize,
    /// RMSprop learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// RMSprop learning rate of the class-K gains (dCBF only; default: --lr). RMSprop moves
    /// a parameter by about its learning rate per step whatever its gradient's size, so at
    /// 1e-3 the gains move slowly (from 2 to 2.2–2.6 in the runs the README reports).
    #[arg(long = "lr-gains")]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_gains: Option<f64>,
    /// Largest LiDAR noise level of the augmentation, in [0, 1] (each sequence draws its level
    /// up to it; 0 disables it). `simulate` and `eval` take `--noise`, the one level they run at.
    #[arg(long = "noise-max", alias = "noise", default_value_t = 0.6)]
    pub noise: f64,
    /// How ϑp is trained (dCBF only).
    #[arg(long, value_enum, default_value = "head")]
    pub theta_p: ThetaArg,
    /// The state inputs after the LiDAR block: the paper's `(δ, a, θ, v)`, or `lane` with the
    /// lateral offset `py` from the lane's centre too (recorded in model.json; an `--init`
    /// model must read the same).
    #[arg(long, value_enum, default_value = "paper")]
    #[serde(default)]
    pub observation: ObservationArg,
    /// Barrier mode of the dCBF rows trained through: disk (the paper's) or footprint (the
    /// car's rectangle); recorded in model.json (dCBF only).
    #[arg(long, value_enum, default_value = "disk")]
    #[serde(default)]
    pub barrier: crate::BarrierArg,
    /// The backup manoeuvres' feasibility rows in the trained QP (on), or the paper's QP (off)
    /// (dCBF only).
    #[arg(long, value_enum, default_value = "on")]
    #[serde(default)]
    pub feasibility: crate::FeasibilityArg,
    /// Episodes held out for validation (the last ones; the paper: 1 of 201).
    #[arg(long, default_value_t = 1)]
    pub val_episodes: usize,
    /// Start from the weights and normalisation of a trained model folder (for example the
    /// dCBF model from the neural ODE: the paper's two-stage scheme).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Train only the dCBF's own parameters — the class-K gains and ϑp (its head, or its
    /// constant) — with the policy network's layers frozen: the paper's second stage, after
    /// `--init` from the neural ODE of the first (dCBF only).
    #[arg(long)]
    #[serde(default)]
    pub freeze_policy: bool,
    /// Threads: each batch is split into this many parts computed in parallel (0: one per
    /// core). The default, 2, gives the same model on every machine (dopri5's steps are chosen
    /// per part); candle's own kernels run single-threaded (its small matrix products are
    /// slower in parallel).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// At most this many batches per epoch (for quick runs).
    #[arg(long)]
    pub max_batches: Option<usize>,
    /// Continue the run whose checkpoint is in --out (the other arguments must match it;
    /// --epochs may grow, --lr, --threads and --max-batches may change).
    #[arg(long)]
    #[serde(skip)]
    pub resume: bool,
    /// Write into an --out that holds other data.
    #[arg(long)]
    #[serde(skip)]
    pub force: bool,
}

pub(super) fn check_args(args: &TrainArgs) -> anyhow::Result<()> {
    if args.epochs == 0 || args.batch == 0 || args.seq == 0 || args.substeps == 0 {
        bail!("--epochs, --batch, --seq and --substeps must be at least 1");
    }
    if !(args.lr.is_finite() && args.lr > 0.0) {
        bail!("--lr must be a positive number, got {}", args.lr);
    }
    check_lr_gains(args.lr_gains)?;
    if !(args.noise.is_finite() && (0.0..=1.0).contains(&args.noise)) {
        bail!("--noise-max must be in [0, 1], got {}", args.noise);
    }
    if args.val_episodes == 0 {
        bail!("--val-episodes must be at least 1 (the best checkpoint is chosen on it)");
    }
    Ok(())
}

/// `--lr-gains`, when given, is a positive number (`train`'s and `dagger`'s flag).
pub(crate) fn check_lr_gains(lr: Option<f64>) -> anyhow::Result<()> {
    match lr {
        Some(lr) if !(lr.is_finite() && lr > 0.0) => {
            bail!("--lr-gains must be a positive number, got {lr}")
        }
        _ => Ok(()),
    }
}

pub(super) fn solver_of(args: &TrainArgs) -> Solver {
    match args.solver {
        TrainSolver::Rk4 => Solver::Rk4 {
            substeps: args.substeps,
        },
        TrainSolver::Dopri5 => Solver::Dopri5(Dopri5Options::default()),
    }
}
