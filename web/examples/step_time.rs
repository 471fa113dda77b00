//! The native side of the browser test's step-time comparison: the time of one 0.1 s control
//! period (LiDAR cast with 40 % noise, then the integration) of the shipped models over the first
//! 10 s of the seed-1 round, by the same `time_control_periods` that the page's
//! `dcbfDemo.benchmark()` calls, with the same warm-up round and repeats. Prints JSON.
//!
//! `cargo run --release -p dcbf-web --example step_time` (the criterion benchmark
//! `cargo bench -p dcbf-web` measures the same thing with statistics).

use dcbf_web::{time_control_periods, Models};

const PERIODS: f64 = 100.0;
const REPEATS: usize = 5;

fn main() {
    let models = Models::new(
        include_bytes!("../../www/models/node/model.json"),
        include_bytes!("../../www/models/node/model.safetensors"),
        include_bytes!("../../www/models/dcbf/model.json"),
        include_bytes!("../../www/models/dcbf/model.safetensors"),
    )
    .unwrap_or_else(|_| panic!("the shipped models load"));
    let mut rows = Vec::new();
    for (controller, solver) in [
        ("dcbf", "dopri5"),
        ("dcbf", "fixed"),
        ("node", "dopri5"),
        ("node", "fixed"),
    ] {
        let run = || {
            time_control_periods(&models, controller, solver, 0.4, 1.0, PERIODS)
                .unwrap_or_else(|_| panic!("the round runs"))
        };
        run();
        let mut times: Vec<f64> = (0..REPEATS).flat_map(|_| run()).collect();
        times.sort_by(f64::total_cmp);
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        let median = times[times.len() / 2];
        rows.push(format!(
            "  \"{controller}_{solver}\": {{\"meanMs\": {mean:.6}, \"medianMs\": {median:.6}, \"n\": {}}}",
            times.len()
        ));
    }
    println!("{{\n{}\n}}", rows.join(",\n"));
}
