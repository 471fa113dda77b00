//! Benchmarks of the safety maths (release): the QP for 2 variables and 5 rows, one dCBF row with
//! its gradients, one 0.1 s control period of the filtered bicycle with a fixed reference, one
//! period of a random-weight network (the second period of an episode: it searches the backup
//! library), the mean period over whole episodes of the shipped dCBF model, and the NMPC
//! expert's mean step along closed-loop episodes with each QP solver.
//!
//! `cargo bench -p dcbf-core --bench core`

use criterion::{criterion_group, criterion_main, Criterion};
use dcbf_core::closed_loop::Synthesized;
use dcbf_core::integrator::Dopri5Options;
use dcbf_core::prelude::*;
use dcbf_core::qp::{backward, OwnedQp, QpGrad};
use dcbf_core::reference::Reference;
use std::hint::black_box;

/// A case-study state closing on the obstacle, where the dCBF row is active for a reference that
/// asks for full acceleration straight ahead.
struct Fixture {
    cs: CaseStudy,
    rows: BicycleDisk,
    x: [f64; 4],
    u: [f64; 2],
    y: [f64; 2],
}

fn fixture() -> Fixture {
    let cs = CaseStudy::default();
    let rows = BicycleDisk::new(cs.bicycle(), vec![cs.disk(cs.obstacle(0.0, 0.0, 10.0))]);
    Fixture {
        cs,
        rows,
        x: [-22.0, 1.5, 0.02, 22.0],
        u: [0.0, 1.0],
        y: [0.0, 3.0],
    }
}

/// Holds `y` fixed.
struct Fixed([f64; 2]);

impl Reference for Fixed {
    fn y(&mut self, _t: f64, _x: &[f64], _u: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&self.0);
    }
}

fn qp(c: &mut Criterion) {
    let f = fixture();
    let mut filter = DcbfFilter::new(f.rows.clone(), f.cs.bounds(), f.cs.params());
    filter.filter(&f.x, &f.u, 0.0, &f.y).unwrap();
    let row = &filter.last_rows[0];
    // The filter's QP: its dCBF row, then `lo ≤ u + ... ≤ hi` as the four bound rows.
    let mut qp = OwnedQp::new(vec![1.0, 1.0], f.y.to_vec());
    let neg_a: Vec<f64> = row.a.iter().map(|a| -a).collect();
    qp.push_row(&neg_a, row.c, RowKind::Safety);
    for i in 0..2 {
        let (lo, hi) = (f.cs.bounds().lower[i], f.cs.bounds().upper[i]);
        let e = |s: f64| -> [f64; 2] { std::array::from_fn(|j| if j == i { s } else { 0.0 }) };
        qp.push_row(&e(1.0), hi - f.u[i], RowKind::Hard);
        qp.push_row(&e(-1.0), f.u[i] - lo, RowKind::Hard);
    }
    let p = qp.view();
    let mut dense = DenseQp::new();
    let mut sol = QpSolution::default();
    dense.solve(&p, &mut sol).unwrap();
    assert!(sol.active[0], "the fixture's dCBF row should be active");
    let mut group = c.benchmark_group("qp_2x5");
    group.bench_function("dense_forward", |b| {
        b.iter(|| dense.solve(black_box(&p), &mut sol).unwrap())
    });
    let mut grad = QpGrad::new();
    group.bench_function("backward", |b| {
        b.iter(|| backward(black_box(&p), &sol, &[1.0, -0.5], &mut grad).unwrap())
    });
    let mut clarabel = ClarabelQp::new();
    let mut csol = QpSolution::default();
    group.bench_function("clarabel_forward", |b| {
        b.iter(|| clarabel.solve(black_box(&p), &mut csol).unwrap())
    });
    group.finish();
}

fn dcbf_row(c: &mut Criterion) {
    let f = fixture();
    let params = f.cs.params();
    let generic = GenericHocbf::new(f.cs.bicycle(), f.rows.disks.clone());
    let (mut row, mut grad) = (DcbfRow::default(), DcbfRowGrad::default());
    let mut group = c.benchmark_group("dcbf_row");
    group.bench_function("bicycle_value", |b| {
        b.iter(|| {
            f.rows
                .row(0, &params, black_box(&f.x), &f.u, 0.3, &mut row)
                .unwrap()
        })
    });
    group.bench_function("bicycle_with_gradients", |b| {
        b.iter(|| {
            f.rows
                .row_with_grad(0, &params, black_box(&f.x), &f.u, 0.3, &mut row, &mut grad)
                .unwrap()
        })
    });
    group.bench_function("generic_value", |b| {
        b.iter(|| {
            generic
                .row(0, &params, black_box(&f.x), &f.u, 0.3, &mut row)
                .unwrap()
        })
    });
    group.bench_function("generic_with_gradients", |b| {
        b.iter(|| {
            generic
                .row_with_grad(0, &params, black_box(&f.x), &f.u, 0.3, &mut row, &mut grad)
                .unwrap()
        })
    });
    group.finish();
}

fn period(c: &mut Criterion) {
    let f = fixture();
    let bicycle = f.cs.bicycle();
    let z0: Vec<f64> = f.x.iter().chain(&f.u).copied().collect();
    let mut group = c.benchmark_group("control_period_0.1s");
    for (name, method) in [
        ("rk4_1_step", Method::Rk4 { substeps: 1 }),
        ("rk4_10_substeps", Method::Rk4 { substeps: 10 }),
        (
            "abm_10_substeps",
            Method::AdamsBashforthMoulton { substeps: 10 },
        ),
        ("dopri5", Method::Dopri5(Dopri5Options::default())),
    ] {
        let mut integrator = Integrator::new(method).unwrap();
        let mut filter = DcbfFilter::new(f.rows.clone(), f.cs.bounds(), f.cs.params());
        let mut reference = Fixed(f.y);
        let mut z = z0.clone();
        group.bench_function(name, |b| {
            b.iter(|| {
                z.copy_from_slice(&z0);
                let mut model = Synthesized::new(&bicycle, Some(&mut filter), &mut reference);
                integrator
                    .integrate(&mut model, 0.0, 0.1, &mut z, None, &mut |_, _| {})
                    .unwrap()
            })
        });
    }
    group.finish();
}

/// One control period of the synthesized model with the paper's network (104, 128, 256, 64, 16,
/// 2) and random weights: the LiDAR cast (40 % noise), the MLP at every right-hand-side
/// evaluation (the LiDAR block of its first layer cached for the period), and, for the dCBF, the
/// rows and the QP inside the integrator. The dCBF runs in three safety settings, measured in the
/// same run: the paper's QP (`paper`: the disk's row and the bound rows), with the feasibility
/// layer (`disk_feasible`) and with the footprint's rows and the feasibility layer
/// (`footprint_feasible`).
/// The dCBF model's cases of the period benches: `dcbf_<integrator>_<safety>` for RK4 one step,
/// dopri5 and `SAFE_FIXED`, each with the paper's QP, the disk with the feasibility layer and the
/// footprint with it.
fn dcbf_cases() -> Vec<(String, Method, dcbf_core::safety::Safety)> {
    use dcbf_core::hocbf::BarrierMode;
    use dcbf_core::safety::Safety;
    let safeties = [
        (
            "paper",
            Safety {
                feasibility: None,
                ..Safety::default()
            },
        ),
        ("disk_feasible", Safety::default()),
        (
            "footprint_feasible",
            Safety {
                barrier: BarrierMode::Footprint,
                ..Safety::default()
            },
        ),
    ];
    let mut cases = Vec::new();
    for (method_name, method) in [
        ("rk4_1_step", Method::Rk4 { substeps: 1 }),
        ("dopri5", Method::Dopri5(Dopri5Options::default())),
        ("safe_fixed", Method::SAFE_FIXED),
    ] {
        for (safety_name, safety) in &safeties {
            cases.push((
                format!("dcbf_{method_name}_{safety_name}"),
                method,
                safety.clone(),
            ));
        }
    }
    cases
}

/// The closed loop of the period benches: the case study, 40 % LiDAR noise.
fn bench_config(
    cs: &CaseStudy,
    controller: dcbf_core::simulator::Controller,
    method: Method,
    safety: dcbf_core::safety::Safety,
) -> dcbf_core::simulator::SimConfig {
    dcbf_core::simulator::SimConfig {
        case: cs.clone(),
        lidar: dcbf_core::lidar::LidarConfig {
            noise: 0.4,
            ..dcbf_core::lidar::LidarConfig::default()
        },
        method,
        controller,
        safety,
    }
}

/// One evaluation of the shipped dCBF network `(104, 128, 256, 64, 16, 2)` as a period's
/// right-hand side pays it: the LiDAR block cached by `set_prefix`, then `forward_with_prefix`
/// on the four state inputs, per kernel (bit-identical outputs; the speed is what differs).
fn policy_forward(c: &mut Criterion) {
    use dcbf_core::policy::{Kernel, Policy};
    let mut policy = Policy::from_bytes(
        include_bytes!("../../www/models/dcbf/model.json"),
        include_bytes!("../../www/models/dcbf/model.safetensors"),
    )
    .unwrap();
    let lidar: Vec<f32> = (0..100)
        .map(|i| 10.0 + 20.0 * ((i as f32) * 0.37).sin().abs())
        .collect();
    let mut group = c.benchmark_group("policy_forward");
    for kernel in [Kernel::Portable, Kernel::Avx2] {
        if policy.set_kernel(kernel).is_err() {
            continue;
        }
        policy.set_prefix(&lidar).unwrap();
        let mut rest = [0.01f32, -0.2, 0.02, 18.0];
        group.bench_function(format!("with_prefix_{}", kernel.name()), |b| {
            b.iter(|| {
                rest[3] += 1e-6;
                policy.forward_with_prefix(&rest).unwrap().y[0]
            })
        });
        group.bench_function(format!("set_prefix_{}", kernel.name()), |b| {
            b.iter(|| policy.set_prefix(&lidar).unwrap())
        });
    }
    group.finish();
}

fn model_period(c: &mut Criterion) {
    use criterion::BatchSize;
    use dcbf_core::policy::{Kind, ModelConfig, Policy};
    use dcbf_core::safety::Safety;
    use dcbf_core::sampler::StartSampler;
    use dcbf_core::scenario::Scenario;
    use dcbf_core::simulator::{Controller, ReferenceSpec, Simulation};

    let cs = CaseStudy::default();
    let start = StartSampler::default().sample_many(&cs, 17, 1).remove(0);
    let scenario = Scenario::new(start, 17);
    let paper = Safety {
        feasibility: None,
        ..Safety::default()
    };
    let mut cases: Vec<_> = dcbf_cases()
        .into_iter()
        .map(|(name, method, safety)| (name, Controller::Dcbf, method, safety))
        .collect();
    for (name, method) in [
        ("node_rk4_1_step", Method::Rk4 { substeps: 1 }),
        ("node_dopri5", Method::Dopri5(Dopri5Options::default())),
    ] {
        cases.push((name.into(), Controller::NeuralOde, method, paper.clone()));
    }
    let mut group = c.benchmark_group("model_period_0.1s");
    let policy = Policy::random(ModelConfig::default_shape(Kind::Dcbf), 0).unwrap();
    for (name, controller, method, safety) in cases {
        let cfg = bench_config(&cs, controller, method, safety);
        // After one period the next observation is pending, so `advance` includes the cast.
        let setup = || {
            let reference = ReferenceSpec::Policy(Box::new(policy.clone()));
            let mut sim = Simulation::new(cfg.clone(), &scenario, reference).unwrap();
            sim.step().unwrap();
            sim
        };
        group.bench_function(&name, |b| {
            b.iter_batched_ref(setup, |s| s.advance().unwrap(), BatchSize::SmallInput)
        });
    }
    group.finish();
}

/// The mean time of a control period (`Simulation::advance`: the LiDAR cast, the backup law's
/// choice, the integration with every row) over whole 10 s episodes of the shipped dCBF model
/// (`www/models/dcbf`, 40 % LiDAR noise) from four seeded starts: what a deployment pays per
/// period, law searches and quiet periods together. One iteration runs the four episodes; the
/// figure is per period.
fn model_episode(c: &mut Criterion) {
    use dcbf_core::hocbf::BarrierMode;
    use dcbf_core::policy::{Kernel, Policy};
    use dcbf_core::safety::Safety;
    use dcbf_core::sampler::StartSampler;
    use dcbf_core::scenario::Scenario;
    use dcbf_core::simulator::{Controller, ReferenceSpec, Simulation};
    use std::time::{Duration, Instant};

    let policy = Policy::from_bytes(
        include_bytes!("../../www/models/dcbf/model.json"),
        include_bytes!("../../www/models/dcbf/model.safetensors"),
    )
    .unwrap();
    let cs = CaseStudy::default();
    let footprint = Safety {
        barrier: BarrierMode::Footprint,
        ..Safety::default()
    };
    // Starts inside the footprint's start set (the strictest), so that every case runs them all.
    let scenarios: Vec<Scenario> = StartSampler {
        safety: footprint.clone(),
        ..StartSampler::default()
    }
    .sample_many(&cs, 17, 4)
    .into_iter()
    .map(|s| Scenario::new(s, 17))
    .collect();
    let mut group = c.benchmark_group("model_episode_mean_period");
    group.sample_size(20);
    // Every case with the fastest kernel; the paper's QP also with the portable one, to compare
    // the kernels in one run (the episodes are bit-identical).
    let mut cases: Vec<_> = dcbf_cases()
        .into_iter()
        .map(|(name, method, safety)| (name, method, safety, Kernel::best()))
        .collect();
    if Kernel::best() != Kernel::Portable {
        for (name, method, safety) in dcbf_cases() {
            if name.ends_with("_paper") && !name.contains("dopri5") {
                cases.push((format!("{name}_portable"), method, safety, Kernel::Portable));
            }
        }
    }
    for (name, method, safety, kernel) in cases {
        let cfg = bench_config(&cs, Controller::Dcbf, method, safety);
        let mut policy = policy.clone();
        policy.set_kernel(kernel).unwrap();
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let (mut spent, mut periods) = (Duration::ZERO, 0u32);
                for _ in 0..iters {
                    for scenario in &scenarios {
                        let reference = ReferenceSpec::Policy(Box::new(policy.clone()));
                        let mut sim = Simulation::new(cfg.clone(), scenario, reference).unwrap();
                        while !sim.done() {
                            let start = Instant::now();
                            sim.advance().unwrap();
                            spent += start.elapsed();
                            periods += 1;
                            sim.record().unwrap();
                        }
                    }
                }
                // Criterion divides by `iters`; report one period.
                spent * iters as u32 / periods
            })
        });
    }
    group.finish();
}

/// The NMPC expert (N = 20, default options) along two 100-period closed-loop episodes from
/// default-sampler starts (the plant is the prediction model `F`), per QP solver: the mean
/// solve time per step (`nmpc_timing` gives the distribution).
fn nmpc_step(c: &mut Criterion) {
    use dcbf_core::nmpc::{rk4_step, Nmpc, NmpcConfig, NmpcQpSolver};
    use dcbf_core::sampler::StartSampler;
    use std::time::{Duration, Instant};

    let cs = CaseStudy::default();
    let starts = StartSampler::default().sample_many(&cs, 7, 2);
    let bicycle = cs.bicycle();
    let mut group = c.benchmark_group("nmpc_step_mean");
    group.sample_size(10);
    for (name, qp_solver) in [
        ("condensed", NmpcQpSolver::Condensed),
        ("clarabel", NmpcQpSolver::Clarabel),
    ] {
        let config = NmpcConfig {
            qp_solver,
            ..NmpcConfig::default()
        };
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let (mut spent, mut steps) = (Duration::ZERO, 0u32);
                for _ in 0..iters {
                    for start in &starts {
                        let mut nmpc = Nmpc::new(config.clone(), cs.clone()).unwrap();
                        let (mut x, mut u) = (start.x, start.u);
                        for k in 0..cs.periods {
                            let t = k as f64 * cs.dt;
                            let t0 = Instant::now();
                            let step = nmpc.solve(x, u, &[start.obstacle], t).unwrap();
                            spent += t0.elapsed();
                            steps += 1;
                            u = black_box(step.u);
                            x = rk4_step(&bicycle, &x, &u, cs.dt);
                        }
                    }
                }
                // Criterion divides by `iters`; report one step.
                spent * iters as u32 / steps
            })
        });
    }
    group.finish();
}

criterion_group!(
    benches,
    qp,
    dcbf_row,
    period,
    policy_forward,
    model_period,
    model_episode,
    nmpc_step
);
criterion_main!(benches);
