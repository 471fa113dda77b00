//! The feasibility certificate: the backup laws' motion against their ODE, the certificate
//! growing along its own law, its rows satisfied by the law's rate, and the rows' derivatives
//! against finite differences.

use dcbf_core::feasibility::{
    default_library, item_scale, Candidate, Certificate, CertificateTuning, Feasibility,
    FeasibilityConfig, Found, Gains, LawTuning, Rollout,
};
use dcbf_core::hocbf::{BarrierMode, Item};
use dcbf_core::prelude::*;
use dcbf_core::rng::SimRng;
use wasm_bindgen_test::wasm_bindgen_test;

fn gains() -> Gains {
    Gains { p1: 2.0, p2: 2.0 }
}

/// A random state around an obstacle at the origin, and the obstacle.
fn random_state(rng: &mut SimRng) -> ([f64; 4], [f64; 2], Obstacle) {
    let x = [
        rng.uniform(-45.0, 15.0),
        rng.uniform(-2.0, 7.0),
        rng.uniform(-0.4, 0.4),
        rng.uniform(4.0, 26.0),
    ];
    let u = [rng.uniform(-0.45, 0.45), rng.uniform(-3.5, 3.5)];
    (x, u, Obstacle::new(0.0, 0.0, rng.uniform(6.0, 14.0)))
}

/// The rollout solves its ODE: `ṗ = v (cos θ, sin θ)`, `θ̇ = v tan δ / l`, `v̇ = a`, `u̇ = ν`
/// (central differences at random times, away from the law's switches).
#[wasm_bindgen_test(unsupported = test)]
fn rollouts_solve_the_closed_loop_ode() {
    let cs = CaseStudy::default();
    let bounds = cs.bounds();
    let mut rng = SimRng::new(5);
    for _ in 0..200 {
        let (x, u, o) = random_state(&mut rng);
        for spec in default_library() {
            let law = spec.resolve(&LawTuning::default(), &bounds, x[3], u, &[o]);
            let r = Rollout::new(law, cs.wheelbase, x, u);
            let p0 = r.at(&0.0);
            for i in 0..4 {
                assert!((p0.x[i] - x[i]).abs() < 1e-12 * (1.0 + x[i].abs()));
            }
            assert!((p0.u[0] - u[0]).abs() < 1e-12 && (p0.u[1] - u[1]).abs() < 1e-12);
            // The rate stays inside the bound rows' box, strictly.
            for tau in [0.0, 0.3, 1.0, 2.5, 6.0] {
                let p = r.at(&tau);
                for i in 0..2 {
                    let (lo, hi) = bounds.enforced(i);
                    let (dlo, dhi) = (-bounds.gain * (p.u[i] - lo), bounds.gain * (hi - p.u[i]));
                    assert!(
                        p.nu[i] > dlo && p.nu[i] < dhi,
                        "{spec:?} τ={tau} {i}: {p:?}"
                    );
                }
            }
            let h = 1e-5;
            for _ in 0..6 {
                let tau = rng.uniform(0.0, 8.0);
                let near = |t: f64| (t - tau).abs() < 3.0 * h;
                if near(*r.t_steer_band()) || near(*r.t_steer_end()) || near(*r.t_speed_band()) {
                    continue;
                }
                let (m, p, c) = (r.at(&(tau - h)), r.at(&(tau + h)), r.at(&tau));
                let d = |i: usize| (p.x[i] - m.x[i]) / (2.0 * h);
                let v = c.x[3];
                let want = [
                    v * c.x[2].cos(),
                    v * c.x[2].sin(),
                    v * c.u[0].tan() / cs.wheelbase,
                    c.u[1],
                ];
                // After the steering end the path is the circle of the target angle while the
                // angle itself is within 1e-6 rad of it: the heading's rate may differ by
                // `v (tan δ − tan δ_s) / l`.
                let residual = if tau > *r.t_steer_end() {
                    2e-6 * v / cs.wheelbase
                } else {
                    0.0
                };
                for i in 0..4 {
                    assert!(
                        (d(i) - want[i]).abs() < 1e-5 * (1.0 + want[i].abs()) + residual,
                        "{} τ={tau} x[{i}]: {} vs {}",
                        spec.name,
                        d(i),
                        want[i]
                    );
                }
                for i in 0..2 {
                    let du = (p.u[i] - m.u[i]) / (2.0 * h);
                    assert!((du - c.nu[i]).abs() < 1e-6 * (1.0 + du.abs()), "u[{i}]");
                }
            }
        }
    }
}

fn certificate<'a>(items: &'a [Item], law: dcbf_core::feasibility::BackupLaw) -> Certificate<'a> {
    Certificate {
        law,
        wheelbase: 2.5,
        items,
        gains: gains(),
        tuning: CertificateTuning::default(),
    }
}

fn infimum(found: &[Found]) -> f64 {
    found.iter().map(|f| f.value).fold(f64::INFINITY, f64::min)
}

/// Along its own law the certificate does not decrease (it grows by the margin's growth), for
/// both barrier modes: the heart of the feasibility argument.
#[wasm_bindgen_test(unsupported = test)]
fn certificates_grow_along_their_law() {
    let cs = CaseStudy::default();
    let bounds = cs.bounds();
    let mut rng = SimRng::new(9);
    let mut checked = 0;
    for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
        for _ in 0..150 {
            let (x, u, o) = random_state(&mut rng);
            let items = mode.items(&cs, &[o]);
            for spec in default_library() {
                let law = spec.resolve(&LawTuning::default(), &bounds, x[3], u, &[o]);
                let cert = certificate(&items, law);
                let r = cert.rollout(&x, &u);
                let mut found = vec![Vec::new()];
                for item in &items {
                    cert.minima(&r, std::slice::from_ref(item), 0.0, &mut found);
                    let found = &found[0];
                    let h0 = infimum(found);
                    // The argument holds inside the certified set; outside it the certificate
                    // promises nothing.
                    if !(h0.is_finite() && h0 >= 0.0) {
                        continue;
                    }
                    for s in [0.05, 0.3, 1.0] {
                        let p = r.at(&s);
                        let r1 = cert.rollout(&p.x, &p.u);
                        let mut again = vec![Vec::new()];
                        cert.minima(&r1, std::slice::from_ref(item), s, &mut again);
                        let h1 = infimum(&again[0]);
                        // Minima below a quarter of the scale are refined to the exact minimiser; above,
                        // the grid's value may be off by a few per cent of the scale (harmless there).
                        let scale = item_scale(item);
                        let tol = if h0 < 0.2 * scale {
                            1e-4 * scale
                        } else {
                            0.1 * scale
                        };
                        assert!(
                            h1 >= h0 - tol,
                            "{mode:?} {}: h fell from {h0} to {h1} after {s} s",
                            spec.name
                        );
                        checked += 1;
                    }
                }
            }
        }
    }
    assert!(checked > 300, "{checked}");
}

/// The rows of the certificate hold at the backup law's own rate, with room, wherever the
/// certificate is non-negative; and their coefficients are the derivatives of the candidates'
/// values (central differences of `g` in `δ`, `a` and along `(h(x, u), t)`).
#[wasm_bindgen_test(unsupported = test)]
fn rows_hold_at_the_law_and_match_finite_differences() {
    let cs = CaseStudy::default();
    let bounds = cs.bounds();
    let bicycle = cs.bicycle();
    let mut rng = SimRng::new(17);
    let mut rows = 0;
    for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
        for _ in 0..120 {
            let (x, u, o) = random_state(&mut rng);
            let t = rng.uniform(0.0, 2.0);
            let items = mode.items(&cs, &[o]);
            let mut xdot = [0.0; 4];
            bicycle.h(&x, &u, &mut xdot);
            for spec in default_library() {
                let law = spec.resolve(&LawTuning::default(), &bounds, x[3], u, &[o]);
                let cert = certificate(&items, law);
                let r = cert.rollout(&x, &u);
                let nu = r.at(&0.0).nu;
                let mut found = vec![Vec::new()];
                for item in &items {
                    cert.minima(&r, std::slice::from_ref(item), t, &mut found);
                    let found = &found[0];
                    let h = infimum(found);
                    for f in found.iter().filter(|f| f.value > -1e6) {
                        let (a, c) = cert.row(item, &x, &u, &xdot, t, f);
                        let at_law = a[0] * nu[0] + a[1] * nu[1] + c;
                        if h >= 0.0 && f.value <= h + 1e-9 {
                            assert!(
                                at_law >= 0.0,
                                "{mode:?} {}: the law violates its row ({at_law}) at {f:?}",
                                spec.name
                            );
                        }
                        // Finite differences of the candidate's value, tracked.
                        let eps = 1e-6;
                        let value = |dx: f64, du: [f64; 2], dt: f64| {
                            let xs: [f64; 4] = std::array::from_fn(|i| x[i] + dx * xdot[i]);
                            let us = [u[0] + du[0], u[1] + du[1]];
                            let rs = Rollout::new(law, cs.wheelbase, xs, us);
                            cert.value_generic(&rs, item, &(t + dt), f)
                        };
                        let fd = [
                            (value(0.0, [eps, 0.0], 0.0) - value(0.0, [-eps, 0.0], 0.0))
                                / (2.0 * eps),
                            (value(0.0, [0.0, eps], 0.0) - value(0.0, [0.0, -eps], 0.0))
                                / (2.0 * eps),
                            (value(eps, [0.0; 2], eps) - value(-eps, [0.0; 2], -eps)) / (2.0 * eps),
                        ];
                        let floor = cert.tuning.tolerance * item_scale(item);
                        let drift = c - cert.tuning.gain * (f.value + floor);
                        let scale = item_scale(item);
                        for (k, (an, fdk)) in [a[0], a[1], drift].iter().zip(fd).enumerate() {
                            assert!(
                                (an - fdk).abs() <= 1e-4 * scale.max(an.abs()),
                                "{mode:?} {} {:?} d{k}: {an} vs {fdk}",
                                spec.name,
                                f.candidate
                            );
                        }
                        rows += 1;
                    }
                }
            }
        }
    }
    assert!(rows > 1000, "{rows}");
}

/// The filter with the feasibility layer at a certified start: its QP is feasible.
#[wasm_bindgen_test(unsupported = test)]
fn a_certified_state_has_a_feasible_certificate() {
    let cs = CaseStudy::default();
    let o = Obstacle::new(0.0, 0.0, 10.0);
    let items = BarrierMode::Disk.items(&cs, &[o]);
    let f = Feasibility::new(
        FeasibilityConfig::default(),
        items,
        cs.wheelbase,
        cs.bounds(),
    );
    let v = f.certify(&[-35.0, 0.0, 0.0, 20.0], &[0.0, 0.0], 0.0, gains());
    assert!(v.score > 0.0, "{v:?}");
    // Level with the disk's centre, closing at 30 m/s 2.5 m from its edge: nothing can save it.
    let v = f.certify(&[-18.0, -12.0, 0.0, 40.0], &[0.0, 0.0], 0.0, gains());
    assert!(v.score < 0.0, "{v:?}");
}

/// Outside the certified set the filter keeps the barriers as long as it can: where the
/// certificate's rows make the QP infeasible but the dCBF and bound rows alone are not, the
/// status says relaxed, `ŷ` satisfies every dCBF and bound row exactly (not loosened with the
/// certificate), and among such answers it violates the certificate's rows least: no more than
/// the plain filter's answer does.
#[wasm_bindgen_test(unsupported = test)]
fn an_uncertified_state_keeps_the_barrier_rows() {
    use dcbf_core::safety::Safety;
    let cs = CaseStudy::default();
    let o = Obstacle::new(0.0, 0.0, 10.0);
    let mut filter = cs.safety_filter(&Safety::default(), &[o]);
    let mut plain = cs.safety_filter(
        &Safety {
            feasibility: None,
            ..Safety::default()
        },
        &[o],
    );
    // Level with the disk's centre (12 m below the vehicle), closing at 12 m/s 20 m behind it:
    // too late for any backup law, yet this instant's rate can still satisfy the barrier's own
    // row.
    for (px, py, v) in [
        (-37.0, -20.0, 22.0),
        (-35.5, -17.0, 22.0),
        (-35.5, -15.0, 22.0),
    ] {
        let (x, u) = ([px, py, 0.0, v], [0.0, 0.0]);
        filter.begin_period(&x, &u, 0.0).unwrap();
        let y = [0.0, 5.0];
        filter.filter(&x, &u, 0.0, &y).unwrap();
        assert_ne!(filter.solution.status, QpStatus::Solved, "{x:?}");
        plain.filter(&x, &u, 0.0, &y).unwrap();
        assert_eq!(plain.solution.status, QpStatus::Solved, "{x:?}");
        let yhat = filter.solution.yhat.clone();
        for (k, row) in filter.last_rows.iter().enumerate() {
            let lhs = row.a[0] * yhat[0] + row.a[1] * yhat[1] + row.c;
            assert!(lhs >= -1e-9 * (1.0 + row.c.abs()), "row {k}: {lhs}");
        }
        let bounds = cs.bounds();
        let (mut g, mut h) = (Vec::new(), Vec::new());
        bounds.append_rows(&u, &mut g, &mut h);
        let xdot = [v, 0.0, 0.0, u[1]];
        let f = filter.feasibility.as_mut().unwrap();
        let nb = h.len();
        let gains = Gains {
            p1: cs.p[0],
            p2: cs.p[1],
        };
        let n = f.append_rows(&x, &u, &xdot, 0.0, gains, &mut g, &mut h);
        assert!(n > 0 && n == filter.feasibility_rows);
        let violation = |r: usize, yh: &[f64]| {
            let (gi, hi) = (&g[2 * r..2 * r + 2], h[r]);
            (gi[0] * yh[0] + gi[1] * yh[1] - hi) / gi[0].hypot(gi[1])
        };
        for r in 0..nb {
            assert!(violation(r, &yhat) <= 1e-9, "bound row {r}");
        }
        let worst = |yh: &[f64]| {
            (nb..nb + n)
                .map(|r| violation(r, yh))
                .fold(f64::MIN, f64::max)
        };
        let (ours, theirs) = (worst(&yhat), worst(&plain.solution.yhat));
        assert!(ours > 0.0 && ours <= theirs + 1e-9, "{ours} vs {theirs}");
    }
}

/// A start on the boundary of the start set: from an accepted start, move the ego along
/// `(dpx, dv)` (toward the vehicle, faster) and bisect between the last accepted and the first
/// rejected point.
fn boundary_start(
    cs: &CaseStudy,
    safety: &dcbf_core::safety::Safety,
    x: [f64; 4],
    o: Obstacle,
    dir: [f64; 4],
) -> Option<[f64; 4]> {
    let at = |s: f64| std::array::from_fn(|i| x[i] + s * dir[i]);
    let ok = |p: &[f64; 4]| cs.check_start(safety, p, &[0.0, 0.0], &[o], cs.p).is_ok();
    if !ok(&x) {
        return None;
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    while ok(&at(hi)) {
        hi *= 2.0;
        if hi > 64.0 {
            return None;
        }
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if ok(&at(mid)) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(at(lo))
}

/// The guarantee under stress, in closed loop: from starts on the boundary of the start set
/// (behind, beside and ahead of a faster vehicle), under the adversarial reference, a reference
/// saturating the steering to each side and a random-weight network, in both barrier modes: the
/// QP is never relaxed along the trajectory, the controls never leave their bounds, `b` never falls below −1e-3 and,
/// in footprint mode, the true rectangles never touch.
#[wasm_bindgen_test(unsupported = test)]
fn boundary_starts_stay_safe_and_feasible_under_stress() {
    use dcbf_core::integrator::{Dopri5Options, Method};
    use dcbf_core::lidar::LidarConfig;
    use dcbf_core::policy::{Kind, ModelConfig, Policy};
    use dcbf_core::safety::Safety;
    use dcbf_core::sampler::Start;
    use dcbf_core::scenario::Scenario;
    use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
    let cs = CaseStudy {
        periods: 30,
        ..CaseStudy::default()
    };
    // Behind, beside, ahead of a faster vehicle; each moved toward danger along its ray.
    let starts = [
        ([-35.0, 0.5, 0.02, 20.0], 10.0, [1.0, 0.0, 0.0, 1.0]),
        ([-5.0, 6.5, 0.0, 12.0], 10.0, [0.0, -1.0, -0.05, 0.5]),
        ([22.0, 0.0, 0.0, 10.0], 13.0, [-1.0, 0.0, 0.0, -0.5]),
    ];
    let mut episodes = 0;
    for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
        let safety = Safety {
            barrier: mode,
            ..Safety::default()
        };
        for (k, (x, v0, dir)) in starts.iter().enumerate() {
            let o = cs.obstacle(0.0, 0.0, *v0);
            let Some(x) = boundary_start(&cs, &safety, *x, o, *dir) else {
                panic!("{mode:?} start {k} is not in the set");
            };
            let mut config = ModelConfig::default_shape(Kind::Dcbf);
            config.output_scale = Some(vec![4.0, 40.0]);
            let references = [
                ReferenceSpec::Adversarial,
                ReferenceSpec::Saturating(1.0),
                ReferenceSpec::Saturating(-1.0),
                ReferenceSpec::Policy(Box::new(Policy::random(config, 11 + k as u64).unwrap())),
            ];
            for reference in references {
                let name = format!("{mode:?} start {k} {reference:?}");
                let cfg = SimConfig {
                    case: cs.clone(),
                    lidar: LidarConfig {
                        noise: 0.3,
                        ..LidarConfig::default()
                    },
                    method: Method::Dopri5(Dopri5Options::default()),
                    controller: Controller::Dcbf,
                    safety: safety.clone(),
                };
                let start = Start {
                    x,
                    u: [0.0, 0.0],
                    obstacle: o,
                };
                let mut sim =
                    Simulation::new(cfg, &Scenario::new(start, k as u64), reference).unwrap();
                sim.run().unwrap();
                let m = sim.metrics();
                // Along the trajectory (every 0.01 s sample, re-solved) the QP is never relaxed;
                // the integrator's trial states can stray outside the set (`relaxed_evals`).
                assert_eq!(m.relaxed_samples, 0, "{name}: relaxed");
                assert_eq!(m.uncertified_periods, 0, "{name}: certificate lost");
                assert!(m.min_b >= -1e-3 && m.min_b_items >= -1e-3, "{name}: {m:?}");
                assert!(m.max_bound_violation <= 1e-9, "{name}: bounds left");
                if mode == BarrierMode::Footprint {
                    assert!(!m.collided, "{name}: contact");
                }
                episodes += 1;
            }
        }
    }
    assert_eq!(episodes, 24);
}

/// A certificate row `(a, c)`.
type Row = ([f64; 2], f64);

/// The second derivatives that training chains through: every row's `∂a/∂w`, `∂c/∂w` for
/// `w = (x, u, p1, p2)` against central differences of the row itself, the minimum re-found at
/// each perturbed point (so an interior minimiser's own motion is in the comparison).
#[wasm_bindgen_test(unsupported = test)]
fn row_gradients_for_training_match_finite_differences() {
    let cs = CaseStudy::default();
    let bounds = cs.bounds();
    let mut rng = SimRng::new(23);
    let mut checked = 0;
    for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
        for _ in 0..40 {
            let (x, u, o) = random_state(&mut rng);
            let t = rng.uniform(0.0, 1.0);
            let items = mode.items(&cs, &[o]);
            let gains = Gains {
                p1: rng.uniform(2.0, 3.5),
                p2: rng.uniform(2.0, 3.5),
            };
            for spec in default_library() {
                let law = spec.resolve(&LawTuning::default(), &bounds, x[3], u, &[o]);
                let at = |w: &[f64; 8]| -> (Vec<Vec<Found>>, Vec<Row>) {
                    let cert = Certificate {
                        gains: Gains { p1: w[6], p2: w[7] },
                        ..certificate(&items, law)
                    };
                    let (xs, us) = ([w[0], w[1], w[2], w[3]], [w[4], w[5]]);
                    let mut xdot = [0.0; 4];
                    cs.bicycle().h(&xs, &us, &mut xdot);
                    let r = cert.rollout(&xs, &us);
                    let mut found = vec![Vec::new(); items.len()];
                    cert.minima_refined(&r, &items, t, &mut found, f64::INFINITY);
                    cert.polish(&xs, &us, t, &items, &mut found);
                    let mut rows = Vec::new();
                    cert.rows_items(&items, &xs, &us, &xdot, t, &found, &mut rows);
                    (found, rows)
                };
                let w0 = [x[0], x[1], x[2], x[3], u[0], u[1], gains.p1, gains.p2];
                let (found, _) = at(&w0);
                let cert = Certificate {
                    gains,
                    ..certificate(&items, law)
                };
                let mut xdot = [0.0; 4];
                cs.bicycle().h(&x, &u, &mut xdot);
                let (st, ct, td) = (x[2].sin(), x[2].cos(), u[0].tan());
                let l = cs.wheelbase;
                let jac = [
                    [0.0, 0.0, -x[3] * st, ct, 0.0, 0.0],
                    [0.0, 0.0, x[3] * ct, st, 0.0, 0.0],
                    [0.0, 0.0, 0.0, td / l, x[3] * (1.0 + td * td) / l, 0.0],
                    [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                ];
                for (q, (item, fq)) in items.iter().zip(&found).enumerate() {
                    for f in fq.iter().filter(|f| f.value > -1e5) {
                        let rg = cert.row_gradient(item, &x, &u, &xdot, &jac, t, f);
                        // The matching minimum at a perturbed point: same kind, nearest τ.
                        let row_near = |w: &[f64; 8]| -> Option<([f64; 2], f64)> {
                            let (found2, rows2) = at(w);
                            let offset: usize = found2[..q].iter().map(|v| v.len()).sum();
                            let kind = |c: &Candidate| std::mem::discriminant(c);
                            found2[q]
                                .iter()
                                .enumerate()
                                .filter(|(_, g)| kind(&g.candidate) == kind(&f.candidate))
                                .min_by(|a, b| {
                                    (a.1.tau - f.tau).abs().total_cmp(&(b.1.tau - f.tau).abs())
                                })
                                .filter(|(_, g)| (g.tau - f.tau).abs() < 0.05)
                                .map(|(i, _)| rows2[offset + i])
                        };
                        for j in 0..8 {
                            // Richardson's extrapolation of two central differences: the row
                            // can be strongly curved (near its steering target the law's band
                            // end is logarithmic in the angle).
                            let h = 1e-5 * (1.0 + w0[j].abs());
                            let diff = |h: f64| -> Option<([f64; 2], f64)> {
                                let (mut wp, mut wm) = (w0, w0);
                                wp[j] += h;
                                wm[j] -= h;
                                let (p, m) = (row_near(&wp)?, row_near(&wm)?);
                                let d = |a: f64, b: f64| (a - b) / (2.0 * h);
                                Some(([d(p.0[0], m.0[0]), d(p.0[1], m.0[1])], d(p.1, m.1)))
                            };
                            let (Some(d1), Some(d2)) = (diff(h), diff(0.5 * h)) else {
                                continue;
                            };
                            let rich = |a: f64, b: f64| (4.0 * b - a) / 3.0;
                            let scale = item_scale(item);
                            for k in 0..2 {
                                let want = rich(d1.0[k], d2.0[k]);
                                let tol = 1e-4 * (scale + want.abs() + rg.da[k][j].abs());
                                assert!(
                                    (rg.da[k][j] - want).abs() <= tol,
                                    "{mode:?} {} {:?} da[{k}][{j}]: {} vs {want}",
                                    spec.name,
                                    f.candidate,
                                    rg.da[k][j]
                                );
                            }
                            let want = rich(d1.1, d2.1);
                            let tol = 1e-4 * (scale + want.abs() + rg.dc[j].abs());
                            assert!(
                                (rg.dc[j] - want).abs() <= tol,
                                "{mode:?} {} {:?} dc[{j}]: {} vs {want}",
                                spec.name,
                                f.candidate,
                                rg.dc[j]
                            );
                            checked += 1;
                        }
                    }
                }
            }
        }
    }
    assert!(checked > 500, "{checked}");
}

/// The certificate's infimum is no more than `g` anywhere just after now, where a fast transient
/// (a car spinning at speed) can put a minimum between the grid's first two nodes: there the
/// minimum must be found inside, not reported at now (whose row follows `g`'s slope at `τ = 0`,
/// which the law itself breaks while `g` falls). Checked on a fine grid over the first 20 ms.
#[wasm_bindgen_test(unsupported = test)]
fn no_minimum_hides_between_now_and_the_first_node() {
    let cs = CaseStudy::default();
    let bounds = cs.bounds();
    let mut rng = SimRng::new(21);
    let (mut checked, mut inside) = (0, 0);
    for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
        for _ in 0..1500 {
            let (mut x, u, o) = random_state(&mut rng);
            // Fast and turning hard: the regime of the random-weight networks' spins.
            x[2] = rng.uniform(-3.2, 3.2);
            x[3] = rng.uniform(30.0, 60.0);
            let items = mode.items(&cs, &[o]);
            for spec in default_library() {
                let law = spec.resolve(&LawTuning::default(), &bounds, x[3], u, &[o]);
                let cert = certificate(&items, law);
                let r = cert.rollout(&x, &u);
                let mut found = vec![Vec::new()];
                for item in &items {
                    cert.minima(&r, std::slice::from_ref(item), 0.0, &mut found);
                    let h = infimum(&found[0]);
                    let g = |tau: f64| {
                        let at = Found {
                            candidate: Candidate::Interior(tau),
                            tau,
                            value: f64::NAN,
                        };
                        cert.value_generic(&r, item, &0.0, &at)
                    };
                    let fine = (0..=200)
                        .map(|k| g(1e-4 * k as f64))
                        .fold(f64::INFINITY, f64::min);
                    let scale = item_scale(item);
                    // Minima far from zero are located to a few per cent of the scale only
                    // (harmless there, see `certificates_grow_along_their_law`).
                    if fine > 0.2 * scale {
                        continue;
                    }
                    assert!(
                        h <= fine + 1e-7 * scale,
                        "{mode:?} {}: infimum {h} above g's {fine} in the first 20 ms ({x:?}, {u:?})",
                        spec.name
                    );
                    inside += usize::from(fine < g(0.0) - 1e-9 * scale);
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 200, "{checked}");
    assert!(
        inside > 0,
        "no state had a minimum just after now: the test proves nothing"
    );
}

/// The smallest `h_q / S_q` over `items` for `law` from `(x, u)` at `t = 0`.
fn score(
    items: &[Item],
    law: dcbf_core::feasibility::BackupLaw,
    x: &[f64; 4],
    u: &[f64; 2],
) -> f64 {
    let cert = certificate(items, law);
    let r = cert.rollout(x, u);
    let mut found = vec![Vec::new(); items.len()];
    cert.minima(&r, items, 0.0, &mut found);
    items
        .iter()
        .zip(&found)
        .map(|(item, f)| infimum(f) / item_scale(item))
        .fold(f64::INFINITY, f64::min)
}

/// A cruising law's certificate moves continuously with the state where the ego's coast speed
/// crosses a vehicle's behind it in the same lane. A law that kept the *current* coast speed
/// would jump there (a hair slower, the vehicle catches up after an arbitrarily long time; a
/// hair faster, never), and a step across the jump left the certificate's rows nothing to hold:
/// the cause of the last relaxed QP of the footprint soak. The library's cruising laws fix their
/// target when chosen, at least `NEAR_MARGIN` from every obstacle's speed.
#[wasm_bindgen_test(unsupported = test)]
fn cruising_certificates_are_continuous_at_a_matched_speed() {
    use dcbf_core::feasibility::{Speed, NEAR_MARGIN};
    let cs = CaseStudy::default();
    let bounds = cs.bounds();
    let tuning = LawTuning::default();
    let lag = tuning.lag * bounds.gain;
    for vx in [0.0, 4.0, 8.37395, 12.0] {
        // The vehicle 40 m behind, its disk across the ego's lane (centre 12 m below it).
        let o = Obstacle::new(-40.0, -2.0, vx);
        for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
            let items = mode.items(&cs, &[o]);
            let state = |dv: f64| ([0.0, 0.0, 0.0, vx + 0.5 + dv], [0.0, -0.5 * lag]);
            let cruising: Vec<_> = default_library()
                .into_iter()
                .filter(|s| matches!(s.speed, Speed::Near { .. }))
                .collect();
            assert_eq!(cruising.len(), 2);
            for spec in cruising {
                // Chosen at a matched coast speed (v + a / k_b = vx).
                let (x, u) = state(0.0);
                let law = spec.resolve(&tuning, &bounds, x[3], u, &[o]);
                let w = x[3] + u[1] / lag;
                assert!((w - vx).abs() < 1e-12);
                let Speed::Near { faster, .. } = spec.speed else {
                    unreachable!()
                };
                let gap = law.v_target - vx;
                if faster {
                    assert!((gap - NEAR_MARGIN).abs() < 1e-12, "{}: {gap}", spec.name);
                } else {
                    assert!(
                        (gap + NEAR_MARGIN).abs() < 1e-12 || law.v_target == 0.0,
                        "{}: {gap}",
                        spec.name
                    );
                }
                let scores: Vec<f64> = [-1e-4, -1e-6, 0.0, 1e-6, 1e-4]
                    .iter()
                    .map(|&dv| {
                        let (x, u) = state(dv);
                        score(&items, law, &x, &u)
                    })
                    .collect();
                let spread = scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                    - scores.iter().cloned().fold(f64::INFINITY, f64::min);
                assert!(
                    spread.is_finite() && spread < 1e-3,
                    "{mode:?} {} at vx {vx}: {scores:?}",
                    spec.name
                );
            }
            // The law the library used to have, targeting the current coast speed, jumps there.
            if vx > 0.0 {
                let (x, u) = state(0.0);
                let base = default_library()[4].resolve(&tuning, &bounds, x[3], u, &[o]);
                let keep = |dv: f64| {
                    let (x, u) = state(dv);
                    let law = dcbf_core::feasibility::BackupLaw {
                        v_target: x[3] + u[1] / lag,
                        ..base
                    };
                    score(&items, law, &x, &u)
                };
                let (below, above) = (keep(-1e-6), keep(1e-6));
                assert!(above - below > 0.1, "{mode:?} at vx {vx}: {below} {above}");
            }
        }
    }
}

/// The first rows of a period reuse the scan that chose the law (the same state): they are the
/// rows a fresh scan gives, bit for bit, in both modes and for random states; at any other state
/// the rows are that state's own.
#[wasm_bindgen_test(unsupported = test)]
fn the_period_start_scan_gives_the_rows_a_fresh_scan_gives() {
    let cs = CaseStudy::default();
    let mut rng = SimRng::new(21);
    let mut compared = 0;
    for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
        for _ in 0..40 {
            let (x, u, o) = random_state(&mut rng);
            let xdot = [x[3] * x[2].cos(), x[3] * x[2].sin(), 0.1, u[1]];
            let near = [x[0] + 0.5, x[1] + 0.1, x[2], x[3]];
            // The rows at `at` after the period began at `x` and, first, rows at `before`.
            let rows = |before: Option<[f64; 4]>, at: [f64; 4]| {
                let items = mode.items(&cs, &[o]);
                let config = FeasibilityConfig::default();
                let mut f = Feasibility::new(config, items, cs.wheelbase, cs.bounds());
                f.begin_period(&x, &u, 0.0, gains());
                let (mut g, mut h) = (Vec::new(), Vec::new());
                if let Some(b) = before {
                    f.append_rows(&b, &u, &xdot, 0.0, gains(), &mut g, &mut h);
                    g.clear();
                    h.clear();
                }
                f.append_rows(&at, &u, &xdot, 0.0, gains(), &mut g, &mut h);
                [g, h].concat()
            };
            for (first, second) in [
                (rows(None, x), rows(Some(near), x)),
                (rows(None, near), rows(Some(x), near)),
            ] {
                assert_eq!(first.len(), second.len(), "{mode:?} {x:?} {u:?}");
                for (a, b) in first.iter().zip(&second) {
                    assert_eq!(a.to_bits(), b.to_bits(), "{mode:?} {x:?} {u:?}");
                }
                compared += first.len();
            }
        }
    }
    assert!(compared > 100, "{compared} coefficients");
}

/// How conservative the certificate is next to the expert: the NMPC's own closed loop, from
/// starts behind the vehicle (the default sampler) and beside it (the trainer's beside family's
/// box), rides the disk at its `b ≥ 1.5` margin and leaves the certified set (the best backup
/// law's score below the rows' tolerance `−η` at some period start) in most episodes. A filter with these rows
/// therefore cannot follow the expert there, which bounds how close a model trained through them
/// can come to the expert's Conser. (the README's DAgger section). Run natively only: twelve
/// NMPC episodes per family.
#[cfg(not(target_arch = "wasm32"))]
#[test]
fn the_experts_overtakes_leave_the_certified_set_in_most_episodes() {
    use dcbf_core::integrator::{Dopri5Options, Method};
    use dcbf_core::lidar::LidarConfig;
    use dcbf_core::nmpc::NmpcConfig;
    use dcbf_core::safety::Safety;
    use dcbf_core::sampler::StartSampler;
    use dcbf_core::scenario::Scenario;
    use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
    let cs = CaseStudy::default();
    let safety = Safety::default();
    let cfg = SimConfig {
        case: cs.clone(),
        lidar: LidarConfig::default(),
        method: Method::Dopri5(Dopri5Options::default()),
        controller: Controller::Nmpc(NmpcConfig::default()),
        safety: safety.clone(),
    };
    let layer = safety.feasibility.clone().unwrap();
    let behind = StartSampler {
        max_draws: 100_000,
        safety: safety.clone(),
        ..StartSampler::default()
    };
    let beside = StartSampler {
        gap: (-15.0, 10.0),
        py: (3.8, 6.5),
        theta: (-0.3, 0.3),
        v: (6.0, 16.0),
        ..behind.clone()
    };
    for (name, sampler) in [("behind", behind), ("beside", beside)] {
        let mut rng = SimRng::new(7);
        let (mut left, mut lowest, mut min_b) = (0, f64::INFINITY, f64::INFINITY);
        for i in 0..12 {
            let sc = Scenario::new(sampler.sample(&cs, &mut rng).unwrap(), i);
            let mut sim = Simulation::new(cfg.clone(), &sc, ReferenceSpec::Zero).unwrap();
            sim.run().unwrap();
            let o = sc.start.obstacle;
            let mut worst = f64::INFINITY;
            for s in sim.samples().iter().step_by(10) {
                let (ox, oy) = o.centre_at(s.t);
                let items = safety.barrier.items(&cs, &[cs.obstacle(ox, oy, o.vx)]);
                let f = Feasibility::new(layer.clone(), items, cs.wheelbase, cs.bounds());
                worst = worst.min(f.certify(&s.x, &s.u, 0.0, gains()).score);
                min_b = min_b.min(s.b);
            }
            // Below what the rows allow (they hold the score above −η).
            left += usize::from(worst < -layer.certificate.tolerance);
            lowest = lowest.min(worst);
        }
        eprintln!(
            "{name}: {left} of 12 expert episodes leave the certified set (lowest score {lowest:.3}); the expert's min b {min_b:.3} m²"
        );
        assert!(
            min_b > 1.4 && min_b < 1.6,
            "{name}: the expert rides its margin"
        );
        assert!(left >= 8, "{name}: {left} of 12");
    }
}
