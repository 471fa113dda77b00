//! `trainer scenarios`: a scenario file of seeded starts from the default sampler (or one start
//! family's box), inside the start set of the chosen barrier mode and feasibility layer.

use crate::files::write_atomic;
use crate::SafetyArgs;
use anyhow::bail;
use clap::Args;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::safety::Safety;
use dcbf_core::scenario::{sample_scenarios, scenarios_to_json, Scenario};
use std::io::Write;
use std::path::PathBuf;

/// Arguments of `trainer scenarios`.
#[derive(Debug, Args)]
pub struct ScenariosArgs {
    /// Number of scenarios.
    #[arg(long, default_value_t = 100)]
    pub count: usize,
    /// Seed of the sampler; scenario i gets the episode seed `seed * 100000 + i`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Draw the starts from this family's box (as `generate --starts wide` and `soak` do)
    /// instead of the default sampler's, still inside the start set.
    #[arg(long, value_enum)]
    pub family: Option<crate::starts::Family>,
    /// The start set the starts are drawn inside (the barrier mode's chain and, with the
    /// feasibility rows, a backup manoeuvre's certificate).
    #[command(flatten)]
    pub safety: SafetyArgs,
    /// The file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite an existing file.
    #[arg(long)]
    pub force: bool,
}

/// The `count` seeded scenarios of `seed` inside the default start set (the disk with the
/// feasibility rows).
pub fn sample(count: usize, seed: u64) -> anyhow::Result<Vec<Scenario>> {
    sample_with(count, seed, &Safety::default())
}

/// The `count` seeded scenarios of `seed` inside the start set of `safety` (shared with `eval
/// --count --seed` and `generate`).
pub fn sample_with(count: usize, seed: u64, safety: &Safety) -> anyhow::Result<Vec<Scenario>> {
    let scenarios = sample_scenarios(&CaseStudy::default(), safety, count, seed);
    if scenarios.len() < count {
        bail!("the sampler found only {} safe starts", scenarios.len());
    }
    Ok(scenarios)
}

/// Runs `trainer scenarios`.
pub fn run(args: &ScenariosArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    if args.out.exists() && !args.force {
        bail!(
            "{} exists; pass --force to overwrite it",
            args.out.display()
        );
    }
    let safety = args.safety.safety();
    let scenarios = match args.family {
        Some(f) => {
            crate::starts::of_family(&CaseStudy::default(), &safety, f, args.count, args.seed)?
        }
        None => sample_with(args.count, args.seed, &safety)?,
    };
    write_atomic(&args.out, scenarios_to_json(&scenarios).as_bytes())?;
    writeln!(
        out,
        "{} scenarios -> {}",
        scenarios.len(),
        args.out.display()
    )?;
    Ok(())
}
