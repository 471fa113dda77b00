//! Per-step solve time of the NMPC expert in closed loop: 20 seeded default-sampler starts,
//! 100 periods each, for N = 20 and N = 30, with the default tolerances (step 1e-4, QP 1e-5),
//! tight ones (1e-6, 1e-8) and in RTI mode, each with the Clarabel QP (the lines without a
//! suffix, as before) and with the condensed dense QP (suffix `, condensed QP`), in the same
//! run (native only: uses `std::time::Instant`). Every line ends with the minimum of `b` over
//! every 0.01 s sample of the plant; a last line per horizon compares the first controls of
//! the default settings (both QP solvers) with a tightly converged Clarabel solve fed the same
//! closed-loop states.
//!
//! `cargo run --release -p dcbf-core --example nmpc_timing` (`NMPC_TIMING_ONLY=condensed` or
//! `=clarabel` runs only that QP solver's lines, and `NMPC_TIMING_SKIP_CHECK=1` skips the
//! comparison with the tight solve, e.g. for a profiler).

use dcbf_core::barrier::Barrier;
use dcbf_core::closed_loop::Stepper;
use dcbf_core::config::CaseStudy;
use dcbf_core::integrator::{Integrator, Method};
use dcbf_core::nmpc::{Nmpc, NmpcConfig, NmpcQpSolver, NmpcStatus};
use dcbf_core::sampler::StartSampler;
use std::time::Instant;

/// The `q`-quantile of sorted values.
fn quantile<T: Copy>(sorted: &[T], q: f64) -> T {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// One closed-loop state: `(t, x, u_prev, u applied)`.
type Visited = (f64, [f64; 4], [f64; 2], [f64; 2]);

/// Runs the 20 episodes, prints the timing line, returns every visited state per episode.
fn run(label: &str, config: NmpcConfig) -> Vec<Vec<Visited>> {
    let horizon = config.horizon;
    let qp_name = match config.qp_solver {
        NmpcQpSolver::Clarabel => "Clarabel iterations",
        NmpcQpSolver::Condensed => "active-set changes",
    };
    let cs = CaseStudy::default();
    let starts = StartSampler::default().sample_many(&cs, 7, 20);
    let mut integ = Integrator::new(Method::Rk4 { substeps: 10 }).expect("valid method");
    let bicycle = cs.bicycle();
    let grid = cs.grid();
    let mut times = Vec::new();
    let mut sqp = Vec::new();
    let mut qp = Vec::new();
    let mut fallbacks = 0;
    let mut qp_fallbacks = 0;
    let mut min_b = f64::INFINITY;
    let mut visited = Vec::new();
    for start in &starts {
        let disk = cs.disk(start.obstacle);
        let mut nmpc = Nmpc::new(config.clone(), cs.clone()).expect("valid config");
        let z0 = start.z();
        let mut plant = Stepper::new(&mut integ, grid, &z0);
        min_b = min_b.min(disk.b(&start.x, &0.0));
        let mut states = Vec::new();
        while !plant.done() {
            let (t, z) = (plant.time(), plant.state());
            let (x, u_prev) = ([z[0], z[1], z[2], z[3]], [z[4], z[5]]);
            let t0 = Instant::now();
            let step = nmpc
                .solve(x, u_prev, &[start.obstacle], t)
                .expect("finite inputs");
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            if let NmpcStatus::Fallback { .. } = step.status {
                fallbacks += 1;
            }
            sqp.push(step.status.iterations());
            qp.push(step.qp_iterations);
            states.push((t, x, u_prev, step.u));
            plant
                .hold(&bicycle, &step.u, &mut |ts, y| {
                    min_b = min_b.min(disk.b(&y[..4], &ts))
                })
                .expect("plant integrates");
        }
        qp_fallbacks += nmpc.condensed_fallbacks();
        visited.push(states);
    }
    times.sort_by(f64::total_cmp);
    sqp.sort_unstable();
    qp.sort_unstable();
    println!(
        "N = {horizon}, {label}: {} steps, solve time median {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max {:.3} ms; \
         SQP iterations median {} p90 {} max {}; {qp_name} per step median {} max {}; {fallbacks} fallbacks; \
         min b {min_b:.4} m²{}",
        times.len(),
        quantile(&times, 0.5),
        quantile(&times, 0.9),
        quantile(&times, 0.99),
        times[times.len() - 1],
        quantile(&sqp, 0.5),
        quantile(&sqp, 0.9),
        sqp[sqp.len() - 1],
        quantile(&qp, 0.5),
        qp[qp.len() - 1],
        if config.qp_solver == NmpcQpSolver::Condensed {
            format!("; {qp_fallbacks} QPs handed to Clarabel")
        } else {
            String::new()
        },
    );
    visited
}

/// Largest `|u − u_tight|` over the visited states, the tight solver (Clarabel, tolerances
/// 1e-9, 100 SQP iterations) fed the same closed-loop states (so warm-started from its own
/// tight plans).
fn first_control_error(config: &NmpcConfig, visited: &[Vec<Visited>]) -> f64 {
    let cs = CaseStudy::default();
    let starts = StartSampler::default().sample_many(&cs, 7, 20);
    let tight = NmpcConfig {
        max_iterations: 100,
        step_tolerance: 1e-9,
        constraint_tolerance: 1e-9,
        qp_tolerance: 1e-9,
        qp_solver: NmpcQpSolver::Clarabel,
        ..config.clone()
    };
    let mut worst = 0.0_f64;
    for (start, states) in starts.iter().zip(visited) {
        let mut nmpc = Nmpc::new(tight.clone(), cs.clone()).expect("valid config");
        for &(t, x, u_prev, u) in states {
            let r = nmpc
                .solve(x, u_prev, &[start.obstacle], t)
                .expect("finite inputs");
            worst = worst.max((r.u[0] - u[0]).abs().max((r.u[1] - u[1]).abs()));
        }
    }
    worst
}

fn main() {
    for horizon in [20, 30] {
        let default = NmpcConfig {
            horizon,
            ..NmpcConfig::default()
        };
        let mut errors = Vec::new();
        let only = std::env::var("NMPC_TIMING_ONLY").unwrap_or_default();
        for (suffix, qp_solver) in [
            ("", NmpcQpSolver::Clarabel),
            (", condensed QP", NmpcQpSolver::Condensed),
        ] {
            let name = if suffix.is_empty() {
                "clarabel"
            } else {
                "condensed"
            };
            if !only.is_empty() && only != name {
                continue;
            }
            let default = NmpcConfig {
                qp_solver,
                ..default.clone()
            };
            let visited = run(&format!("SQP, default tolerances{suffix}"), default.clone());
            if std::env::var_os("NMPC_TIMING_SKIP_CHECK").is_none() {
                errors.push((suffix, first_control_error(&default, &visited)));
            }
            run(
                &format!("SQP, tight (step 1e-6, QP 1e-8){suffix}"),
                NmpcConfig {
                    step_tolerance: 1e-6,
                    qp_tolerance: 1e-8,
                    ..default.clone()
                },
            );
            run(
                &format!("RTI{suffix}"),
                NmpcConfig {
                    rti: true,
                    ..default
                },
            );
        }
        for (suffix, e) in errors {
            let name = if suffix.is_empty() {
                "Clarabel QP"
            } else {
                "condensed QP"
            };
            println!(
                "N = {horizon}, SQP, default tolerances, {name}: max |u − u_tight| over the visited states {e:.2e}"
            );
        }
    }
}
