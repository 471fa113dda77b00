//! The native figure next to the page's in-browser step time: the mean time of one 0.1 s control
//! period (LiDAR cast with 40 % noise, then the integration; for the dCBF in the page's default
//! barrier mode, the footprint with the feasibility layer) over the whole first 10 s of the
//! seed-1 round with the shipped models, timed by the same `time_control_periods` the page's
//! `dcbfDemo.benchmark()` calls (natively with a monotonic clock, in the browser with
//! `performance.now()`). `cargo bench -p dcbf-web`.

use criterion::{criterion_group, criterion_main, Criterion};
use dcbf_web::{time_control_periods, Models};
use std::time::Duration;

/// Periods of the round that one measurement averages over (10 s).
const PERIODS: u64 = 100;

fn control_period(c: &mut Criterion) {
    let models = Models::new(
        include_bytes!("../../www/models/node/model.json"),
        include_bytes!("../../www/models/node/model.safetensors"),
        include_bytes!("../../www/models/dcbf/model.json"),
        include_bytes!("../../www/models/dcbf/model.safetensors"),
    )
    .unwrap_or_else(|_| panic!("the shipped models load"));
    let mut group = c.benchmark_group("page_control_period_0.1s");
    for (controller, solver) in [
        ("dcbf", "dopri5"),
        ("dcbf", "fixed"),
        ("node", "dopri5"),
        ("node", "fixed"),
    ] {
        group.bench_function(format!("{controller}_{solver}"), |b| {
            // Whole rounds, so that every measurement is the mean over the same 100 periods.
            b.iter_custom(|iters| {
                let rounds = iters.div_ceil(PERIODS);
                let mut ms = 0.0;
                for _ in 0..rounds {
                    let times =
                        time_control_periods(&models, controller, solver, 0.4, 1.0, PERIODS as f64)
                            .unwrap_or_else(|_| panic!("the round runs"));
                    ms += times.iter().sum::<f64>();
                }
                Duration::from_secs_f64(ms / 1e3 * iters as f64 / (rounds * PERIODS) as f64)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, control_period);
criterion_main!(benches);
