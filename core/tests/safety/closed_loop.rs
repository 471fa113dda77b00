//! The safety guarantee in closed loop: the bicycle with the dCBF filter under adversarial and
//! random references keeps `b ≥ −1e-3 m²` at every 0.01 s sample and its control bounds, over
//! 1,000 seeded starts that meet the preconditions; the same loop without the filter collides.
//! Also: discretisation is part of the guarantee (one RK4 step per period is not enough).

use crate::common::{random_params, random_point};
use dcbf_core::closed_loop::{run_episode, EpisodeSummary};
use dcbf_core::integrator::Dopri5Options;
use dcbf_core::prelude::*;
use dcbf_core::reference::AdversarialReference;
use dcbf_core::rng::SimRng;
use dcbf_core::sampler::{Start, StartSampler};
use dcbf_core::scenario::Scenario;
use dcbf_core::simulator::ReferenceSpec;
use wasm_bindgen_test::wasm_bindgen_test;

const TOLERANCE: f64 = -1e-3;

fn episode(
    cs: &CaseStudy,
    start: &Start,
    reference: &str,
    seed: u64,
    method: Method,
    filtered: bool,
) -> EpisodeSummary {
    let disk = cs.disk(start.obstacle);
    let mut filter = DcbfFilter::new(
        BicycleDisk::new(cs.bicycle(), vec![disk]),
        cs.bounds(),
        cs.params(),
    );
    // Built as the simulator builds it: the random reference draws from the episode's seed.
    let mut reference = ReferenceSpec::named(reference)
        .unwrap()
        .build(cs, &Scenario::new(start.clone(), seed))
        .unwrap();
    let z0 = start.z();
    let grid = cs.grid();
    let mut integrator = Integrator::new(method).unwrap();
    run_episode(
        &cs.bicycle(),
        filtered.then_some(&mut filter),
        &mut reference,
        &[disk],
        &cs.bounds(),
        &z0,
        grid,
        &mut integrator,
    )
    .unwrap()
}

fn starts(count: usize, seed: u64) -> (CaseStudy, Vec<Start>) {
    let cs = CaseStudy::default();
    let starts = StartSampler::default().sample_many(&cs, seed, count);
    assert_eq!(starts.len(), count);
    (cs, starts)
}

struct Audit {
    min_b: f64,
    max_violation: f64,
    relaxed: usize,
}

fn audit(reference: &str, method: Method, count: usize, seed: u64) -> Audit {
    let (cs, starts) = starts(count, seed);
    let mut a = Audit {
        min_b: f64::INFINITY,
        max_violation: 0.0,
        relaxed: 0,
    };
    for (i, s) in starts.iter().enumerate() {
        let e = episode(&cs, s, reference, seed + i as u64, method, true);
        assert_eq!(e.samples, cs.periods * 10 + 1);
        a.min_b = a.min_b.min(e.min_b);
        a.max_violation = a.max_violation.max(e.max_bound_violation);
        a.relaxed += e.relaxed_evals;
    }
    a
}

#[wasm_bindgen_test(unsupported = test)]
fn filtered_rate_satisfies_every_row_where_feasible() {
    let mut rng = SimRng::new(21);
    let cs = CaseStudy::default();
    let (mut feasible, mut relaxed) = (0, 0);
    for _ in 0..5000 {
        let (x, u, obstacle, t) = random_point(&mut rng);
        let mut filter = DcbfFilter::new(
            BicycleDisk::new(cs.bicycle(), vec![cs.disk(obstacle)]),
            cs.bounds(),
            random_params(&mut rng),
        );
        let y = [rng.uniform(-5.0, 5.0), rng.uniform(-30.0, 30.0)];
        filter.filter(&x, &u, t, &y).unwrap();
        let s = &filter.solution;
        let udot = &s.yhat;
        // The control-bound rows always hold.
        for i in 0..2 {
            let (lo, hi) = (cs.bounds().lower[i], cs.bounds().upper[i]);
            assert!(udot[i] <= cs.bound_gain * (hi - u[i]) + 1e-9);
            assert!(-udot[i] <= cs.bound_gain * (u[i] - lo) + 1e-9);
        }
        let row = &filter.last_rows[0];
        let scale = 1.0 + row.a.iter().map(|a| a.abs()).sum::<f64>() + row.c.abs();
        match s.status {
            QpStatus::Solved => {
                feasible += 1;
                assert!(
                    row.psi_next(udot) >= -1e-9 * scale,
                    "psi3 = {}",
                    row.psi_next(udot)
                );
            }
            QpStatus::Relaxed { slack } => {
                relaxed += 1;
                assert!(slack > 0.0);
                assert!(row.psi_next(udot) >= -slack * (1.0 + 1e-5) - 1e-8 * scale);
            }
        }
    }
    eprintln!("random states: {feasible} feasible, {relaxed} relaxed");
    assert!(feasible > 3000);
}

/// 1,000 seeded starts under `reference` with dopri5's defaults: every sample at or above the
/// tolerance and every control inside its bounds.
fn assert_1000_dopri5_episodes_safe(reference: &str, seed: u64) {
    let a = audit(
        reference,
        Method::Dopri5(Dopri5Options::default()),
        1000,
        seed,
    );
    eprintln!(
        "{reference}, dopri5: min b = {:.3e}, relaxed evaluations = {}",
        a.min_b, a.relaxed
    );
    assert!(a.min_b >= TOLERANCE, "min b = {}", a.min_b);
    assert!(
        a.max_violation <= 1e-9,
        "bound violated by {}",
        a.max_violation
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn dcbf_keeps_1000_adversarial_episodes_safe_with_dopri5() {
    assert_1000_dopri5_episodes_safe("adversarial", 100);
}

#[wasm_bindgen_test(unsupported = test)]
fn dcbf_keeps_1000_random_episodes_safe_with_dopri5() {
    assert_1000_dopri5_episodes_safe("random", 200);
}

#[wasm_bindgen_test(unsupported = test)]
fn without_the_filter_the_same_loop_collides() {
    let (cs, starts) = starts(200, 100);
    let mut entered_disk = 0;
    let mut hit = 0;
    for (i, s) in starts.iter().enumerate() {
        let e = episode(
            &cs,
            s,
            "adversarial",
            i as u64,
            Method::Dopri5(Dopri5Options::default()),
            false,
        );
        entered_disk += usize::from(e.min_b < TOLERANCE);
        // The true rectangles: the ego's centre within 1 m (its half-width) of the obstacle's.
        hit += usize::from(min_distance_to_rectangle(&cs, s) <= 1.0);
    }
    eprintln!("no filter: {entered_disk}/200 entered the disk, {hit}/200 hit the rectangle");
    assert_eq!(entered_disk, 200);
    assert!(hit >= 150, "only {hit} collisions");
}

/// Replays the unfiltered adversarial episode and returns the smallest distance of the ego's
/// centre to the obstacle's rectangle.
fn min_distance_to_rectangle(cs: &CaseStudy, s: &Start) -> f64 {
    struct Rect<'a>(&'a Start);
    impl Barrier for Rect<'_> {
        fn b<S: Real>(&self, x: &[S], t: &S) -> S {
            // signed distance of the centre to the rectangle (positive outside), as numbers
            let o = self.0.obstacle;
            let (cx, cy) = o.centre_at(t.value());
            let dx = (x[0].value() - cx).abs() - o.length / 2.0;
            let dy = (x[1].value() - cy).abs() - o.width / 2.0;
            let outside = dx.max(0.0).hypot(dy.max(0.0));
            S::cst(if dx > 0.0 || dy > 0.0 {
                outside
            } else {
                dx.max(dy)
            })
        }
    }
    let mut reference = AdversarialReference::new(s.obstacle, [cs.delta_max, cs.accel_max]);
    let z0 = s.z();
    let grid = cs.grid();
    let mut integrator = Integrator::new(Method::Dopri5(Dopri5Options::default())).unwrap();
    run_episode::<_, BicycleDisk, _, _>(
        &cs.bicycle(),
        None,
        &mut reference,
        &[Rect(s)],
        &cs.bounds(),
        &z0,
        grid,
        &mut integrator,
    )
    .unwrap()
    .min_b
}

/// The paper's fixed-step setting (one RK4 step per 0.1 s period) dips well below zero under an
/// adversarial reference; ten sub-steps (0.01 s) keep `b ≥ −1e-3`. This is the fixed-step mode's
/// cost of safety: 40 right-hand-side evaluations per period instead of 4.
#[wasm_bindgen_test(unsupported = test)]
fn fixed_step_needs_substeps_to_stay_safe() {
    let one = audit("adversarial", Method::Rk4 { substeps: 1 }, 200, 300);
    let ten = audit("adversarial", Method::Rk4 { substeps: 10 }, 200, 300);
    let abm = audit("adversarial", Method::SAFE_FIXED, 200, 300);
    eprintln!(
        "adversarial min b: rk4 x1 {:.3e}, rk4 x10 {:.3e}, SAFE_FIXED {:.3e}",
        one.min_b, ten.min_b, abm.min_b
    );
    assert!(
        one.min_b < -0.1,
        "one RK4 step per period was expected to dip: {}",
        one.min_b
    );
    assert!(ten.min_b >= TOLERANCE, "rk4 x10: {}", ten.min_b);
    assert!(abm.min_b >= TOLERANCE, "SAFE_FIXED: {}", abm.min_b);
    assert!(ten.max_violation <= 1e-9 && abm.max_violation <= 1e-9);
}
