//! `trainer train`: imitation learning of the neural ODE or the dCBF model from an expert
//! dataset, with candle.
//!
//! Scheme (the paper's): sequences of `--seq` consecutive periods, batches of `--batch`,
//! RMSprop. Within a period the observation and the ego state come from the data, the control
//! is integrated over the period by the ODE solver (gradients through every stage and the QP),
//! and it is carried from period to period; the loss is the mean squared error of the control
//! at each period's end against the expert's, per control divided by the expert's spread.
//! LiDAR noise is augmentation: each sequence gets a level uniform in `[0, --noise]`.
//!
//! Output folder: `model.safetensors` + `model.json` (the best epoch by validation loss),
//! `history.json` and `loss.svg`/`loss.png` (updated every epoch), and `checkpoint/` (the last finished
//! epoch, exactly: weights in f64, optimiser state, the epoch counter) for `--resume`.

use crate::dataset::{self, Dataset};
use crate::files::{check_output_dir, prepare_output_dir, read, write_atomic};
use crate::model::ode::Solver;
use crate::model::optim::RmsProp;
use crate::model::policy_net::{serialize, tensor_entry, varmap_bytes};
use crate::model::synthesized::{PeriodInput, SeqBatch, ThetaMode, TrainModel};
use crate::plots::{save, Curve, LinePlot};
use anyhow::{bail, Context};
use candle_core::{DType, Device, Tensor, Var};
use clap::{Args, ValueEnum};
use dcbf_core::config::CaseStudy;
use dcbf_core::integrator::Dopri5Options;
use dcbf_core::lidar::add_noise;
use dcbf_core::policy::{Kind, ModelConfig};
use dcbf_core::rng::SimRng;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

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
    /// Largest LiDAR noise level of the augmentation, in [0, 1] (each sequence draws its level
    /// up to it; 0 disables it). `simulate` and `eval` take `--noise`, the one level they run at.
    #[arg(long = "noise-max", alias = "noise", default_value_t = 0.6)]
    pub noise: f64,
    /// How ϑp is trained (dCBF only).
    #[arg(long, value_enum, default_value = "head")]
    pub theta_p: ThetaArg,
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

/// One epoch's record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based.
    pub epoch: usize,
    /// Mean training loss over the epoch's batches.
    pub train_loss: f64,
    /// Validation loss after the epoch (noise-free, open loop).
    pub val_loss: f64,
    /// Wall-clock seconds of the epoch (training and validation).
    pub seconds: f64,
    /// Batches run.
    pub batches: usize,
    /// Mean right-hand-side evaluations per batch (forward).
    pub rhs_evals_per_batch: f64,
    /// Fraction of QP solves with the dCBF row active (dCBF only).
    pub qp_active_fraction: f64,
    /// QP solves that needed the relaxation.
    pub qp_relaxed: usize,
    /// Mean gradient norm.
    pub grad_norm: f64,
}

/// `checkpoint/state.json` and the `training` object of `model.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct TrainState {
    args: TrainArgs,
    data_manifest_sha256: String,
    loss_scale: [f64; 2],
    /// The configuration the run was set up with (normalisation, architecture).
    config: ModelConfig,
    epochs_done: usize,
    best_epoch: usize,
    best_val_loss: f64,
    history: Vec<EpochRecord>,
}

/// The per-column mean and spread of a set of values, with a floor on the spread.
fn mean_std(values: impl Iterator<Item = f64> + Clone, floor: f64) -> (f64, f64) {
    let (mut n, mut s) = (0usize, 0.0);
    for v in values.clone() {
        n += 1;
        s += v;
    }
    let mean = s / n.max(1) as f64;
    let var = values.map(|v| (v - mean).powi(2)).sum::<f64>() / n.max(1) as f64;
    (mean, var.sqrt().max(floor))
}

/// Normalisation of the inputs and scale of the outputs, from the training episodes.
pub fn fit_config(
    kind: Kind,
    train: &[&dataset::EpisodeData],
    rays: usize,
    dt: f64,
) -> ModelConfig {
    let mut c = ModelConfig::default_shape(kind);
    c.layers[0] = rays + 4;
    let mut mean = Vec::with_capacity(rays + 4);
    let mut std = Vec::with_capacity(rays + 4);
    for r in 0..rays {
        let col = train
            .iter()
            .flat_map(move |e| e.lidar.iter().skip(r).step_by(rays).map(|&d| f64::from(d)));
        let (m, s) = mean_std(col, 1.0);
        mean.push(m as f32);
        std.push(s as f32);
    }
    let cols: [(usize, usize, f64); 4] = [(0, 2, 1e-3), (1, 2, 1e-2), (2, 4, 1e-2), (3, 4, 0.1)];
    for (i, (j, width, floor)) in cols.into_iter().enumerate() {
        let col = train.iter().flat_map(move |e| {
            let v = if i < 2 { &e.u } else { &e.state };
            v.iter().skip(j).step_by(width).copied()
        });
        let (m, s) = mean_std(col, floor);
        mean.push(m as f32);
        std.push(s as f32);
    }
    let scale: Vec<f32> = (0..2)
        .map(|j| {
            let col = train.iter().flat_map(move |e| {
                e.u.iter()
                    .skip(j)
                    .step_by(2)
                    .zip(e.u_next.iter().skip(j).step_by(2))
                    .map(move |(a, b)| (b - a) / dt)
            });
            let (_, s) = mean_std(col, if j == 0 { 1e-2 } else { 0.1 });
            s as f32
        })
        .collect();
    c.input_mean = mean;
    c.input_std = std;
    c.output_scale = Some(scale);
    c
}

/// The spread of the expert's controls, the loss's per-control scale.
pub fn loss_scale(train: &[&dataset::EpisodeData]) -> [f64; 2] {
    std::array::from_fn(|j| {
        let col = train
            .iter()
            .flat_map(move |e| e.u.iter().skip(j).step_by(2).copied());
        mean_std(col, if j == 0 { 1e-3 } else { 1e-2 }).1
    })
}

/// A batch of sequences `(episode, start)` with LiDAR noise levels.
fn gather(
    episodes: &[&dataset::EpisodeData],
    picks: &[(usize, usize, f64)],
    seq: usize,
    rays: usize,
    range: f64,
    rng: &mut SimRng,
) -> candle_core::Result<SeqBatch> {
    let b = picks.len();
    let dev = Device::Cpu;
    let mut periods = Vec::with_capacity(seq);
    let mut targets = Vec::with_capacity(seq);
    let mut scan = vec![0.0; rays];
    for k in 0..seq {
        let mut lidar = Vec::with_capacity(b * rays);
        let mut x = Vec::with_capacity(b * 4);
        let mut obs = Vec::with_capacity(b * 3);
        let mut target = Vec::with_capacity(b * 2);
        for &(e, start, noise) in picks {
            let ep = episodes[e];
            let row = start + k;
            for (d, &s) in scan.iter_mut().zip(&ep.lidar[row * rays..(row + 1) * rays]) {
                *d = f64::from(s);
            }
            add_noise(&mut scan, noise, range, rng);
            lidar.extend_from_slice(&scan);
            x.extend_from_slice(&ep.state[row * 4..row * 4 + 4]);
            obs.extend_from_slice(&ep.obstacle[row * 3..row * 3 + 3]);
            target.extend_from_slice(&ep.u_next[row * 2..row * 2 + 2]);
        }
        periods.push(PeriodInput {
            lidar: Tensor::from_vec(lidar, (b, rays), &dev)?,
            x: Tensor::from_vec(x, (b, 4), &dev)?,
            obstacle: Tensor::from_vec(obs, (b, 3), &dev)?,
        });
        targets.push(Tensor::from_vec(target, (b, 2), &dev)?);
    }
    let u0: Vec<f64> = picks
        .iter()
        .flat_map(|&(e, s, _)| episodes[e].u[s * 2..s * 2 + 2].to_vec())
        .collect();
    Ok(SeqBatch {
        periods,
        u0: Tensor::from_vec(u0, (b, 2), &dev)?,
        targets,
    })
}

/// The seeded stream of an epoch (so that a resumed run sees the same batches).
pub fn epoch_rng(seed: u64, epoch: usize) -> SimRng {
    SimRng::new(seed ^ (epoch as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// The epoch's sequences: per episode a random offset in `[0, seq)`, then non-overlapping
/// windows, all shuffled; each with a noise level uniform in `[0, noise]`.
pub fn epoch_plan(
    lengths: &[usize],
    seq: usize,
    noise: f64,
    rng: &mut SimRng,
) -> Vec<(usize, usize, f64)> {
    let mut picks = Vec::new();
    for (e, &len) in lengths.iter().enumerate() {
        let offset = (rng.next_u64() % seq as u64) as usize;
        let mut s = offset;
        while s + seq <= len {
            picks.push((e, s, 0.0));
            s += seq;
        }
    }
    for i in (1..picks.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        picks.swap(i, j);
    }
    for p in &mut picks {
        p.2 = rng.uniform(0.0, noise);
    }
    picks
}

fn solver_of(args: &TrainArgs) -> Solver {
    match args.solver {
        TrainSolver::Rk4 => Solver::Rk4 {
            substeps: args.substeps,
        },
        TrainSolver::Dopri5 => Solver::Dopri5(Dopri5Options::default()),
    }
}

fn check_args(args: &TrainArgs) -> anyhow::Result<()> {
    if args.epochs == 0 || args.batch == 0 || args.seq == 0 || args.substeps == 0 {
        bail!("--epochs, --batch, --seq and --substeps must be at least 1");
    }
    if !(args.lr.is_finite() && args.lr > 0.0) {
        bail!("--lr must be a positive number, got {}", args.lr);
    }
    if !(args.noise.is_finite() && (0.0..=1.0).contains(&args.noise)) {
        bail!("--noise-max must be in [0, 1], got {}", args.noise);
    }
    if args.val_episodes == 0 {
        bail!("--val-episodes must be at least 1 (the best checkpoint is chosen on it)");
    }
    Ok(())
}

/// The dataset must match the case study this build trains for.
fn check_dataset(
    data: &Dataset,
    dir: &Path,
    case: &CaseStudy,
    args: &TrainArgs,
) -> anyhow::Result<()> {
    let c = &data.manifest.config;
    let manifest = dir.join("manifest.json");
    if (c.dt - case.dt).abs() > 1e-12 {
        bail!(
            "{}: dt {} s, but the case study's control period is {} s (a dataset from another configuration)",
            manifest.display(),
            c.dt,
            case.dt
        );
    }
    let lidar = dcbf_core::lidar::LidarConfig::default();
    if c.rays != lidar.rays || (c.lidar_range - lidar.range).abs() > 1e-12 {
        bail!(
            "{}: {} rays of range {} m, but the model takes {} rays of {} m (a dataset from another configuration)",
            manifest.display(),
            c.rays,
            c.lidar_range,
            lidar.rays,
            lidar.range
        );
    }
    if c.steps < args.seq {
        bail!(
            "{}: episodes of {} periods are shorter than --seq {}",
            manifest.display(),
            c.steps,
            args.seq
        );
    }
    if c.episodes <= args.val_episodes {
        bail!(
            "{}: {} episodes leave none for training after --val-episodes {}",
            manifest.display(),
            c.episodes,
            args.val_episodes
        );
    }
    Ok(())
}

/// Loads `DIR/model.json` and `DIR/model.safetensors` of an `--init` model.
fn load_init(
    dir: &Path,
) -> anyhow::Result<(ModelConfig, std::collections::HashMap<String, Tensor>)> {
    let json = read(&dir.join("model.json"))?;
    let st = read(&dir.join("model.safetensors"))?;
    dcbf_core::policy::Policy::from_bytes(&json, &st)
        .with_context(|| format!("{}: not a model folder", dir.display()))?;
    let config = ModelConfig::from_json(&json)?;
    let tensors = candle_core::safetensors::load_buffer(&st, &Device::Cpu)?;
    Ok((config, tensors))
}

/// Copies the tensors of `from` whose names the map holds (shapes must match).
fn load_into(
    map: &candle_nn::VarMap,
    from: &std::collections::HashMap<String, Tensor>,
    what: &str,
) -> anyhow::Result<()> {
    let data = map.data().lock().expect("VarMap mutex poisoned");
    for (name, var) in data.iter() {
        if let Some(t) = from.get(name) {
            if t.dims() != var.dims() {
                bail!(
                    "{what}: tensor {name} has shape {:?}, the model needs {:?}",
                    t.dims(),
                    var.dims()
                );
            }
            var.set(&t.to_dtype(var.dtype())?)?;
        }
    }
    Ok(())
}

/// `picks` in `parts` contiguous chunks of near-equal size.
fn split<T>(picks: &[T], parts: usize) -> Vec<&[T]> {
    let parts = parts.clamp(1, picks.len().max(1));
    let base = picks.len() / parts;
    let extra = picks.len() % parts;
    let mut out = Vec::with_capacity(parts);
    let mut at = 0;
    for i in 0..parts {
        let n = base + usize::from(i < extra);
        out.push(&picks[at..at + n]);
        at += n;
    }
    out
}

/// The loss of a batch given as parts (each part's loss weighted by its share of the
/// samples) and, with `grad`, each part's gradients; the parts run on their own threads.
fn batch_loss(
    model: &TrainModel,
    parts: &[SeqBatch],
    grad: bool,
) -> candle_core::Result<(f64, Vec<candle_core::backprop::GradStore>, usize)> {
    let total: usize = parts.iter().map(|p| p.u0.dims()[0]).sum();
    let run = |b: &SeqBatch| -> candle_core::Result<(f64, Option<candle_core::backprop::GradStore>, usize)> {
        let (loss, stats) = model.sequence_loss(b, None)?;
        let loss = (loss * (b.u0.dims()[0] as f64 / total as f64))?;
        let value = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        let grads = if grad { Some(loss.backward()?) } else { None };
        Ok((value, grads, stats.rhs_evals()))
    };
    let results: Vec<candle_core::Result<_>> = if parts.len() == 1 {
        vec![run(&parts[0])]
    } else {
        std::thread::scope(|s| {
            let handles: Vec<_> = parts.iter().map(|b| s.spawn(move || run(b))).collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| candle_core::bail!("a training thread panicked"))
                })
                .collect()
        })
    };
    let (mut loss, mut stores, mut evals) = (0.0, Vec::new(), 0);
    for r in results {
        let (l, g, e) = r?;
        loss += l;
        stores.extend(g);
        evals += e;
    }
    Ok((loss, stores, evals))
}

/// What one training step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// The batch's loss before the update.
    pub loss: f64,
    /// `‖∇loss‖₂` over every trainable variable.
    pub grad_norm: f64,
    /// Right-hand-side evaluations of the forward pass.
    pub rhs_evals: usize,
    /// Whether the optimiser stepped (not when the loss or the gradient is non-finite).
    pub updated: bool,
}

/// A model with its optimiser and the batch layout: one training step at a time.
#[derive(Debug)]
pub struct Trainer {
    /// The model being trained.
    pub model: TrainModel,
    opt: RmsProp,
    opt_lr: f64,
    /// The optimiser's variables' names, in its order.
    names: Vec<String>,
    threads: usize,
    seq: usize,
    rays: usize,
    range: f64,
}

impl Trainer {
    /// A trainer of `model` with RMSprop at `lr`, batches split over `threads`, sequences of
    /// `seq` periods of `rays`-ray scans of range `range`.
    pub fn new(
        model: TrainModel,
        lr: f64,
        threads: usize,
        seq: usize,
        rays: usize,
        range: f64,
    ) -> anyhow::Result<Self> {
        let named = model.named_vars();
        let names = named.iter().map(|(n, _)| n.clone()).collect();
        let opt = RmsProp::new(named.into_iter().map(|(_, v)| v).collect(), lr)?;
        Ok(Self {
            model,
            opt,
            opt_lr: lr,
            names,
            threads: threads.max(1),
            seq,
            rays,
            range,
        })
    }

    /// From now on only the dCBF's own parameters are trained (the gains, ϑp's head or
    /// constant); the policy network's layers stay as they are.
    pub fn freeze_policy(&mut self) -> anyhow::Result<()> {
        let keep: Vec<(String, Var)> = self
            .model
            .named_vars()
            .into_iter()
            .filter(|(n, _)| n.starts_with("extra.") || n.starts_with("theta_head."))
            .collect();
        if keep.is_empty() {
            bail!("the model has no dCBF parameters to train");
        }
        self.names = keep.iter().map(|(n, _)| n.clone()).collect();
        self.opt = RmsProp::new(keep.into_iter().map(|(_, v)| v).collect(), self.opt_lr)?;
        Ok(())
    }

    fn parts(
        &self,
        episodes: &[&dataset::EpisodeData],
        picks: &[(usize, usize, f64)],
        rng: &mut SimRng,
    ) -> candle_core::Result<Vec<SeqBatch>> {
        split(picks, self.threads)
            .into_iter()
            .map(|p| gather(episodes, p, self.seq, self.rays, self.range, rng))
            .collect()
    }

    /// One step on the sequences `picks` (`(episode, first period, noise level)`): forward,
    /// backward, and the RMSprop update if loss and gradient are finite.
    pub fn step(
        &mut self,
        episodes: &[&dataset::EpisodeData],
        picks: &[(usize, usize, f64)],
        rng: &mut SimRng,
    ) -> anyhow::Result<StepReport> {
        let parts = self.parts(episodes, picks, rng)?;
        let (loss, stores, rhs_evals) = batch_loss(&self.model, &parts, true)?;
        let grads = self.opt.gradients(&stores)?;
        let grad_norm = RmsProp::grad_norm(&grads)?;
        let updated = loss.is_finite() && grad_norm.is_finite();
        if updated {
            self.opt.step(&grads)?;
            self.model.project()?;
        }
        Ok(StepReport {
            loss,
            grad_norm,
            rhs_evals,
            updated,
        })
    }

    /// The loss of every non-overlapping window of `episodes`, noise-free (validation).
    pub fn loss(&self, episodes: &[&dataset::EpisodeData]) -> anyhow::Result<f64> {
        let mut picks = Vec::new();
        for (e, ep) in episodes.iter().enumerate() {
            let mut s = 0;
            while s + self.seq <= ep.steps() {
                picks.push((e, s, 0.0));
                s += self.seq;
            }
        }
        let parts = self.parts(episodes, &picks, &mut SimRng::new(0))?;
        Ok(batch_loss(&self.model, &parts, false)?.0)
    }
}

fn write_best(model: &TrainModel, out: &Path, state: &TrainState) -> anyhow::Result<()> {
    let mut config = model.export_config()?;
    let a = &state.args;
    let best = state.history.iter().find(|h| h.epoch == state.best_epoch);
    config.training = Some(serde_json::json!({
        "solver": model.solver.name(),
        "substeps": a.substeps,
        "seed": a.seed,
        "epoch": state.best_epoch,
        "epochs": a.epochs,
        "val_loss": state.best_val_loss,
        "train_loss": best.map(|h| h.train_loss),
        "batch": a.batch,
        "seq": a.seq,
        "lr": a.lr,
        "noise": a.noise,
        "theta_p": a.theta_p,
        "val_episodes": a.val_episodes,
        "loss_scale": state.loss_scale,
        "data_manifest_sha256": state.data_manifest_sha256,
        "init": a.init,
    }));
    crate::model::policy_net::save_model(&model.net_vars, &config, out)
}

fn write_checkpoint(trainer: &Trainer, out: &Path, state: &TrainState) -> anyhow::Result<()> {
    let model = &trainer.model;
    let dir = out.join("checkpoint");
    write_atomic(
        &dir.join("weights.safetensors"),
        &varmap_bytes(&model.net_vars, DType::F64)?,
    )?;
    write_atomic(
        &dir.join("extras.safetensors"),
        &varmap_bytes(&model.extra_vars, DType::F64)?,
    )?;
    let entries = trainer
        .opt
        .state()
        .iter()
        .zip(&trainer.names)
        .map(|(t, name)| tensor_entry(name, t, DType::F64))
        .collect::<candle_core::Result<Vec<_>>>()?;
    write_atomic(&dir.join("optimizer.safetensors"), &serialize(&entries)?)?;
    // The state file last: it names what the tensors above belong to.
    write_atomic(
        &dir.join("state.json"),
        serde_json::to_string_pretty(state)?.as_bytes(),
    )
}

fn read_checkpoint(trainer: &mut Trainer, out: &Path) -> anyhow::Result<()> {
    let dir = out.join("checkpoint");
    let model = &trainer.model;
    for (file, map) in [
        ("weights.safetensors", &model.net_vars),
        ("extras.safetensors", &model.extra_vars),
    ] {
        let p = dir.join(file);
        let t = candle_core::safetensors::load_buffer(&read(&p)?, &Device::Cpu)
            .with_context(|| format!("{}: not a safetensors file", p.display()))?;
        load_into(map, &t, &p.display().to_string())?;
    }
    let p = dir.join("optimizer.safetensors");
    let t = candle_core::safetensors::load_buffer(&read(&p)?, &Device::Cpu)
        .with_context(|| format!("{}: not a safetensors file", p.display()))?;
    let state = trainer
        .names
        .iter()
        .map(|n| {
            t.get(n)
                .cloned()
                .with_context(|| format!("{}: no state for `{n}`", p.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    trainer
        .opt
        .set_state(state)
        .with_context(|| format!("{}", p.display()))?;
    Ok(())
}

fn plot_history(out: &Path, history: &[EpochRecord], label: &str) -> anyhow::Result<()> {
    let curve = |name: &str, f: fn(&EpochRecord) -> f64| Curve {
        label: name.to_owned(),
        points: history.iter().map(|h| (h.epoch as f64, f(h))).collect(),
    };
    let plot = LinePlot {
        title: format!("{label}: imitation loss"),
        x_label: "epoch".into(),
        y_label: "loss (normalised MSE of the controls)".into(),
        curves: vec![
            curve("train", |h| h.train_loss),
            curve("validation", |h| h.val_loss),
        ],
        log_y: true,
        hlines: vec![],
        y_range: None,
    };
    save(&plot, &out.join("loss"))
}

/// Runs `trainer train`.
pub fn run(args: &TrainArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    check_args(args)?;
    // Candle's matrix products read this on every call; in parallel its small products are
    // slower than serial, so the batch is split over threads instead.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        args.threads
    };
    let case = CaseStudy::default();
    case.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let state_path = args.out.join("checkpoint").join("state.json");
    let resumed: Option<TrainState> = if args.resume {
        let bytes = read(&state_path)
            .with_context(|| "--resume needs a checkpoint in --out".to_string())?;
        let s: TrainState = serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not a training checkpoint", state_path.display()))?;
        // What may change on resume: the number of epochs (to train on), the learning rate
        // (a schedule by hand), the threads and the batch cap.
        let mut want = s.args.clone();
        want.epochs = args.epochs;
        want.out = args.out.clone();
        want.lr = args.lr;
        want.threads = args.threads;
        want.max_batches = args.max_batches;
        if serde_json::to_value(&want)? != serde_json::to_value(args)? {
            bail!(
                "{}: the checkpoint was made with other arguments ({}); resume with the same ones",
                state_path.display(),
                serde_json::to_string(&s.args)?
            );
        }
        Some(s)
    } else {
        check_output_dir(&args.out, args.force)?;
        None
    };
    let data = dataset::load(&args.data)?;
    check_dataset(&data, &args.data, &case, args)?;
    let manifest_sha = dataset::sha256_hex(&read(&args.data.join("manifest.json"))?);
    if let Some(s) = &resumed {
        if s.data_manifest_sha256 != manifest_sha {
            bail!(
                "{}: the dataset changed since the checkpoint was made",
                args.data.display()
            );
        }
    }
    let rays = data.manifest.config.rays;
    let range = data.manifest.config.lidar_range;
    let n_train = data.episodes.len() - args.val_episodes;
    let train: Vec<&dataset::EpisodeData> = data.episodes[..n_train].iter().collect();
    let val: Vec<&dataset::EpisodeData> = data.episodes[n_train..].iter().collect();
    let kind = match args.model {
        ModelArg::Node => Kind::Node,
        ModelArg::Dcbf => Kind::Dcbf,
    };
    let init = args.init.as_deref().map(load_init).transpose()?;
    if resumed.is_none() {
        // Every input has been read and checked: only now create the output folder.
        prepare_output_dir(&args.out, args.force)?;
    }
    let (config, scale) = match (&resumed, &init) {
        (Some(s), _) => (s.config.clone(), s.loss_scale),
        (None, Some((c, _))) => {
            let mut c = c.clone();
            c.kind = kind;
            c.training = None;
            (c, loss_scale(&train))
        }
        (None, None) => (fit_config(kind, &train, rays, case.dt), loss_scale(&train)),
    };
    let theta_mode = match args.theta_p {
        ThetaArg::Head => ThetaMode::Head,
        ThetaArg::Param => ThetaMode::Param,
        ThetaArg::Fixed => ThetaMode::Fixed,
    };
    let safety = crate::SafetyArgs {
        barrier: args.barrier,
        feasibility: args.feasibility,
    }
    .safety();
    let model = TrainModel::new_for(
        &case,
        config.clone(),
        theta_mode,
        case.theta_p,
        solver_of(args),
        scale,
        DType::F64,
        args.seed,
        safety,
    )?;
    if let Some((_, tensors)) = &init {
        load_into(&model.net_vars, tensors, "--init")?;
    }
    if args.freeze_policy && args.model != ModelArg::Dcbf {
        bail!("--freeze-policy trains the dCBF's parameters alone: it needs --model dcbf");
    }
    let mut trainer = Trainer::new(model, args.lr, threads, args.seq, rays, range)?;
    if args.freeze_policy {
        trainer.freeze_policy()?;
    }
    let mut state = match resumed {
        Some(s) => {
            read_checkpoint(&mut trainer, &args.out)?;
            let mut s = s;
            s.args.epochs = args.epochs;
            s.args.lr = args.lr;
            s.args.threads = args.threads;
            s.args.max_batches = args.max_batches;
            s
        }
        None => TrainState {
            args: args.clone(),
            data_manifest_sha256: manifest_sha,
            loss_scale: scale,
            config,
            epochs_done: 0,
            best_epoch: 0,
            best_val_loss: f64::INFINITY,
            history: Vec::new(),
        },
    };
    let label = match kind {
        Kind::Node => "neural ODE",
        Kind::Dcbf => "dCBF",
    };
    writeln!(
        out,
        "train {label}: {} training episodes, {} validation, solver {}, batch {} × {} periods, lr {}, noise ≤ {}{}",
        train.len(),
        val.len(),
        trainer.model.solver.name(),
        args.batch,
        args.seq,
        args.lr,
        args.noise,
        if state.epochs_done > 0 { format!(", resuming after epoch {}", state.epochs_done) } else { String::new() }
    )?;
    if state.epochs_done == 0 {
        let v = trainer.loss(&val)?;
        writeln!(out, "epoch 0: validation loss {v:.5}")?;
    }
    let lengths: Vec<usize> = train.iter().map(|e| e.steps()).collect();
    let counters = trainer.model.barrier_counters();
    for epoch in state.epochs_done + 1..=args.epochs {
        let start = Instant::now();
        let mut rng = epoch_rng(args.seed, epoch);
        let mut plan = epoch_plan(&lengths, args.seq, args.noise, &mut rng);
        let mut batches: Vec<&[(usize, usize, f64)]> = plan.chunks(args.batch).collect();
        if let Some(m) = args.max_batches {
            batches.truncate(m);
        }
        let bar = ProgressBar::new(batches.len() as u64).with_style(
            ProgressStyle::with_template(&format!(
                "epoch {epoch}/{} [{{bar:30}}] {{pos}}/{{len}} batches {{elapsed}} (eta {{eta}}) {{msg}}",
                args.epochs
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        counters.take();
        let (mut sum, mut evals, mut gsum) = (0.0, 0usize, 0.0);
        let n_batches = batches.len();
        for (i, picks) in batches.into_iter().enumerate() {
            let kept = || {
                if state.epochs_done > 0 {
                    format!(
                        "the checkpoint of epoch {} and the best model (epoch {}) in {} are kept",
                        state.epochs_done,
                        state.best_epoch,
                        args.out.display()
                    )
                } else {
                    "no epoch had finished, nothing was written".to_string()
                }
            };
            let report = match trainer.step(&train, picks, &mut rng) {
                Ok(r) => r,
                Err(e) => {
                    bar.abandon();
                    bail!(
                        "training stopped at epoch {epoch}, batch {}: {e:#}; {}",
                        i + 1,
                        kept()
                    );
                }
            };
            let (l, g) = (report.loss, report.grad_norm);
            if !report.updated {
                bar.abandon();
                bail!(
                    "training stopped at epoch {epoch}, batch {}: non-finite {}; {}",
                    i + 1,
                    if l.is_finite() { "gradient" } else { "loss" },
                    kept()
                );
            }
            sum += l;
            gsum += g;
            evals += report.rhs_evals;
            bar.inc(1);
            bar.set_message(format!("loss {:.4}", sum / (i + 1) as f64));
        }
        bar.finish_and_clear();
        plan.clear();
        let (solved, active, relaxed) = counters.take();
        let v = match trainer.loss(&val) {
            Ok(v) if v.is_finite() => v,
            Ok(_) => bail!(
                "training stopped after epoch {epoch}: non-finite validation loss; the checkpoint of epoch {} is kept",
                state.epochs_done
            ),
            Err(e) => bail!(
                "training stopped after epoch {epoch}: validation failed: {e:#}; the checkpoint of epoch {} is kept",
                state.epochs_done
            ),
        };
        let record = EpochRecord {
            epoch,
            train_loss: sum / n_batches.max(1) as f64,
            val_loss: v,
            seconds: start.elapsed().as_secs_f64(),
            batches: n_batches,
            rhs_evals_per_batch: evals as f64 / n_batches.max(1) as f64,
            qp_active_fraction: if solved > 0 {
                active as f64 / solved as f64
            } else {
                0.0
            },
            qp_relaxed: relaxed,
            grad_norm: gsum / n_batches.max(1) as f64,
        };
        writeln!(
            out,
            "epoch {epoch}: train {:.5}, validation {:.5}, {:.1} s, {:.0} RHS/batch{}",
            record.train_loss,
            record.val_loss,
            record.seconds,
            record.rhs_evals_per_batch,
            if kind == Kind::Dcbf {
                format!(
                    ", dCBF row active {:.1} %, relaxed {}",
                    100.0 * record.qp_active_fraction,
                    record.qp_relaxed
                )
            } else {
                String::new()
            }
        )?;
        state.history.push(record);
        state.epochs_done = epoch;
        if v < state.best_val_loss {
            state.best_val_loss = v;
            state.best_epoch = epoch;
            write_best(&trainer.model, &args.out, &state)?;
        }
        write_checkpoint(&trainer, &args.out, &state)?;
        write_atomic(
            &args.out.join("history.json"),
            serde_json::to_string_pretty(&state.history)?.as_bytes(),
        )?;
        plot_history(&args.out, &state.history, label)?;
    }
    let total: f64 = state.history.iter().map(|h| h.seconds).sum();
    writeln!(
        out,
        "best: epoch {} with validation loss {:.5}; {} epochs in {:.1} s; model in {}",
        state.best_epoch,
        state.best_val_loss,
        state.epochs_done,
        total,
        args.out.display()
    )?;
    Ok(())
}
