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
//!
//! One job per file: `args` (the flags and their checks), `data` (normalisation, the loss scale,
//! the seeded epoch plan, the dataset's checks), `step` (one optimiser step, [`Trainer`]),
//! `checkpoint` (the best model, the checkpoint, `--init`); this file the run: set-up, the epoch
//! loop, its records and the loss plot.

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
use dcbf_core::policy::{Kind, ModelConfig, Observation};
use dcbf_core::rng::SimRng;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod args;
mod checkpoint;
mod data;
mod step;

pub(crate) use args::check_lr_gains;
use args::{check_args, solver_of};
pub use args::{ModelArg, ObservationArg, ThetaArg, TrainArgs, TrainSolver};
use checkpoint::{
    carry_init_optimizer, load_init, load_into, read_checkpoint, write_best, write_checkpoint,
};
use data::{check_dataset, gather, split};
pub use data::{epoch_plan, epoch_rng, fit_config, loss_scale};
pub use step::{StepReport, Trainer};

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
    let resumed = resumed_state(args)?;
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
            if c.observation != args.observation.observation() {
                bail!(
                    "--init {}: the model reads observation {}, --observation is {}",
                    args.init.as_deref().unwrap_or(Path::new("")).display(),
                    c.observation.name(),
                    args.observation.observation().name()
                );
            }
            let mut c = c.clone();
            c.kind = kind;
            c.training = None;
            (c, loss_scale(&train))
        }
        (None, None) => (
            fit_config(kind, args.observation.observation(), &train, rays, case.dt),
            loss_scale(&train),
        ),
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
    if args.lr_gains.is_some() && args.model != ModelArg::Dcbf {
        bail!("--lr-gains sets the dCBF's gains' learning rate: it needs --model dcbf");
    }
    let mut trainer = Trainer::new(model, args.lr, threads, args.seq, rays, range)?;
    if args.freeze_policy {
        trainer.freeze_policy()?;
    }
    if let Some(lr) = args.lr_gains {
        trainer.set_lr("extra.gains", lr)?;
    }
    let carried = match (&resumed, &args.init) {
        (None, Some(dir)) => carry_init_optimizer(&mut trainer, dir)?,
        _ => 0,
    };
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
    if carried > 0 {
        writeln!(
            out,
            "warm start: the optimiser's averages of {carried} of {} variables carried from the --init model's checkpoint",
            trainer.names.len()
        )?;
    }
    if state.epochs_done == 0 {
        let v = trainer.loss(&val)?;
        writeln!(out, "epoch 0: validation loss {v:.5}")?;
    }
    let lengths: Vec<usize> = train.iter().map(|e| e.steps()).collect();
    for epoch in state.epochs_done + 1..=args.epochs {
        let record = run_epoch(&mut trainer, &train, &val, &lengths, args, &state, epoch)?;
        let v = record.val_loss;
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

/// The checkpoint's state for `--resume` (checked to have been made with the same arguments, up
/// to what may change on resume), or `None` for a fresh run (whose output folder is checked).
fn resumed_state(args: &TrainArgs) -> anyhow::Result<Option<TrainState>> {
    if !args.resume {
        check_output_dir(&args.out, args.force)?;
        return Ok(None);
    }
    let state_path = args.out.join("checkpoint").join("state.json");
    let bytes =
        read(&state_path).with_context(|| "--resume needs a checkpoint in --out".to_string())?;
    let s: TrainState = serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not a training checkpoint", state_path.display()))?;
    // What may change on resume: the number of epochs (to train on), the learning rate (a
    // schedule by hand), the threads and the batch cap.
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
    Ok(Some(s))
}

/// One epoch: the seeded plan's batches through `trainer.step`, then the validation loss. A
/// failed or non-finite batch stops training with what was kept.
fn run_epoch(
    trainer: &mut Trainer,
    train: &[&dataset::EpisodeData],
    val: &[&dataset::EpisodeData],
    lengths: &[usize],
    args: &TrainArgs,
    state: &TrainState,
    epoch: usize,
) -> anyhow::Result<EpochRecord> {
    let counters = trainer.model.barrier_counters();
    let start = Instant::now();
    let mut rng = epoch_rng(args.seed, epoch);
    let mut plan = epoch_plan(lengths, args.seq, args.noise, &mut rng);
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
        let report = match trainer.step(train, picks, &mut rng) {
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
    let v = match trainer.loss(val) {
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
    Ok(EpochRecord {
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
    })
}
