//! `trainer generate`: expert data from the NMPC in closed loop.
//!
//! In the footprint barrier mode the starts are drawn inside (or, from a scenario file,
//! checked against) the footprint's start set, and the expert keeps the car's body, not only
//! its centre, off the vehicle: it plans with every disk enlarged by the ego's half-diagonal
//! `√((L/2)² + (W/2)²)` ([`NmpcConfig::clearance`]), so a centre outside the enlarged disk puts
//! every point of the ego outside the paper's disk, which covers the vehicle. Every footprint
//! episode is checked for contact of the true rectangles at every 0.01 s sample.

use crate::dataset::{
    episode_name, sha256_hex, DatasetConfig, EpisodeData, FileEntry, Manifest, FORMAT, VERSION,
};
use crate::files::{read, write_atomic};
use crate::scenarios::{sample, sample_with};
use crate::BarrierArg;
use anyhow::{bail, Context};
use clap::Args;
use dcbf_core::barrier::Barrier;
use dcbf_core::hocbf::BarrierMode;
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::quantile;
use dcbf_core::nmpc::{NmpcConfig, NmpcQpSolver};
use dcbf_core::prelude::CaseStudy;
use dcbf_core::safety::Safety;
use dcbf_core::scenario::{parse_scenarios_with, Scenario};
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// An expert episode with a sample below this `b` is a breach, m² (integration error above it).
const UNSAFE_B: f64 = -1e-3;

/// Where `generate`'s episodes start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum StartsArg {
    /// The default sampler's box (the paper's: behind the vehicle).
    Default,
    /// The start families of `crate::starts::WIDE`.
    Wide,
}

/// Arguments of `trainer generate`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Output folder (manifest.json, generate.json and episodes/NNNN.safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of episodes (the paper: 201 = 200 train + 1 validation).
    #[arg(long = "count", alias = "episodes", default_value_t = 201)]
    pub episodes: usize,
    /// Control periods of 0.1 s per episode.
    #[arg(long = "periods", alias = "steps", default_value_t = 100)]
    pub steps: usize,
    /// Seed of the default sampler (ignored with --scenarios).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Take the starts from a scenario file instead of the sampler (its first --count entries).
    #[arg(long)]
    pub scenarios: Option<PathBuf>,
    /// The NMPC's horizon in periods.
    #[arg(long, default_value_t = 20)]
    pub horizon: usize,
    /// Where the episodes start: default (the default sampler's box, behind the vehicle) or
    /// wide (behind 30 %, beside the vehicle 20 %, on the start set's boundary 20 %, ahead of a
    /// faster vehicle 15 %, after a drag of the page 15 %), all inside the start set.
    #[arg(
        long,
        value_enum,
        default_value = "default",
        conflicts_with = "scenarios"
    )]
    pub starts: StartsArg,
    /// disk (the paper's: the expert keeps the ego's centre out of the disk) or footprint (the
    /// car's body: starts inside the footprint's start set, the expert's disks enlarged by the
    /// ego's half-diagonal, every episode checked for contact).
    #[arg(long, value_enum, default_value = "disk")]
    pub barrier: BarrierArg,
    /// Start over in a folder that holds other data.
    #[arg(long)]
    pub force: bool,
}

/// What a footprint-mode episode is checked for.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct FootprintCheck {
    /// Whether the ego's and a vehicle's true rectangles overlapped at any 0.01 s sample.
    contact: bool,
    /// The smallest `b` of the expert's enlarged disks over every sample, m²: `≥ 0` puts every
    /// point of the ego outside the paper's disk.
    min_b_body: f64,
}

/// The sidecar `episodes/NNNN.json`: the manifest's entry and, in footprint mode, its check
/// (a disk-mode sidecar is the entry alone, byte for byte).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Sidecar {
    #[serde(flatten)]
    entry: FileEntry,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    footprint: Option<FootprintCheck>,
}

/// `generate.json`: the settings, and the barrier mode when it is not the disk (a disk-mode
/// file is the settings alone, byte for byte, as before the mode existed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Marker {
    #[serde(flatten)]
    config: DatasetConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    barrier: Option<String>,
}

impl Marker {
    fn mode(&self) -> &str {
        self.barrier.as_deref().unwrap_or("disk")
    }
}

/// The ego's half-diagonal `√((L/2)² + (W/2)²)`, m: the footprint expert's clearance.
fn half_diagonal(case: &CaseStudy) -> f64 {
    0.5 * case.ego_length.hypot(case.ego_width)
}

/// The smallest `b` over `obstacles` of the disks `case` plans with, at `x` and `t`.
fn planning_b(
    case: &CaseStudy,
    obstacles: &[dcbf_core::obstacle::Obstacle],
    x: &[f64],
    t: f64,
) -> f64 {
    obstacles
        .iter()
        .map(|o| case.disk(*o).b(x, &t))
        .fold(f64::INFINITY, f64::min)
}

/// Runs one expert episode: `steps + 1` periods so that the last row has its next control.
/// With `footprint` (the case the expert plans with), the episode's footprint check too.
pub(crate) fn episode(
    cfg: &SimConfig,
    scenario: &Scenario,
    steps: usize,
    footprint: Option<&CaseStudy>,
) -> anyhow::Result<(EpisodeData, FileEntry, Option<FootprintCheck>, Vec<f64>)> {
    let mut sim = Simulation::new(cfg.clone(), scenario, ReferenceSpec::Zero)?;
    let rays = cfg.lidar.rays;
    let mut data = EpisodeData {
        u_start: scenario.start.u,
        ..EpisodeData::default()
    };
    let clock = Instant::now();
    let mut applied = Vec::with_capacity(2 * (steps + 1));
    for k in 0..=steps {
        if k < steps {
            // The scan of period k, cast at its start (the one the expert's step sees): without
            // this the scan held would still be period k − 1's.
            sim.sense()?;
            let z = sim.state();
            let t = sim.time();
            let o = scenario.start.obstacle;
            let (ox, oy) = o.centre_at(t);
            data.lidar.extend(sim.scan().iter().map(|&d| d as f32));
            data.state.extend_from_slice(&z[..4]);
            data.obstacle.extend([ox, oy, o.vx]);
            data.t.push(t);
        }
        sim.advance_timed(&mut || clock.elapsed().as_secs_f64())?;
        sim.record()?;
        applied.extend_from_slice(&sim.state()[4..6]);
    }
    debug_assert_eq!(data.lidar.len(), steps * rays);
    data.u = applied[..2 * steps].to_vec();
    data.u_next = applied[2..].to_vec();
    let m = sim.metrics();
    let obstacles = scenario.obstacles();
    let check = footprint.map(|planning| FootprintCheck {
        contact: m.collided,
        min_b_body: sim
            .samples()
            .iter()
            .map(|q| planning_b(planning, &obstacles, &q.x, q.t))
            .fold(f64::INFINITY, f64::min),
    });
    let entry = FileEntry {
        name: String::new(),
        sha256: String::new(),
        min_b: m.min_b,
        max_bound_violation: m.max_bound_violation,
        overtaken: m.overtaken,
        fallbacks: m.fallbacks,
        family: None,
    };
    Ok((data, entry, check, sim.step_times().to_vec()))
}

/// The sidecar that marks episode `i` as complete (written after its data file).
fn sidecar(out: &Path, i: usize) -> PathBuf {
    out.join(format!("episodes/{i:04}.json"))
}

/// A finished episode from an interrupted run, if its files are whole (and, in footprint mode,
/// its sidecar holds the check).
fn finished(out: &Path, i: usize, footprint: bool) -> Option<Sidecar> {
    let side: Sidecar = serde_json::from_slice(&std::fs::read(sidecar(out, i)).ok()?).ok()?;
    if side.footprint.is_some() != footprint {
        return None;
    }
    let bytes = std::fs::read(out.join(&side.entry.name)).ok()?;
    (sha256_hex(&bytes) == side.entry.sha256).then_some(side)
}

/// The start set of `mode` (with the feasibility rows).
fn start_set(mode: BarrierMode) -> Safety {
    Safety {
        barrier: mode,
        ..Safety::default()
    }
}

/// The set-up `trainer generate` runs the expert in, for episodes of `steps` periods, in
/// barrier mode `mode` (footprint: the expert's disks enlarged by the ego's half-diagonal).
pub(crate) fn expert_config(
    steps: usize,
    horizon: usize,
    mode: BarrierMode,
) -> anyhow::Result<SimConfig> {
    let case = CaseStudy {
        periods: steps + 1,
        ..CaseStudy::default()
    };
    // The expert labels with the Clarabel path: the shipped dataset and models were made with
    // it. The condensed path (the default elsewhere) moves the labels by about 1e-5, yet the
    // dCBF's Table I Conser. over training seeds 0-2 was 3.98-4.33 m² on these labels and
    // 3.78-9.78 on the condensed ones (README, "The NMPC expert and its data"): not understood
    // yet, so the labels stay.
    let nmpc = NmpcConfig {
        horizon,
        clearance: match mode {
            BarrierMode::Disk => 0.0,
            BarrierMode::Footprint => half_diagonal(&case),
        },
        qp_solver: NmpcQpSolver::Clarabel,
        ..NmpcConfig::default()
    };
    nmpc.validate()?;
    Ok(SimConfig {
        case,
        lidar: LidarConfig::default(),
        method: Method::Dopri5(Dopri5Options::default()),
        controller: Controller::Nmpc(nmpc),
        safety: start_set(mode),
    })
}

/// The case the expert of `cfg` plans with, when it has a clearance (footprint mode).
fn footprint_case(cfg: &SimConfig) -> Option<CaseStudy> {
    match &cfg.controller {
        Controller::Nmpc(n) if n.clearance > 0.0 => Some(n.planning_case(&cfg.case)),
        _ => None,
    }
}

/// `count` expert episodes of `steps` periods from the default sampler's starts of `seed`, in
/// memory (what `trainer generate` writes, for benchmarks and tests).
pub fn expert_episodes(count: usize, steps: usize, seed: u64) -> anyhow::Result<Vec<EpisodeData>> {
    let cfg = expert_config(steps, NmpcConfig::default().horizon, BarrierMode::Disk)?;
    sample(count, seed)?
        .iter()
        .map(|s| episode(&cfg, s, steps, None).map(|e| e.0))
        .collect()
}

/// Runs `trainer generate`.
pub fn run(args: &GenerateArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.episodes == 0 || args.steps == 0 {
        bail!("--count and --periods must be at least 1");
    }
    let mode = args.barrier.mode();
    let cfg = expert_config(args.steps, args.horizon, mode)?;
    let case = cfg.case.clone();
    let planning = footprint_case(&cfg);
    // The family of each episode, for a wide dataset.
    let mut families: Vec<String> = Vec::new();
    let (scenarios, seed, scenarios_sha256) = match &args.scenarios {
        Some(path) => {
            let bytes = read(path)?;
            let all = parse_scenarios_with(&bytes, &case, &cfg.safety)
                .with_context(|| path.display().to_string())?;
            if all.len() < args.episodes {
                bail!(
                    "{} holds {} scenarios, fewer than --count {}",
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
        None => (
            match args.starts {
                StartsArg::Default => sample_with(args.episodes, args.seed, &cfg.safety)?,
                StartsArg::Wide => {
                    let drawn = crate::starts::wide(&case, &cfg.safety, args.episodes, args.seed)?;
                    families = drawn.iter().map(|(_, f)| f.name().to_string()).collect();
                    drawn.into_iter().map(|(s, _)| s).collect()
                }
            },
            Some(args.seed),
            None,
        ),
    };
    if let Some(planning) = &planning {
        // The expert cannot keep the body out from a start whose centre is already inside its
        // enlarged disk.
        for (i, s) in scenarios.iter().enumerate() {
            let b = planning_b(planning, &s.obstacles(), &s.start.x, 0.0);
            if b.is_nan() || b <= 0.0 {
                bail!(
                    "scenario {i}: the footprint expert needs the ego's centre outside its disk of radius r + half-diagonal = {:.2} m (b = {b:.3} m² at t = 0)",
                    planning.radius
                );
            }
        }
    }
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
        starts: (args.starts == StartsArg::Wide).then(|| "wide".to_string()),
    };
    let marker = Marker {
        config: config.clone(),
        barrier: (mode != BarrierMode::Disk).then(|| mode.name().to_string()),
    };
    prepare(&args.out, &marker, args.force)?;
    let bar = ProgressBar::new(args.episodes as u64).with_style(
        ProgressStyle::with_template(
            "generate [{bar:30}] {pos}/{len} episodes {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let footprint = planning.is_some();
    let resumed = (0..args.episodes)
        .filter(|&i| finished(&args.out, i, footprint).is_some())
        .count();
    bar.inc(resumed as u64);
    let results: Vec<anyhow::Result<(Sidecar, Vec<f64>)>> = scenarios
        .par_iter()
        .enumerate()
        .map(|(i, scenario)| {
            if let Some(side) = finished(&args.out, i, footprint) {
                return Ok((side, Vec::new()));
            }
            let (data, mut entry, check, times) =
                episode(&cfg, scenario, args.steps, planning.as_ref())
                    .with_context(|| format!("episode {i}"))?;
            let bytes = data.to_safetensors(cfg.lidar.rays)?;
            entry.name = episode_name(i);
            entry.family = families.get(i).cloned();
            entry.sha256 = sha256_hex(&bytes);
            write_atomic(&args.out.join(&entry.name), &bytes)?;
            let side = Sidecar {
                entry,
                footprint: check,
            };
            write_atomic(
                &sidecar(&args.out, i),
                serde_json::to_string(&side)?.as_bytes(),
            )?;
            bar.inc(1);
            Ok((side, times))
        })
        .collect();
    bar.finish_and_clear();
    let mut files = Vec::with_capacity(args.episodes);
    let mut checks = Vec::new();
    let mut times = Vec::new();
    for r in results {
        let (side, t) = r?;
        files.push(side.entry);
        checks.extend(side.footprint);
        times.extend(t);
    }
    let manifest = Manifest { config, files };
    write_atomic(
        &args.out.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)?.as_bytes(),
    )?;
    let f = &manifest.files;
    let min_b = f.iter().map(|e| e.min_b).fold(f64::INFINITY, f64::min);
    let contacts: Vec<usize> = (0..checks.len()).filter(|&i| checks[i].contact).collect();
    let footprint_report = match &planning {
        None => String::new(),
        Some(p) => format!(
            ", footprint expert (disk r + {:.2} m): contacts {}/{}, min b of its disk = {:.4e}",
            p.radius - case.radius,
            contacts.len(),
            checks.len(),
            checks
                .iter()
                .map(|c| c.min_b_body)
                .fold(f64::INFINITY, f64::min)
        ),
    };
    writeln!(
        out,
        "generate: {} episodes x {} periods ({} resumed), min b = {:.4e}{footprint_report}, overtakes {}/{}, fallbacks {}, max bound violation {:.1e}, NMPC step median {:.0} µs, max {:.0} µs -> {}",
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
    if manifest.config.starts.is_some() {
        // Per family: episodes, the smallest b, overtakes.
        let mut names: Vec<&str> = Vec::new();
        for e in f {
            let n = e.family.as_deref().unwrap_or("?");
            if !names.contains(&n) {
                names.push(n);
            }
        }
        for n in names {
            let of: Vec<&FileEntry> = f
                .iter()
                .filter(|e| e.family.as_deref() == Some(n))
                .collect();
            writeln!(
                out,
                "  {n}: {} episodes, min b = {:.4e}, overtakes {}/{}",
                of.len(),
                of.iter().map(|e| e.min_b).fold(f64::INFINITY, f64::min),
                of.iter().filter(|e| e.overtaken).count(),
                of.len()
            )?;
        }
    }
    // The expert's data must be safe at every 0.01 s sample (a breach beyond the integration's
    // tolerance is not a demonstration to imitate).
    let unsafe_episodes: Vec<usize> = (0..f.len()).filter(|&i| f[i].min_b < UNSAFE_B).collect();
    if let Some(&i) = unsafe_episodes.first() {
        bail!(
            "the expert left the safe set (b < {UNSAFE_B:e} m²) in {} episode(s), first episode {i} (b = {:.4e}; written to {})",
            unsafe_episodes.len(),
            f[i].min_b,
            args.out.display()
        );
    }
    if let Some(&i) = contacts.first() {
        bail!(
            "the footprint expert touched a vehicle in {} episode(s), first episode {i} (written to {}; see episodes/{i:04}.json)",
            contacts.len(),
            args.out.display()
        );
    }
    Ok(())
}

/// Readies the output folder: a new or empty one gets `generate.json`; one from an interrupted
/// run with the same settings is resumed; anything else needs `--force` (and then starts over).
/// A dataset of the other barrier mode is named as such.
fn prepare(out: &Path, config: &Marker, force: bool) -> anyhow::Result<()> {
    let marker = out.join("generate.json");
    let existing = std::fs::read(&marker)
        .ok()
        .and_then(|b| serde_json::from_slice::<Marker>(&b).ok());
    let same = existing.as_ref() == Some(config);
    if let Some(e) = existing.as_ref().filter(|e| e.mode() != config.mode()) {
        if !force {
            bail!(
                "{} holds a {}-mode dataset and this run is --barrier {}: pass --force to start over",
                out.display(),
                e.mode(),
                config.mode()
            );
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> DatasetConfig {
        DatasetConfig {
            format: FORMAT.into(),
            version: VERSION,
            episodes: 3,
            steps: 30,
            rays: 100,
            lidar_range: 30.0,
            dt: 0.1,
            seed: Some(2),
            scenarios_sha256: None,
            horizon: 20,
            starts: None,
        }
    }

    #[test]
    fn disk_mode_files_are_the_settings_and_entries_alone() {
        let marker = Marker {
            config: config(),
            barrier: None,
        };
        let text = serde_json::to_string_pretty(&marker).unwrap();
        assert_eq!(text, serde_json::to_string_pretty(&config()).unwrap());
        assert_eq!(serde_json::from_str::<Marker>(&text).unwrap(), marker);
        let entry = FileEntry {
            name: episode_name(1),
            sha256: "ab".into(),
            min_b: 1.5,
            max_bound_violation: 0.0,
            overtaken: true,
            fallbacks: 0,
            family: None,
        };
        let side = Sidecar {
            entry: entry.clone(),
            footprint: None,
        };
        let text = serde_json::to_string(&side).unwrap();
        assert_eq!(text, serde_json::to_string(&entry).unwrap());
        assert_eq!(serde_json::from_str::<Sidecar>(&text).unwrap(), side);
        // Footprint mode adds its fields and reads them back.
        let marker = Marker {
            config: config(),
            barrier: Some("footprint".into()),
        };
        let text = serde_json::to_string_pretty(&marker).unwrap();
        assert!(text.contains("\"barrier\": \"footprint\""), "{text}");
        assert_eq!(
            serde_json::from_str::<Marker>(&text).unwrap().mode(),
            "footprint"
        );
        let side = Sidecar {
            entry,
            footprint: Some(FootprintCheck {
                contact: false,
                min_b_body: 2.0,
            }),
        };
        let text = serde_json::to_string(&side).unwrap();
        assert_eq!(serde_json::from_str::<Sidecar>(&text).unwrap(), side);
    }

    #[test]
    fn the_footprint_expert_plans_with_the_disk_enlarged_by_the_half_diagonal() {
        let disk = expert_config(10, 20, BarrierMode::Disk).unwrap();
        assert_eq!(footprint_case(&disk), None);
        assert_eq!(disk.safety, Safety::default());
        let fp = expert_config(10, 20, BarrierMode::Footprint).unwrap();
        let planning = footprint_case(&fp).unwrap();
        // 5 × 2 m car: √(2.5² + 1²) = 2.693 m.
        assert!((planning.radius - (15.5 + 7.25f64.sqrt())).abs() < 1e-12);
        assert_eq!(fp.safety.barrier, BarrierMode::Footprint);
    }

    #[test]
    fn an_episode_keeps_the_control_it_started_from() {
        // A DAgger label starts from the model's control, not the sampler's zero.
        let cfg = expert_config(3, 20, BarrierMode::Disk).unwrap();
        let mut scenario = sample(1, 4).unwrap().remove(0);
        scenario.start.u = [0.02, 0.5];
        let (data, entry, _, _) = episode(&cfg, &scenario, 3, None).unwrap();
        assert_eq!(data.u_start, [0.02, 0.5]);
        assert_ne!(
            data.u[..2],
            data.u_start[..],
            "the expert's first control is its own"
        );
        assert!(entry.min_b > 0.0);
    }
}
