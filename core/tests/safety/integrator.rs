//! Tests of the ODE integrators against known solutions, observed orders of
//! convergence, tolerance proportionality, dense output, non-smooth
//! right-hand sides and bad input.

use dcbf_core::integrator::{
    dopri5_fixed_steps, Dopri5Options, IntegrateError, Integrator, Method, OdeRhs, RhsFailed,
    Stats, Tableau,
};
use std::f64::consts::PI;
use wasm_bindgen_test::wasm_bindgen_test;

/// A right-hand side from a closure, counting its calls.
struct Sys<F> {
    dim: usize,
    f: F,
    calls: usize,
}

impl<F: FnMut(f64, &[f64], &mut [f64])> OdeRhs for Sys<F> {
    fn dim(&self) -> usize {
        self.dim
    }
    fn rhs(&mut self, t: f64, y: &[f64], dydt: &mut [f64]) -> Result<(), RhsFailed> {
        self.calls += 1;
        (self.f)(t, y, dydt);
        Ok(())
    }
}

fn sys<F: FnMut(f64, &[f64], &mut [f64])>(dim: usize, f: F) -> Sys<F> {
    Sys { dim, f, calls: 0 }
}

fn no_sample() -> impl FnMut(f64, &[f64]) {
    |_, _| {}
}

fn tight() -> Method {
    Method::Dopri5(Dopri5Options {
        rtol: 1e-10,
        atol: 1e-12,
        ..Dopri5Options::default()
    })
}

fn run<R: OdeRhs>(method: Method, rhs: &mut R, t0: f64, t1: f64, y0: &[f64]) -> (Vec<f64>, Stats) {
    let mut y = y0.to_vec();
    let stats = Integrator::new(method)
        .unwrap()
        .integrate(rhs, t0, t1, &mut y, None, &mut no_sample())
        .unwrap();
    (y, stats)
}

fn max_err(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// A test problem with its exact solution.
struct Problem {
    name: &'static str,
    dim: usize,
    f: fn(f64, &[f64], &mut [f64]),
    exact: fn(f64) -> Vec<f64>,
    t1: f64,
}

fn problems() -> Vec<Problem> {
    vec![
        Problem {
            name: "decay",
            dim: 1,
            f: |_, y, d| d[0] = -y[0],
            exact: |t| vec![(-t).exp()],
            t1: 2.0,
        },
        Problem {
            name: "growth",
            dim: 1,
            f: |_, y, d| d[0] = 0.5 * y[0],
            exact: |t| vec![(0.5 * t).exp()],
            t1: 2.0,
        },
        Problem {
            name: "oscillator",
            dim: 2,
            f: |_, y, d| {
                d[0] = y[1];
                d[1] = -y[0];
            },
            exact: |t| vec![t.sin(), t.cos()],
            t1: 2.0 * PI,
        },
        Problem {
            name: "cos",
            dim: 1,
            f: |t, _, d| d[0] = t.cos(),
            exact: |t| vec![t.sin()],
            t1: 3.0,
        },
        Problem {
            // y' = A y, A = [[-1, 1, 0], [-1, -1, 0], [0, 0, -2]],
            // exp(tA) = blockdiag(e^-t [[cos, sin], [-sin, cos]], e^-2t).
            name: "linear3",
            dim: 3,
            f: |_, y, d| {
                d[0] = -y[0] + y[1];
                d[1] = -y[0] - y[1];
                d[2] = -2.0 * y[2];
            },
            exact: |t| {
                let e = (-t).exp();
                vec![
                    e * (t.cos() + t.sin()),
                    e * (t.cos() - t.sin()),
                    (-2.0 * t).exp(),
                ]
            },
            t1: 2.0,
        },
    ]
}

#[wasm_bindgen_test(unsupported = test)]
fn known_solutions_all_methods() {
    let methods: [(Method, f64); 4] = [
        (tight(), 1e-8),
        (Method::Rk4 { substeps: 500 }, 1e-8),
        (Method::AdamsBashforthMoulton { substeps: 800 }, 1e-8),
        (Method::Euler { substeps: 20_000 }, 2e-3),
    ];
    for p in problems() {
        for (method, tol) in methods {
            let mut rhs = sys(p.dim, p.f);
            let (y, stats) = run(method, &mut rhs, 0.0, p.t1, &(p.exact)(0.0));
            let err = max_err(&y, &(p.exact)(p.t1));
            println!("{:<10} {:?}: error {err:.2e} ({stats})", p.name, method);
            assert!(
                err < tol,
                "{} with {method:?}: error {err:e} >= {tol:e}",
                p.name
            );
            if p.name == "oscillator" {
                let energy = y[0] * y[0] + y[1] * y[1];
                assert!(
                    (energy - 1.0).abs() < 2.0 * tol,
                    "energy drift {}",
                    energy - 1.0
                );
            }
        }
    }
}

/// Least-squares slope of log2(error) against log2(1/h).
fn fitted_order(steps: &[usize], errors: &[f64]) -> f64 {
    let xs: Vec<f64> = steps.iter().map(|&n| (n as f64).log2()).collect();
    let ys: Vec<f64> = errors.iter().map(|e| -e.log2()).collect();
    let mx = xs.iter().sum::<f64>() / xs.len() as f64;
    let my = ys.iter().sum::<f64>() / ys.len() as f64;
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    sxy / sxx
}

fn oscillator() -> Sys<impl FnMut(f64, &[f64], &mut [f64])> {
    sys(2, |_, y: &[f64], d: &mut [f64]| {
        d[0] = y[1];
        d[1] = -y[0];
    })
}

fn oscillator_error(y: &[f64], t: f64) -> f64 {
    max_err(y, &[t.sin(), t.cos()])
}

#[wasm_bindgen_test(unsupported = test)]
fn observed_orders_of_fixed_step_methods() {
    let t1 = 2.0;
    type Case = (&'static str, fn(usize) -> Method, &'static [usize], f64);
    let cases: [Case; 4] = [
        (
            "euler",
            |n| Method::Euler { substeps: n },
            &[200, 400, 800, 1600],
            1.0,
        ),
        (
            "rk4",
            |n| Method::Rk4 { substeps: n },
            &[10, 20, 40, 80],
            4.0,
        ),
        (
            "rk38",
            |n| Method::Rk38 { substeps: n },
            &[10, 20, 40, 80],
            4.0,
        ),
        (
            "abm",
            |n| Method::AdamsBashforthMoulton { substeps: n },
            &[20, 40, 80, 160],
            4.0,
        ),
    ];
    for (name, method, steps, expected) in cases {
        let errors: Vec<f64> = steps
            .iter()
            .map(|&n| {
                let (y, _) = run(method(n), &mut oscillator(), 0.0, t1, &[0.0, 1.0]);
                oscillator_error(&y, t1)
            })
            .collect();
        let p = fitted_order(steps, &errors);
        println!("observed order {name}: {p:.3} (errors {errors:?})");
        assert!(
            (p - expected).abs() < 0.3,
            "{name}: order {p} vs {expected}"
        );
    }
    let steps = [5, 10, 20, 40];
    let errors: Vec<f64> = steps
        .iter()
        .map(|&n| {
            let mut y = [0.0, 1.0];
            let stats = dopri5_fixed_steps(&mut oscillator(), 0.0, t1, &mut y, n).unwrap();
            assert_eq!(stats.rhs_evals, 1 + 6 * n);
            oscillator_error(&y, t1)
        })
        .collect();
    let p = fitted_order(&steps, &errors);
    println!("observed order dopri5 (fixed steps): {p:.3} (errors {errors:?})");
    assert!((p - 5.0).abs() < 0.3, "dopri5: order {p}");
}

#[wasm_bindgen_test(unsupported = test)]
fn adaptive_error_follows_tolerance() {
    for (name, dim, f, exact, t1) in [
        (
            "decay",
            1,
            (|_, y, d| d[0] = -y[0]) as fn(f64, &[f64], &mut [f64]),
            (|t: f64| vec![(-t).exp()]) as fn(f64) -> Vec<f64>,
            2.0,
        ),
        (
            "oscillator",
            2,
            |_, y, d| {
                d[0] = y[1];
                d[1] = -y[0];
            },
            |t: f64| vec![t.sin(), t.cos()],
            2.0 * PI,
        ),
    ] {
        let mut previous = f64::INFINITY;
        for tol in [1e-3, 1e-6, 1e-9] {
            let method = Method::Dopri5(Dopri5Options {
                rtol: tol,
                atol: tol,
                ..Dopri5Options::default()
            });
            let mut rhs = sys(dim, f);
            let (y, stats) = run(method, &mut rhs, 0.0, t1, &exact(0.0));
            let err = max_err(&y, &exact(t1));
            println!("{name} tol {tol:e}: error {err:.2e} ({stats})");
            assert!(
                err < previous,
                "{name}: error did not decrease at tol {tol:e}"
            );
            assert!(err < 100.0 * tol, "{name}: error {err:e} vs tol {tol:e}");
            assert_eq!(stats.rhs_evals, rhs.calls);
            // FSAL: one evaluation at t0, one for hinit, six per attempted step.
            assert_eq!(stats.rhs_evals, 2 + 6 * (stats.accepted + stats.rejected));
            previous = err;
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn stats_count_every_rhs_call() {
    let methods = [
        Method::Dopri5(Dopri5Options::default()),
        Method::Dopri5(Dopri5Options {
            h_init: Some(0.01),
            ..Dopri5Options::default()
        }),
        Method::Rk4 { substeps: 7 },
        Method::Euler { substeps: 7 },
        Method::AdamsBashforthMoulton { substeps: 7 },
        Method::AdamsBashforthMoulton { substeps: 2 },
    ];
    for method in methods {
        for sample_dt in [None, Some(0.05), Some(0.5)] {
            let mut integrator = Integrator::new(method).unwrap();
            let mut rhs = oscillator();
            let mut total = Stats::default();
            let mut y = [0.0, 1.0];
            for call in 0..3 {
                let t0 = call as f64;
                total += integrator
                    .integrate(&mut rhs, t0, t0 + 1.0, &mut y, sample_dt, &mut no_sample())
                    .unwrap();
            }
            assert_eq!(
                total.rhs_evals, rhs.calls,
                "{method:?} sample_dt {sample_dt:?}"
            );
            if let Method::Dopri5(o) = method {
                let per_call = if o.h_init.is_some() { 1 } else { 2 };
                assert_eq!(
                    total.rhs_evals,
                    3 * per_call + 6 * (total.accepted + total.rejected)
                );
            }
        }
    }
    // Fixed steps: RK4 4 per step, ABM 4 per bootstrap step and 2 after;
    // no evaluation at t1 unless a sample needs the interpolant there.
    let count = |method: Method, dt: Option<f64>| {
        let mut y = [0.0, 1.0];
        Integrator::new(method)
            .unwrap()
            .integrate(&mut oscillator(), 0.0, 1.0, &mut y, dt, &mut no_sample())
            .unwrap()
    };
    let s = count(Method::Rk4 { substeps: 10 }, None);
    assert_eq!((s.rhs_evals, s.accepted, s.rejected), (40, 10, 0));
    assert_eq!(count(Method::Rk4 { substeps: 10 }, Some(0.1)).rhs_evals, 40);
    assert_eq!(
        count(Method::Rk4 { substeps: 10 }, Some(0.01)).rhs_evals,
        41
    );
    assert_eq!(
        count(Method::Euler { substeps: 10 }, Some(0.01)).rhs_evals,
        10
    );
    assert_eq!(
        count(Method::AdamsBashforthMoulton { substeps: 10 }, None).rhs_evals,
        4 * 3 + 2 * 7
    );
    assert_eq!(
        count(Method::AdamsBashforthMoulton { substeps: 1 }, None).rhs_evals,
        4
    );
    assert_eq!(
        format!("{s}"),
        "40 rhs evaluations, 10 accepted steps (0 with an inadmissible evaluation), 0 rejected steps"
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn abm_with_one_substep_is_one_rk4_step() {
    let y0 = [0.3, -0.7];
    let (a, _) = run(
        Method::AdamsBashforthMoulton { substeps: 1 },
        &mut oscillator(),
        0.0,
        0.4,
        &y0,
    );
    let (b, _) = run(
        Method::Rk4 { substeps: 1 },
        &mut oscillator(),
        0.0,
        0.4,
        &y0,
    );
    assert_eq!(a, b);
    let (a, _) = run(
        Method::AdamsBashforthMoulton { substeps: 3 },
        &mut oscillator(),
        0.0,
        0.4,
        &y0,
    );
    let (b, _) = run(
        Method::Rk4 { substeps: 3 },
        &mut oscillator(),
        0.0,
        0.4,
        &y0,
    );
    assert_eq!(a, b);
}

fn sampled(method: Method, t1: f64, dt: f64) -> Vec<(f64, Vec<f64>)> {
    let mut out = Vec::new();
    let mut y = [0.0, 1.0];
    Integrator::new(method)
        .unwrap()
        .integrate(&mut oscillator(), 0.0, t1, &mut y, Some(dt), &mut |t, y| {
            out.push((t, y.to_vec()))
        })
        .unwrap();
    assert_eq!(
        out.last().unwrap().1,
        y.to_vec(),
        "last sample is the final state"
    );
    out
}

#[wasm_bindgen_test(unsupported = test)]
fn dense_output_matches_exact_solution() {
    let dopri = Method::Dopri5(Dopri5Options {
        rtol: 1e-8,
        atol: 1e-8,
        ..Dopri5Options::default()
    });
    for (method, tol) in [
        (dopri, 1e-6),
        (Method::Rk4 { substeps: 10 }, 1e-6),
        (Method::AdamsBashforthMoulton { substeps: 10 }, 1e-5),
        (Method::Euler { substeps: 1000 }, 1e-3),
    ] {
        let samples = sampled(method, 1.0, 0.01);
        assert_eq!(samples.len(), 101, "{method:?}");
        assert_eq!(samples[0].0, 0.0);
        assert_eq!(samples[100].0, 1.0);
        let mut worst: f64 = 0.0;
        for (k, (t, y)) in samples.iter().enumerate() {
            if k < 100 {
                assert_eq!(*t, k as f64 * 0.01, "grid point {k} is t0 + k*dt");
            }
            worst = worst.max(oscillator_error(y, *t));
        }
        println!("dense output {method:?}: max error {worst:.2e}");
        assert!(worst < tol, "{method:?}: dense error {worst:e}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn dopri5_dense_output_is_4th_order_between_steps() {
    // Large steps (loose tolerance) so the interpolation error dominates;
    // the samples must stay within a small multiple of the step error.
    let method = Method::Dopri5(Dopri5Options {
        rtol: 1e-5,
        atol: 1e-5,
        ..Dopri5Options::default()
    });
    let samples = sampled(method, 10.0, 0.013);
    let worst = samples
        .iter()
        .map(|(t, y)| oscillator_error(y, *t))
        .fold(0.0, f64::max);
    let (y, _) = run(method, &mut oscillator(), 0.0, 10.0, &[0.0, 1.0]);
    let end = oscillator_error(&y, 10.0);
    println!("dopri5 rtol 1e-5: dense max error {worst:.2e}, end error {end:.2e}");
    assert!(
        worst < 10.0 * end.max(1e-5),
        "dense {worst:e} vs end {end:e}"
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn sample_placement_and_merging() {
    let rk4 = Method::Rk4 { substeps: 10 };
    let times = |dt: f64| {
        sampled(rk4, 1.0, dt)
            .iter()
            .map(|s| s.0)
            .collect::<Vec<_>>()
    };
    assert_eq!(times(0.3), vec![0.0, 0.3, 0.6, 0.8999999999999999, 1.0]);
    assert_eq!(times(0.1).len(), 11);
    assert_eq!(times(1.0 / 3.0).len(), 4);
    assert_eq!(
        times(1.0 - 1e-12),
        vec![0.0, 1.0],
        "within 1e-9*dt of t1: merged"
    );
    assert_eq!(times(5.0), vec![0.0, 1.0]);
    // Grid points at step ends carry the exact step values.
    let samples = sampled(rk4, 1.0, 0.1);
    let (y_half, _) = run(
        Method::Rk4 { substeps: 5 },
        &mut oscillator(),
        0.0,
        0.5,
        &[0.0, 1.0],
    );
    assert_eq!(samples[5].1, y_half);
}

#[wasm_bindgen_test(unsupported = test)]
fn non_smooth_rhs_is_integrated_with_rejections() {
    let method = Method::Dopri5(Dopri5Options::default());
    // Sliding mode: y decreases with slope 1 to 0.5 and then chatters there.
    let mut sliding = sys(1, |_, y: &[f64], d: &mut [f64]| {
        d[0] = -(y[0] - 0.5).signum()
    });
    let (y, stats) = run(method, &mut sliding, 0.0, 2.0, &[1.0]);
    println!("sign switch: y(2) = {}, {stats}", y[0]);
    assert!((y[0] - 0.5).abs() < 1e-2);
    assert!(stats.rejected > 0);
    // A kink in time: y' = 1 before t = 0.7, -1 after; exact y(2) = -0.6.
    let mut kink = sys(1, |t, _: &[f64], d: &mut [f64]| {
        d[0] = if t < 0.7 { 1.0 } else { -1.0 }
    });
    // The embedded estimate underrates a jump inside a step, so the error
    // is large at loose tolerances, but it still falls with the tolerance.
    let mut errors = Vec::new();
    for tol in [1e-3, 1e-5, 1e-7, 1e-9] {
        let method = Method::Dopri5(Dopri5Options {
            rtol: tol,
            atol: tol,
            ..Dopri5Options::default()
        });
        let (y, stats) = run(method, &mut kink, 0.0, 2.0, &[0.0]);
        println!(
            "time kink, tol {tol:e}: error {:.2e}, {stats}",
            (y[0] + 0.6).abs()
        );
        errors.push((y[0] + 0.6).abs());
    }
    assert!(
        errors[0] < 0.1 && errors[2] < 1e-4 && errors[3] < 1e-5,
        "{errors:?}"
    );
    let (_, kinked) = run(method, &mut kink, 0.0, 2.0, &[0.0]);
    let mut smooth = sys(1, |_, _: &[f64], d: &mut [f64]| d[0] = 1.0);
    let (_, plain) = run(method, &mut smooth, 0.0, 2.0, &[0.0]);
    println!("time kink: {kinked}; smooth: {plain}");
    assert!(kinked.rejected > plain.rejected);
    // |y - 0.5| kink in the state: u = y - 0.5 solves u' = -3|u| - 0.5, so
    // u = (2/3) e^{-3t} - 1/6 until u = 0 at t* = ln(4)/3, then
    // u = (1 - e^{3(t - t*)})/6.
    let mut abs = sys(1, |_, y: &[f64], d: &mut [f64]| {
        d[0] = -3.0 * (y[0] - 0.5).abs() - 0.5
    });
    let exact = 0.5 + (1.0 - (3.0 * (2.0 - 4f64.ln() / 3.0)).exp()) / 6.0;
    let tight = Method::Dopri5(Dopri5Options {
        rtol: 1e-9,
        atol: 1e-9,
        ..Dopri5Options::default()
    });
    let (y, stats) = run(tight, &mut abs, 0.0, 2.0, &[1.0]);
    println!("abs kink: y(2) = {} (exact {exact}), {stats}", y[0]);
    assert!(((y[0] - exact) / exact).abs() < 1e-6);
}

fn invalid(result: Result<Stats, IntegrateError>) -> bool {
    matches!(result, Err(IntegrateError::InvalidOptions { .. }))
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_input_is_rejected() {
    let mut integrator = Integrator::new(Method::Dopri5(Dopri5Options::default())).unwrap();
    let mut rhs = oscillator();
    let mut y = [0.0, 1.0];
    let called = std::cell::Cell::new(false);
    let mut flag = |_: f64, _: &[f64]| called.set(true);
    assert!(invalid(
        integrator.integrate(&mut rhs, 1.0, 0.0, &mut y, None, &mut flag)
    ));
    assert!(invalid(integrator.integrate(
        &mut rhs,
        0.0,
        1.0,
        &mut [1.0],
        None,
        &mut flag
    )));
    assert!(invalid(integrator.integrate(
        &mut rhs,
        0.0,
        1.0,
        &mut [f64::NAN, 0.0],
        None,
        &mut flag
    )));
    assert!(invalid(integrator.integrate(
        &mut rhs,
        0.0,
        f64::INFINITY,
        &mut y,
        None,
        &mut flag
    )));
    assert!(invalid(integrator.integrate(
        &mut rhs,
        f64::NAN,
        1.0,
        &mut y,
        None,
        &mut flag
    )));
    for dt in [0.0, -0.1, f64::NAN, f64::INFINITY] {
        assert!(invalid(integrator.integrate(
            &mut rhs,
            0.0,
            1.0,
            &mut y,
            Some(dt),
            &mut flag
        )));
    }
    assert!(!called.get(), "no samples on invalid input");
    assert_eq!(rhs.calls, 0, "no evaluations on invalid input");
    assert_eq!(y, [0.0, 1.0]);
    assert!(invalid(integrator.integrate(
        &mut sys(0, |_, _, _| {}),
        0.0,
        1.0,
        &mut [],
        None,
        &mut flag
    )));

    let bad_options = [
        Dopri5Options {
            rtol: 0.0,
            ..Default::default()
        },
        Dopri5Options {
            rtol: -1e-3,
            ..Default::default()
        },
        Dopri5Options {
            rtol: f64::NAN,
            ..Default::default()
        },
        Dopri5Options {
            atol: -1.0,
            ..Default::default()
        },
        Dopri5Options {
            h_init: Some(0.0),
            ..Default::default()
        },
        Dopri5Options {
            h_min: -1.0,
            ..Default::default()
        },
        Dopri5Options {
            h_max: 0.0,
            ..Default::default()
        },
        Dopri5Options {
            h_min: 1.0,
            h_max: 0.5,
            ..Default::default()
        },
        Dopri5Options {
            max_steps: 0,
            ..Default::default()
        },
        Dopri5Options {
            safety: 1.5,
            ..Default::default()
        },
        Dopri5Options {
            fac_min: 0.0,
            ..Default::default()
        },
        Dopri5Options {
            fac_max: 0.5,
            ..Default::default()
        },
        Dopri5Options {
            beta: 0.3,
            ..Default::default()
        },
    ];
    for options in bad_options {
        assert!(options.validate().is_err(), "{options:?}");
        assert!(matches!(
            Integrator::new(Method::Dopri5(options)),
            Err(IntegrateError::InvalidOptions { .. })
        ));
    }
    assert!(Dopri5Options::default().validate().is_ok());
    for method in [
        Method::Rk4 { substeps: 0 },
        Method::Euler { substeps: 0 },
        Method::AdamsBashforthMoulton { substeps: 0 },
    ] {
        assert!(matches!(
            Integrator::new(method),
            Err(IntegrateError::InvalidOptions { .. })
        ));
    }
    assert!(invalid(dopri5_fixed_steps(
        &mut oscillator(),
        0.0,
        1.0,
        &mut [0.0, 1.0],
        0
    )));
    let err = Integrator::new(Method::Rk4 { substeps: 0 }).unwrap_err();
    assert_eq!(err.to_string(), "invalid options: substeps must be >= 1");
}

#[wasm_bindgen_test(unsupported = test)]
fn nan_rhs_is_non_finite_for_every_method() {
    for method in [
        Method::Dopri5(Dopri5Options::default()),
        Method::Rk4 { substeps: 4 },
        Method::Euler { substeps: 4 },
        Method::AdamsBashforthMoulton { substeps: 8 },
    ] {
        // Finite until t = 0.5, NaN afterwards.
        let mut rhs = sys(1, |t, _: &[f64], d: &mut [f64]| {
            d[0] = if t > 0.5 { f64::NAN } else { 1.0 }
        });
        let mut y = [0.0];
        let result = Integrator::new(method).unwrap().integrate(
            &mut rhs,
            0.0,
            1.0,
            &mut y,
            Some(0.1),
            &mut no_sample(),
        );
        match result {
            Err(IntegrateError::NonFinite { t }) => assert!(t > 0.5 && t <= 1.0, "t = {t}"),
            other => panic!("{method:?}: expected NonFinite, got {other:?}"),
        }
    }
    // Overflow of the state is caught as well.
    let mut blowup = sys(1, |_, y: &[f64], d: &mut [f64]| d[0] = y[0] * y[0]);
    let result = Integrator::new(Method::Euler { substeps: 10 })
        .unwrap()
        .integrate(&mut blowup, 0.0, 1.0, &mut [1e200], None, &mut no_sample());
    assert!(
        matches!(result, Err(IntegrateError::NonFinite { .. })),
        "{result:?}"
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn step_limits_are_reported() {
    // Stiff: the explicit method is stability-limited to h ≈ 3.3e-6.
    let mut stiff = sys(1, |t, y: &[f64], d: &mut [f64]| {
        d[0] = -1e6 * (y[0] - t.cos())
    });
    let method = Method::Dopri5(Dopri5Options {
        max_steps: 50,
        ..Dopri5Options::default()
    });
    let result = Integrator::new(method).unwrap().integrate(
        &mut stiff,
        0.0,
        1.0,
        &mut [0.0],
        None,
        &mut no_sample(),
    );
    assert!(
        matches!(
            result,
            Err(IntegrateError::MaxStepsExceeded { max_steps: 50, .. })
        ),
        "{result:?}"
    );
    // Blow-up of y' = y² at t = 1 with a minimum step: the controller must
    // go below h_min before reaching t = 2.
    let mut blowup = sys(1, |_, y: &[f64], d: &mut [f64]| d[0] = y[0] * y[0]);
    let method = Method::Dopri5(Dopri5Options {
        h_min: 1e-6,
        rtol: 1e-3,
        atol: 1e-4,
        ..Dopri5Options::default()
    });
    let result = Integrator::new(method).unwrap().integrate(
        &mut blowup,
        0.0,
        2.0,
        &mut [1.0],
        None,
        &mut no_sample(),
    );
    match result {
        Err(IntegrateError::StepSizeUnderflow { t, h }) => {
            assert!(t < 1.0 && t > 0.99 && h < 1e-6, "t = {t}, h = {h}")
        }
        other => panic!("expected StepSizeUnderflow, got {other:?}"),
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn empty_interval_returns_immediately() {
    for method in [
        Method::Dopri5(Dopri5Options::default()),
        Method::Rk4 { substeps: 3 },
        Method::Euler { substeps: 3 },
        Method::AdamsBashforthMoulton { substeps: 3 },
    ] {
        let mut rhs = oscillator();
        let mut y = [0.25, 0.5];
        let mut samples = Vec::new();
        let stats = Integrator::new(method)
            .unwrap()
            .integrate(&mut rhs, 1.5, 1.5, &mut y, Some(0.1), &mut |t, y| {
                samples.push((t, y.to_vec()))
            })
            .unwrap();
        assert_eq!(stats, Stats::default());
        assert_eq!(rhs.calls, 0);
        assert_eq!(samples, vec![(1.5, vec![0.25, 0.5])]);
        assert_eq!(y, [0.25, 0.5]);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn buffers_follow_the_dimension_across_calls() {
    let mut integrator = Integrator::new(Method::Dopri5(Dopri5Options {
        rtol: 1e-9,
        atol: 1e-9,
        ..Dopri5Options::default()
    }))
    .unwrap();
    for dim in [2, 3, 1, 3] {
        let mut rhs = sys(dim, |_, y: &[f64], d: &mut [f64]| {
            for (di, yi) in d.iter_mut().zip(y) {
                *di = -yi;
            }
        });
        let mut y = vec![1.0; dim];
        integrator
            .integrate(&mut rhs, 0.0, 1.0, &mut y, None, &mut no_sample())
            .unwrap();
        assert!(
            y.iter().all(|v| (v - (-1.0f64).exp()).abs() < 1e-8),
            "{y:?}"
        );
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn tableaus_are_consistent() {
    for tab in [Tableau::euler(), Tableau::rk4(), Tableau::dopri5()] {
        assert_eq!(tab.a.len(), tab.stages());
        assert_eq!(tab.b.len(), tab.stages());
        for (i, row) in tab.a.iter().enumerate() {
            assert_eq!(row.len(), i);
            assert!(
                (row.iter().sum::<f64>() - tab.c[i]).abs() < 1e-14,
                "{} row {i}",
                tab.name
            );
        }
        let bc = |p: i32| {
            tab.b
                .iter()
                .zip(tab.c)
                .map(|(b, c)| b * c.powi(p))
                .sum::<f64>()
        };
        for p in 0..tab.order.min(5) as i32 {
            // Bushy-tree conditions Σ b_i c_i^p = 1/(p+1).
            assert!(
                (bc(p) - 1.0 / (p as f64 + 1.0)).abs() < 1e-14,
                "{} p {p}",
                tab.name
            );
        }
    }
    let dp = Tableau::dopri5();
    assert!(dp.fsal);
    assert_eq!(dp.a[6], &dp.b[..6]);
    let e = dp.e.unwrap();
    // The embedded 4th-order weights b - e also sum to 1, and to 1/2 against c.
    let b4: Vec<f64> = dp.b.iter().zip(e).map(|(b, e)| b - e).collect();
    assert!((b4.iter().sum::<f64>() - 1.0).abs() < 1e-14);
    assert!((b4.iter().zip(dp.c).map(|(b, c)| b * c).sum::<f64>() - 0.5).abs() < 1e-14);
    // Dense output: the d weights sum to zero (θ-polynomial vanishes at both ends).
    assert!(dp.d.unwrap().iter().sum::<f64>().abs() < 1e-12);
}

/// `y' = −50 y` whose evaluations are admissible only at `y ≥ −1e-6` (the solution stays
/// positive; a stage that overshoots below zero is a trial state off the solution). `tracked`
/// says whether the integrator is told.
struct Overshoot {
    tracked: bool,
    admissible: bool,
    overshoots: usize,
}

impl OdeRhs for Overshoot {
    fn dim(&self) -> usize {
        1
    }
    fn rhs(&mut self, _t: f64, y: &[f64], dydt: &mut [f64]) -> Result<(), RhsFailed> {
        if y[0] < -1e-6 {
            self.admissible = false;
            self.overshoots += 1;
        }
        dydt[0] = -50.0 * y[0];
        Ok(())
    }
    fn take_admissible(&mut self) -> bool {
        !self.tracked || std::mem::replace(&mut self.admissible, true)
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn steps_with_inadmissible_stages_are_retried_shorter_or_counted() {
    let loose = Method::Dopri5(Dopri5Options {
        rtol: 1e-2,
        atol: 1e-2,
        ..Dopri5Options::default()
    });
    let run_on = |method: Method, tracked: bool| {
        let mut rhs = Overshoot {
            tracked,
            admissible: true,
            overshoots: 0,
        };
        let (y, stats) = run(method, &mut rhs, 0.0, 1.0, &[1.0]);
        (y[0], stats, rhs.overshoots)
    };
    // Untold, the loose adaptive steps overshoot in their stages.
    let (_, blind, overshoots) = run_on(loose, false);
    assert!(
        overshoots > 0,
        "the test needs overshooting stages: {blind}"
    );
    assert_eq!(blind.inadmissible, 0);
    // Told, every step with an overshooting stage is retried shorter, so none is accepted, and
    // the answer keeps the tolerance.
    let (y, told, _) = run_on(loose, true);
    assert_eq!(told.inadmissible, 0, "{told}");
    assert!(told.rejected > blind.rejected, "{told} vs {blind}");
    assert!((y - (-50.0f64).exp()).abs() < 1e-2, "{y}");
    // A fixed-step method cannot retry: it counts the steps. RK4 with h = 0.05 (hλ = 2.5, inside
    // its stability region) has overshooting stages in its first steps.
    let (_, fixed, overshoots) = run_on(Method::Rk4 { substeps: 20 }, true);
    assert!(overshoots > 0 && fixed.inadmissible > 0, "{fixed}");
    assert!(fixed.inadmissible <= fixed.accepted);
}

#[wasm_bindgen_test(unsupported = test)]
fn fixed_step_calls_with_inadmissible_steps_are_refined_when_asked() {
    let run_refined = |method: Method, y0: f64, refine: usize| {
        let mut rhs = Overshoot {
            tracked: true,
            admissible: true,
            overshoots: 0,
        };
        let mut integ = Integrator::new(method).unwrap().refine_inadmissible(refine);
        let mut y = [y0];
        let mut samples = Vec::new();
        let stats = integ
            .integrate(&mut rhs, 0.0, 1.0, &mut y, Some(0.01), &mut |t, z| {
                samples.push((t, z[0]))
            })
            .unwrap();
        (y[0], stats, samples)
    };
    for method in [
        Method::Rk4 { substeps: 20 },
        Method::AdamsBashforthMoulton { substeps: 20 },
    ] {
        let (_, plain, plain_samples) = run_refined(method, 1.0, 1);
        assert!(plain.inadmissible > 0 && plain.rejected == 0, "{plain}");
        let (y, refined, samples) = run_refined(method, 1.0, 16);
        // The whole call is redone on finer grids until no step has an overshooting stage; the
        // discarded attempts' steps are rejected, the kept one's accepted (a multiple of 20).
        assert_eq!(refined.inadmissible, 0, "{method:?}: {refined}");
        assert!(
            refined.rejected >= 20 && refined.accepted % 20 == 0,
            "{refined}"
        );
        assert!(
            refined.accepted > 20 && refined.accepted <= 20 * 16,
            "{refined}"
        );
        assert!(refined.rhs_evals > plain.rhs_evals);
        assert!((y - (-50.0f64).exp()).abs() < 1e-4, "{method:?}: {y}");
        // Every sample once, in order, on the same grid as without refinement, from the kept
        // attempt (all positive: the finer grid's solution).
        assert_eq!(samples.len(), plain_samples.len());
        for (s, p) in samples.iter().zip(&plain_samples) {
            assert_eq!(s.0, p.0);
            assert!(s.1 > 0.0, "{s:?}");
        }
        // From an inadmissible start refinement cannot help, and is not tried.
        let (_, outside, _) = run_refined(method, -1.0, 16);
        assert_eq!(outside.rejected, 0, "{outside}");
        assert_eq!(outside.accepted, 20);
    }
}

/// The closed loop refines fixed-step periods with the feasibility layer only.
#[wasm_bindgen_test(unsupported = test)]
fn the_closed_loop_refines_with_the_feasibility_layer_only() {
    use dcbf_core::safety::Safety;
    let rejected = |safety: Safety| {
        let mut rhs = Overshoot {
            tracked: true,
            admissible: true,
            overshoots: 0,
        };
        let mut integ = safety.integrator(Method::SAFE_FIXED).unwrap();
        let mut y = [1.0];
        let stats = integ
            .integrate(&mut rhs, 0.0, 1.0, &mut y, None, &mut |_, _| {})
            .unwrap();
        stats.rejected
    };
    assert!(rejected(Safety::default()) > 0);
    let paper = Safety {
        feasibility: None,
        ..Safety::default()
    };
    assert_eq!(rejected(paper), 0);
}

/// A right-hand side that cannot be evaluated past `t = 0.05`, counting its calls.
struct FailsLate {
    calls_after: usize,
}

impl OdeRhs for FailsLate {
    fn dim(&self) -> usize {
        1
    }
    fn rhs(&mut self, t: f64, _y: &[f64], dydt: &mut [f64]) -> Result<(), RhsFailed> {
        if t > 0.05 {
            self.calls_after += 1;
            return Err(RhsFailed);
        }
        dydt[0] = 1.0;
        Ok(())
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn a_failed_evaluation_stops_every_method_at_once() {
    for method in [
        Method::Dopri5(Dopri5Options::default()),
        Method::Rk4 { substeps: 10 },
        Method::SAFE_FIXED,
        Method::Euler { substeps: 10 },
    ] {
        let mut rhs = FailsLate { calls_after: 0 };
        let mut y = [0.0];
        let err = Integrator::new(method)
            .unwrap()
            .integrate(&mut rhs, 0.0, 0.1, &mut y, None, &mut no_sample())
            .unwrap_err();
        match err {
            IntegrateError::RhsFailed { t } => assert!(t > 0.05 && t <= 0.1, "{method:?}: {t}"),
            other => panic!("{method:?}: {other}"),
        }
        assert_eq!(
            rhs.calls_after, 1,
            "{method:?} evaluated again after a failure"
        );
    }
}
