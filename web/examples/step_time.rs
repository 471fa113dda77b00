//! The native side of the browser test's step-time comparison: the time of one 0.1 s control
//! period (LiDAR cast with 40 % noise, then the integration) of the shipped models over the first
//! 10 s of the seed-1 round, by the same `time_control_periods_in` that the page's
//! `dcbfDemo.benchmark()` calls, with the same warm-up round and repeats, for the dCBF in both
//! barrier modes (the neural ODE has no rows: its figure is the footprint round's). Prints JSON
//! keyed `controller[_barrier]_solver` — on the fastest kernel of the network, and again under
//! `…_portable` on the portable one, whose lanes are as wide as wasm's — and under
//! `round_<barrier>` the smallest `b` and `b_q` of each car over the first 10 s of the page's
//! seed-1 round at 40 % noise (the browser test's run, to compare: the episodes are
//! bit-identical natively and in wasm).
//!
//! `cargo run --release -p dcbf-web --example step_time` (the criterion benchmark
//! `cargo bench -p dcbf-web` measures the same thing with statistics).

use dcbf_core::policy::Kernel;
use dcbf_web::{time_control_periods_in, Models, Simulation};

const PERIODS: f64 = 100.0;
const REPEATS: usize = 5;
/// `(key, barrier, controller, solver)`: the page's settings the browser test times too.
const CASES: [(&str, &str, &str, &str); 6] = [
    ("dcbf_footprint_dopri5", "footprint", "dcbf", "dopri5"),
    ("dcbf_disk_dopri5", "disk", "dcbf", "dopri5"),
    ("dcbf_footprint_fixed", "footprint", "dcbf", "fixed"),
    ("dcbf_disk_fixed", "disk", "dcbf", "fixed"),
    ("node_dopri5", "footprint", "node", "dopri5"),
    ("node_fixed", "footprint", "node", "fixed"),
];

fn main() {
    let models = Models::new(
        include_bytes!("../../www/models/node/model.json"),
        include_bytes!("../../www/models/node/model.safetensors"),
        include_bytes!("../../www/models/dcbf/model.json"),
        include_bytes!("../../www/models/dcbf/model.safetensors"),
    )
    .unwrap_or_else(|_| panic!("the shipped models load"));
    let mut rows = Vec::new();
    // Each case on the fastest kernel, then (`<key>_portable`) on the portable one, whose lanes
    // are as wide as wasm's: the browser test reports its ratio against both.
    let mut portable = models.clone();
    portable
        .set_kernel(Kernel::Portable)
        .unwrap_or_else(|_| panic!("every CPU runs the portable kernel"));
    let mut kernels = vec![(&models, "")];
    if Kernel::best() != Kernel::Portable {
        kernels.push((&portable, "_portable"));
    }
    for (models, suffix) in kernels {
        for (key, barrier, controller, solver) in CASES {
            let run = || {
                time_control_periods_in(models, barrier, controller, solver, 0.4, 1.0, PERIODS)
                    .unwrap_or_else(|_| panic!("the round runs"))
            };
            run();
            let mut times: Vec<f64> = (0..REPEATS).flat_map(|_| run()).collect();
            times.sort_by(f64::total_cmp);
            let mean = times.iter().sum::<f64>() / times.len() as f64;
            let median = times[times.len() / 2];
            rows.push(format!(
                "  \"{key}{suffix}\": {{\"meanMs\": {mean:.6}, \"medianMs\": {median:.6}, \"n\": {}}}",
                times.len()
            ));
        }
    }
    for barrier in ["footprint", "disk"] {
        let mut sim = Simulation::new(&models, 1.0).unwrap_or_else(|_| panic!("the round starts"));
        let ok = sim.set_barrier(barrier).is_ok() && sim.set_noise(0.4).is_ok();
        assert!(ok && sim.set_speed(5.0).is_ok());
        while sim.time() < 10.0 - 1e-9 {
            assert!(sim.step(0.25).is_ok());
        }
        let list = |v: Vec<f64>| {
            let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
            format!("[{}]", items.join(", "))
        };
        rows.push(format!(
            "  \"round_{barrier}\": {{\"minB\": {}, \"minBItems\": {}, \"contacts\": {}}}",
            list(sim.scene().read_cars().iter().map(|c| c.min_b).collect()),
            list(
                sim.scene()
                    .read_cars()
                    .iter()
                    .map(|c| c.min_b_items)
                    .collect()
            ),
            list(
                sim.scene()
                    .read_cars()
                    .iter()
                    .map(|c| c.contacts.samples as f64)
                    .collect()
            ),
        ));
    }
    println!("{{\n{}\n}}", rows.join(",\n"));
}
