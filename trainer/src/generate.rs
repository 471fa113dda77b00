//! `trainer generate`: expert data from the NMPC in closed loop.

use crate::dataset::{
    episode_name, sha256_hex, DatasetConfig, EpisodeData, FileEntry, Manifest, FORMAT, VERSION,
};
use crate::files::{read, write_atomic};
use crate::scenarios::sample;
use anyhow::{bail, Context};
use clap::Args;
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::quantile;
use dcbf_core::nmpc::NmpcConfig;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::scenario::{parse_scenarios, Scenario};
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `trainer generate`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Output folder (manifest.json, generate.json and episodes/NNNN.safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of episodes (the paper: 201 = 200 train + 1 validation).
    #[arg(long, default_value_t = 201)]
    pub episodes: usize,
    /// Periods of 0.1 s per episode.
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Seed of the default sampler (ignored with --scenarios).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Take the starts from a scenario file instead of the sampler (its first --episodes entries).
    #[arg(long)]
    pub scenarios: Option<PathBuf>,
    /// The NMPC's horizon in periods.
    #[arg(long, default_value_t = 20)]
    pub horizon: usize,
    /// Start over in a folder that holds other data.
    #[arg(long)]
    pub force: bool,
}

/// Runs one expert episode: `steps + 1` periods so that the last row has its next control.
fn episode(
    cfg: &SimConfig,
    scenario: &Scenario,
    steps: usize,
) -> anyhow::Result<(EpisodeData, FileEntry, Vec<f64>)> {
    let mut sim = Simulation::new(cfg.clone(), scenario, ReferenceSpec::Zero)?;
    let rays = cfg.lidar.rays;
    let mut data = EpisodeData::default();
    let mut times = Vec::with_capacity(steps + 1);
    let mut applied = Vec::with_capacity(2 * (steps + 1));
    for k in 0..=steps {
        if k < steps {
            let z = sim.state();
            let t = sim.time();
            let o = scenario.start.obstacle;
            let (ox, oy) = o.centre_at(t);
            data.lidar.extend(sim.scan().iter().map(|&d| d as f32));
            data.state.extend_from_slice(&z[..4]);
            data.obstacle.extend([ox, oy, o.vx]);
            data.t.push(t);
        }
        let start = Instant::now();
        sim.advance()?;
        times.push(start.elapsed().as_secs_f64());
        sim.record()?;
        applied.extend_from_slice(&sim.state()[4..6]);
    }
    debug_assert_eq!(data.lidar.len(), steps * rays);
    data.u = applied[..2 * steps].to_vec();
    data.u_next = applied[2..].to_vec();
    let m = sim.metrics(&times);
    let entry = FileEntry {
        name: String::new(),
        sha256: String::new(),
        min_b: m.min_b,
        max_bound_violation: m.max_bound_violation,
        overtaken: m.overtaken,
        fallbacks: m.fallbacks,
    };
    Ok((data, entry, times))
}

/// The sidecar that marks episode `i` as complete (written after its data file).
fn sidecar(out: &Path, i: usize) -> PathBuf {
    out.join(format!("episodes/{i:04}.json"))
}

/// A finished episode from an interrupted run, if its files are whole.
fn finished(out: &Path, i: usize) -> Option<FileEntry> {
    let entry: FileEntry = serde_json::from_slice(&std::fs::read(sidecar(out, i)).ok()?).ok()?;
    let bytes = std::fs::read(out.join(&entry.name)).ok()?;
    (sha256_hex(&bytes) == entry.sha256).then_some(entry)
}

/// The set-up `trainer generate` runs the expert in, for episodes of `steps` periods.
fn expert_config(steps: usize, horizon: usize) -> anyhow::Result<SimConfig> {
    let nmpc = NmpcConfig {
        horizon,
        ..NmpcConfig::default()
    };
    nmpc.validate()?;
    Ok(SimConfig {
        case: CaseStudy {
            periods: steps + 1,
            ..CaseStudy::default()
        },
        lidar: LidarConfig::default(),
        method: Method::Dopri5(Dopri5Options::default()),
        controller: Controller::Nmpc(nmpc),
        safety: Default::default(),
    })
}

/// `count` expert episodes of `steps` periods from the default sampler's starts of `seed`, in
/// memory (what `trainer generate` writes, for benchmarks and tests).
pub fn expert_episodes(count: usize, steps: usize, seed: u64) -> anyhow::Result<Vec<EpisodeData>> {
    let cfg = expert_config(steps, NmpcConfig::default().horizon)?;
    sample(count, seed)?
        .iter()
        .map(|s| episode(&cfg, s, steps).map(|e| e.0))
        .collect()
}

/// Runs `trainer generate`.
pub fn run(args: &GenerateArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.episodes == 0 || args.steps == 0 {
        bail!("--episodes and --steps must be at least 1");
    }
    let case = CaseStudy {
        periods: args.steps + 1,
        ..CaseStudy::default()
    };
    let (scenarios, seed, scenarios_sha256) = match &args.scenarios {
        Some(path) => {
            let bytes = read(path)?;
            let all = parse_scenarios(&bytes, &case).with_context(|| path.display().to_string())?;
            if all.len() < args.episodes {
                bail!(
                    "{} holds {} scenarios, fewer than --episodes {}",
                    path.display(),
                    all.len(),
                    args.episodes
                );
            }
            (
                all[..args.episodes].to_vec(),
                None,
                Some(sha256_hex(&bytes)),
            )
        }
        None => (sample(args.episodes, args.seed)?, Some(args.seed), None),
    };
    let cfg = expert_config(args.steps, args.horizon)?;
    let lidar = cfg.lidar.clone();
    let config = DatasetConfig {
        format: FORMAT.into(),
        version: VERSION,
        episodes: args.episodes,
        steps: args.steps,
        rays: lidar.rays,
        lidar_range: lidar.range,
        dt: case.dt,
        seed,
        scenarios_sha256,
        horizon: args.horizon,
    };
    prepare(&args.out, &config, args.force)?;
    let bar = ProgressBar::new(args.episodes as u64).with_style(
        ProgressStyle::with_template(
            "generate [{bar:30}] {pos}/{len} episodes {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let resumed = (0..args.episodes)
        .filter(|&i| finished(&args.out, i).is_some())
        .count();
    bar.inc(resumed as u64);
    let results: Vec<anyhow::Result<(FileEntry, Vec<f64>)>> = scenarios
        .par_iter()
        .enumerate()
        .map(|(i, scenario)| {
            if let Some(entry) = finished(&args.out, i) {
                return Ok((entry, Vec::new()));
            }
            let (data, mut entry, times) =
                episode(&cfg, scenario, args.steps).with_context(|| format!("episode {i}"))?;
            let bytes = data.to_safetensors(cfg.lidar.rays)?;
            entry.name = episode_name(i);
            entry.sha256 = sha256_hex(&bytes);
            write_atomic(&args.out.join(&entry.name), &bytes)?;
            write_atomic(
                &sidecar(&args.out, i),
                serde_json::to_string(&entry)?.as_bytes(),
            )?;
            bar.inc(1);
            Ok((entry, times))
        })
        .collect();
    bar.finish_and_clear();
    let mut files = Vec::with_capacity(args.episodes);
    let mut times = Vec::new();
    for r in results {
        let (entry, t) = r?;
        files.push(entry);
        times.extend(t);
    }
    let manifest = Manifest { config, files };
    write_atomic(
        &args.out.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)?.as_bytes(),
    )?;
    let f = &manifest.files;
    let min_b = f.iter().map(|e| e.min_b).fold(f64::INFINITY, f64::min);
    writeln!(
        out,
        "generate: {} episodes x {} periods ({} resumed), min b = {:.4e}, overtakes {}/{}, fallbacks {}, max bound violation {:.1e}, NMPC step median {:.0} µs, max {:.0} µs -> {}",
        f.len(),
        args.steps,
        resumed,
        min_b,
        f.iter().filter(|e| e.overtaken).count(),
        f.len(),
        f.iter().map(|e| e.fallbacks).sum::<usize>(),
        f.iter().map(|e| e.max_bound_violation).fold(0.0, f64::max),
        quantile(&times, 0.5).unwrap_or(f64::NAN) * 1e6,
        quantile(&times, 1.0).unwrap_or(f64::NAN) * 1e6,
        args.out.display()
    )?;
    Ok(())
}

/// Readies the output folder: a new or empty one gets `generate.json`; one from an interrupted
/// run with the same settings is resumed; anything else needs `--force` (and then starts over).
fn prepare(out: &Path, config: &DatasetConfig, force: bool) -> anyhow::Result<()> {
    let marker = out.join("generate.json");
    let same = std::fs::read(&marker)
        .ok()
        .and_then(|b| serde_json::from_slice::<DatasetConfig>(&b).ok())
        .is_some_and(|c| &c == config);
    if !same {
        let non_empty = out.exists()
            && std::fs::read_dir(out)
                .with_context(|| format!("reading {}", out.display()))?
                .next()
                .is_some();
        if non_empty {
            if !force {
                bail!(
                    "{} holds other data (or a dataset generated with other settings); pass --force to start over",
                    out.display()
                );
            }
            let episodes = out.join("episodes");
            if episodes.exists() {
                std::fs::remove_dir_all(&episodes)
                    .with_context(|| format!("removing {}", episodes.display()))?;
            }
        }
        write_atomic(&marker, serde_json::to_string_pretty(config)?.as_bytes())?;
    }
    Ok(())
}
