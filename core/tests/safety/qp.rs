//! Integration tests of the QP layer: solver agreement, KKT, scaling, relaxation,
//! gradients and input validation.

use dcbf_core::qp::*;
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};
use wasm_bindgen_test::wasm_bindgen_test;

/// The same problem with the safety rows' right-hand sides loosened by `s`.
fn loosened(p: &OwnedQp, s: f64) -> OwnedQp {
    let mut p = p.clone();
    for (h, k) in p.h.iter_mut().zip(&p.kinds) {
        if *k == RowKind::Safety {
            *h += s;
        }
    }
    p
}

fn unif(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    let u = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    lo + (hi - lo) * u
}

fn below(rng: &mut ChaCha8Rng, n: usize) -> usize {
    (rng.next_u64() % n as u64) as usize
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// A dCBF-like problem: n = 2, 1–2 safety rows of norm 10⁰–10³, a non-empty hard box.
fn dcbf(rng: &mut ChaCha8Rng) -> OwnedQp {
    let w = vec![unif(rng, 0.1, 10.0), unif(rng, 0.1, 10.0)];
    let y = vec![unif(rng, -5.0, 5.0), unif(rng, -5.0, 5.0)];
    let (mut g, mut h, mut kinds) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..1 + below(rng, 2) {
        let th = unif(rng, 0.0, std::f64::consts::TAU);
        let nr = 10f64.powf(unif(rng, 0.0, 3.0));
        g.extend([nr * th.cos(), nr * th.sin()]);
        h.push(nr * unif(rng, -4.0, 3.0));
        kinds.push(RowKind::Safety);
    }
    for j in 0..2 {
        let lo = unif(rng, -3.0, 3.0);
        let hi = lo + unif(rng, 0.01, 4.0);
        let mut e = [0.0; 2];
        e[j] = 1.0;
        g.extend(e);
        h.push(hi);
        e[j] = -1.0;
        g.extend(e);
        h.push(-lo);
        kinds.extend([RowKind::Hard, RowKind::Hard]);
    }
    OwnedQp {
        weights: w,
        y,
        g,
        h,
        kinds,
    }
}

/// A general problem: n in 1..=4, r in 0..=8, hard rows feasible at a random point.
fn general(rng: &mut ChaCha8Rng) -> OwnedQp {
    let n = 1 + below(rng, 4);
    let r = below(rng, 9);
    let w: Vec<f64> = (0..n).map(|_| unif(rng, 0.1, 10.0)).collect();
    let y: Vec<f64> = (0..n).map(|_| unif(rng, -3.0, 3.0)).collect();
    let x0: Vec<f64> = (0..n).map(|_| unif(rng, -2.0, 2.0)).collect();
    let (mut g, mut h, mut kinds) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..r {
        let sc = 10f64.powf(unif(rng, -1.0, 2.0));
        let row: Vec<f64> = (0..n).map(|_| sc * unif(rng, -1.0, 1.0)).collect();
        let hard = below(rng, 3) == 0;
        let off = if hard {
            dot(&row, &x0) + norm(&row) * unif(rng, 0.0, 1.0)
        } else {
            norm(&row) * unif(rng, -2.5, 1.5)
        };
        g.extend(&row);
        h.push(off);
        kinds.push(if hard { RowKind::Hard } else { RowKind::Safety });
    }
    OwnedQp {
        weights: w,
        y,
        g,
        h,
        kinds,
    }
}

fn solve_with(solver: &mut dyn QpSolver, p: &OwnedQp) -> Result<QpSolution, QpError> {
    let mut s = QpSolution::new();
    solver.solve(&p.view(), &mut s).map(|()| s)
}

fn slack_of(s: &QpSolution) -> f64 {
    match s.status {
        QpStatus::Solved => 0.0,
        QpStatus::Relaxed { slack } => slack,
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn dense_and_clarabel_agree_on_10k_random_problems() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (mut dense, mut clar) = (DenseQp::new(), ClarabelQp::new());
    let (mut out_d, mut out_c) = (QpSolution::new(), QpSolution::new());
    let (mut infeasible, mut max_dy, mut max_ds) = (0, 0.0_f64, 0.0_f64);
    for case in 0..10_000 {
        let p = if case % 10 < 7 {
            dcbf(&mut rng)
        } else {
            general(&mut rng)
        };
        dense
            .solve(&p.view(), &mut out_d)
            .unwrap_or_else(|e| panic!("dense {case}: {e} {p:?}"));
        clar.solve(&p.view(), &mut out_c)
            .unwrap_or_else(|e| panic!("clarabel {case}: {e} {p:?}"));
        assert_eq!(
            std::mem::discriminant(&out_d.status),
            std::mem::discriminant(&out_c.status),
            "case {case}: {:?} vs {:?}\n{p:?}",
            out_d.status,
            out_c.status
        );
        if let QpStatus::Relaxed { slack } = out_d.status {
            infeasible += 1;
            let ds = (slack - slack_of(&out_c)).abs() / slack.max(1.0);
            max_ds = max_ds.max(ds);
            assert!(
                ds <= 1e-7,
                "case {case}: slack {slack} vs {:?}\n{p:?}",
                out_c.status
            );
        }
        for (a, b) in out_d.yhat.iter().zip(&out_c.yhat) {
            let d = (a - b).abs() / a.abs().max(1.0);
            max_dy = max_dy.max(d);
            assert!(
                d <= 1e-7,
                "case {case}: {:?} vs {:?}\n{p:?}",
                out_d.yhat,
                out_c.yhat
            );
        }
    }
    eprintln!(
        "10k agreement: {infeasible} infeasible, max |Δŷ| = {max_dy:.3e}, max |Δs| = {max_ds:.3e}"
    );
    assert!(
        infeasible > 2_000 && infeasible < 5_000,
        "{infeasible} infeasible"
    );
}

/// Checks the KKT conditions of `sol` for `p` (safety rows loosened by `loosen`).
fn assert_kkt(p: &OwnedQp, sol: &QpSolution, loosen: f64, tol: f64, ctx: &str) {
    let n = p.n();
    let p = loosened(p, loosen);
    let yn = norm(&sol.yhat).max(1.0);
    let mut stat: Vec<f64> = (0..n)
        .map(|j| p.weights[j] * (sol.yhat[j] - p.y[j]))
        .collect();
    let scale = norm(&stat)
        + 1.0
        + (0..p.h.len())
            .map(|i| sol.lambda[i] * norm(p.row(i)))
            .sum::<f64>();
    for (i, &l) in sol.lambda.iter().enumerate() {
        let gi = p.row(i);
        let res = dot(gi, &sol.yhat) - p.h[i];
        let sc = norm(gi) * yn + p.h[i].abs();
        assert!(res <= tol * sc, "{ctx}: row {i} violated by {res}");
        assert!(l >= 0.0, "{ctx}: λ{i} = {l}");
        // Complementarity relative to the multiplier scale and the row scale.
        assert!(
            l * res.abs() <= tol * scale * sc,
            "{ctx}: complementarity row {i}"
        );
        for j in 0..n {
            stat[j] += gi[j] * l;
        }
    }
    assert!(norm(&stat) <= tol * scale, "{ctx}: stationarity {stat:?}");
}

fn loosening(sol: &QpSolution) -> f64 {
    match sol.status {
        QpStatus::Solved => 0.0,
        QpStatus::Relaxed { slack } => loosened_slack(slack),
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn kkt_conditions_hold_on_random_problems() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (mut dense, mut clar) = (DenseQp::new(), ClarabelQp::new());
    for case in 0..3_000 {
        let p = if case % 2 == 0 {
            dcbf(&mut rng)
        } else {
            general(&mut rng)
        };
        let d = solve_with(&mut dense, &p).expect("dense");
        assert_kkt(&p, &d, loosening(&d), 1e-9, &format!("dense {case}"));
        let c = solve_with(&mut clar, &p).expect("clarabel");
        assert_kkt(
            &p,
            &c,
            loosening(&c),
            1e-9,
            &format!("clarabel {case} {p:?} {c:?}"),
        );
    }
}

/// Brute force for n = 2: the KKT point among all active sets of size ≤ 2.
fn brute_force(p: &OwnedQp) -> Option<Vec<f64>> {
    let r = p.h.len();
    let mut sets: Vec<Vec<usize>> = vec![vec![]];
    sets.extend((0..r).map(|i| vec![i]));
    for i in 0..r {
        sets.extend((i + 1..r).map(|j| vec![i, j]));
    }
    let mut best: Option<(f64, Vec<f64>)> = None;
    for set in sets {
        // (G_A H⁻¹ G_Aᵀ) λ = G_A y − h_A ; ŷ = y − H⁻¹ G_Aᵀ λ.
        let k = set.len();
        let s = |a: usize, b: usize| -> f64 {
            (0..2)
                .map(|j| p.row(set[a])[j] * p.row(set[b])[j] / p.weights[j])
                .sum()
        };
        let rhs: Vec<f64> = set.iter().map(|&i| dot(p.row(i), &p.y) - p.h[i]).collect();
        let lam = match k {
            0 => vec![],
            1 => vec![rhs[0] / s(0, 0)],
            _ => {
                let det = s(0, 0) * s(1, 1) - s(0, 1) * s(1, 0);
                if det.abs() <= 1e-12 * s(0, 0) * s(1, 1) {
                    continue;
                }
                vec![
                    (rhs[0] * s(1, 1) - rhs[1] * s(0, 1)) / det,
                    (rhs[1] * s(0, 0) - rhs[0] * s(1, 0)) / det,
                ]
            }
        };
        if lam.iter().any(|&l| l < 0.0) {
            continue;
        }
        let mut yh = p.y.clone();
        for (a, &i) in set.iter().enumerate() {
            for ((yj, gj), wj) in yh.iter_mut().zip(p.row(i)).zip(&p.weights) {
                *yj -= gj * lam[a] / wj;
            }
        }
        let feasible =
            (0..r).all(|i| dot(p.row(i), &yh) - p.h[i] <= 1e-12 * (norm(p.row(i)) + p.h[i].abs()));
        let obj: f64 = (0..2)
            .map(|j| 0.5 * p.weights[j] * (yh[j] - p.y[j]).powi(2))
            .sum();
        if feasible && best.as_ref().is_none_or(|(b, _)| obj < *b) {
            best = Some((obj, yh));
        }
    }
    best.map(|(_, y)| y)
}

#[wasm_bindgen_test(unsupported = test)]
fn scaled_safety_row_matches_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut dense = DenseQp::new();
    let mut checked = 0;
    for _ in 0..2_000 {
        let th = unif(&mut rng, 0.0, std::f64::consts::TAU);
        let p = OwnedQp {
            weights: vec![unif(&mut rng, 0.1, 10.0), unif(&mut rng, 0.1, 10.0)],
            y: vec![unif(&mut rng, -2.0, 2.0), unif(&mut rng, -2.0, 2.0)],
            g: vec![
                1e3 * th.cos(),
                1e3 * th.sin(),
                1.0,
                0.0,
                -1.0,
                0.0,
                0.0,
                1.0,
                0.0,
                -1.0,
            ],
            h: vec![1e3 * unif(&mut rng, -0.9, 0.9), 1.0, 1.0, 1.0, 1.0],
            kinds: vec![
                RowKind::Safety,
                RowKind::Hard,
                RowKind::Hard,
                RowKind::Hard,
                RowKind::Hard,
            ],
        };
        let d = solve_with(&mut dense, &p).expect("dense");
        assert_eq!(d.status, QpStatus::Solved, "{p:?}");
        let b = brute_force(&p).expect("feasible problem has a KKT point");
        for (x, y) in d.yhat.iter().zip(&b) {
            assert!(
                (x - y).abs() <= 1e-10 * y.abs().max(1.0),
                "{:?} vs {b:?}\n{p:?}",
                d.yhat
            );
        }
        checked += 1;
    }
    assert_eq!(checked, 2_000);
}

/// A problem with `active` rows clearly active (λ ≫ 0) and two rows clearly slack.
fn nondegenerate(rng: &mut ChaCha8Rng, n: usize, active: usize) -> OwnedQp {
    loop {
        let w: Vec<f64> = (0..n).map(|_| unif(rng, 0.3, 3.0)).collect();
        // Pick the solution and multipliers, then y from stationarity.
        let yhat: Vec<f64> = (0..n).map(|_| unif(rng, -1.0, 1.0)).collect();
        let (mut g, mut h, mut kinds) = (Vec::new(), Vec::new(), Vec::new());
        let mut yy = yhat.clone();
        for i in 0..active + 2 {
            let sc = 10f64.powf(unif(rng, -0.5, 1.0));
            let row: Vec<f64> = (0..n).map(|_| sc * unif(rng, -1.0, 1.0)).collect();
            if i < active {
                let lam = unif(rng, 0.5, 2.0) / norm(&row);
                for j in 0..n {
                    yy[j] += row[j] * lam / w[j];
                }
                h.push(dot(&row, &yhat));
            } else {
                h.push(dot(&row, &yhat) + norm(&row) * unif(rng, 0.5, 1.5));
            }
            g.extend(&row);
            kinds.push(if i % 2 == 0 {
                RowKind::Safety
            } else {
                RowKind::Hard
            });
        }
        let p = OwnedQp {
            weights: w,
            y: yy,
            g,
            h,
            kinds,
        };
        // Reject ill-conditioned active sets.
        let mut s = QpSolution::new();
        if DenseQp::new().solve(&p.view(), &mut s).is_ok()
            && s.status == QpStatus::Solved
            && s.active.iter().filter(|&&a| a).count() == active
            && (0..n).all(|j| (s.yhat[j] - yhat[j]).abs() < 1e-8)
        {
            return p;
        }
    }
}

fn fd_check(p: &OwnedQp, c: &[f64], ctx: &str) {
    fd_check_with_floor(p, c, ctx, 1e-3);
}

/// `fd_check` with the absolute floor of the tolerance at `floor` times 1e-5 times the largest
/// gradient component.
fn fd_check_with_floor(p: &OwnedQp, c: &[f64], ctx: &str, floor: f64) {
    fd_check_except(p, c, ctx, floor, |_, _| false);
}

/// [`fd_check_with_floor`] skipping the entries `skip(field, k)` says.
fn fd_check_except(
    p: &OwnedQp,
    c: &[f64],
    ctx: &str,
    floor: f64,
    skip: impl Fn(&str, usize) -> bool,
) {
    let mut dense = DenseQp::new();
    let loss = |q: &OwnedQp| -> f64 {
        let mut d = DenseQp::new();
        dot(&solve_with(&mut d, q).expect("fd solve").yhat, c)
    };
    let sol = solve_with(&mut dense, p).expect("solve");
    let mut grad = QpGrad::new();
    backward(&p.view(), &sol, c, &mut grad).expect("backward");
    let scale = [&grad.dy, &grad.dg, &grad.dh, &grad.dweights]
        .iter()
        .flat_map(|v| v.iter())
        .fold(0.0_f64, |m, v| m.max(v.abs()));
    type Field = fn(&mut OwnedQp) -> &mut Vec<f64>;
    let fields: [(&str, Field, &Vec<f64>); 4] = [
        ("y", |q| &mut q.y, &grad.dy),
        ("g", |q| &mut q.g, &grad.dg),
        ("h", |q| &mut q.h, &grad.dh),
        ("w", |q| &mut q.weights, &grad.dweights),
    ];
    for (name, field, an) in fields {
        for (k, &an_k) in an.iter().enumerate() {
            if skip(name, k) {
                continue;
            }
            let mut q = p.clone();
            let x = field(&mut q)[k];
            let eps = 1e-6 * x.abs().max(1.0);
            field(&mut q)[k] = x + eps;
            let up = loss(&q);
            field(&mut q)[k] = x - eps;
            let dn = loss(&q);
            let fd = (up - dn) / (2.0 * eps);
            let err = (an_k - fd).abs();
            assert!(
                err <= 1e-5 * fd.abs().max(floor * scale),
                "{ctx}: d{name}[{k}] analytic {an_k} vs fd {fd}\n{p:?}"
            );
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn backward_matches_central_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for n in 2..=3 {
        for active in 0..=2 {
            for rep in 0..30 {
                let p = nondegenerate(&mut rng, n, active);
                let c: Vec<f64> = (0..n).map(|_| unif(&mut rng, -1.0, 1.0)).collect();
                fd_check(&p, &c, &format!("n={n} active={active} rep={rep}"));
            }
        }
    }
}

fn grad_of(p: &OwnedQp, c: &[f64]) -> QpGrad {
    let sol = solve_with(&mut DenseQp::new(), p).expect("solve");
    let mut grad = QpGrad::new();
    backward(&p.view(), &sol, c, &mut grad).expect("backward");
    for v in [&grad.dy, &grad.dg, &grad.dh, &grad.dweights] {
        assert!(v.iter().all(|x| x.is_finite()), "{grad:?}");
    }
    grad
}

#[wasm_bindgen_test(unsupported = test)]
fn degenerate_active_sets_give_finite_gradients() {
    let hard2 = vec![RowKind::Hard; 2];
    // Active with λ = 0: y on the boundary.
    let weak = OwnedQp {
        weights: vec![1.0, 2.0],
        y: vec![1.0, 0.5],
        g: vec![1.0, 0.0],
        h: vec![1.0],
        kinds: vec![RowKind::Safety],
    };
    let g = grad_of(&weak, &[1.0, 1.0]);
    assert!(
        g.dy.iter().all(|v| (v - 1.0).abs() < 1e-12),
        "weakly active row is treated as inactive: {:?}",
        g.dy
    );
    // Two identical active rows: ŷ = (1, y₂), so ∂L/∂y = (0, c₂).
    let twin = OwnedQp {
        weights: vec![1.0, 1.0],
        y: vec![2.0, 0.5],
        g: vec![1.0, 0.0, 1.0, 0.0],
        h: vec![1.0, 1.0],
        kinds: hard2.clone(),
    };
    let g = grad_of(&twin, &[1.0, 1.0]);
    assert!(
        g.dy[0].abs() < 1e-8 && (g.dy[1] - 1.0).abs() < 1e-8,
        "{:?}",
        g.dy
    );
    // Scaled duplicate of a row (norms 1 and 1e3).
    let scaled_twin = OwnedQp {
        g: vec![1.0, 0.0, 1e3, 0.0],
        h: vec![1.0, 1e3],
        ..twin.clone()
    };
    let g = grad_of(&scaled_twin, &[1.0, 1.0]);
    assert!(
        g.dy[0].abs() < 1e-8 && (g.dy[1] - 1.0).abs() < 1e-8,
        "{:?}",
        g.dy
    );
    // Three active rows through one point in 2-D.
    let three = OwnedQp {
        weights: vec![1.0, 3.0],
        y: vec![1.0, 1.0],
        g: vec![1.0, 0.0, 0.0, 1.0, 1.0, 1.0],
        h: vec![0.0, 0.0, 0.0],
        kinds: vec![RowKind::Safety, RowKind::Hard, RowKind::Safety],
    };
    let sol = solve_with(&mut DenseQp::new(), &three).expect("solve");
    assert!(norm(&sol.yhat) < 1e-12);
    let g = grad_of(&three, &[0.3, -0.7]);
    assert!(norm(&g.dy) < 1e-6, "ŷ is pinned at the vertex: {:?}", g.dy);
    // The same through clarabel's solution.
    let sol = solve_with(&mut ClarabelQp::new(), &three).expect("solve");
    let mut grad = QpGrad::new();
    backward(&three.view(), &sol, &[0.3, -0.7], &mut grad).expect("backward");
    assert!(grad.dg.iter().chain(&grad.dy).all(|v| v.is_finite()));
}

fn base() -> OwnedQp {
    OwnedQp {
        weights: vec![1.0, 2.0],
        y: vec![0.5, -0.5],
        g: vec![1.0, 1.0, -1.0, 0.0],
        h: vec![0.2, 1.0],
        kinds: vec![RowKind::Safety, RowKind::Hard],
    }
}

fn both(p: &OwnedQp) -> [Result<QpSolution, QpError>; 2] {
    [
        solve_with(&mut DenseQp::new(), p),
        solve_with(&mut ClarabelQp::new(), p),
    ]
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_inputs_give_typed_errors() {
    let cases: Vec<(OwnedQp, QpError)> = vec![
        (
            OwnedQp {
                y: vec![0.0],
                ..base()
            },
            QpError::Dimension {
                what: "y",
                expected: 2,
                found: 1,
            },
        ),
        (
            OwnedQp {
                g: vec![1.0; 3],
                ..base()
            },
            QpError::Dimension {
                what: "g",
                expected: 4,
                found: 3,
            },
        ),
        (
            OwnedQp {
                kinds: vec![RowKind::Hard],
                ..base()
            },
            QpError::Dimension {
                what: "kinds",
                expected: 2,
                found: 1,
            },
        ),
        (
            OwnedQp {
                weights: vec![],
                y: vec![],
                g: vec![],
                ..base()
            },
            QpError::NoVariables,
        ),
        (
            OwnedQp {
                weights: vec![1.0, 0.0],
                ..base()
            },
            QpError::NonPositiveWeight {
                index: 1,
                value: 0.0,
            },
        ),
        (
            OwnedQp {
                weights: vec![-3.0, 1.0],
                ..base()
            },
            QpError::NonPositiveWeight {
                index: 0,
                value: -3.0,
            },
        ),
        (
            OwnedQp {
                g: vec![1.0, 1.0, -1.0, 0.0, 1.0, 0.0],
                h: vec![0.2, -1.0, -1.0],
                kinds: vec![RowKind::Safety, RowKind::Hard, RowKind::Hard],
                ..base()
            },
            QpError::HardRowsInfeasible { row: None },
        ),
        (
            OwnedQp {
                g: vec![1.0, 1.0, 0.0, 0.0],
                h: vec![0.2, -1.0],
                ..base()
            },
            QpError::HardRowsInfeasible { row: Some(1) },
        ),
    ];
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for what in ["weights", "y", "g", "h"] {
            let mut p = base();
            let v = match what {
                "weights" => &mut p.weights,
                "y" => &mut p.y,
                "g" => &mut p.g,
                _ => &mut p.h,
            };
            let index = v.len() - 1;
            v[index] = bad;
            for r in both(&p) {
                assert_eq!(r.unwrap_err(), QpError::NonFinite { what, index });
            }
        }
    }
    for (p, want) in cases {
        for r in both(&p) {
            let got = r.unwrap_err();
            match (&got, &want) {
                (QpError::HardRowsInfeasible { .. }, QpError::HardRowsInfeasible { row: None }) => {
                }
                _ => assert_eq!(got, want, "{p:?}"),
            }
        }
    }
    let mut big = base();
    big.weights = vec![1.0; 9];
    big.y = vec![0.0; 9];
    big.g = vec![1.0; 18];
    assert_eq!(
        solve_with(&mut DenseQp::new(), &big).unwrap_err(),
        QpError::TooLarge { n: 9, rows: 2 }
    );
    assert!(solve_with(&mut ClarabelQp::new(), &big).is_ok());
    let sol = solve_with(&mut DenseQp::new(), &base()).expect("solve");
    let mut grad = QpGrad::new();
    assert_eq!(
        backward(&base().view(), &sol, &[1.0], &mut grad).unwrap_err(),
        QpError::Dimension {
            what: "grad_yhat",
            expected: 2,
            found: 1
        }
    );
    assert_eq!(
        backward(&base().view(), &sol, &[1.0, f64::NAN], &mut grad).unwrap_err(),
        QpError::NonFinite {
            what: "grad_yhat",
            index: 1
        }
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn garbage_never_panics_or_returns_nan() {
    const POOL: [f64; 14] = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        1e300,
        -1e300,
        1e-300,
        -1e-300,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        3.7,
        -2.2,
        f64::MIN_POSITIVE,
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let pick = |rng: &mut ChaCha8Rng| {
        if below(rng, 3) == 0 {
            POOL[below(rng, POOL.len())]
        } else {
            unif(rng, -5.0, 5.0)
        }
    };
    let (mut oks, mut errs) = (0, 0);
    for _ in 0..3_000 {
        let n = 1 + below(&mut rng, 3);
        let r = below(&mut rng, 5);
        let len = |rng: &mut ChaCha8Rng, l: usize| if below(rng, 20) == 0 { l + 1 } else { l };
        let (lw, ly, lg, lh) = (
            len(&mut rng, n),
            len(&mut rng, n),
            len(&mut rng, r * n),
            len(&mut rng, r),
        );
        let p = OwnedQp {
            weights: (0..lw).map(|_| pick(&mut rng).abs()).collect(),
            y: (0..ly).map(|_| pick(&mut rng)).collect(),
            g: (0..lg).map(|_| pick(&mut rng)).collect(),
            h: (0..lh).map(|_| pick(&mut rng)).collect(),
            kinds: (0..r)
                .map(|i| {
                    if i % 2 == 0 {
                        RowKind::Safety
                    } else {
                        RowKind::Hard
                    }
                })
                .collect(),
        };
        for res in both(&p) {
            match res {
                Ok(s) => {
                    oks += 1;
                    assert!(
                        s.yhat.iter().chain(&s.lambda).all(|v| v.is_finite()),
                        "{p:?} {s:?}"
                    );
                    let mut grad = QpGrad::new();
                    if backward(&p.view(), &s, &vec![1.0; n], &mut grad).is_ok() {
                        assert!(grad
                            .dg
                            .iter()
                            .chain(&grad.dy)
                            .chain(&grad.dh)
                            .all(|v| v.is_finite()));
                    }
                }
                Err(_) => errs += 1,
            }
        }
    }
    eprintln!("garbage: {oks} Ok, {errs} Err");
    assert!(oks > 500);
}

#[wasm_bindgen_test(unsupported = test)]
fn relaxed_solution_has_minimal_slack() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut dense, mut clar) = (DenseQp::new(), ClarabelQp::new());
    let mut relaxed = 0;
    while relaxed < 300 {
        let p = dcbf(&mut rng);
        let d = solve_with(&mut dense, &p).expect("dense");
        let QpStatus::Relaxed { slack } = d.status else {
            continue;
        };
        relaxed += 1;
        assert!(slack > 0.0);
        for i in 0..p.h.len() {
            let res = dot(p.row(i), &d.yhat) - p.h[i];
            let tol = 1e-12 * (norm(p.row(i)) * norm(&d.yhat).max(1.0) + p.h[i].abs());
            match p.kinds[i] {
                RowKind::Hard => assert!(res <= tol, "hard row {i} violated by {res}"),
                RowKind::Safety => assert!(res <= loosened_slack(slack) + tol, "safety row {i}"),
            }
        }
        // Slightly less slack is infeasible, slightly more is feasible, for the other solver.
        let below_s = solve_with(&mut clar, &loosened(&p, slack * (1.0 - 1e-4))).expect("clarabel");
        assert!(
            matches!(below_s.status, QpStatus::Relaxed { .. }),
            "{p:?} s*={slack}"
        );
        let above_s = solve_with(&mut clar, &loosened(&p, slack * (1.0 + 1e-4))).expect("clarabel");
        assert_eq!(above_s.status, QpStatus::Solved, "{p:?} s*={slack}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn solution_buffers_are_reused() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut dense = DenseQp::new();
    let mut out = QpSolution::new();
    let p = dcbf(&mut rng);
    dense.solve(&p.view(), &mut out).expect("solve");
    let ptrs = (out.yhat.as_ptr(), out.lambda.as_ptr(), out.active.as_ptr());
    for _ in 0..10 {
        let q = dcbf(&mut rng);
        if q.h.len() == p.h.len() {
            dense.solve(&q.view(), &mut out).expect("solve");
            assert_eq!(
                ptrs,
                (out.yhat.as_ptr(), out.lambda.as_ptr(), out.active.as_ptr())
            );
        }
    }
}

/// The relaxed solution is differentiated as the whole layer computes it: the slack `s*` of
/// phase 1 moves with the data too (its LP sensitivity), not only phase 2.
#[wasm_bindgen_test(unsupported = test)]
fn backward_of_relaxed_solutions_matches_central_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut dense = DenseQp::new();
    let mut checked = 0;
    while checked < 200 {
        let p = dcbf(&mut rng);
        let Ok(sol) = solve_with(&mut dense, &p) else {
            continue;
        };
        let QpStatus::Relaxed { slack } = sol.status else {
            continue;
        };
        // Skip near-degenerate vertices, where the derivative is one-sided.
        if slack < 1e-3 {
            continue;
        }
        let c: Vec<f64> = (0..p.y.len()).map(|_| unif(&mut rng, -1.0, 1.0)).collect();
        // Phase 2 runs in the polytope loosened by s*·1e-6 + 1e-9 around the LP's vertex, which
        // moves ŷ at that order: the absolute floor is 1e-5 of the largest component.
        fd_check_with_floor(&p, &c, &format!("relaxed #{checked} s*={slack}"), 1.0);
        checked += 1;
    }
}

/// A relaxed solve whose slack's LP has a degenerate optimum: the slack is set by a safety row
/// and a hard bound that both act on `ŷ_0` alone, so `ŷ_1` is free along an edge, and the
/// candidate vertex completed by a third row (whose multiplier is zero) violates another row.
/// An optimal dual still gives the slack's sensitivity. (The rows are a footprint + feasibility
/// QP of the trainer's sequence check: four corner rows, the bound box, four certificate rows.)
/// The `ŷ_1` coefficients of the rows that act on `ŷ_0` alone are skipped: giving the tight row a
/// `ŷ_1` term tilts it along the optimal edge, where `s*` has a kink (its one-sided derivatives
/// are the edge's two ends), so central differences average two slopes there.
#[wasm_bindgen_test(unsupported = test)]
fn backward_of_a_relaxed_solve_at_a_degenerate_slack_optimum() {
    let p = OwnedQp {
        weights: vec![1.0, 1.0],
        y: vec![-0.4274832623212136, -3.9148291648729394],
        g: vec![
            -677.4041554640671,
            0.0,
            -136.307402703247,
            0.0,
            136.30740270324702,
            0.0,
            677.4041554640672,
            0.0,
            1.0,
            0.0,
            -1.0,
            0.0,
            0.0,
            1.0,
            0.0,
            -1.0,
            -3348.0580941104445,
            32.75868664323735,
            -3073.3894484172242,
            33.32933846059134,
            -2646.782335526163,
            43.616843668022476,
            -2372.113689832942,
            44.18749548537646,
        ],
        h: vec![
            183.1890460106593,
            -115.07236546263934,
            835.8092053008386,
            537.5477938275401,
            0.4804615089720199,
            0.5175384910279801,
            3.6911282931298937,
            4.292871706870106,
            212.09613726366405,
            -538.3636779048381,
            206.43805562300258,
            -544.0217595454998,
        ],
        kinds: [
            [RowKind::Safety; 4],
            [RowKind::Hard; 4],
            [RowKind::Safety; 4],
        ]
        .concat(),
    };
    let sol = solve_with(&mut DenseQp::new(), &p).unwrap();
    let QpStatus::Relaxed { slack } = sol.status else {
        panic!("the problem must relax: {:?}", sol.status);
    };
    assert!((slack - 49.5819).abs() < 1e-3, "{slack}");
    for c in [[1.0, 0.0], [0.0, 1.0], [0.6, -0.8]] {
        fd_check_except(&p, &c, "degenerate slack optimum", 1.0, |field, k| {
            field == "g" && p.g[k] == 0.0
        });
    }
}
