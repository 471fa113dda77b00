//! Tests of the NMPC expert: exact Jacobians, independent validation against a tightly
//! converged solve, closed-loop safety audited every 0.01 s, bad inputs, reset and RTI, and the
//! condensed dense QP solver (the default) against Clarabel.

use dcbf_core::barrier::Barrier;
use dcbf_core::closed_loop::{EpisodeGrid, Stepper};
use dcbf_core::config::CaseStudy;
use dcbf_core::integrator::{Integrator, Method};
use dcbf_core::nmpc::*;
use dcbf_core::obstacle::Obstacle;
use dcbf_core::sampler::{Start, StartSampler};
use dcbf_core::system::Bicycle;
use wasm_bindgen_test::wasm_bindgen_test;

/// What one closed-loop episode did.
#[derive(Debug, Default)]
struct Episode {
    /// Minimum of `b` over every 0.01 s sample.
    min_b: f64,
    /// Largest `min(b(t_k), b(t_{k+1})) − min_{[t_k, t_{k+1}]} b` over the periods.
    max_dip: f64,
    /// Largest `|δ|`, `|a|` applied.
    max_u: [f64; 2],
    /// SQP iterations per step (0 for fallbacks).
    iterations: Vec<usize>,
    fallbacks: usize,
    converged: usize,
    max_iterations: usize,
    /// `px − xo` at the end.
    final_gap: f64,
    max_slack: f64,
    /// `(t, x, u_prev, step)` of every period.
    trace: Vec<(f64, [f64; 4], [f64; 2], NmpcStep)>,
    /// The plan's controls at every period.
    plans: Vec<Vec<[f64; 2]>>,
}

/// Runs `periods` periods from `start`: solve, hold `u` over 0.1 s, integrate the plant with
/// RK4 at 0.01 s steps, audit `b` at every 0.01 s sample.
fn episode(nmpc: &mut Nmpc, start: &Start, periods: usize) -> Episode {
    let cs = CaseStudy::default();
    let disk = cs.disk(start.obstacle);
    let mut integ = Integrator::new(Method::Rk4 { substeps: 10 }).unwrap();
    let z0 = start.z();
    let mut plant = Stepper::new(&mut integ, grid(&cs, periods), &z0);
    let mut ep = Episode {
        min_b: f64::INFINITY,
        ..Default::default()
    };
    while !plant.done() {
        let (t, z) = (plant.time(), plant.state());
        let (x, u_prev) = ([z[0], z[1], z[2], z[3]], [z[4], z[5]]);
        let step = nmpc.solve(x, u_prev, &[start.obstacle], t).unwrap();
        match step.status {
            NmpcStatus::Converged { iterations } => {
                ep.converged += 1;
                ep.iterations.push(iterations);
            }
            NmpcStatus::MaxIterations { iterations } => {
                ep.max_iterations += 1;
                ep.iterations.push(iterations);
            }
            NmpcStatus::Fallback { .. } => {
                ep.fallbacks += 1;
                ep.iterations.push(0);
            }
        }
        ep.max_slack = ep.max_slack.max(step.max_slack);
        let u = step.u;
        assert!(u.iter().all(|v| v.is_finite()));
        for m in 0..2 {
            ep.max_u[m] = ep.max_u[m].max(u[m].abs());
        }
        ep.trace.push((t, x, u_prev, step));
        ep.plans.push(nmpc.plan().unwrap().u.clone());
        // b at the period's start, then at every sample after it.
        let mut samples = vec![disk.b(&x, &t)];
        plant
            .hold(&cs.bicycle(), &u, &mut |ts, y| {
                samples.push(disk.b(&y[..4], &ts));
            })
            .unwrap();
        let ends = samples[0].min(*samples.last().unwrap());
        let lo = samples.iter().copied().fold(f64::INFINITY, f64::min);
        ep.min_b = ep.min_b.min(lo);
        ep.max_dip = ep.max_dip.max(ends - lo);
    }
    let x = plant.state();
    let t_end = periods as f64 * cs.dt;
    ep.final_gap = x[0] - start.obstacle.centre_at(t_end).0;
    ep
}

/// The case study's grid for `periods` periods.
fn grid(cs: &CaseStudy, periods: usize) -> EpisodeGrid {
    EpisodeGrid {
        periods,
        ..cs.grid()
    }
}

fn starts(seed: u64) -> Vec<Start> {
    let cs = CaseStudy::default();
    let s = StartSampler::default().sample_many(&cs, seed, 20);
    assert_eq!(s.len(), 20);
    s
}

fn median(v: &mut [usize]) -> usize {
    v.sort_unstable();
    v[v.len() / 2]
}

/// Test 1: the dual-number Jacobians of `F` equal central finite differences.
#[wasm_bindgen_test(unsupported = test)]
fn jacobians_match_central_differences() {
    let bicycle = Bicycle::default();
    let points = [
        ([-30.0, 1.0, 0.05, 18.0], [0.1, 1.0]),
        ([0.0, -2.0, -0.3, 25.0], [-0.45, -3.5]),
        ([12.0, 4.0, 0.7, 3.0], [0.5, 4.0]),
        ([5.0, 0.0, 0.0, 0.0], [0.2, 0.0]),
    ];
    let mut worst: f64 = 0.0;
    for (x, u) in points {
        let lin = linearise(&bicycle, &x, &u, 0.1);
        let f = rk4_step(&bicycle, &x, &u, 0.1);
        for i in 0..4 {
            assert!((lin.f[i] - f[i]).abs() <= 1e-14 * (1.0 + f[i].abs()));
        }
        for j in 0..6 {
            let h = 1e-6 * (1.0 + if j < 4 { x[j].abs() } else { u[j - 4].abs() });
            let (mut xp, mut xm, mut up, mut um) = (x, x, u, u);
            if j < 4 {
                xp[j] += h;
                xm[j] -= h;
            } else {
                up[j - 4] += h;
                um[j - 4] -= h;
            }
            let fp = rk4_step(&bicycle, &xp, &up, 0.1);
            let fm = rk4_step(&bicycle, &xm, &um, 0.1);
            for i in 0..4 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                let ad = if j < 4 { lin.a[i][j] } else { lin.b[i][j - 4] };
                let rel = (fd - ad).abs() / (1.0 + ad.abs());
                worst = worst.max(rel);
                assert!(rel < 1e-6, "∂F{i}/∂z{j}: dual {ad}, central {fd}");
            }
        }
    }
    // The safety gradient too.
    let cs = CaseStudy::default();
    let disk = cs.disk(cs.obstacle(3.0, 0.0, 10.0));
    let x = [-8.0, 2.5, 0.1, 20.0];
    let (b, g) = safety_row(&disk, &x, 0.7);
    assert!((b - disk.b(&x, &0.7)).abs() < 1e-12);
    for j in 0..4 {
        let (mut xp, mut xm) = (x, x);
        xp[j] += 1e-5;
        xm[j] -= 1e-5;
        let fd = (disk.b(&xp, &0.7) - disk.b(&xm, &0.7)) / 2e-5;
        assert!((fd - g[j]).abs() < 1e-6 * (1.0 + g[j].abs()));
    }
    println!("jacobians: worst relative difference to central differences {worst:.2e}");
}

/// A tightly converged cold-start solver, with Clarabel's QP (independent of the default
/// condensed QP solver).
fn tight() -> Nmpc {
    Nmpc::new(
        NmpcConfig {
            qp_solver: NmpcQpSolver::Clarabel,
            max_iterations: 100,
            step_tolerance: 1e-9,
            constraint_tolerance: 1e-9,
            qp_tolerance: 1e-9,
            ..NmpcConfig::default()
        },
        CaseStudy::default(),
    )
    .unwrap()
}

/// Test 2: the production solve (default options, warm-started along a closed loop) agrees
/// with tightly converged solves of the same problems (100 SQP iterations, tolerances 1e-9):
/// - a tight solver fed the same closed-loop states (so warm-started from its own tight
///   plans): the first controls agree to 1e-4 everywhere;
/// - a tight cold-start solve (`u_prev` held): the production objective is never worse; the
///   first controls agree to 1e-3 wherever the cold solve reaches the same local minimum
///   (objectives equal to 1e-6), and the cases where the cold solve ends in a worse local
///   minimum (the problem is not convex) are counted.
#[wasm_bindgen_test(unsupported = test)]
fn production_agrees_with_tight_solve() {
    let cs = CaseStudy::default();
    let config = NmpcConfig::default();
    let (mut du_warm, mut du_cold, mut dj_worst) = (0.0_f64, 0.0_f64, f64::NEG_INFINITY);
    let (mut cases, mut other_minimum) = (0, 0);
    for start in starts(11) {
        let mut production = Nmpc::new(config.clone(), cs.clone()).unwrap();
        let ep = episode(&mut production, &start, 41);
        let mut tight_warm = tight();
        for (k, (t, x, u_prev, step)) in ep.trace.iter().enumerate() {
            assert!(!step.status.is_fallback());
            let w = tight_warm
                .solve(*x, *u_prev, &[start.obstacle], *t)
                .unwrap();
            assert!(matches!(w.status, NmpcStatus::Converged { .. }));
            let du = (step.u[0] - w.u[0]).abs().max((step.u[1] - w.u[1]).abs());
            assert!(
                du < 1e-4,
                "k {k}: production {:?} vs tight {:?}",
                step.u,
                w.u
            );
            du_warm = du_warm.max(du);
            // The sampled start and mid-overtake states: against a tight cold start.
            if k % 10 != 0 {
                continue;
            }
            let mut cold = tight();
            let r = cold.solve(*x, *u_prev, &[start.obstacle], *t).unwrap();
            // Both plans' controls, scored by rolling them out independently of either
            // solver's states.
            let score = |u: &[[f64; 2]]| {
                plan_objective(&config, &cs, *x, *u_prev, u, &[start.obstacle], *t).unwrap()
            };
            let j_cold = score(&cold.plan().unwrap().u);
            let j_prod = score(&ep.plans[k]);
            let dj = (j_prod - j_cold) / (1.0 + j_cold.abs());
            assert!(dj < 1e-6, "k {k}: objective {j_prod} vs tight {j_cold}");
            dj_worst = dj_worst.max(dj);
            cases += 1;
            if dj < -1e-6 {
                other_minimum += 1;
                continue;
            }
            let du = (step.u[0] - r.u[0]).abs().max((step.u[1] - r.u[1]).abs());
            assert!(
                du < 1e-3,
                "k {k}: production {:?} vs cold {:?}",
                step.u,
                r.u
            );
            du_cold = du_cold.max(du);
        }
    }
    println!(
        "validation: 20 × 41 states vs the warm tight solve: max |Δu| {du_warm:.2e}; \
         {cases} states vs the cold tight solve: max |Δu| {du_cold:.2e} where it reaches the same \
         minimum, {other_minimum} where it ends in a worse one, max relative objective excess {dj_worst:.2e}"
    );
}

/// Test 3: closed loop from 20 seeded starts, audited every 0.01 s.
#[wasm_bindgen_test(unsupported = test)]
fn closed_loop_is_safe_and_overtakes() {
    let cs = CaseStudy::default();
    let mut min_b = f64::INFINITY;
    let mut max_dip: f64 = 0.0;
    let mut its = Vec::new();
    let (mut conv, mut maxit, mut fb) = (0, 0, 0);
    let mut min_gap = f64::INFINITY;
    for start in starts(7) {
        let mut nmpc = Nmpc::new(NmpcConfig::default(), cs.clone()).unwrap();
        let ep = episode(&mut nmpc, &start, cs.periods);
        assert!(ep.min_b >= 0.0, "start {start:?}: min b {}", ep.min_b);
        assert!(ep.max_u[0] <= cs.delta_max && ep.max_u[1] <= cs.accel_max);
        assert_eq!(ep.fallbacks, 0, "start {start:?}");
        assert!(ep.final_gap > 5.0, "start {start:?}: gap {}", ep.final_gap);
        assert_eq!(ep.max_slack, 0.0);
        min_b = min_b.min(ep.min_b);
        max_dip = max_dip.max(ep.max_dip);
        min_gap = min_gap.min(ep.final_gap);
        its.extend(ep.iterations.iter().copied());
        conv += ep.converged;
        maxit += ep.max_iterations;
        fb += ep.fallbacks;
    }
    let max_it = its.iter().copied().max().unwrap();
    println!(
        "closed loop (20 × 100 periods): min b over every 0.01 s sample {min_b:.4} m², \
         largest inter-node dip {max_dip:.4} m² (margin {} m²), min final gap {min_gap:.1} m, \
         SQP iterations median {} max {max_it}, statuses: {conv} converged, {maxit} max-iterations, {fb} fallback",
        NmpcConfig::default().margin,
        median(&mut its)
    );
    assert!(max_dip < NmpcConfig::default().margin / 1.5);
}

/// Test 4: bad inputs are typed errors; an unavoidable collision gives a soft solution.
#[wasm_bindgen_test(unsupported = test)]
fn bad_inputs_and_unavoidable_start() {
    let cs = CaseStudy::default();
    for config in [
        NmpcConfig {
            horizon: 0,
            ..NmpcConfig::default()
        },
        NmpcConfig {
            horizon: 61,
            ..NmpcConfig::default()
        },
        NmpcConfig {
            weights: NmpcWeights {
                q_v: 0.0,
                ..NmpcWeights::default()
            },
            ..NmpcConfig::default()
        },
        NmpcConfig {
            weights: NmpcWeights {
                s_delta: -1.0,
                ..NmpcWeights::default()
            },
            ..NmpcConfig::default()
        },
        NmpcConfig {
            margin: f64::NAN,
            ..NmpcConfig::default()
        },
        NmpcConfig {
            max_iterations: 0,
            ..NmpcConfig::default()
        },
    ] {
        assert!(matches!(
            Nmpc::new(config, cs.clone()),
            Err(NmpcError::InvalidConfig { .. })
        ));
    }
    assert!(matches!(
        Nmpc::new(
            NmpcConfig::default(),
            CaseStudy {
                dt: 0.0,
                ..CaseStudy::default()
            }
        ),
        Err(NmpcError::InvalidCase(_))
    ));
    let mut nmpc = Nmpc::new(NmpcConfig::default(), cs.clone()).unwrap();
    let obs = cs.obstacle(0.0, 0.0, 8.0);
    let x = [-30.0, 0.0, 0.0, 20.0];
    let nan_obs = Obstacle {
        vx: f64::NAN,
        ..obs
    };
    for (x, u, o, t) in [
        ([f64::NAN, 0.0, 0.0, 20.0], [0.0, 0.0], obs, 0.0),
        (x, [0.0, f64::INFINITY], obs, 0.0),
        (x, [0.0, 0.0], nan_obs, 0.0),
        (x, [0.0, 0.0], obs, f64::NAN),
    ] {
        assert!(matches!(
            nmpc.solve(x, u, &[o], t),
            Err(NmpcError::NonFinite { .. })
        ));
    }
    assert!(nmpc.plan().is_none());
    assert!(matches!(
        plan_objective(
            &NmpcConfig::default(),
            &cs,
            x,
            [0.0, 0.0],
            &[[0.0, 0.0]; 3],
            &[obs],
            0.0
        ),
        Err(NmpcError::WrongLength {
            expected: 20,
            got: 3,
            ..
        })
    ));
    // Just behind the disk (b ≈ 1.8 m² at py = 0) closing at 17 m/s: the disk cannot be
    // avoided, the soft constraint takes up the violation.
    let x = [-9.9, 0.0, 0.0, 25.0];
    assert!(cs.disk(obs).b(&x, &0.0) > 0.0);
    let step = nmpc.solve(x, [0.0, 0.0], &[obs], 0.0).unwrap();
    println!(
        "unavoidable start: status {:?}, max slack {:.3} m², u {:?}",
        step.status, step.max_slack, step.u
    );
    assert!(step.max_slack > 0.0 || step.status.is_fallback());
    assert!(step.u.iter().all(|v| v.is_finite()));
    assert!(step.u[0].abs() <= cs.delta_max && step.u[1].abs() <= cs.accel_max);
    assert!(step.objective.is_finite());
    // Continue a few periods through the collision: never a panic or NaN.
    let mut integ = Integrator::new(Method::Rk4 { substeps: 10 }).unwrap();
    let z0 = [x[0], x[1], x[2], x[3], step.u[0], step.u[1]];
    let mut plant = Stepper::new(&mut integ, grid(&cs, 20), &z0);
    let mut u = step.u;
    while plant.period() < 19 {
        plant.hold(&cs.bicycle(), &u, &mut |_, _| {}).unwrap();
        let z = plant.state();
        let s = nmpc
            .solve([z[0], z[1], z[2], z[3]], u, &[obs], plant.time())
            .unwrap();
        assert!(s.u.iter().all(|v| v.is_finite()));
        u = s.u;
    }
    // Several obstacles and none at all work too (the QP is rebuilt for each count).
    let two = [obs, cs.obstacle(60.0, 0.0, 9.0)];
    let s = nmpc
        .solve([-40.0, 0.0, 0.0, 20.0], [0.0, 0.0], &two, 0.0)
        .unwrap();
    assert!(!s.status.is_fallback() && s.max_slack == 0.0);
    let s = nmpc
        .solve([-40.0, 0.0, 0.0, 20.0], [0.0, 0.0], &[], 0.0)
        .unwrap();
    assert!(matches!(s.status, NmpcStatus::Converged { .. }));
}

/// Test 5: reset gives a cold start identical to a fresh solver's; RTI stays safe.
#[wasm_bindgen_test(unsupported = test)]
fn reset_cold_start_and_rti() {
    let cs = CaseStudy::default();
    let start = &starts(3)[0];
    let mut nmpc = Nmpc::new(NmpcConfig::default(), cs.clone()).unwrap();
    let ep = episode(&mut nmpc, start, 15);
    let (t, x, u_prev, _) = ep.trace[14].clone();
    assert!(nmpc.will_warm_start(t + cs.dt));
    nmpc.reset();
    assert!(nmpc.plan().is_none() && !nmpc.will_warm_start(t));
    let after_reset = nmpc.solve(x, u_prev, &[start.obstacle], t).unwrap();
    let mut fresh = Nmpc::new(NmpcConfig::default(), cs.clone()).unwrap();
    let fresh_step = fresh.solve(x, u_prev, &[start.obstacle], t).unwrap();
    assert!(!after_reset.status.is_fallback());
    assert_eq!(after_reset, fresh_step);
    assert_eq!(nmpc.plan(), fresh.plan());

    let mut rti = Nmpc::new(
        NmpcConfig {
            rti: true,
            ..NmpcConfig::default()
        },
        cs.clone(),
    )
    .unwrap();
    let mut min_b = f64::INFINITY;
    let mut fallbacks = 0;
    let mut its = Vec::new();
    for start in starts(5).iter().take(5) {
        rti.reset();
        let ep = episode(&mut rti, start, cs.periods);
        assert!(ep.iterations.iter().all(|&i| i <= 1));
        assert!(ep.min_b >= 0.0, "RTI: min b {}", ep.min_b);
        assert!(ep.final_gap > 5.0, "RTI: gap {}", ep.final_gap);
        min_b = min_b.min(ep.min_b);
        fallbacks += ep.fallbacks;
        its.extend(ep.trace.iter().map(|s| s.3.qp_iterations));
    }
    println!(
        "RTI (5 episodes): min b {min_b:.4} m², {fallbacks} fallbacks, QP iterations (active-set changes) per step median {}",
        median(&mut its)
    );
    assert_eq!(fallbacks, 0);
}

/// `max |a − b|` over two lists of vectors.
fn max_diff<const D: usize>(a: &[[f64; D]], b: &[[f64; D]]) -> f64 {
    a.iter()
        .zip(b)
        .flat_map(|(p, q)| p.iter().zip(q).map(|(x, y)| (x - y).abs()))
        .fold(0.0, f64::max)
}

/// `config` with the given QP solver.
fn with_solver(config: NmpcConfig, qp_solver: NmpcQpSolver) -> NmpcConfig {
    NmpcConfig {
        qp_solver,
        ..config
    }
}

/// Test 6: the condensed dense QP and Clarabel solve the same subproblems.
///
/// On states along closed-loop episodes of the (condensed) default expert, at sampled and
/// mid-overtake states, and on the unavoidable start (where the linearised hard problem is
/// infeasible and the slacks are positive):
/// - tightly converged cold SQP solves with each solver: the first controls agree to 1e-6
///   (measured: 8e-9, also where the slack is positive);
/// - one cold RTI iteration (one QP from the same iterate, the same line search) with each
///   solver, Clarabel at tolerance 1e-10: the whole returned plans (controls and states, i.e.
///   the QP steps scaled by the same `α`) agree to 5e-3 (measured: up to 5e-4 with a positive
///   slack, 5e-6 without). Those differences are Clarabel's: checked on the QPs themselves,
///   the condensed step is feasible to 1e-12 and (without its 1e-7 m² safety back-off, which
///   costs `ρ·1e-7` per node with a positive slack) its objective is the lower one; Clarabel's
///   steps take every `σ_j` about `−1e-9` (inside its feasibility tolerance), which the
///   penalty `ρ = 1e5` rewards by `2e-3`, more than the cost of moving the controls by
///   `1e-3` along the weakly weighted directions, and far from the solution (the first RTI
///   step with slacks of 10 m²: objectives of `1e6`) its relative gap tolerance is loose in
///   absolute terms.
#[wasm_bindgen_test(unsupported = test)]
fn condensed_qp_matches_clarabel() {
    let cs = CaseStudy::default();
    let rti = NmpcConfig {
        rti: true,
        qp_tolerance: 1e-10,
        ..NmpcConfig::default()
    };
    let tight_config = NmpcConfig {
        max_iterations: 100,
        step_tolerance: 1e-9,
        constraint_tolerance: 1e-9,
        qp_tolerance: 1e-9,
        ..NmpcConfig::default()
    };
    // (t, x, u_prev, obstacle) of the states to compare.
    let mut states = Vec::new();
    for start in starts(13).iter().take(10) {
        let mut nmpc = Nmpc::new(NmpcConfig::default(), cs.clone()).unwrap();
        let ep = episode(&mut nmpc, start, 60);
        assert_eq!(nmpc.condensed_fallbacks(), 0);
        for (k, (t, x, u_prev, _)) in ep.trace.iter().enumerate() {
            if k % 4 == 0 {
                states.push((*t, *x, *u_prev, start.obstacle));
            }
        }
    }
    // The unavoidable start and its continuation through the disk (controls held).
    let obs = cs.obstacle(0.0, 0.0, 8.0);
    for k in 0..6 {
        let t = 0.1 * k as f64;
        let x = [-9.9 + 1.7 * k as f64, 0.3 * k as f64, 0.02, 25.0];
        states.push((t, x, [0.0, 0.0], obs));
    }
    let (mut d_rti, mut d_tight) = (0.0_f64, 0.0_f64);
    let (mut active, mut slack) = (0, 0);
    for (t, x, u_prev, o) in &states {
        let disk = cs.disk(*o);
        let mut plans = Vec::new();
        for solver in [NmpcQpSolver::Condensed, NmpcQpSolver::Clarabel] {
            let mut n = Nmpc::new(with_solver(rti.clone(), solver), cs.clone()).unwrap();
            let s = n.solve(*x, *u_prev, &[*o], *t).unwrap();
            assert!(
                !s.status.is_fallback(),
                "{solver:?} at {x:?}: {:?}",
                s.status
            );
            assert_eq!(n.condensed_fallbacks(), 0);
            plans.push(n.plan().unwrap().clone());
        }
        let d = max_diff(&plans[0].u, &plans[1].u).max(max_diff(&plans[0].x, &plans[1].x));
        assert!(d < 5e-3, "RTI plans differ by {d:.2e} at t {t}, x {x:?}");
        d_rti = d_rti.max(d);
        let mut steps = Vec::new();
        for solver in [NmpcQpSolver::Condensed, NmpcQpSolver::Clarabel] {
            let mut n = Nmpc::new(with_solver(tight_config.clone(), solver), cs.clone()).unwrap();
            let s = n.solve(*x, *u_prev, &[*o], *t).unwrap();
            assert!(!s.status.is_fallback());
            assert_eq!(n.condensed_fallbacks(), 0);
            let plan = n.plan().unwrap().clone();
            steps.push((s, plan));
        }
        let (c, r) = (&steps[0], &steps[1]);
        let du = (c.0.u[0] - r.0.u[0]).abs().max((c.0.u[1] - r.0.u[1]).abs());
        assert!(
            du < 1e-6,
            "first controls {:?} vs {:?} at t {t}, x {x:?}",
            c.0.u,
            r.0.u
        );
        d_tight = d_tight.max(du);
        // The safety constraint active at some node of the converged plan, or the slack needed.
        let lowest =
            c.1.x
                .iter()
                .enumerate()
                .map(|(j, xj)| disk.b(xj, &(t + (j + 1) as f64 * cs.dt)))
                .fold(f64::INFINITY, f64::min);
        if c.0.max_slack > 0.0 {
            slack += 1;
        } else if lowest < NmpcConfig::default().margin + 1e-6 {
            active += 1;
        }
    }
    println!(
        "condensed vs Clarabel on {} states ({active} with the safety constraint active, {slack} \
         with a positive slack): one RTI QP step max difference {d_rti:.2e}, converged first \
         controls max difference {d_tight:.2e}",
        states.len()
    );
    assert!(active >= 10 && slack >= 3, "active {active}, slack {slack}");
}

/// Test 7: the closed loop with Clarabel (the independent check) is as safe as the default
/// condensed path, and both experts apply nearly the same controls.
#[wasm_bindgen_test(unsupported = test)]
fn closed_loop_with_clarabel_matches_condensed() {
    let cs = CaseStudy::default();
    let mut worst = 0.0_f64;
    for start in starts(7).iter().take(5) {
        let mut eps = Vec::new();
        for solver in [NmpcQpSolver::Condensed, NmpcQpSolver::Clarabel] {
            let mut nmpc =
                Nmpc::new(with_solver(NmpcConfig::default(), solver), cs.clone()).unwrap();
            let ep = episode(&mut nmpc, start, cs.periods);
            assert!(ep.min_b >= 1.44, "{solver:?}: min b {}", ep.min_b);
            assert_eq!(ep.fallbacks, 0);
            assert_eq!(nmpc.condensed_fallbacks(), 0);
            assert!(ep.final_gap > 5.0);
            eps.push(ep);
        }
        for (a, b) in eps[0].trace.iter().zip(&eps[1].trace) {
            worst = worst.max(max_diff(&[a.3.u], &[b.3.u]));
        }
    }
    println!("closed loop, condensed vs Clarabel applied controls: max difference {worst:.2e}");
    assert!(worst < 1e-3);
}
