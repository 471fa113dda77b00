//! `trainer soak`: the stress suite of the safety guarantee. Seeded episodes of the dCBF model
//! over a grid of cells — start family × reference × one or two vehicles × integrator — each
//! audited at every 0.01 s sample, with an exit status that fails on any breach of the
//! guarantee.
//!
//! * **Start families**, every start inside the guarantee's start set of the chosen
//!   [`Safety`] ([`CaseStudy::check_start`]), drawn by rejection from a seeded stream (the
//!   rejections are counted and reported): `behind` (the default sampler's box), `beside` (next
//!   to the vehicle, in the overtaking lane), `ahead` (in front of a faster vehicle) and
//!   `boundary` (a start of the other three families moved along a seeded ray toward danger —
//!   closer to the vehicle, closing faster — and bisected to within 1e-6 of the set's boundary,
//!   keeping the accepted end).
//! * **References**: adversarial, steering saturated to the left and to the right with full
//!   throttle, seeded random, and a seeded random-weight network of the paper's shape (outputs
//!   ±4 rad/s, ±40 m/s³) reading the LiDAR with 0, 30 and 60 % noise.
//! * **Vehicles**: one, or a second one 35–70 m ahead of the first in its lane (added only if the
//!   start stays in the set with both).
//! * **Integrators**: dopri5 with its default options and `Method::SAFE_FIXED`.
//!
//! Exit status: an error when any sample falls below −1e-3 m² (the paper's disk or any item of
//! the barrier mode), any QP is relaxed, a control leaves its bounds by more than 1e-9, or — in
//! footprint mode, whose rows cover the car's body — the true rectangles touch; the report (and
//! `--out`'s files) is written first. `--allow-violations` only reports.
//!
//! Every draw comes from `--seed`: the starts of a (family, reference, vehicles) triple from one
//! stream (the two integrators run the same episodes), each episode's noise, reference and
//! network from its own seed, so the same seed gives the same table, and a subset of the grid
//! (`--families`, `--references`, `--vehicles`, `--integrators`) the same episodes as the full
//! grid's (episode `i` of a cell is reproduced with `--count i+1` and the cell's filters).

use crate::files::{check_output_dir, prepare_output_dir, write_atomic};
use crate::starts::{boundary_start, draw, Draws, Family, FAMILIES};
use crate::SafetyArgs;
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::{quantile, EpisodeMetrics};
use dcbf_core::policy::{Kind, ModelConfig, Policy};
use dcbf_core::prelude::CaseStudy;
use dcbf_core::rng::{SimRng, SplitMix64};
use dcbf_core::safety::Safety;
use dcbf_core::scenario::{Scenario, ScenarioSpec};
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::io::Write;
use std::path::PathBuf;

/// Episodes per cell of `--quick`.
const QUICK_PER_CELL: usize = 2;
/// A sample below this counts as a breach of `b ≥ 0`, m² (integration error above it).
const TOLERANCE: f64 = -1e-3;
/// A control this far outside its bounds counts as a bound violation.
const BOUND_TOLERANCE: f64 = 1e-9;
/// Violating episodes listed in the markdown (all of them are in the JSON).
const LISTED_VIOLATIONS: usize = 40;

/// Arguments of `trainer soak`.
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Episodes per cell of the grid (112 cells; the default gives 10,080 episodes).
    #[arg(long = "count", alias = "per-cell", default_value_t = 90)]
    pub per_cell: usize,
    /// Seed of every draw: the starts, the second vehicles, the references, the networks and
    /// the LiDAR noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A short run (2 episodes per cell), as CI runs it.
    #[arg(long, conflicts_with = "per_cell")]
    pub quick: bool,
    /// The barrier mode and the feasibility layer.
    #[command(flatten)]
    pub safety: SafetyArgs,
    /// Report breaches of the guarantee without failing.
    #[arg(long)]
    pub allow_violations: bool,
    /// Only these start families (comma-separated; all by default).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub families: Vec<Family>,
    /// Only these references (comma-separated; all by default; `policy` is its three noise
    /// levels).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub references: Vec<SoakReference>,
    /// Only these numbers of vehicles (comma-separated: 1, 2; both by default).
    #[arg(long, value_delimiter = ',', value_parser = clap::value_parser!(u8).range(1..=2))]
    pub vehicles: Vec<u8>,
    /// Only these integrators (comma-separated; both by default).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub integrators: Vec<SoakIntegrator>,
    /// A folder to write soak.md (the report printed) and soak.json (every cell's figures,
    /// the totals, the rejections per family, the violating episodes and the settings).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an `--out` folder that already holds data.
    #[arg(long)]
    pub force: bool,
}

/// What produces the reference `y`: core's built-in references (spelled as
/// [`ReferenceSpec::NAMED`] spells them) and the random-weight policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SoakReference {
    /// Full authority toward the obstacle.
    Adversarial,
    /// Full steering to the left and full throttle.
    SaturateLeft,
    /// Full steering to the right and full throttle.
    SaturateRight,
    /// Seeded uniform noise, held over each period.
    Random,
    /// A seeded random-weight network of the paper's shape reading the LiDAR (0, 30, 60 % noise).
    Policy,
}

impl SoakReference {
    fn name(self) -> &'static str {
        match self {
            Self::Adversarial => "adversarial",
            Self::SaturateLeft => "saturate-left",
            Self::SaturateRight => "saturate-right",
            Self::Random => "random",
            Self::Policy => "policy",
        }
    }
}

/// The reference slots of the grid: built-in references do not read the LiDAR, so only the
/// policy sweeps the noise.
const SLOTS: [(SoakReference, f64); 7] = [
    (SoakReference::Adversarial, 0.0),
    (SoakReference::SaturateLeft, 0.0),
    (SoakReference::SaturateRight, 0.0),
    (SoakReference::Random, 0.0),
    (SoakReference::Policy, 0.0),
    (SoakReference::Policy, 0.3),
    (SoakReference::Policy, 0.6),
];

/// The integrators.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SoakIntegrator {
    /// Adaptive Dormand–Prince 5(4), default options.
    Dopri5,
    /// `Method::SAFE_FIXED`: Adams–Bashforth–Moulton, 20 sub-steps per period.
    Abm,
}

const INTEGRATORS: [SoakIntegrator; 2] = [SoakIntegrator::Dopri5, SoakIntegrator::Abm];

impl SoakIntegrator {
    fn name(self) -> &'static str {
        match self {
            Self::Dopri5 => "dopri5",
            Self::Abm => "abm x20",
        }
    }

    fn method(self) -> Method {
        match self {
            Self::Dopri5 => Method::Dopri5(Dopri5Options::default()),
            Self::Abm => Method::SAFE_FIXED,
        }
    }
}

/// One (family, reference slot, vehicles) triple: the starts its cells share.
#[derive(Clone, Copy, Debug)]
struct Key {
    /// Its index in the full grid (the seed of its starts, whatever subset runs).
    index: usize,
    family: Family,
    slot: usize,
    vehicles: usize,
}

/// One cell: a key and an integrator.
#[derive(Clone, Copy, Debug)]
struct Cell {
    key: usize,
    integrator: SoakIntegrator,
}

/// The keys of the full grid that the filters keep.
fn keys(args: &SoakArgs) -> Vec<Key> {
    let mut keys = Vec::new();
    for (f, &family) in Family::ALL.iter().enumerate() {
        for (s, &(reference, _)) in SLOTS.iter().enumerate() {
            for (v, vehicles) in [1usize, 2].into_iter().enumerate() {
                let index = (f * SLOTS.len() + s) * 2 + v;
                let keep = (if args.families.is_empty() {
                    FAMILIES.contains(&family)
                } else {
                    args.families.contains(&family)
                }) && (args.references.is_empty()
                    || args.references.contains(&reference))
                    && (args.vehicles.is_empty() || args.vehicles.contains(&(vehicles as u8)));
                if keep {
                    keys.push(Key {
                        index,
                        family,
                        slot: s,
                        vehicles,
                    });
                }
            }
        }
    }
    keys
}

/// A well-mixed 64-bit function of two words (splitmix64 of their combination).
fn mix(a: u64, b: u64) -> u64 {
    SplitMix64::new(a ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64()
}

/// A seeded random-weight network of the paper's shape whose outputs span the controls' rates.
fn policy(seed: u64) -> anyhow::Result<Policy> {
    let mut config = ModelConfig::default_shape(Kind::Dcbf);
    config.output_scale = Some(vec![4.0, 40.0]);
    config.input_std = vec![1.0; config.layers[0]];
    for s in config.input_std.iter_mut().take(100) {
        *s = 10.0;
    }
    Ok(Policy::random(config, seed)?)
}

/// The `n` scenarios of `key` (from one stream seeded by the soak's seed and the key's index in
/// the full grid) and how they were drawn.
fn scenarios(
    cs: &CaseStudy,
    safety: &Safety,
    seed: u64,
    key: &Key,
    n: usize,
) -> anyhow::Result<(Vec<Scenario>, Draws)> {
    let key_seed = mix(seed, key.index as u64 + 1);
    let mut rng = SimRng::new(key_seed);
    let mut draws = Draws::default();
    let sampler = key.family.sampler(safety);
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let start = match key.family {
            Family::Boundary => boundary_start(cs, safety, &mut rng, &mut draws)?,
            f => draw(cs, &sampler, f, &mut rng, &mut draws.rejected)?,
        };
        draws.starts += 1;
        let mut scenario = Scenario::new(start, mix(key_seed, i as u64 + 1));
        if key.vehicles == 2 {
            let o = scenario.start.obstacle;
            let second = cs.obstacle(o.x0 + rng.uniform(35.0, 70.0), o.y0, rng.uniform(8.0, 12.0));
            let (x, u) = (&scenario.start.x, &scenario.start.u);
            if cs.check_start(safety, x, u, &[o, second], cs.p).is_ok() {
                scenario.extra_obstacles.push(second);
                draws.second_vehicle_added += 1;
            } else {
                draws.second_vehicle_dropped += 1;
            }
        }
        out.push(scenario);
    }
    Ok((out, draws))
}

/// What one episode gave.
#[derive(Debug)]
struct Outcome {
    metrics: EpisodeMetrics,
    vehicles: usize,
    below: usize,
    /// `(v, gap, distance to the disk's edge, slack)` at each relaxed sample.
    relaxed_at: Vec<[f64; 4]>,
}

fn run_episode(
    cs: &CaseStudy,
    safety: &Safety,
    key: &Key,
    cell: &Cell,
    scenario: &Scenario,
) -> anyhow::Result<Outcome> {
    let (reference, noise) = SLOTS[key.slot];
    let reference = match reference {
        SoakReference::Policy => {
            let p = policy(scenario.seed)?;
            // The start was checked with the case study's gains, which the filter takes from
            // the network.
            if p.config().gains.p != cs.p {
                bail!("the random network's gains differ from the case study's");
            }
            ReferenceSpec::Policy(Box::new(p))
        }
        built_in => ReferenceSpec::named(built_in.name()).context("a built-in reference")?,
    };
    let cfg = SimConfig {
        case: cs.clone(),
        lidar: LidarConfig {
            noise,
            ..LidarConfig::default()
        },
        method: cell.integrator.method(),
        controller: Controller::Dcbf,
        safety: safety.clone(),
    };
    let mut sim = Simulation::new(cfg, scenario, reference)?;
    sim.run()?;
    let samples = sim.samples();
    let below = samples
        .iter()
        .filter(|s| s.b.min(s.b_items) < TOLERANCE)
        .count();
    let relaxed_at = samples
        .iter()
        .filter(|s| s.relaxed)
        .map(|s| {
            let edge = (s.b + cs.radius * cs.radius).max(0.0).sqrt() - cs.radius;
            [s.x[3], s.x[0] - s.obstacle[0], edge, s.slack]
        })
        .collect();
    Ok(Outcome {
        metrics: sim.metrics(),
        vehicles: 1 + scenario.extra_obstacles.len(),
        below,
        relaxed_at,
    })
}

/// A cell's figures (or the totals').
#[derive(Clone, Debug, Serialize)]
struct Figures {
    family: String,
    reference: String,
    lidar_noise: f64,
    vehicles: usize,
    integrator: String,
    episodes: usize,
    /// Episodes that ran with two vehicles (the others kept one).
    two_vehicle_episodes: usize,
    /// Smallest `b` of the paper's disk over every sample, m².
    min_b: f64,
    /// Smallest `b_q` of the barrier mode's items over every sample, m².
    min_b_items: f64,
    /// Samples with `min(b, b_items) < −1e-3` m².
    samples_below: usize,
    episodes_below: usize,
    relaxed_episodes: usize,
    relaxed_samples: usize,
    /// Accepted integrator steps with a relaxed QP.
    relaxed_steps: usize,
    /// Relaxed evaluations, trial states of rejected steps included (not a breach).
    relaxed_evals: usize,
    max_slack: f64,
    uncertified_periods: usize,
    uncertified_episodes: usize,
    /// The lowest certificate at a period's start, in units of the item's scale.
    min_certificate: f64,
    bound_violations: usize,
    max_bound_violation: f64,
    /// Episodes in which the true rectangles touched.
    contacts: usize,
}

impl Figures {
    fn new(family: &str, reference: &str, noise: f64, vehicles: usize, integrator: &str) -> Self {
        Self {
            family: family.into(),
            reference: reference.into(),
            lidar_noise: noise,
            vehicles,
            integrator: integrator.into(),
            episodes: 0,
            two_vehicle_episodes: 0,
            min_b: f64::INFINITY,
            min_b_items: f64::INFINITY,
            samples_below: 0,
            episodes_below: 0,
            relaxed_episodes: 0,
            relaxed_samples: 0,
            relaxed_steps: 0,
            relaxed_evals: 0,
            max_slack: 0.0,
            uncertified_periods: 0,
            uncertified_episodes: 0,
            min_certificate: f64::INFINITY,
            bound_violations: 0,
            max_bound_violation: 0.0,
            contacts: 0,
        }
    }

    fn add(&mut self, o: &Outcome) {
        let m = &o.metrics;
        self.episodes += 1;
        self.two_vehicle_episodes += usize::from(o.vehicles == 2);
        self.min_b = self.min_b.min(m.min_b);
        self.min_b_items = self.min_b_items.min(m.min_b_items);
        self.samples_below += o.below;
        self.episodes_below += usize::from(o.below > 0);
        // Relaxed trial states of rejected steps are reported, not breaches.
        self.relaxed_episodes += usize::from(m.relaxed());
        self.relaxed_samples += m.relaxed_samples;
        self.relaxed_steps += m.relaxed_steps;
        self.relaxed_evals += m.relaxed_evals;
        self.max_slack = self.max_slack.max(m.max_slack);
        self.uncertified_periods += m.uncertified_periods;
        self.uncertified_episodes += usize::from(m.uncertified_periods > 0);
        if let Some(c) = m.min_certificate {
            self.min_certificate = self.min_certificate.min(c);
        }
        self.bound_violations += usize::from(m.max_bound_violation > BOUND_TOLERANCE);
        self.max_bound_violation = self.max_bound_violation.max(m.max_bound_violation);
        self.contacts += usize::from(m.collided);
    }

    fn merge(&mut self, o: &Figures) {
        self.episodes += o.episodes;
        self.two_vehicle_episodes += o.two_vehicle_episodes;
        self.min_b = self.min_b.min(o.min_b);
        self.min_b_items = self.min_b_items.min(o.min_b_items);
        self.samples_below += o.samples_below;
        self.episodes_below += o.episodes_below;
        self.relaxed_episodes += o.relaxed_episodes;
        self.relaxed_samples += o.relaxed_samples;
        self.relaxed_steps += o.relaxed_steps;
        self.relaxed_evals += o.relaxed_evals;
        self.max_slack = self.max_slack.max(o.max_slack);
        self.uncertified_periods += o.uncertified_periods;
        self.uncertified_episodes += o.uncertified_episodes;
        self.min_certificate = self.min_certificate.min(o.min_certificate);
        self.bound_violations += o.bound_violations;
        self.max_bound_violation = self.max_bound_violation.max(o.max_bound_violation);
        self.contacts += o.contacts;
    }

    fn label(&self) -> String {
        let noise = if self.reference == "policy" {
            format!(" {:.0} %", self.lidar_noise * 100.0)
        } else {
            String::new()
        };
        format!(
            "{}/{}{noise}/{} vehicle{}/{}",
            self.family,
            self.reference,
            self.vehicles,
            if self.vehicles == 1 { "" } else { "s" },
            self.integrator
        )
    }

    /// What breaches the guarantee (contacts only when the rows cover the car's body).
    fn breaches(&self, footprint: bool) -> Vec<String> {
        let mut out = Vec::new();
        if self.samples_below > 0 {
            out.push(format!(
                "{} samples below -1e-3 m² in {} episodes (min b {:.3e}, items {:.3e})",
                self.samples_below, self.episodes_below, self.min_b, self.min_b_items
            ));
        }
        if self.relaxed_episodes > 0 {
            out.push(format!(
                "{} relaxed episodes ({} samples, {} steps)",
                self.relaxed_episodes, self.relaxed_samples, self.relaxed_steps
            ));
        }
        if self.bound_violations > 0 {
            out.push(format!(
                "{} bound violations (largest {:.1e})",
                self.bound_violations, self.max_bound_violation
            ));
        }
        if footprint && self.contacts > 0 {
            out.push(format!("{} contacts", self.contacts));
        }
        out
    }

    fn row(&self, bold: bool) -> String {
        let b = |s: String| if bold { format!("**{s}**") } else { s };
        let noise = if self.reference == "policy" {
            format!("{:.0} %", self.lidar_noise * 100.0)
        } else if bold {
            String::new()
        } else {
            "—".into()
        };
        format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            self.family,
            self.reference,
            noise,
            if self.vehicles == 0 {
                String::new()
            } else {
                format!("{} ({})", self.vehicles, self.two_vehicle_episodes)
            },
            self.integrator,
            b(self.episodes.to_string()),
            b(format!("{:.3e}", self.min_b)),
            b(format!("{:.3e}", self.min_b_items)),
            b(self.samples_below.to_string()),
            b(format!(
                "{} ({} / {})",
                self.relaxed_episodes, self.relaxed_samples, self.relaxed_steps
            )),
            self.relaxed_evals,
            self.uncertified_periods,
            if self.min_certificate.is_finite() {
                format!("{:.4}", self.min_certificate)
            } else {
                "—".into()
            },
            b(format!(
                "{} ({:.1e})",
                self.bound_violations, self.max_bound_violation
            )),
            b(self.contacts.to_string()),
        )
    }
}

/// One episode that breached the guarantee, with what it takes to run it again.
#[derive(Debug, Serialize)]
struct Violation {
    cell: String,
    /// The episode's index in its cell (`--count` one more reproduces it).
    episode: usize,
    /// The scenario's seed.
    seed: u64,
    what: Vec<String>,
    min_b: f64,
    min_b_items: f64,
    min_b_time: f64,
    relaxed_samples: usize,
    relaxed_steps: usize,
    relaxed_evals: usize,
    max_bound_violation: f64,
    contact: bool,
    /// The start as a scenario-file entry.
    scenario: ScenarioSpec,
}

fn episode_breaches(o: &Outcome, footprint: bool) -> Vec<String> {
    let m = &o.metrics;
    let mut out = Vec::new();
    if o.below > 0 {
        out.push(format!("{} samples below -1e-3 m²", o.below));
    }
    if m.relaxed() {
        out.push(format!(
            "relaxed ({} samples, {} steps)",
            m.relaxed_samples, m.relaxed_steps
        ));
    }
    if m.max_bound_violation > BOUND_TOLERANCE {
        out.push(format!("bound violation {:.1e}", m.max_bound_violation));
    }
    if footprint && m.collided {
        out.push("contact".into());
    }
    out
}

/// The whole report, as soak.json holds it.
#[derive(Debug, Serialize)]
struct Report {
    settings: serde_json::Value,
    passed: bool,
    failed_cells: Vec<String>,
    rejections: Vec<serde_json::Value>,
    cells: Vec<Figures>,
    totals: Figures,
    violations: Vec<Violation>,
}

/// Runs `trainer soak`, prints its report and fails on a breach of the guarantee (unless
/// `--allow-violations`).
pub fn run(args: &SoakArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let per_cell = if args.quick {
        QUICK_PER_CELL
    } else {
        args.per_cell
    };
    if per_cell == 0 {
        bail!("--count (episodes per cell) must be at least 1");
    }
    if let Some(dir) = &args.out {
        check_output_dir(dir, args.force)?;
    }
    let safety = args.safety.safety();
    let footprint = safety.barrier == dcbf_core::hocbf::BarrierMode::Footprint;
    let cs = CaseStudy::default();
    let keys = keys(args);
    let integrators: Vec<SoakIntegrator> = INTEGRATORS
        .into_iter()
        .filter(|i| args.integrators.is_empty() || args.integrators.contains(i))
        .collect();
    if keys.is_empty() || integrators.is_empty() {
        bail!("the filters leave no cell to run");
    }
    let cells: Vec<Cell> = (0..keys.len())
        .flat_map(|key| {
            integrators
                .iter()
                .map(move |&integrator| Cell { key, integrator })
        })
        .collect();

    let drawn: Vec<anyhow::Result<(Vec<Scenario>, Draws)>> = keys
        .par_iter()
        .map(|key| scenarios(&cs, &safety, args.seed, key, per_cell))
        .collect();
    let mut starts = Vec::with_capacity(keys.len());
    let mut draws: Vec<Draws> = Family::ALL.iter().map(|_| Draws::default()).collect();
    for (key, d) in keys.iter().zip(drawn) {
        let (s, d) = d.with_context(|| format!("drawing the {} starts", key.family.name()))?;
        let f = Family::ALL
            .iter()
            .position(|&f| f == key.family)
            .unwrap_or(0);
        draws[f].add(&d);
        starts.push(s);
    }

    let total = cells.len() * per_cell;
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template("soak [{bar:30}] {pos}/{len} episodes {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let jobs: Vec<(usize, usize)> = (0..cells.len())
        .flat_map(|c| (0..per_cell).map(move |i| (c, i)))
        .collect();
    let results: Vec<anyhow::Result<Outcome>> = jobs
        .par_iter()
        .map(|&(c, i)| {
            let cell = &cells[c];
            let key = &keys[cell.key];
            let r = run_episode(&cs, &safety, key, cell, &starts[cell.key][i]);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();

    let mut figures: Vec<Figures> = cells
        .iter()
        .map(|c| {
            let k = &keys[c.key];
            let (reference, noise) = SLOTS[k.slot];
            Figures::new(
                k.family.name(),
                reference.name(),
                noise,
                k.vehicles,
                c.integrator.name(),
            )
        })
        .collect();
    let mut relaxations: Vec<[f64; 4]> = Vec::new();
    let mut violations = Vec::new();
    for (&(c, i), r) in jobs.iter().zip(results) {
        let o = r.with_context(|| format!("{} episode {i}", figures[c].label()))?;
        figures[c].add(&o);
        let what = episode_breaches(&o, footprint);
        if !what.is_empty() {
            let scenario = &starts[cells[c].key][i];
            let m = &o.metrics;
            violations.push(Violation {
                cell: figures[c].label(),
                episode: i,
                seed: scenario.seed,
                what,
                min_b: m.min_b,
                min_b_items: m.min_b_items,
                min_b_time: m.min_b_time,
                relaxed_samples: m.relaxed_samples,
                relaxed_steps: m.relaxed_steps,
                relaxed_evals: m.relaxed_evals,
                max_bound_violation: m.max_bound_violation,
                contact: m.collided,
                scenario: ScenarioSpec::from_scenario(scenario),
            });
        }
        relaxations.extend(o.relaxed_at);
    }
    let mut totals = Figures::new("**all**", "", 0.0, 0, "");
    for f in &figures {
        totals.merge(f);
    }
    let failed: Vec<String> = figures
        .iter()
        .filter_map(|f| {
            let b = f.breaches(footprint);
            (!b.is_empty()).then(|| format!("{}: {}", f.label(), b.join(", ")))
        })
        .collect();

    let mut md = String::new();
    let feasibility = if safety.feasibility.is_some() {
        "on"
    } else {
        "off"
    };
    writeln!(
        md,
        "## trainer soak: barrier {}, feasibility {feasibility}, seed {}, {per_cell} episodes per cell\n",
        safety.barrier.name(),
        args.seed
    )?;
    writeln!(md, "| start | reference | LiDAR noise | vehicles (with 2) | integrator | episodes | min b (m²) | min b items (m²) | samples below −1e-3 | relaxed episodes (samples / steps) | relaxed trial evaluations | uncertified periods | lowest certificate | bound violations (largest) | contacts |")?;
    writeln!(
        md,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )?;
    for f in &figures {
        writeln!(md, "{}", f.row(false))?;
    }
    writeln!(md, "{}", totals.row(true))?;
    writeln!(
        md,
        "\nContacts of the true rectangles are {} in {} mode.",
        if footprint {
            "breaches"
        } else {
            "reported, not breaches (the disk covers the ego's centre, not its body),"
        },
        safety.barrier.name()
    )?;
    report_rejections(&draws, args, &mut md)?;
    report_relaxations(&relaxations, &mut md)?;
    report_violations(&violations, &mut md)?;
    if failed.is_empty() {
        writeln!(
            md,
            "\nPassed: no breach of the guarantee in {} episodes.",
            totals.episodes
        )?;
    } else {
        writeln!(
            md,
            "\nFAILED: {} of {} cells breached the guarantee{}.",
            failed.len(),
            figures.len(),
            if args.allow_violations {
                " (--allow-violations: reported only)"
            } else {
                ""
            }
        )?;
    }
    out.write_all(md.as_bytes())?;

    if let Some(dir) = &args.out {
        let rejections = Family::ALL
            .iter()
            .zip(&draws)
            .filter(|(_, d)| d.starts > 0)
            .map(|(f, d)| {
                let mut v = serde_json::to_value(d).unwrap_or_default();
                v["family"] = f.name().into();
                v["rejection_rate"] = (d.rejected as f64 / (d.rejected + d.starts) as f64).into();
                v
            })
            .collect();
        let report = Report {
            settings: serde_json::json!({
                "seed": args.seed,
                "per_cell": per_cell,
                "quick": args.quick,
                "barrier": safety.barrier.name(),
                "feasibility": feasibility,
                "allow_violations": args.allow_violations,
                "families": keys.iter().map(|k| k.family.name()).fold(Vec::new(), dedup),
                "references": keys.iter().map(|k| SLOTS[k.slot].0.name()).fold(Vec::new(), dedup),
                "vehicles": keys.iter().map(|k| k.vehicles).fold(Vec::new(), dedup),
                "integrators": integrators.iter().map(|i| i.name()).collect::<Vec<_>>(),
                "tolerance_m2": TOLERANCE,
                "bound_tolerance": BOUND_TOLERANCE,
                "version": env!("CARGO_PKG_VERSION"),
            }),
            passed: failed.is_empty(),
            failed_cells: failed.clone(),
            rejections,
            cells: figures,
            totals,
            violations,
        };
        prepare_output_dir(dir, args.force)?;
        let json = serde_json::to_string_pretty(&report).context("encoding soak.json")?;
        write_atomic(&dir.join("soak.json"), json.as_bytes())?;
        write_atomic(&dir.join("soak.md"), md.as_bytes())?;
    }
    if !failed.is_empty() && !args.allow_violations {
        let shown: Vec<&str> = failed.iter().take(6).map(String::as_str).collect();
        let more = if failed.len() > shown.len() {
            format!("; and {} more cells", failed.len() - shown.len())
        } else {
            String::new()
        };
        bail!(
            "soak: the guarantee was breached in {} of {} cells: {}{more} (--allow-violations only reports)",
            failed.len(),
            cells.len(),
            shown.join("; ")
        );
    }
    Ok(())
}

fn dedup<T: PartialEq>(mut v: Vec<T>, x: T) -> Vec<T> {
    if !v.contains(&x) {
        v.push(x);
    }
    v
}

/// How many draws each family rejected.
fn report_rejections(draws: &[Draws], args: &SoakArgs, md: &mut String) -> anyhow::Result<()> {
    writeln!(
        md,
        "\nStarts drawn inside the start set (barrier {}, feasibility {}):\n",
        args.safety.barrier.mode().name(),
        if args.safety.safety().feasibility.is_some() {
            "on"
        } else {
            "off"
        }
    )?;
    writeln!(md, "| family | starts | rejected draws | rejection rate | boundary: rays redrawn, bisection steps, mean ray length, largest bracket | second vehicle kept / dropped |")?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    for (f, d) in Family::ALL.iter().zip(draws) {
        if d.starts == 0 {
            continue;
        }
        writeln!(
            md,
            "| {} | {} | {} | {:.1} % | {} | {} / {} |",
            f.name(),
            d.starts,
            d.rejected,
            100.0 * d.rejected as f64 / (d.rejected + d.starts) as f64,
            if *f == Family::Boundary {
                format!(
                    "{}, {}, {:.2}, {:.1e}",
                    d.rays_redrawn,
                    d.bisection_steps,
                    d.ray_length / d.starts as f64,
                    d.max_bracket
                )
            } else {
                "—".into()
            },
            d.second_vehicle_added,
            d.second_vehicle_dropped
        )?;
    }
    writeln!(
        md,
        "\n(The boundary family's rejected draws are those of its base starts; a ray's length is \
         its distance in (px [m], py [m], θ [rad], v [m/s]) from its base start to the boundary.)"
    )?;
    Ok(())
}

/// Where the QP was infeasible: the state at every relaxed 0.01 s sample, as quantiles.
fn report_relaxations(at: &[[f64; 4]], md: &mut String) -> anyhow::Result<()> {
    if at.is_empty() {
        writeln!(md, "\nNo relaxed QP sample.")?;
        return Ok(());
    }
    writeln!(
        md,
        "\nAt the {} relaxed samples (quantiles 0 / 10 / 50 / 90 / 100 %):\n",
        at.len()
    )?;
    writeln!(md, "| quantity | min | p10 | median | p90 | max |")?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    let names = [
        "speed v (m/s)",
        "longitudinal gap px − x_obstacle (m)",
        "distance to the disk's edge √(b + r²) − r (m)",
        "slack",
    ];
    for (k, name) in names.iter().enumerate() {
        let v: Vec<f64> = at.iter().map(|a| a[k]).collect();
        let q = |p: f64| quantile(&v, p).unwrap_or(f64::NAN);
        writeln!(
            md,
            "| {name} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            q(0.0),
            q(0.1),
            q(0.5),
            q(0.9),
            q(1.0)
        )?;
    }
    Ok(())
}

/// The episodes that breached the guarantee, with their starts.
fn report_violations(v: &[Violation], md: &mut String) -> anyhow::Result<()> {
    if v.is_empty() {
        return Ok(());
    }
    writeln!(
        md,
        "\nEpisodes that breached the guarantee ({}{}):\n",
        v.len(),
        if v.len() > LISTED_VIOLATIONS {
            format!(", the first {LISTED_VIOLATIONS}; soak.json lists all")
        } else {
            String::new()
        }
    )?;
    writeln!(
        md,
        "| cell | episode | seed | what | min b | min b items | start (px, py, θ, v; vehicles at x) |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for e in v.iter().take(LISTED_VIOLATIONS) {
        let s = &e.scenario;
        let mut vehicles = vec![s.obstacle.clone()];
        vehicles.extend(s.extra_obstacles.iter().cloned());
        let vehicles: Vec<String> = vehicles
            .iter()
            .map(|o| {
                format!(
                    "{:.3} @ {:.3} m/s",
                    o.x.unwrap_or(0.0),
                    o.v.unwrap_or(f64::NAN)
                )
            })
            .collect();
        writeln!(
            md,
            "| {} | {} | {} | {} | {:.3e} | {:.3e} | ({:.6}, {:.6}, {:.6}, {:.6}); {} |",
            e.cell,
            e.episode,
            e.seed,
            e.what.join(", "),
            e.min_b,
            e.min_b_items,
            s.ego.px,
            s.ego.py,
            s.ego.theta.unwrap_or(0.0),
            s.ego.v.unwrap_or(f64::NAN),
            vehicles.join(", ")
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_references_are_spelled_as_core_spells_them() {
        for r in SoakReference::value_variants() {
            let flag = r.to_possible_value().unwrap();
            assert_eq!(flag.get_name(), r.name());
            if *r != SoakReference::Policy {
                assert!(ReferenceSpec::named(r.name()).is_some(), "{}", r.name());
            }
        }
    }

    #[test]
    fn the_grid_has_112_cells_and_its_keys_do_not_depend_on_the_filters() {
        let args = |extra: &[&str]| {
            use clap::Parser;
            #[derive(Parser)]
            struct A {
                #[command(flatten)]
                soak: SoakArgs,
            }
            A::parse_from(["soak"].iter().chain(extra)).soak
        };
        let all = keys(&args(&[]));
        assert_eq!(all.len() * INTEGRATORS.len(), 112);
        assert_eq!(
            all.iter().map(|k| k.index).collect::<Vec<_>>(),
            (0..56).collect::<Vec<_>>()
        );
        let some = keys(&args(&[
            "--families",
            "ahead",
            "--references",
            "policy",
            "--vehicles",
            "2",
        ]));
        assert_eq!(some.len(), 3);
        for k in &some {
            let same = &all[k.index];
            assert_eq!(
                (same.family, same.slot, same.vehicles),
                (k.family, k.slot, k.vehicles)
            );
            assert_eq!(k.family, Family::Ahead);
            assert_eq!(k.vehicles, 2);
        }
    }
}
