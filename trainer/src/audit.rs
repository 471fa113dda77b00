//! `trainer audit`: the closed-loop safety audit of the filter alone (the safety filter of the
//! chosen barrier mode and feasibility layer, on seeded starts of the default sampler's box kept
//! inside the guarantee's start set). Fails, unless `--allow-violations` (or `--no-filter`, whose
//! violations are the point), when a sample falls below −1e-3 m², a QP is relaxed, a control
//! leaves its bounds, or — in footprint mode — the true rectangles touch.

use crate::files::{check_output_dir, prepare_output_dir, write_atomic};
use crate::SafetyArgs;
use anyhow::{bail, Context};
use clap::builder::PossibleValuesParser;
use clap::{Args, ValueEnum};
use dcbf_core::barrier::{Barrier, DiskBarrier};
use dcbf_core::closed_loop::{run_episode, EpisodeError, EpisodeSummary};
use dcbf_core::geometry::{rects_overlap, Rect};
use dcbf_core::hocbf::{BarrierMode, ItemBarrier};
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::obstacle::Obstacle;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::real::Real;
use dcbf_core::scenario::sample_scenarios;
use dcbf_core::simulator::ReferenceSpec;
use serde::Serialize;
use std::cell::Cell;
use std::fmt::Write as _;
use std::io::Write;
use std::path::PathBuf;

/// A sample below this counts as a breach of `b ≥ 0`, m².
const TOLERANCE: f64 = -1e-3;
/// A control this far outside its bounds counts as a bound violation.
const BOUND_TOLERANCE: f64 = 1e-9;

/// The integrators.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SolverKind {
    /// Adaptive Dormand–Prince 5(4).
    Dopri5,
    /// Classic RK4, `--substeps` fixed steps per period.
    Rk4,
    /// Kutta's 3/8-rule RK4, `--substeps` fixed steps per period: torchdiffeq's `rk4`, and
    /// what its `fixed_adams` runs when called once per period (one step).
    Rk38,
    /// Forward Euler, `--substeps` fixed steps per period.
    Euler,
    /// Adams–Bashforth–Moulton 4 (after torchdiffeq's fixed_adams), `--substeps` per period.
    Abm,
}

/// Arguments of `trainer audit`.
#[derive(Debug, Args)]
pub struct AuditArgs {
    /// What produces the reference `y`: one of core's built-in references (adversarial: full
    /// authority toward the obstacle; saturate-left / saturate-right: full steering to one side
    /// and full throttle; random: seeded noise held over each period; zero; expert: the NMPC's
    /// control, reached by each period's end).
    #[arg(long, default_value = "adversarial",
          value_parser = PossibleValuesParser::new(ReferenceSpec::NAMED))]
    pub reference: String,
    /// Number of seeded starts (the default sampler's box, kept inside the start set).
    #[arg(long, default_value_t = 200)]
    pub count: usize,
    /// Seed of the starts and of the random reference (episode `i` draws from `seed · 100000 +
    /// i`, the convention of `trainer scenarios`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Integrator.
    #[arg(long, value_enum, default_value = "dopri5")]
    pub solver: SolverKind,
    /// Fixed steps per 0.1 s period for rk4, rk38, euler and abm.
    #[arg(long, default_value_t = 10)]
    pub substeps: usize,
    /// dopri5's relative tolerance.
    #[arg(long, default_value_t = Dopri5Options::default().rtol)]
    pub rtol: f64,
    /// dopri5's absolute tolerance.
    #[arg(long, default_value_t = Dopri5Options::default().atol)]
    pub atol: f64,
    /// Periods per episode.
    #[arg(long, default_value_t = 100)]
    pub periods: usize,
    /// The dCBF gain ϑp, a value (the built-in references have no head to give it; `train
    /// --theta-p` says how a model learns it).
    #[arg(long = "theta-p-value", alias = "theta-p", default_value_t = 2.0)]
    pub theta_p: f64,
    /// Run the plain neural ODE `u̇ = y` instead of the filter (to see what the filter prevents).
    #[arg(long)]
    pub no_filter: bool,
    /// The barrier mode and the feasibility layer (of the filter and of the start set).
    #[command(flatten)]
    pub safety: SafetyArgs,
    /// Report breaches of the guarantee without failing.
    #[arg(long)]
    pub allow_violations: bool,
    /// A folder to write audit.md and audit.json (the figures and the settings).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an `--out` folder that already holds data.
    #[arg(long)]
    pub force: bool,
}

impl SolverKind {
    /// The method, with `substeps` fixed steps per period for the fixed-step solvers and the
    /// default tolerances for dopri5.
    pub fn method(self, substeps: usize) -> anyhow::Result<Method> {
        if substeps == 0 {
            bail!("--substeps must be at least 1");
        }
        Ok(match self {
            SolverKind::Dopri5 => Method::Dopri5(Dopri5Options::default()),
            SolverKind::Rk4 => Method::Rk4 { substeps },
            SolverKind::Rk38 => Method::Rk38 { substeps },
            SolverKind::Euler => Method::Euler { substeps },
            SolverKind::Abm => Method::AdamsBashforthMoulton { substeps },
        })
    }
}

impl AuditArgs {
    fn method(&self) -> anyhow::Result<Method> {
        Ok(match self.solver.method(self.substeps)? {
            Method::Dopri5(o) => Method::Dopri5(Dopri5Options {
                rtol: self.rtol,
                atol: self.atol,
                ..o
            }),
            m => m,
        })
    }
}

/// The audit's view of a sample: `b` of the barrier mode's items (what `run_episode` minimises),
/// and on the side the paper's disk and whether the true rectangles touch.
struct Audited<'a> {
    items: Vec<ItemBarrier>,
    disks: Vec<DiskBarrier>,
    obstacles: Vec<Obstacle>,
    ego: (f64, f64),
    min_disk: &'a Cell<f64>,
    contact: &'a Cell<bool>,
}

impl Barrier for Audited<'_> {
    fn b<S: Real>(&self, x: &[S], t: &S) -> S {
        let xv: [f64; 4] = std::array::from_fn(|k| x[k].value());
        let tv = t.value();
        let disk = self
            .disks
            .iter()
            .map(|d| d.b(&xv, &tv))
            .fold(f64::INFINITY, f64::min);
        self.min_disk.set(self.min_disk.get().min(disk));
        if !self.contact.get() {
            let ego = Rect {
                cx: xv[0],
                cy: xv[1],
                heading: xv[2],
                length: self.ego.0,
                width: self.ego.1,
            };
            let touch = self.obstacles.iter().any(|o| {
                let (cx, cy) = o.centre_at(tv);
                let r = Rect {
                    cx,
                    cy,
                    heading: 0.0,
                    length: o.length,
                    width: o.width,
                };
                rects_overlap(&ego, &r)
            });
            self.contact.set(touch);
        }
        let mut best: Option<S> = None;
        for item in &self.items {
            let v = item.b(x, t);
            if best.as_ref().is_none_or(|b| v.value() < b.value()) {
                best = Some(v);
            }
        }
        best.unwrap_or_else(|| S::cst(f64::INFINITY))
    }
}

/// What the audit found over all episodes (the minima start at +∞).
#[derive(Debug, Serialize)]
struct Totals {
    episodes: usize,
    /// Smallest `b` of the paper's disk over every sample, m².
    min_b: f64,
    /// Smallest `b_q` of the barrier mode's items (= `min_b` for the disk), m².
    min_b_items: f64,
    /// Mean over the episodes of their smallest `b` (the paper's "Conser."), m².
    mean_min_b: f64,
    #[serde(skip)]
    sum_min_b: f64,
    /// Episodes with a sample below −1e-3 m² (disk or items).
    episodes_below: usize,
    /// Relaxed evaluations, trial states of rejected steps included (not a breach).
    relaxed_evals: usize,
    /// Accepted integrator steps with a relaxed QP: the trajectory's relaxations.
    relaxed_steps: usize,
    /// Episodes with a relaxed step.
    relaxed_episodes: usize,
    max_slack: f64,
    /// Episodes whose controls left their bounds by more than 1e-9.
    bound_violations: usize,
    max_bound_violation: f64,
    /// Episodes in which the true rectangles touched.
    contacts: usize,
    /// Control periods that began with no backup law certifying the state.
    uncertified_periods: usize,
    rhs_evals: usize,
    rhs_evals_per_period: f64,
    /// Episodes of the plain neural ODE that diverged (`tan δ` → ∞).
    diverged: usize,
}

impl Totals {
    fn new() -> Self {
        Self {
            episodes: 0,
            min_b: f64::INFINITY,
            min_b_items: f64::INFINITY,
            mean_min_b: f64::NAN,
            sum_min_b: 0.0,
            episodes_below: 0,
            relaxed_evals: 0,
            relaxed_steps: 0,
            relaxed_episodes: 0,
            max_slack: 0.0,
            bound_violations: 0,
            max_bound_violation: 0.0,
            contacts: 0,
            uncertified_periods: 0,
            rhs_evals: 0,
            rhs_evals_per_period: f64::NAN,
            diverged: 0,
        }
    }

    /// One episode: `s` over the items, `min_disk` of the paper's disk.
    fn add(&mut self, s: &EpisodeSummary, min_disk: f64, contact: bool, uncertified: usize) {
        self.episodes += 1;
        self.min_b = self.min_b.min(min_disk);
        self.min_b_items = self.min_b_items.min(s.min_b);
        self.sum_min_b += min_disk;
        self.episodes_below += usize::from(min_disk.min(s.min_b) < TOLERANCE);
        self.relaxed_evals += s.relaxed_evals;
        self.relaxed_steps += s.stats.inadmissible;
        self.relaxed_episodes += usize::from(s.stats.inadmissible > 0);
        self.max_slack = self.max_slack.max(s.max_slack);
        self.bound_violations += usize::from(s.max_bound_violation > BOUND_TOLERANCE);
        self.max_bound_violation = self.max_bound_violation.max(s.max_bound_violation);
        self.contacts += usize::from(contact);
        self.uncertified_periods += uncertified;
        self.rhs_evals += s.stats.rhs_evals;
    }

    /// What breaches the guarantee (contacts only when the rows cover the car's body).
    fn breaches(&self, footprint: bool) -> Vec<String> {
        let mut out = Vec::new();
        if self.episodes_below > 0 {
            out.push(format!(
                "{} episodes below -1e-3 m² (min b {:.3e}, items {:.3e})",
                self.episodes_below, self.min_b, self.min_b_items
            ));
        }
        if self.relaxed_episodes > 0 {
            out.push(format!(
                "{} relaxed episodes ({} steps, max slack {:.3e})",
                self.relaxed_episodes, self.relaxed_steps, self.max_slack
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
}

/// Runs the audit, prints its report and fails on a breach of the guarantee (unless
/// `--allow-violations` or `--no-filter`).
pub fn run(args: &AuditArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    if let Some(dir) = &args.out {
        check_output_dir(dir, args.force)?;
    }
    let cs = CaseStudy {
        theta_p: args.theta_p,
        periods: args.periods,
        ..CaseStudy::default()
    };
    cs.validate()?;
    let safety = args.safety.safety();
    let footprint = safety.barrier == BarrierMode::Footprint;
    let mut integrator = safety
        .integrator(args.method()?)
        .context("integrator options")?;
    let scenarios = sample_scenarios(&cs, &safety, args.count, args.seed);
    if scenarios.len() < args.count {
        bail!("the sampler found only {} safe starts", scenarios.len());
    }
    let grid = cs.grid();
    let bounds = cs.bounds();
    let mut totals = Totals::new();
    for (i, scenario) in scenarios.iter().enumerate() {
        let start = &scenario.start;
        let obstacles = [start.obstacle];
        let mut filter = cs.safety_filter(&safety, &obstacles);
        let mut reference = ReferenceSpec::named(&args.reference)
            .context("--reference")?
            .build(&cs, scenario)?;
        let (min_disk, contact) = (Cell::new(f64::INFINITY), Cell::new(false));
        let audited = Audited {
            items: safety
                .barrier
                .items(&cs, &obstacles)
                .into_iter()
                .map(ItemBarrier)
                .collect(),
            disks: obstacles.iter().map(|&o| cs.disk(o)).collect(),
            obstacles: obstacles.to_vec(),
            ego: (cs.ego_length, cs.ego_width),
            min_disk: &min_disk,
            contact: &contact,
        };
        let z0 = start.z();
        let result = run_episode(
            &cs.bicycle(),
            (!args.no_filter).then_some(&mut filter),
            &mut reference,
            std::slice::from_ref(&audited),
            &bounds,
            &z0,
            grid,
            &mut integrator,
        );
        match result {
            Ok(summary) => {
                let uncertified = filter
                    .feasibility
                    .as_ref()
                    .map_or(0, |f| f.uncertified_periods);
                totals.add(&summary, min_disk.get(), contact.get(), uncertified);
            }
            // Without the filter nothing bounds the steering angle: the plain neural ODE can
            // drive tan δ to infinity, and that is a finding, not a failure of the audit.
            Err(EpisodeError::Integrate(_)) if args.no_filter => totals.diverged += 1,
            Err(e) => return Err(e).with_context(|| format!("episode {i}")),
        }
    }
    let t = &mut totals;
    t.mean_min_b = t.sum_min_b / t.episodes.max(1) as f64;
    t.rhs_evals_per_period = t.rhs_evals as f64 / (t.episodes.max(1) * cs.periods) as f64;
    let feasibility = if safety.feasibility.is_some() {
        "on"
    } else {
        "off"
    };
    let controller = if args.no_filter { "node" } else { "dcbf" };
    let solver = match args.solver {
        SolverKind::Dopri5 => format!(" rtol={} atol={}", args.rtol, args.atol),
        _ => format!(" substeps={}", args.substeps),
    };
    let mut report = String::new();
    writeln!(
        report,
        "controller={controller} barrier={} feasibility={feasibility} reference={} solver={:?}{solver} episodes={}",
        safety.barrier.name(),
        args.reference,
        args.solver,
        t.episodes
    )?;
    writeln!(
        report,
        "min_b={:.6e} min_b_items={:.6e} mean_min_b={:.4} episodes_below_-1e-3={} diverged={} relaxed_evals={} relaxed_steps={} relaxed_episodes={} max_slack={:.3e} bound_violations={} max_bound_violation={:.3e} contacts={} uncertified_periods={} rhs_evals_per_period={:.1}",
        t.min_b,
        t.min_b_items,
        t.mean_min_b,
        t.episodes_below,
        t.diverged,
        t.relaxed_evals,
        t.relaxed_steps,
        t.relaxed_episodes,
        t.max_slack,
        t.bound_violations,
        t.max_bound_violation,
        t.contacts,
        t.uncertified_periods,
        t.rhs_evals_per_period
    )?;
    // The plain neural ODE has no guarantee to breach: its violations are what it shows.
    let breaches = if args.no_filter {
        Vec::new()
    } else {
        t.breaches(footprint)
    };
    if !breaches.is_empty() {
        writeln!(
            report,
            "FAILED: {}{}",
            breaches.join("; "),
            if args.allow_violations {
                " (--allow-violations: reported only)"
            } else {
                ""
            }
        )?;
    }
    out.write_all(report.as_bytes())?;
    if let Some(dir) = &args.out {
        let settings = serde_json::json!({
            "controller": controller,
            "barrier": safety.barrier.name(),
            "feasibility": feasibility,
            "reference": args.reference,
            "solver": format!("{:?}", args.solver),
            "rtol": args.rtol,
            "atol": args.atol,
            "substeps": args.substeps,
            "count": args.count,
            "seed": args.seed,
            "periods": args.periods,
            "theta_p": args.theta_p,
            "allow_violations": args.allow_violations,
            "tolerance_m2": TOLERANCE,
            "bound_tolerance": BOUND_TOLERANCE,
            "version": env!("CARGO_PKG_VERSION"),
        });
        let json = serde_json::json!({
            "settings": settings,
            "passed": breaches.is_empty(),
            "breaches": breaches,
            "totals": &*t,
        });
        let mut md = String::new();
        writeln!(
            md,
            "## trainer audit: {controller}, barrier {}, feasibility {feasibility}, reference {:?}, {:?}{solver}, seed {}\n",
            safety.barrier.name(),
            args.reference,
            args.solver,
            args.seed
        )?;
        writeln!(md, "| episodes | min b (m²) | min b items (m²) | mean min b (m²) | episodes below −1e-3 | relaxed episodes (steps / trial evals) | max slack | bound violations (largest) | contacts | uncertified periods | diverged | RHS evals / period |")?;
        writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|")?;
        writeln!(
            md,
            "| {} | {:.3e} | {:.3e} | {:.4} | {} | {} ({} / {}) | {:.2e} | {} ({:.1e}) | {} | {} | {} | {:.1} |\n",
            t.episodes,
            t.min_b,
            t.min_b_items,
            t.mean_min_b,
            t.episodes_below,
            t.relaxed_episodes,
            t.relaxed_steps,
            t.relaxed_evals,
            t.max_slack,
            t.bound_violations,
            t.max_bound_violation,
            t.contacts,
            t.uncertified_periods,
            t.diverged,
            t.rhs_evals_per_period
        )?;
        writeln!(md, "```\n{}```", report)?;
        prepare_output_dir(dir, args.force)?;
        let json = serde_json::to_string_pretty(&json).context("encoding audit.json")?;
        write_atomic(&dir.join("audit.json"), json.as_bytes())?;
        write_atomic(&dir.join("audit.md"), md.as_bytes())?;
    }
    if !breaches.is_empty() && !args.allow_violations {
        bail!(
            "audit: the guarantee was breached: {} (--allow-violations only reports)",
            breaches.join("; ")
        );
    }
    Ok(())
}
