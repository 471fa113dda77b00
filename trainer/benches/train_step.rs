//! One training step — a batch of 20 sequences of 10 periods: forward through the ODE solver
//! (and the QP), backward, RMSprop — on expert data, as the PyTorch + qpth + torchdiffeq peer
//! measures it. `cargo bench -p dcbf-trainer --bench train_step`.

use candle_core::DType;
use criterion::{criterion_group, criterion_main, Criterion};
use dcbf_core::config::CaseStudy;
use dcbf_core::integrator::Dopri5Options;
use dcbf_core::policy::Kind;
use dcbf_trainer::dataset::EpisodeData;
use dcbf_trainer::model::ode::Solver;
use dcbf_trainer::model::synthesized::{ThetaMode, TrainModel};
use dcbf_trainer::train::{epoch_plan, epoch_rng, fit_config, loss_scale, Trainer};
use std::time::Duration;

fn trainer(episodes: &[&EpisodeData], kind: Kind, solver: Solver) -> Trainer {
    let case = CaseStudy::default();
    let config = fit_config(kind, episodes, 100, case.dt);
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
    // `trainer train`'s default split of each batch.
    Trainer::new(model, 1e-3, 2, 10, 100, 30.0).unwrap()
}

fn bench(c: &mut Criterion) {
    // As `trainer train` does: candle's kernels serial, the batch split over the cores.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let data = dcbf_trainer::expert_episodes(4, 100, 0).unwrap();
    let episodes: Vec<&EpisodeData> = data.iter().collect();
    let lengths: Vec<usize> = episodes.iter().map(|e| e.steps()).collect();
    let plan = epoch_plan(&lengths, 10, 0.6, &mut epoch_rng(0, 1));
    let picks = &plan[..20];
    let mut group = c.benchmark_group("train_step_batch20x10");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    for (name, kind, solver) in [
        ("node_rk4", Kind::Node, Solver::Rk4 { substeps: 1 }),
        ("dcbf_rk4", Kind::Dcbf, Solver::Rk4 { substeps: 1 }),
        (
            "dcbf_dopri5",
            Kind::Dcbf,
            Solver::Dopri5(Dopri5Options::default()),
        ),
    ] {
        let mut t = trainer(&episodes, kind, solver);
        let mut rng = epoch_rng(0, 2);
        group.bench_function(name, |b| {
            b.iter(|| {
                let r = t.step(&episodes, picks, &mut rng).unwrap();
                assert!(r.updated);
                r.loss
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
