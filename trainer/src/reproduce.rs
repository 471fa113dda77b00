//! `trainer reproduce`: generate → train (both models) → eval → export, in one command.

use crate::eval::{EvalArgs, FixedSolver};
use crate::files::{prepare_output_dir, read, write_atomic};
use crate::simulate::ControllerKind;
use crate::train::{ModelArg, ThetaArg, TrainArgs, TrainSolver};
use crate::{BarrierArg, FeasibilityArg, GenerateArgs, SafetyArgs};
use anyhow::bail;
use clap::Args;
use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `trainer reproduce`.
#[derive(Clone, Debug, Args)]
pub struct ReproduceArgs {
    /// Output folder: data/, models/{node,dcbf}/, eval/ and summary.md.
    #[arg(long)]
    pub out: PathBuf,
    /// Small settings (21 episodes, 3 epochs, 10 scenarios) that finish in a few minutes.
    #[arg(long)]
    pub quick: bool,
    /// Seed of the data and the training (evaluation uses seed + 1's scenarios).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also copy the two trained models into DIR/dcbf and DIR/node (e.g. www/models, the page's).
    #[arg(long)]
    pub export: Option<PathBuf>,
    /// Check the two trained models against those in DIR/dcbf and DIR/node byte for byte (e.g.
    /// www/models: a full run must reproduce the shipped models); a difference fails the run,
    /// naming the file and both SHA-256s.
    #[arg(long, conflicts_with = "export")]
    pub verify: Option<PathBuf>,
    /// The dCBF's QP in training and evaluation: the paper's (off, the default: Table I as the
    /// paper ran it), or with the feasibility layer's certificate rows (on).
    #[arg(long, value_enum, default_value = "off")]
    pub feasibility: FeasibilityArg,
    /// Write into folders that already hold data (--out, and --export's model folders).
    #[arg(long)]
    pub force: bool,
}

struct Settings {
    episodes: usize,
    epochs: usize,
    scenarios: usize,
}

impl ReproduceArgs {
    fn settings(&self) -> Settings {
        if self.quick {
            Settings {
                episodes: 21,
                epochs: 3,
                scenarios: 10,
            }
        } else {
            Settings {
                episodes: 201,
                epochs: 30,
                scenarios: 100,
            }
        }
    }
}

/// The training `reproduce` runs (the paper's settings: RK4 one step, batch 20 × 10, RMSprop 1e-3,
/// noise up to 0.6, the ϑp head, the disk) for `model` on `data` into `out`; `dagger` starts
/// from it too.
pub(crate) fn train_args(
    data: &Path,
    model: ModelArg,
    out: PathBuf,
    epochs: usize,
    seed: u64,
    feasibility: FeasibilityArg,
    force: bool,
) -> TrainArgs {
    TrainArgs {
        data: data.to_path_buf(),
        model,
        out,
        epochs,
        solver: TrainSolver::Rk4,
        substeps: 1,
        seed,
        batch: 20,
        seq: 10,
        lr: 1e-3,
        lr_gains: None,
        noise: 0.6,
        theta_p: ThetaArg::Head,
        observation: crate::ObservationArg::Paper,
        // The paper's disk (Table I stays the paper's).
        barrier: crate::BarrierArg::Disk,
        feasibility,
        val_episodes: 1,
        init: None,
        freeze_policy: false,
        threads: 2,
        max_batches: None,
        resume: false,
        force,
    }
}

fn export(models: &Path, to: &Path, force: bool) -> anyhow::Result<()> {
    for kind in ["dcbf", "node"] {
        let dest = to.join(kind);
        for f in ["model.json", "model.safetensors"] {
            if dest.join(f).exists() && !force {
                bail!(
                    "{} already holds a model; pass --force to replace it",
                    dest.display()
                );
            }
        }
    }
    for kind in ["dcbf", "node"] {
        for f in ["model.safetensors", "model.json"] {
            let bytes = read(&models.join(kind).join(f))?;
            write_atomic(&to.join(kind).join(f), &bytes)?;
        }
    }
    Ok(())
}

/// Checks that the models in `produced/{dcbf,node}` are byte for byte those in
/// `reference/{dcbf,node}` (their `model.json` and `model.safetensors`).
pub fn verify_models(produced: &Path, reference: &Path) -> anyhow::Result<()> {
    let mut differ = Vec::new();
    for kind in ["dcbf", "node"] {
        for f in ["model.json", "model.safetensors"] {
            let (a, b) = (produced.join(kind).join(f), reference.join(kind).join(f));
            let (x, y) = (read(&a)?, read(&b)?);
            if x != y {
                differ.push(format!(
                    "{} (sha256 {}) differs from {} (sha256 {})",
                    a.display(),
                    crate::dataset::sha256_hex(&x),
                    b.display(),
                    crate::dataset::sha256_hex(&y)
                ));
            }
        }
    }
    if !differ.is_empty() {
        bail!(
            "the trained models are not those of {}: {}",
            reference.display(),
            differ.join("; ")
        );
    }
    Ok(())
}

/// Runs `trainer reproduce`.
pub fn run(args: &ReproduceArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let s = args.settings();
    prepare_output_dir(&args.out, args.force)?;
    if let Some(to) = &args.export {
        for kind in ["dcbf", "node"] {
            if to.join(kind).join("model.json").exists() && !args.force {
                bail!(
                    "{} already holds a model; pass --force to replace it",
                    to.join(kind).display()
                );
            }
        }
    }
    if let Some(reference) = &args.verify {
        // Before the long run, not after it.
        for kind in ["dcbf", "node"] {
            for f in ["model.json", "model.safetensors"] {
                if !reference.join(kind).join(f).is_file() {
                    bail!(
                        "--verify {}: no {}",
                        reference.display(),
                        reference.join(kind).join(f).display()
                    );
                }
            }
        }
    }
    let data = args.out.join("data");
    let models = args.out.join("models");
    let eval_dir = args.out.join("eval");
    let mut stages: Vec<(String, f64)> = Vec::new();
    let mut timed = |name: &str,
                     f: &mut dyn FnMut(&mut dyn Write) -> anyhow::Result<()>,
                     out: &mut dyn Write|
     -> anyhow::Result<()> {
        writeln!(out, "\n== {name}")?;
        let t = Instant::now();
        f(out)?;
        stages.push((name.to_string(), t.elapsed().as_secs_f64()));
        Ok(())
    };
    let gen = GenerateArgs {
        out: data.clone(),
        episodes: s.episodes,
        steps: 100,
        seed: args.seed,
        scenarios: None,
        horizon: 20,
        starts: crate::generate::StartsArg::Default,
        // Table I is the paper's: the disk, in the expert and in the dCBF's rows.
        barrier: BarrierArg::Disk,
        force: args.force,
    };
    timed("generate", &mut |o| crate::generate::run(&gen, o), out)?;
    let node = train_args(
        &data,
        ModelArg::Node,
        models.join("node"),
        s.epochs,
        args.seed,
        args.feasibility,
        args.force,
    );
    timed(
        "train neural ODE",
        &mut |o| crate::train::run(&node, o),
        out,
    )?;
    let dcbf = train_args(
        &data,
        ModelArg::Dcbf,
        models.join("dcbf"),
        s.epochs,
        args.seed,
        args.feasibility,
        args.force,
    );
    timed("train dCBF", &mut |o| crate::train::run(&dcbf, o), out)?;
    let eval = EvalArgs {
        models: models.clone(),
        scenarios: None,
        count: s.scenarios,
        seed: args.seed + 1,
        noise: 0.4,
        controllers: vec![
            ControllerKind::Nmpc,
            ControllerKind::Node,
            ControllerKind::Dcbf,
        ],
        fixed: ["safe", "fixed_adams", "rk4x1"]
            .iter()
            .map(|f| FixedSolver::parse(f).map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<_>>()?,
        safety: SafetyArgs {
            barrier: BarrierArg::Disk,
            feasibility: args.feasibility,
        },
        plot_scenario: 0,
        data: Some(data.clone()),
        out: eval_dir.clone(),
        force: args.force,
    };
    timed("eval", &mut |o| crate::eval::run(&eval, o), out)?;
    if let Some(to) = &args.export {
        timed("export", &mut |_| export(&models, to, args.force), out)?;
    }
    if let Some(reference) = &args.verify {
        verify_models(&models, reference)?;
        writeln!(
            out,
            "verify: both models are byte for byte those of {}",
            reference.display()
        )?;
    }
    let table = String::from_utf8(read(&eval_dir.join("table.md"))?)?;
    let mut md = String::new();
    let cmd = format!(
        "trainer reproduce --out {}{}{}{}",
        args.out.display(),
        if args.quick { " --quick" } else { "" },
        if args.seed != 0 {
            format!(" --seed {}", args.seed)
        } else {
            String::new()
        },
        if args.feasibility == FeasibilityArg::On {
            " --feasibility on"
        } else {
            ""
        }
    );
    let _ = writeln!(
        md,
        "# Reproduction ({})\n",
        if args.quick { "quick" } else { "full" }
    );
    let _ = writeln!(md, "Produced by `{cmd}`: {} expert episodes × 100 periods, both models trained {} epochs (RK4, batch 20 × 10 periods), evaluated on {} scenarios of the default sampler (seed {}) with 40 % LiDAR noise.\n", s.episodes, s.epochs, s.scenarios, args.seed + 1);
    md.push_str(&table);
    md.push_str("\n![controls and safety](eval/profiles.png)\n\n![trajectories](eval/trajectories.png)\n\n![snapshots](eval/snapshots.png)\n\n![minimum of b](eval/min_b_histogram.png)\n\n![open loop on the validation episode (Fig. 2b)](eval/open_loop.png)\n\n![training, dCBF](models/dcbf/loss.png)\n\n");
    md.push_str("| stage | wall time |\n|---|---|\n");
    let total: f64 = stages.iter().map(|s| s.1).sum();
    for (name, t) in &stages {
        let _ = writeln!(md, "| {name} | {t:.1} s |");
    }
    let _ = writeln!(md, "| total | {total:.1} s |");
    write_atomic(&args.out.join("summary.md"), md.as_bytes())?;
    writeln!(
        out,
        "\nreproduce: {total:.1} s in all; summary in {}",
        args.out.join("summary.md").display()
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verify_accepts_the_same_models_and_names_a_different_file() {
        let root = std::env::temp_dir().join(format!("dcbf-verify-{}", std::process::id()));
        let (a, b) = (root.join("a"), root.join("b"));
        for dir in [&a, &b] {
            for kind in ["dcbf", "node"] {
                std::fs::create_dir_all(dir.join(kind)).unwrap();
                std::fs::write(dir.join(kind).join("model.json"), kind).unwrap();
                std::fs::write(dir.join(kind).join("model.safetensors"), [1u8, 2, 3]).unwrap();
            }
        }
        verify_models(&a, &b).unwrap();
        std::fs::write(b.join("node").join("model.safetensors"), [1u8, 2, 4]).unwrap();
        let e = verify_models(&a, &b).unwrap_err().to_string();
        assert!(
            e.contains("node") && e.contains("model.safetensors") && e.contains("sha256"),
            "{e}"
        );
        assert!(!e.contains("model.json"), "{e}");
        std::fs::remove_file(b.join("dcbf").join("model.json")).unwrap();
        assert!(verify_models(&a, &b).is_err(), "a missing file is an error");
        let _ = std::fs::remove_dir_all(&root);
    }
}
