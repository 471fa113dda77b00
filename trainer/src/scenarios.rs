//! `trainer scenarios`: a scenario file of seeded starts from the default sampler.

use crate::files::write_atomic;
use anyhow::bail;
use clap::Args;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::sampler::StartSampler;
use dcbf_core::scenario::{scenarios_to_json, Scenario};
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
    /// The file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite an existing file.
    #[arg(long)]
    pub force: bool,
}

/// The `count` seeded scenarios of `seed` (shared with `eval --count --seed`).
pub fn sample(count: usize, seed: u64) -> anyhow::Result<Vec<Scenario>> {
    let cs = CaseStudy::default();
    let starts = StartSampler::default().sample_many(&cs, seed, count);
    if starts.len() < count {
        bail!("the sampler found only {} safe starts", starts.len());
    }
    Ok(starts
        .into_iter()
        .enumerate()
        .map(|(i, start)| Scenario::new(start, seed.wrapping_mul(100_000).wrapping_add(i as u64)))
        .collect())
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
    let scenarios = sample(args.count, args.seed)?;
    write_atomic(&args.out, scenarios_to_json(&scenarios).as_bytes())?;
    writeln!(
        out,
        "{} scenarios -> {}",
        scenarios.len(),
        args.out.display()
    )?;
    Ok(())
}
