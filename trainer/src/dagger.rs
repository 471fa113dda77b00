//! `trainer dagger`: imitation beyond the expert's own states (Ross, Gordon & Bagnell, *A
//! Reduction of Imitation Learning and Structured Prediction to No-Regret Online Learning*,
//! AISTATS 2011). Each round rolls the current model out in closed loop (with LiDAR noise) from
//! wide starts, asks the expert what to do from the states the model visited (an expert episode
//! from each), adds those episodes to the data, and trains the model further on the aggregate
//! (warm-started from the current one). Every round's model is evaluated on one fixed set of
//! wide starts, next to the expert on the same starts: `history.json`.
//!
//! Layout of `--out`: `round-R/data` (the aggregated dataset: the base's training episodes, the
//! rounds' labelled ones, the base's validation episode last), `round-R/model`, `history.json`,
//! and `dagger.{svg,png}` (each round's Conser. per family next to the expert's, its Safety, and
//! how far the model's path is from the expert's).
//! A finished round is not run again: an interrupted run resumes at the first unfinished round.

use crate::dataset::{episode_name, load, sha256_hex, Dataset, DatasetConfig, FileEntry, Manifest};
use crate::files::{check_output_dir, read, write_atomic};
use crate::generate::{episode, expert_config};
use crate::plots::{save, Curve, LinePlot, Stacked};
use crate::reproduce::train_args;
use crate::starts::wide;
use crate::train::{ModelArg, TrainArgs};
use crate::FeasibilityArg;
use anyhow::{bail, Context};
use clap::Args;
use dcbf_core::barrier::Barrier;
use dcbf_core::hocbf::BarrierMode;
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::{mean_distance, EpisodeMetrics};
use dcbf_core::nmpc::NmpcConfig;
use dcbf_core::policy::{Kind, Policy};
use dcbf_core::prelude::CaseStudy;
use dcbf_core::rng::SplitMix64;
use dcbf_core::safety::Safety;
use dcbf_core::sampler::Start;
use dcbf_core::scenario::Scenario;
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Arguments of `trainer dagger`.
#[derive(Clone, Debug, Args)]
pub struct DaggerArgs {
    /// The expert dataset the model was trained on (`trainer generate`).
    #[arg(long)]
    pub data: PathBuf,
    /// The trained model to start from (its model.json says node or dcbf).
    #[arg(long)]
    pub init: PathBuf,
    /// Output folder: round-R/{data,model} and history.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Rounds of roll out, label, aggregate, retrain.
    #[arg(long, default_value_t = 2)]
    pub rounds: usize,
    /// Closed-loop roll-outs of the current model per round (wide starts).
    #[arg(long, default_value_t = 20)]
    pub count: usize,
    /// A visited state every this many periods of a roll-out is labelled by the expert.
    #[arg(long, default_value_t = 10)]
    pub label_every: usize,
    /// Training epochs per round (warm-started from the previous round's model).
    #[arg(long, default_value_t = 5)]
    pub epochs: usize,
    /// Sequences per training batch (as `train --batch`).
    #[arg(long, default_value_t = 20)]
    pub batch: usize,
    /// Periods per training sequence (as `train --seq`).
    #[arg(long, default_value_t = 10)]
    pub seq: usize,
    /// LiDAR noise level of the roll-outs and of the evaluation, in [0, 1].
    #[arg(long, default_value_t = 0.4)]
    pub noise: f64,
    /// Wide starts of the fixed evaluation set.
    #[arg(long, default_value_t = 20)]
    pub validation: usize,
    /// Seed of the roll-outs' starts, the evaluation set and the training.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// RMSprop learning rate of the class-K gains in each round's training (as `train
    /// --lr-gains`; default: the --init model's, as its model.json records it).
    #[arg(long = "lr-gains")]
    pub lr_gains: Option<f64>,
    /// The dCBF's QP in the roll-outs, the evaluation and each round's training: the paper's
    /// (off) or with the backup manoeuvres' feasibility rows (on).
    #[arg(long, value_enum, default_value = "off")]
    pub feasibility: FeasibilityArg,
    /// Start over in an `--out` folder that holds other data (a run's own folder resumes).
    #[arg(long)]
    pub force: bool,
}

/// One round's closed-loop figures on the evaluation set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoundRecord {
    /// 0: the initial model.
    pub round: usize,
    /// Episodes in the data the round's model was trained on.
    pub episodes: usize,
    /// Labelled episodes this round added (0 for round 0).
    pub labelled: usize,
    /// Visited states the expert could not start from (inside the disk) or left unsafe.
    pub dropped: usize,
    /// The model's Conser. (mean of the per-episode minimum of `b`) and its std, m².
    pub conser: [f64; 2],
    /// The model's Safety (the smallest `b`), m².
    pub safety: f64,
    /// Episodes whose rectangles touched.
    pub collisions: usize,
    /// Completed overtakes.
    pub overtakes: usize,
    /// The expert's Conser. on the same starts, m².
    pub nmpc_conser: [f64; 2],
    /// Per start family of the evaluation set: `(family, the model's Conser., the expert's)`,
    /// m² (the ahead and after-drag starts, with their large `b`, dominate the overall mean).
    #[serde(default)]
    pub families: Vec<FamilyConser>,
    /// Mean over the evaluation set of the mean distance between the model's position and the
    /// expert's at the same 0.01 s samples, m: a small Conser. is only the expert's if the path
    /// is too (absent in histories written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deviation: Option<f64>,
    /// Evaluation episodes with a relaxed QP (absent in older histories).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relaxed: Option<usize>,
    /// The best validation loss of the round's training (absent for round 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_loss: Option<f64>,
}

/// A family's Conser. (mean, std): the model's and the expert's.
pub type FamilyConser = (String, [f64; 2], [f64; 2]);

/// Conser. (mean, std), Safety, collisions, overtakes.
type Figures = ([f64; 2], f64, usize, usize);

/// What an evaluation of the fixed set gives a round's record.
struct Evaluation {
    figures: Figures,
    families: Vec<FamilyConser>,
    deviation: f64,
    relaxed: usize,
}

/// One closed-loop episode of [`roll_out`].
struct RolledOut {
    metrics: EpisodeMetrics,
    /// The states every `every` periods (empty for `every = 0`).
    visited: Vec<Start>,
    /// `(px, py)` at every recorded sample.
    path: Vec<[f64; 2]>,
}

/// `history.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct History {
    /// The settings that made it (a resumed run must match them).
    pub settings: String,
    /// Round by round.
    pub rounds: Vec<RoundRecord>,
}

/// An expert episode's file and its manifest entry.
type Labelled = (Vec<u8>, FileEntry);

fn mix(a: u64, b: u64) -> u64 {
    SplitMix64::new(a ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64()
}

/// The closed loop of `policy` (or the expert) on `scenarios`, noise `noise`: each episode's
/// metrics, its path and, every `every` periods, the state, controls, time and vehicle it
/// visited.
fn roll_out(
    cs: &CaseStudy,
    qp: &Safety,
    controller: Controller,
    policy: Option<&Policy>,
    scenarios: &[Scenario],
    noise: f64,
    every: usize,
) -> anyhow::Result<Vec<RolledOut>> {
    let cfg = SimConfig {
        case: cs.clone(),
        lidar: LidarConfig {
            noise,
            ..LidarConfig::default()
        },
        method: Method::Dopri5(Dopri5Options::default()),
        controller,
        safety: qp.clone(),
    };
    scenarios
        .par_iter()
        .map(|s| {
            let reference = match policy {
                Some(p) => ReferenceSpec::Policy(Box::new(p.clone())),
                None => ReferenceSpec::Zero,
            };
            let mut sim = Simulation::new(cfg.clone(), s, reference)?;
            let o = s.start.obstacle;
            let mut visited = Vec::new();
            while !sim.done() {
                if every > 0 && sim.period() % every == 0 {
                    let z = sim.state();
                    let (ox, oy) = o.centre_at(sim.time());
                    visited.push(Start {
                        x: [z[0], z[1], z[2], z[3]],
                        u: [z[4], z[5]],
                        obstacle: cs.obstacle(ox, oy, o.vx),
                    });
                }
                sim.step()?;
            }
            let path = sim.samples().iter().map(|q| [q.x[0], q.x[1]]).collect();
            Ok(RolledOut {
                metrics: sim.metrics(),
                visited,
                path,
            })
        })
        .collect()
}

/// A round's record from its evaluation.
fn record(
    round: usize,
    (episodes, labelled, dropped): (usize, usize, usize),
    e: Evaluation,
    nmpc_conser: [f64; 2],
    val_loss: Option<f64>,
) -> RoundRecord {
    let (conser, safety, collisions, overtakes) = e.figures;
    RoundRecord {
        round,
        episodes,
        labelled,
        dropped,
        conser,
        safety,
        collisions,
        overtakes,
        nmpc_conser,
        families: e.families,
        deviation: Some(e.deviation),
        relaxed: Some(e.relaxed),
        val_loss,
    }
}

/// `dagger.{svg,png}` from the history: one panel per start family (the model's Conser. per
/// round, the expert's as a dashed line), then the Safety and the distance from the expert's
/// path.
fn plot(history: &History, stem: &Path) -> anyhow::Result<()> {
    let rounds = &history.rounds;
    let mut names: Vec<&str> = Vec::new();
    for r in rounds {
        for f in &r.families {
            if !names.contains(&f.0.as_str()) {
                names.push(&f.0);
            }
        }
    }
    let mut panels: Vec<LinePlot> = names
        .iter()
        .map(|&n| {
            let points: Vec<(f64, f64)> = rounds
                .iter()
                .filter_map(|r| {
                    let f = r.families.iter().find(|f| f.0 == n)?;
                    Some((r.round as f64, f.1[0]))
                })
                .collect();
            let expert = rounds
                .iter()
                .find_map(|r| r.families.iter().find(|f| f.0 == n))
                .map_or(f64::NAN, |f| f.2[0]);
            LinePlot {
                title: format!("{n} starts: Conser. per round"),
                x_label: "DAgger round".into(),
                y_label: "Conser. (m²)".into(),
                curves: vec![Curve {
                    label: "model".into(),
                    points,
                }],
                log_y: false,
                hlines: vec![(expert, "NMPC expert, same starts".into())],
                y_range: None,
            }
        })
        .collect();
    panels.push(LinePlot {
        title: "Safety: the smallest b over every evaluation start".into(),
        x_label: "DAgger round".into(),
        y_label: "min b (m²)".into(),
        curves: vec![Curve {
            label: "model".into(),
            points: rounds.iter().map(|r| (r.round as f64, r.safety)).collect(),
        }],
        log_y: false,
        hlines: vec![(0.0, "b = 0".into())],
        y_range: None,
    });
    panels.push(LinePlot {
        title: "distance from the expert's path, every evaluation start".into(),
        x_label: "DAgger round".into(),
        y_label: "mean distance (m)".into(),
        curves: vec![Curve {
            label: "model".into(),
            points: rounds
                .iter()
                .filter_map(|r| Some((r.round as f64, r.deviation?)))
                .collect(),
        }],
        log_y: false,
        hlines: vec![],
        y_range: None,
    });
    save(&Stacked { panels }, stem)
}

/// The episodes of `all` whose start is of family `name`.
fn of_family<'a>(
    all: &[&'a EpisodeMetrics],
    families: &[&str],
    name: &str,
) -> Vec<&'a EpisodeMetrics> {
    all.iter()
        .zip(families)
        .filter(|(_, f)| **f == name)
        .map(|(e, _)| *e)
        .collect()
}

/// Conser. (mean, std), Safety, collisions and overtakes of a set of episodes.
fn figures(m: &[&EpisodeMetrics]) -> Figures {
    let n = m.len().max(1) as f64;
    let mean = m.iter().map(|e| e.min_b).sum::<f64>() / n;
    let var = m.iter().map(|e| (e.min_b - mean).powi(2)).sum::<f64>() / n;
    (
        [mean, var.sqrt()],
        m.iter().map(|e| e.min_b).fold(f64::INFINITY, f64::min),
        m.iter().filter(|e| e.collided).count(),
        m.iter().filter(|e| e.overtaken).count(),
    )
}

fn load_policy(dir: &Path) -> anyhow::Result<Policy> {
    Policy::from_bytes(
        &read(&dir.join("model.json"))?,
        &read(&dir.join("model.safetensors"))?,
    )
    .with_context(|| format!("model {}", dir.display()))
}

/// Writes `dir` as a dataset: `base` (its files copied, the last one — the validation episode —
/// kept last) with `extra` inserted before it.
fn write_dataset(
    dir: &Path,
    base_dir: &Path,
    base: &Dataset,
    extra: &[Labelled],
) -> anyhow::Result<()> {
    let n = base.manifest.files.len();
    let mut files = Vec::with_capacity(n + extra.len());
    let mut put = |bytes: &[u8], entry: &FileEntry| -> anyhow::Result<()> {
        let name = episode_name(files.len());
        write_atomic(&dir.join(&name), bytes)?;
        files.push(FileEntry {
            name,
            sha256: sha256_hex(bytes),
            ..entry.clone()
        });
        Ok(())
    };
    for e in &base.manifest.files[..n - 1] {
        put(&read(&base_dir.join(&e.name))?, e)?;
    }
    for (bytes, e) in extra {
        put(bytes, e)?;
    }
    let last = &base.manifest.files[n - 1];
    put(&read(&base_dir.join(&last.name))?, last)?;
    let config = DatasetConfig {
        episodes: files.len(),
        ..base.manifest.config.clone()
    };
    write_atomic(
        &dir.join("manifest.json"),
        serde_json::to_string_pretty(&Manifest { config, files })?.as_bytes(),
    )
}

/// Runs `trainer dagger`.
pub fn run(args: &DaggerArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.rounds == 0 || args.count == 0 || args.label_every == 0 || args.epochs == 0 {
        bail!("--rounds, --count, --label-every and --epochs must be at least 1");
    }
    if !(args.noise.is_finite() && (0.0..=1.0).contains(&args.noise)) {
        bail!("--noise must be in [0, 1], got {}", args.noise);
    }
    if args.validation == 0 {
        bail!("--validation must be at least 1");
    }
    crate::train::check_lr_gains(args.lr_gains)?;
    let base = load(&args.data).with_context(|| format!("--data {}", args.data.display()))?;
    if base.manifest.files.len() < 2 {
        bail!(
            "--data {}: needs at least 2 episodes (one is the validation's)",
            args.data.display()
        );
    }
    let init = load_policy(&args.init)?;
    let kind = init.config().kind;
    let lr_gains = args.lr_gains.or_else(|| {
        let training = init.config().training.as_ref()?;
        training.get("lr_gains")?.as_f64()
    });
    let steps = base.manifest.config.steps;
    let mut settings = format!(
        "data {} init {} rounds {} count {} label-every {} epochs {} batch {} seq {} noise {} validation {} seed {}",
        args.data.display(),
        args.init.display(),
        args.rounds,
        args.count,
        args.label_every,
        args.epochs,
        args.batch,
        args.seq,
        args.noise,
        args.validation,
        args.seed
    );
    if let Some(lr) = lr_gains {
        settings.push_str(&format!(" lr-gains {lr}"));
    }
    if args.feasibility == FeasibilityArg::On {
        settings.push_str(" feasibility on");
    }
    let qp = crate::SafetyArgs {
        barrier: crate::BarrierArg::Disk,
        feasibility: args.feasibility,
    }
    .safety();
    let history_path = args.out.join("history.json");
    let mut history: History = match std::fs::read(&history_path) {
        Ok(b) => {
            let h: History = serde_json::from_slice(&b)
                .with_context(|| format!("{}: not a dagger history", history_path.display()))?;
            if h.settings != settings && !args.force {
                bail!(
                    "{} holds a run with other settings; pass --force to start over",
                    args.out.display()
                );
            }
            if h.settings == settings {
                h
            } else {
                History::default()
            }
        }
        Err(_) => {
            check_output_dir(&args.out, args.force)?;
            History::default()
        }
    };
    history.settings = settings;
    std::fs::create_dir_all(&args.out)?;
    let cs = CaseStudy {
        periods: steps,
        ..CaseStudy::default()
    };
    let safety = Safety::default();
    let controller = match kind {
        Kind::Node => Controller::NeuralOde,
        Kind::Dcbf => Controller::Dcbf,
    };
    let drawn = wide(&cs, &safety, args.validation, mix(args.seed, 0xE7A1))?;
    let families: Vec<&'static str> = drawn.iter().map(|(_, f)| f.name()).collect();
    let validation: Vec<Scenario> = drawn.into_iter().map(|(s, _)| s).collect();
    let nmpc = roll_out(
        &cs,
        &qp,
        Controller::Nmpc(NmpcConfig::default()),
        None,
        &validation,
        0.0,
        0,
    )?;
    let nmpc_metrics: Vec<&EpisodeMetrics> = nmpc.iter().map(|e| &e.metrics).collect();
    let (nmpc_conser, ..) = figures(&nmpc_metrics);
    // Conser. per family, in the order the families first appear.
    let per_family = |m: &[&EpisodeMetrics]| -> Vec<FamilyConser> {
        let mut names: Vec<&str> = Vec::new();
        for f in &families {
            if !names.contains(f) {
                names.push(f);
            }
        }
        names
            .into_iter()
            .map(|n| {
                let (model, expert) = (
                    of_family(m, &families, n),
                    of_family(&nmpc_metrics, &families, n),
                );
                (n.to_string(), figures(&model).0, figures(&expert).0)
            })
            .collect()
    };
    let evaluate = |p: &Policy| -> anyhow::Result<Evaluation> {
        let r = roll_out(
            &cs,
            &qp,
            controller.clone(),
            Some(p),
            &validation,
            args.noise,
            0,
        )?;
        let m: Vec<&EpisodeMetrics> = r.iter().map(|e| &e.metrics).collect();
        let deviation = r
            .iter()
            .zip(&nmpc)
            .map(|(a, b)| mean_distance(&a.path, &b.path))
            .sum::<f64>()
            / r.len().max(1) as f64;
        Ok(Evaluation {
            figures: figures(&m),
            families: per_family(&m),
            deviation,
            relaxed: m.iter().filter(|e| e.relaxed()).count(),
        })
    };
    let save = |h: &History| -> anyhow::Result<()> {
        write_atomic(&history_path, serde_json::to_string_pretty(h)?.as_bytes())?;
        plot(h, &args.out.join("dagger"))
    };
    if history.rounds.is_empty() {
        let e = evaluate(&init)?;
        let episodes = base.manifest.files.len();
        history
            .rounds
            .push(record(0, (episodes, 0, 0), e, nmpc_conser, None));
        save(&history)?;
    }
    let expert = expert_config(steps, 20, BarrierMode::Disk)?;
    for r in 1..=args.rounds {
        let dir = args.out.join(format!("round-{r}"));
        let (prev_model, prev_data) = if r == 1 {
            (args.init.clone(), args.data.clone())
        } else {
            let d = args.out.join(format!("round-{}", r - 1));
            (d.join("model"), d.join("data"))
        };
        if history.rounds.iter().any(|h| h.round == r) && dir.join("model/model.json").is_file() {
            writeln!(out, "round {r}: done earlier, kept")?;
            continue;
        }
        let policy = load_policy(&prev_model)?;
        let prev = load(&prev_data)?;
        // Roll out the current model; label every visited state the expert can start from.
        let starts: Vec<Scenario> = wide(&cs, &safety, args.count, mix(args.seed, r as u64))?
            .into_iter()
            .map(|(s, _)| s)
            .collect();
        let visited: Vec<Start> = roll_out(
            &cs,
            &qp,
            controller.clone(),
            Some(&policy),
            &starts,
            args.noise,
            args.label_every,
        )?
        .into_iter()
        .flat_map(|e| e.visited)
        .collect();
        let labelled: Vec<anyhow::Result<Option<Labelled>>> = visited
            .par_iter()
            .enumerate()
            .map(|(i, s)| {
                if cs.disk(s.obstacle).b(&s.x, &0.0) <= 0.0 || s.x[3] < 0.0 {
                    return Ok(None);
                }
                let scenario = Scenario::new(s.clone(), mix(args.seed, (r * 100_000 + i) as u64));
                let (data, entry, _, _) = episode(&expert, &scenario, steps, None)?;
                if entry.min_b < -1e-3 {
                    return Ok(None);
                }
                let entry = FileEntry {
                    family: Some(format!("dagger-{r}")),
                    ..entry
                };
                Ok(Some((data.to_safetensors(expert.lidar.rays)?, entry)))
            })
            .collect();
        let mut extra = Vec::new();
        let mut dropped = 0;
        for l in labelled {
            match l? {
                Some(e) => extra.push(e),
                None => dropped += 1,
            }
        }
        write_dataset(&dir.join("data"), &prev_data, &prev, &extra)?;
        // The reproduction's training (the paper's settings) with this round's data, sizes
        // and seed, warm-started from the current model.
        let model_arg = match kind {
            Kind::Node => ModelArg::Node,
            Kind::Dcbf => ModelArg::Dcbf,
        };
        let seed = mix(args.seed, 0x7A1 + r as u64) % 1_000_000;
        let base_args = train_args(
            &dir.join("data"),
            model_arg,
            dir.join("model"),
            args.epochs,
            seed,
            args.feasibility,
            true,
        );
        let train = TrainArgs {
            batch: args.batch,
            seq: args.seq,
            observation: crate::ObservationArg::of(init.config().observation),
            lr_gains,
            init: Some(prev_model.clone()),
            ..base_args
        };
        crate::train::run(&train, &mut std::io::sink())
            .with_context(|| format!("round {r}: training"))?;
        let model = load_policy(&dir.join("model"))?;
        let e = evaluate(&model)?;
        let episodes = prev.manifest.files.len() + extra.len();
        let val_loss = model
            .config()
            .training
            .as_ref()
            .and_then(|t| t.get("val_loss")?.as_f64());
        let rec = record(
            r,
            (episodes, extra.len(), dropped),
            e,
            nmpc_conser,
            val_loss,
        );
        history.rounds.retain(|h| h.round != r);
        history.rounds.push(rec);
        save(&history)?;
    }
    writeln!(
        out,
        "| round | data episodes | labelled (dropped) | Conser. (m²) | Safety (m²) | collisions | relaxed QPs (episodes) | overtakes | distance from the expert's path (m) | NMPC Conser. (m²) |"
    )?;
    writeln!(out, "|---|---|---|---|---|---|---|---|---|---|")?;
    let or_dash = |v: Option<String>| v.unwrap_or_else(|| "—".into());
    for h in &history.rounds {
        writeln!(
            out,
            "| {} | {} | {} ({}) | {:.2} ± {:.2} | {:.3} | {} | {} | {}/{} | {} | {:.2} ± {:.2} |",
            h.round,
            h.episodes,
            h.labelled,
            h.dropped,
            h.conser[0],
            h.conser[1],
            h.safety,
            h.collisions,
            or_dash(h.relaxed.map(|n| n.to_string())),
            h.overtakes,
            args.validation,
            or_dash(h.deviation.map(|d| format!("{d:.2}"))),
            h.nmpc_conser[0],
            h.nmpc_conser[1]
        )?;
    }
    for h in &history.rounds {
        let parts: Vec<String> = h
            .families
            .iter()
            .map(|(f, m, e)| format!("{f} {:.2} (expert {:.2})", m[0], e[0]))
            .collect();
        writeln!(
            out,
            "round {}, Conser. per family: {}",
            h.round,
            parts.join(", ")
        )?;
    }
    writeln!(
        out,
        "-> {} and {}",
        history_path.display(),
        args.out.join("dagger.svg").display()
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(r: usize, behind: f64, deviation: Option<f64>) -> RoundRecord {
        RoundRecord {
            round: r,
            episodes: 10,
            labelled: 0,
            dropped: 0,
            conser: [behind, 0.0],
            safety: 0.5,
            collisions: 0,
            overtakes: 2,
            nmpc_conser: [1.47, 0.0],
            families: vec![
                ("behind".into(), [behind, 0.0], [1.47, 0.0]),
                ("beside".into(), [30.0, 0.0], [6.0, 0.0]),
            ],
            deviation,
            relaxed: Some(0),
            val_loss: None,
        }
    }

    #[test]
    fn the_plot_draws_every_family_next_to_the_expert_from_the_first_round_on() {
        let dir = std::env::temp_dir().join(format!("dcbf-dagger-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let stem = dir.join("dagger");
        let mut h = History {
            settings: String::new(),
            rounds: vec![round(0, 4.0, Some(2.0))],
        };
        // Round 0 alone: a point per panel, marked.
        plot(&h, &stem).unwrap();
        let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
        assert!(svg.contains("behind starts") && svg.contains("beside starts"));
        assert!(svg.contains("NMPC expert, same starts"));
        assert_eq!(
            svg.matches("<circle").count(),
            4,
            "two families, the Safety and the distance"
        );
        // A history from before the distance was recorded still draws.
        h.rounds.push(round(1, 2.0, None));
        plot(&h, &stem).unwrap();
        let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
        assert!(svg.contains("<polyline"), "the rounds joined");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
