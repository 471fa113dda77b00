//! `trainer soak`: the safety guarantee at scale. Seeded episodes of the dCBF model over a grid of
//! references (adversarial, random, a random-weight policy seeing noisy LiDAR), LiDAR noise up to
//! 60 %, one or two obstacles and both integrators, each audited at every 0.01 s sample.

use crate::scenarios::sample;
use anyhow::{bail, Context};
use clap::Args;
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::metrics::{quantile, EpisodeMetrics};
use dcbf_core::policy::{Kind, ModelConfig, Policy};
use dcbf_core::prelude::CaseStudy;
use dcbf_core::rng::SimRng;
use dcbf_core::sampler::check_preconditions;
use dcbf_core::scenario::Scenario;
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::io::Write;

/// Arguments of `trainer soak`.
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Episodes per cell of the grid (20 cells; the default gives 10,000 episodes).
    #[arg(long, default_value_t = 500)]
    pub per_cell: usize,
    /// Seed of the starts, the references and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A short run (10 episodes per cell), as CI runs it.
    #[arg(long)]
    pub quick: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RefKind {
    Adversarial,
    Random,
    Policy,
}

#[derive(Clone, Debug)]
struct Cell {
    reference: RefKind,
    noise: f64,
    obstacles: usize,
    method: Method,
    solver: &'static str,
}

/// The grid: built-in references do not read the LiDAR, so only the policy sweeps the noise.
fn grid() -> Vec<Cell> {
    let mut cells = Vec::new();
    let solvers = [
        ("dopri5", Method::Dopri5(Dopri5Options::default())),
        ("abm x10", Method::SAFE_FIXED),
    ];
    for (reference, noises) in [
        (RefKind::Adversarial, &[0.0][..]),
        (RefKind::Random, &[0.0][..]),
        (RefKind::Policy, &[0.0, 0.3, 0.6][..]),
    ] {
        for &noise in noises {
            for obstacles in [1, 2] {
                for (solver, method) in solvers {
                    cells.push(Cell {
                        reference,
                        noise,
                        obstacles,
                        method,
                        solver,
                    });
                }
            }
        }
    }
    cells
}

/// Adds a second preceding vehicle 35–70 m ahead of the first in the same lane, if the
/// preconditions hold for it too (else the scenario keeps one).
fn with_second_obstacle(cs: &CaseStudy, mut s: Scenario, rng: &mut SimRng) -> Scenario {
    let o = s.start.obstacle;
    let second = cs.obstacle(o.x0 + rng.uniform(35.0, 70.0), o.y0, rng.uniform(8.0, 12.0));
    if check_preconditions(cs, &s.start.x, &s.start.u, second).is_ok() {
        s.extra_obstacles.push(second);
    }
    s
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

#[derive(Debug, Default)]
struct Totals {
    episodes: usize,
    min_b: f64,
    below: usize,
    relaxed_episodes: usize,
    relaxed_samples: usize,
    max_slack: f64,
    bound_violations: usize,
    max_bound_violation: f64,
    collisions: usize,
}

impl Totals {
    fn add(&mut self, m: &EpisodeMetrics) {
        if self.episodes == 0 {
            self.min_b = f64::INFINITY;
        }
        self.episodes += 1;
        self.min_b = self.min_b.min(m.min_b);
        self.below += usize::from(m.min_b < -1e-3);
        self.relaxed_episodes += usize::from(m.relaxed_samples > 0 || m.relaxed_evals > 0);
        self.relaxed_samples += m.relaxed_samples;
        self.max_slack = self.max_slack.max(m.max_slack);
        self.bound_violations += usize::from(m.max_bound_violation > 1e-9);
        self.max_bound_violation = self.max_bound_violation.max(m.max_bound_violation);
        self.collisions += usize::from(m.collided);
    }
}

/// Runs `trainer soak` and prints its table.
pub fn run(args: &SoakArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let per_cell = if args.quick { 10 } else { args.per_cell };
    if per_cell == 0 {
        bail!("--per-cell must be at least 1");
    }
    let cs = CaseStudy::default();
    let cells = grid();
    let starts = sample(per_cell, args.seed)?;
    let total = cells.len() * per_cell;
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template("soak [{bar:30}] {pos}/{len} episodes {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let jobs: Vec<(usize, usize)> = (0..cells.len())
        .flat_map(|c| (0..per_cell).map(move |i| (c, i)))
        .collect();
    #[allow(clippy::type_complexity)]
    let results: Vec<anyhow::Result<(usize, EpisodeMetrics, Vec<[f64; 4]>)>> = jobs
        .par_iter()
        .map(|&(c, i)| {
            let cell = &cells[c];
            let mut scenario = starts[i].clone();
            scenario.seed = args
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add((c * per_cell + i) as u64);
            if cell.obstacles == 2 {
                let mut rng = SimRng::new(scenario.seed);
                scenario = with_second_obstacle(&cs, scenario, &mut rng);
            }
            let reference = match cell.reference {
                RefKind::Adversarial => ReferenceSpec::Adversarial,
                RefKind::Random => ReferenceSpec::Random,
                RefKind::Policy => ReferenceSpec::Policy(Box::new(policy(scenario.seed)?)),
            };
            let cfg = SimConfig {
                case: cs.clone(),
                lidar: LidarConfig {
                    noise: cell.noise,
                    ..LidarConfig::default()
                },
                method: cell.method,
                controller: Controller::Dcbf,
                safety: Default::default(),
            };
            let mut sim = Simulation::new(cfg, &scenario, reference)?;
            sim.run().with_context(|| format!("cell {c} episode {i}"))?;
            bar.inc(1);
            let at_relaxations: Vec<[f64; 4]> = sim
                .samples()
                .iter()
                .filter(|s| s.relaxed)
                .map(|s| {
                    let edge = (s.b + cs.radius * cs.radius).max(0.0).sqrt() - cs.radius;
                    [s.x[3], s.x[0] - s.obstacle[0], edge, s.slack]
                })
                .collect();
            Ok((c, sim.metrics(&[]), at_relaxations))
        })
        .collect();
    bar.finish_and_clear();
    let mut totals: Vec<Totals> = cells.iter().map(|_| Totals::default()).collect();
    let mut relaxations: Vec<[f64; 4]> = Vec::new();
    for r in results {
        let (c, m, at) = r?;
        totals[c].add(&m);
        relaxations.extend(at);
    }
    writeln!(out, "| reference | LiDAR noise | obstacles | integrator | episodes | min b (m²) | below −1e-3 | relaxed episodes (samples) | max slack | bound violations (largest) | collisions |")?;
    writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|")?;
    let mut all = Totals::default();
    for (cell, t) in cells.iter().zip(&totals) {
        writeln!(
            out,
            "| {:?} | {:.0} % | {} | {} | {} | {:.3e} | {} | {} ({}) | {:.2e} | {} ({:.1e}) | {} |",
            cell.reference,
            cell.noise * 100.0,
            cell.obstacles,
            cell.solver,
            t.episodes,
            t.min_b,
            t.below,
            t.relaxed_episodes,
            t.relaxed_samples,
            t.max_slack,
            t.bound_violations,
            t.max_bound_violation,
            t.collisions
        )?;
        if all.episodes == 0 {
            all.min_b = f64::INFINITY;
        }
        all.episodes += t.episodes;
        all.min_b = all.min_b.min(t.min_b);
        all.below += t.below;
        all.relaxed_episodes += t.relaxed_episodes;
        all.relaxed_samples += t.relaxed_samples;
        all.max_slack = all.max_slack.max(t.max_slack);
        all.bound_violations += t.bound_violations;
        all.max_bound_violation = all.max_bound_violation.max(t.max_bound_violation);
        all.collisions += t.collisions;
    }
    writeln!(
        out,
        "| **all** | | | | **{}** | **{:.3e}** | **{}** | {} ({}) | {:.2e} | **{}** ({:.1e}) | **{}** |",
        all.episodes, all.min_b, all.below, all.relaxed_episodes, all.relaxed_samples, all.max_slack,
        all.bound_violations, all.max_bound_violation, all.collisions
    )?;
    report_relaxations(&relaxations, out)?;
    Ok(())
}

/// Where the QP was infeasible: the state at every relaxed 0.01 s sample, as quantiles.
fn report_relaxations(at: &[[f64; 4]], out: &mut dyn Write) -> anyhow::Result<()> {
    if at.is_empty() {
        writeln!(out, "\nNo relaxed QP sample.")?;
        return Ok(());
    }
    writeln!(
        out,
        "\nAt the {} relaxed samples (quantiles 0 / 10 / 50 / 90 / 100 %):\n",
        at.len()
    )?;
    writeln!(out, "| quantity | min | p10 | median | p90 | max |")?;
    writeln!(out, "|---|---|---|---|---|---|")?;
    let names = [
        "speed v (m/s)",
        "longitudinal gap px − x_obstacle (m)",
        "distance to the disk's edge √(b + r²) − r (m)",
        "slack (m²/s³)",
    ];
    for (k, name) in names.iter().enumerate() {
        let v: Vec<f64> = at.iter().map(|a| a[k]).collect();
        let q = |p: f64| quantile(&v, p).unwrap_or(f64::NAN);
        writeln!(
            out,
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
