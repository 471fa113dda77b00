//! `trainer audit`: the closed-loop safety audit of the filter alone.

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use dcbf_core::closed_loop::{run_episode, EpisodeError, EpisodeGrid, EpisodeSummary};
use dcbf_core::filter::DcbfFilter;
use dcbf_core::hocbf::BicycleDisk;
use dcbf_core::integrator::{Dopri5Options, Integrator, Method};
use dcbf_core::prelude::CaseStudy;
use dcbf_core::reference::{AdversarialReference, RandomReference, Reference, ZeroReference};
use dcbf_core::sampler::StartSampler;
use std::io::Write;

/// The built-in references.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ReferenceKind {
    /// Full authority toward the obstacle.
    Adversarial,
    /// Seeded uniform noise, held over each period.
    Random,
    /// Hold the controls.
    Zero,
}

/// The integrators.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SolverKind {
    /// Adaptive Dormand–Prince 5(4).
    Dopri5,
    /// Classic RK4, `--substeps` fixed steps per period.
    Rk4,
    /// Forward Euler, `--substeps` fixed steps per period.
    Euler,
    /// Adams–Bashforth–Moulton 4 (torchdiffeq's fixed_adams), `--substeps` per period.
    Abm,
}

/// Arguments of `trainer audit`.
#[derive(Debug, Args)]
pub struct AuditArgs {
    /// What produces the reference `y`.
    #[arg(long, value_enum, default_value = "adversarial")]
    pub reference: ReferenceKind,
    /// Number of seeded starts (the default sampler, preconditions enforced).
    #[arg(long, default_value_t = 200)]
    pub count: usize,
    /// Seed of the starts (and of the random reference).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Integrator.
    #[arg(long, value_enum, default_value = "dopri5")]
    pub solver: SolverKind,
    /// Fixed steps per 0.1 s period for rk4, euler and abm.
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
    /// The dCBF gain ϑp.
    #[arg(long, default_value_t = 2.0)]
    pub theta_p: f64,
    /// Run the plain neural ODE `u̇ = y` instead of the filter (to see what the filter prevents).
    #[arg(long)]
    pub no_filter: bool,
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

/// What the audit found over all episodes (`worst_min_b` starts at +∞).
#[derive(Debug)]
struct Totals {
    episodes: usize,
    worst_min_b: f64,
    sum_min_b: f64,
    below_tolerance: usize,
    relaxed_evals: usize,
    relaxed_episodes: usize,
    max_slack: f64,
    max_bound_violation: f64,
    rhs_evals: usize,
    diverged: usize,
}

impl Totals {
    fn new() -> Self {
        Self {
            episodes: 0,
            worst_min_b: f64::INFINITY,
            sum_min_b: 0.0,
            below_tolerance: 0,
            relaxed_evals: 0,
            relaxed_episodes: 0,
            max_slack: 0.0,
            max_bound_violation: 0.0,
            rhs_evals: 0,
            diverged: 0,
        }
    }

    fn add(&mut self, s: &EpisodeSummary) {
        self.episodes += 1;
        self.worst_min_b = self.worst_min_b.min(s.min_b);
        self.sum_min_b += s.min_b;
        self.below_tolerance += usize::from(s.min_b < -1e-3);
        self.relaxed_evals += s.relaxed_evals;
        self.relaxed_episodes += usize::from(s.relaxed_evals > 0);
        self.max_slack = self.max_slack.max(s.max_slack);
        self.max_bound_violation = self.max_bound_violation.max(s.max_bound_violation);
        self.rhs_evals += s.stats.rhs_evals;
    }
}

/// Runs the audit and prints its report.
pub fn run(args: &AuditArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    let cs = CaseStudy {
        theta_p: args.theta_p,
        periods: args.periods,
        ..CaseStudy::default()
    };
    cs.validate()?;
    let mut integrator = Integrator::new(args.method()?).context("integrator options")?;
    let starts = StartSampler::default().sample_many(&cs, args.seed, args.count);
    if starts.len() < args.count {
        bail!("the sampler found only {} safe starts", starts.len());
    }
    let grid = EpisodeGrid {
        t0: 0.0,
        dt: cs.dt,
        periods: cs.periods,
        sample_dt: cs.sample_dt,
    };
    let bounds = cs.bounds();
    let mut totals = Totals::new();
    for (i, start) in starts.iter().enumerate() {
        let disk = cs.disk(start.obstacle);
        let mut filter = DcbfFilter::new(
            BicycleDisk::new(cs.bicycle(), vec![disk]),
            bounds.clone(),
            cs.params(),
        );
        let mut reference: Box<dyn Reference> = match args.reference {
            ReferenceKind::Adversarial => Box::new(AdversarialReference::new(
                start.obstacle,
                [cs.delta_max, cs.accel_max],
            )),
            ReferenceKind::Random => Box::new(RandomReference::new(
                args.seed.wrapping_add(i as u64),
                vec![2.0, 10.0],
            )),
            ReferenceKind::Zero => Box::new(ZeroReference),
        };
        let z0: Vec<f64> = start.x.iter().chain(&start.u).copied().collect();
        let result = run_episode(
            &cs.bicycle(),
            (!args.no_filter).then_some(&mut filter),
            &mut reference,
            &[disk],
            &bounds,
            &z0,
            grid,
            &mut integrator,
        );
        match result {
            Ok(summary) => totals.add(&summary),
            // Without the filter nothing bounds the steering angle: the plain neural ODE can
            // drive tan δ to infinity, and that is a finding, not a failure of the audit.
            Err(EpisodeError::Integrate(_)) if args.no_filter => totals.diverged += 1,
            Err(e) => return Err(e).with_context(|| format!("episode {i}")),
        }
    }
    let t = &totals;
    writeln!(
        out,
        "controller={} reference={:?} solver={:?}{} episodes={}",
        if args.no_filter { "node" } else { "dcbf" },
        args.reference,
        args.solver,
        match args.solver {
            SolverKind::Dopri5 => format!(" rtol={} atol={}", args.rtol, args.atol),
            _ => format!(" substeps={}", args.substeps),
        },
        t.episodes
    )?;
    writeln!(
        out,
        "min_b={:.6e} mean_min_b={:.4} episodes_below_-1e-3={} diverged={} relaxed_evals={} relaxed_episodes={} max_slack={:.3e} max_bound_violation={:.3e} rhs_evals_per_period={:.1}",
        t.worst_min_b,
        t.sum_min_b / t.episodes.max(1) as f64,
        t.below_tolerance,
        t.diverged,
        t.relaxed_evals,
        t.relaxed_episodes,
        t.max_slack,
        t.max_bound_violation,
        t.rhs_evals as f64 / (t.episodes.max(1) * cs.periods) as f64
    )?;
    Ok(())
}
