//! Per-step solve time of the NMPC expert in closed loop: 20 seeded default-sampler starts,
//! 100 periods each, for N = 20 and N = 30, with the default tolerances (step 1e-4, QP 1e-5),
//! tight ones (1e-6, 1e-8) and in RTI mode (native only: uses `std::time::Instant`).
//!
//! `cargo run --release -p dcbf-core --example nmpc_timing`

use dcbf_core::config::CaseStudy;
use dcbf_core::integrator::{Integrator, Method, OdeRhs};
use dcbf_core::nmpc::{Nmpc, NmpcConfig, NmpcStatus};
use dcbf_core::sampler::StartSampler;
use dcbf_core::system::{Bicycle, ControlSystem};
use std::time::Instant;

/// The plant `z = (x, u)` with the control held (`u̇ = 0`).
struct Plant(Bicycle);

impl OdeRhs for Plant {
    fn dim(&self) -> usize {
        6
    }
    fn rhs(&mut self, _t: f64, y: &[f64], dydt: &mut [f64]) {
        self.0.h(&y[..4], &y[4..], &mut dydt[..4]);
        dydt[4] = 0.0;
        dydt[5] = 0.0;
    }
}

/// The `q`-quantile of sorted values.
fn quantile<T: Copy>(sorted: &[T], q: f64) -> T {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn run(label: &str, config: NmpcConfig) {
    let horizon = config.horizon;
    let cs = CaseStudy::default();
    let starts = StartSampler::default().sample_many(&cs, 7, 20);
    let mut integ = Integrator::new(Method::Rk4 { substeps: 10 }).expect("valid method");
    let mut plant = Plant(cs.bicycle());
    let mut times = Vec::new();
    let mut sqp = Vec::new();
    let mut qp = Vec::new();
    let mut fallbacks = 0;
    for start in &starts {
        let mut nmpc = Nmpc::new(config.clone(), cs.clone()).expect("valid config");
        let (mut x, mut u_prev) = (start.x, start.u);
        for k in 0..cs.periods {
            let t = k as f64 * cs.dt;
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
            let mut z = [x[0], x[1], x[2], x[3], step.u[0], step.u[1]];
            integ
                .integrate(&mut plant, t, t + cs.dt, &mut z, None, &mut |_, _| {})
                .expect("plant integrates");
            x = [z[0], z[1], z[2], z[3]];
            u_prev = step.u;
        }
    }
    times.sort_by(f64::total_cmp);
    sqp.sort_unstable();
    qp.sort_unstable();
    println!(
        "N = {horizon}, {label}: {} steps, solve time median {:.3} ms, p90 {:.3} ms, max {:.3} ms; \
         SQP iterations median {} p90 {} max {}; Clarabel iterations per step median {} max {}; {fallbacks} fallbacks",
        times.len(),
        quantile(&times, 0.5),
        quantile(&times, 0.9),
        times[times.len() - 1],
        quantile(&sqp, 0.5),
        quantile(&sqp, 0.9),
        sqp[sqp.len() - 1],
        quantile(&qp, 0.5),
        qp[qp.len() - 1],
    );
}

fn main() {
    for horizon in [20, 30] {
        let default = NmpcConfig {
            horizon,
            ..NmpcConfig::default()
        };
        run("SQP, default tolerances", default.clone());
        run(
            "SQP, tight (step 1e-6, QP 1e-8)",
            NmpcConfig {
                step_tolerance: 1e-6,
                qp_tolerance: 1e-8,
                ..default.clone()
            },
        );
        run(
            "RTI",
            NmpcConfig {
                rti: true,
                ..default
            },
        );
    }
}
