//! One training step — a batch of 20 (and 200) sequences of 10 periods: forward through the ODE
//! solver (and the QP), backward, RMSprop — on expert data, as the PyTorch + qpth + torchdiffeq
//! and JAX peers measure it. `cargo bench -p dcbf-trainer --bench train_step`.
//!
//! Each case runs with the batch split over one thread (`_t1`, against a peer held to one core)
//! and over two (`_t2`, `trainer train`'s default on this machine's two cores); candle's own
//! kernels stay serial, as in `trainer train`.

use candle_core::DType;
use criterion::{criterion_group, criterion_main, Criterion};
use dcbf_core::config::CaseStudy;
use dcbf_core::integrator::Dopri5Options;
use dcbf_core::policy::{Kind, Observation};
use dcbf_trainer::dataset::EpisodeData;
use dcbf_trainer::model::ode::Solver;
use dcbf_trainer::model::synthesized::{ThetaMode, TrainModel};
use dcbf_trainer::train::{epoch_plan, epoch_rng, fit_config, loss_scale, Trainer};
use std::time::Duration;

fn trainer(episodes: &[&EpisodeData], kind: Kind, solver: Solver, threads: usize) -> Trainer {
    let case = CaseStudy::default();
    let config = fit_config(kind, Observation::Paper, episodes, 100, case.dt);
    let model = TrainModel::new(
        &case,
        config,
        ThetaMode::Head,
        case.theta_p,
        solver,
        loss_scale(episodes),
        DType::F64,
        0,
    )
    .unwrap();
    Trainer::new(model, 1e-3, threads, 10, 100, 30.0).unwrap()
}

fn bench(c: &mut Criterion) {
    // As `trainer train` does: candle's kernels serial, the batch split over the cores.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    // Expert episodes of 100 periods: enough windows of 10 for the batch of 200.
    let data = dcbf_trainer::expert_episodes(24, 100, 0).unwrap();
    let episodes: Vec<&EpisodeData> = data.iter().collect();
    let lengths: Vec<usize> = episodes.iter().map(|e| e.steps()).collect();
    let plan = epoch_plan(&lengths, 10, 0.6, &mut epoch_rng(0, 1));
    // dopri5 at `trainer train`'s tolerances (rtol 1e-4, atol 1e-6) and at the JAX peer's
    // (diffrax's PIDController, rtol 1e-3, atol 1e-4).
    let peer_tol = Dopri5Options {
        rtol: 1e-3,
        atol: 1e-4,
        ..Dopri5Options::default()
    };
    let rk4 = Solver::Rk4 { substeps: 1 };
    let cases = [
        ("node_rk4", Kind::Node, rk4, true),
        ("dcbf_rk4", Kind::Dcbf, rk4, true),
        (
            "dcbf_dopri5",
            Kind::Dcbf,
            Solver::Dopri5(Dopri5Options::default()),
            false,
        ),
        (
            "dcbf_dopri5_tol1e-3",
            Kind::Dcbf,
            Solver::Dopri5(peer_tol),
            true,
        ),
    ];
    for (batch, seconds) in [(20, 8), (200, 20)] {
        assert!(
            plan.len() >= batch,
            "{} windows for a batch of {batch}",
            plan.len()
        );
        let picks = &plan[..batch];
        let mut group = c.benchmark_group(format!("train_step_batch{batch}x10"));
        group
            .sample_size(10)
            .measurement_time(Duration::from_secs(seconds));
        // The batch of 200 runs the cases the JAX peer runs at 200.
        for (name, kind, solver, at_200) in cases {
            if batch == 200 && !at_200 {
                continue;
            }
            for threads in [1, 2] {
                let mut t = trainer(&episodes, kind, solver, threads);
                let mut rng = epoch_rng(0, 2);
                group.bench_function(format!("{name}_t{threads}"), |b| {
                    b.iter(|| {
                        let r = t.step(&episodes, picks, &mut rng).unwrap();
                        assert!(r.updated);
                        r.loss
                    })
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
