//! The HOCBF chain: generic (Taylor mode + dual numbers) against the hand-derived bicycle path,
//! against finite differences, the relative degree, and bad input.

use crate::common::{close, random_params, random_point};
use dcbf_core::hocbf::{relative_degree, HocbfError};
use dcbf_core::prelude::*;
use dcbf_core::rng::SimRng;
use wasm_bindgen_test::wasm_bindgen_test;

fn case(obstacle: Obstacle) -> (BicycleDisk, GenericHocbf<Bicycle, DiskBarrier>) {
    let disk = DiskBarrier::new(obstacle, 15.5, 12.0);
    (
        BicycleDisk::new(Bicycle::default(), vec![disk]),
        GenericHocbf::new(Bicycle::default(), vec![disk]),
    )
}

#[wasm_bindgen_test(unsupported = test)]
fn fast_path_equals_generic_chain_values_and_gradients() {
    let mut rng = SimRng::new(11);
    let (mut rf, mut rg) = (DcbfRow::default(), DcbfRow::default());
    let (mut gf, mut gg) = (DcbfRowGrad::default(), DcbfRowGrad::default());
    for _ in 0..300 {
        let (x, u, obstacle, t) = random_point(&mut rng);
        let params = random_params(&mut rng);
        let (fast, generic) = case(obstacle);
        fast.row_with_grad(0, &params, &x, &u, t, &mut rf, &mut gf)
            .unwrap();
        generic
            .row_with_grad(0, &params, &x, &u, t, &mut rg, &mut gg)
            .unwrap();
        for (a, b) in rf.psi.iter().zip(&rg.psi) {
            assert!(close(*a, *b, 1e-10), "psi {a} vs {b}");
        }
        for (a, b) in rf.a.iter().zip(&rg.a) {
            assert!(close(*a, *b, 1e-10), "a {a} vs {b}");
        }
        assert!(close(rf.c, rg.c, 1e-10), "c {} vs {}", rf.c, rg.c);
        assert_eq!(gf.n_vars, 9);
        assert_eq!(gg.n_vars, 9);
        for (j, (a, b)) in gf.da.iter().zip(&gg.da).enumerate() {
            assert!(close(*a, *b, 1e-10), "da[{j}] {a} vs {b}");
        }
        for (j, (a, b)) in gf.dc.iter().zip(&gg.dc).enumerate() {
            assert!(close(*a, *b, 1e-10), "dc[{j}] {a} vs {b}");
        }
        // The value-only path of both gives the same row as the gradient path.
        let mut r = DcbfRow::default();
        generic.row(0, &params, &x, &u, t, &mut r).unwrap();
        assert_eq!(r.psi.len(), 3);
        assert!(close(r.c, rg.c, 1e-12));
        fast.row(0, &params, &x, &u, t, &mut r).unwrap();
        assert!(close(r.c, rf.c, 1e-12));
    }
}

/// Integrates the bicycle with `u(t) = u0 + udot·t` exactly enough (RK4, tiny steps) to take
/// time derivatives of ψ by central differences.
fn flow(x: &[f64; 4], u0: &[f64; 2], udot: &[f64; 2], tau: f64) -> ([f64; 4], [f64; 2]) {
    let bike = Bicycle::default();
    let n = 200;
    let h = tau / n as f64;
    let mut z = [x[0], x[1], x[2], x[3], u0[0], u0[1]];
    let f = |z: &[f64; 6]| {
        let mut d = [0.0; 4];
        bike.h(&z[..4], &z[4..], &mut d);
        [d[0], d[1], d[2], d[3], udot[0], udot[1]]
    };
    let add =
        |z: &[f64; 6], k: &[f64; 6], s: f64| std::array::from_fn::<f64, 6, _>(|i| z[i] + s * k[i]);
    for _ in 0..n {
        let k1 = f(&z);
        let k2 = f(&add(&z, &k1, h / 2.0));
        let k3 = f(&add(&z, &k2, h / 2.0));
        let k4 = f(&add(&z, &k3, h));
        z = std::array::from_fn(|i| z[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    }
    ([z[0], z[1], z[2], z[3]], [z[4], z[5]])
}

#[wasm_bindgen_test(unsupported = test)]
fn chain_matches_finite_differences_along_the_flow() {
    let mut rng = SimRng::new(5);
    let mut row = DcbfRow::default();
    let mut worst = [0.0f64; 3];
    for _ in 0..50 {
        let (x, u, obstacle, t) = random_point(&mut rng);
        let params = random_params(&mut rng);
        let udot = [rng.uniform(-0.5, 0.5), rng.uniform(-3.0, 3.0)];
        let (fast, _) = case(obstacle);
        let eps = 1e-4;
        let psi_at = |tau: f64| {
            let (xs, us) = flow(&x, &u, &udot, tau);
            let mut r = DcbfRow::default();
            fast.row(0, &params, &xs, &us, t + tau, &mut r).unwrap();
            r.psi
        };
        let (plus, minus) = (psi_at(eps), psi_at(-eps));
        fast.row(0, &params, &x, &u, t, &mut row).unwrap();
        // ψ1 = ψ̇0 + p1 ψ0,  ψ2 = ψ̇1 + p2 ψ1,  ψ3 = a·u̇ + c = ψ̇2 + ϑp ψ2.
        let checks = [
            (
                (plus[0] - minus[0]) / (2.0 * eps) + params.p[0] * row.psi[0],
                row.psi[1],
            ),
            (
                (plus[1] - minus[1]) / (2.0 * eps) + params.p[1] * row.psi[1],
                row.psi[2],
            ),
            (
                (plus[2] - minus[2]) / (2.0 * eps) + params.theta_p * row.psi[2],
                row.psi_next(&udot),
            ),
        ];
        for (i, (fd, exact)) in checks.iter().enumerate() {
            let rel = (fd - exact).abs() / 1f64.max(exact.abs());
            worst[i] = worst[i].max(rel);
            assert!(rel < 1e-6, "psi{} fd {fd} vs {exact}", i + 1);
        }
    }
    eprintln!("finite differences of psi1, psi2, psi3 (relative): {worst:?}");
}

#[wasm_bindgen_test(unsupported = test)]
fn row_gradients_match_central_differences() {
    let mut rng = SimRng::new(9);
    let (mut row, mut grad) = (DcbfRow::default(), DcbfRowGrad::default());
    for _ in 0..50 {
        let (x, u, obstacle, t) = random_point(&mut rng);
        let params = random_params(&mut rng);
        let (fast, _) = case(obstacle);
        fast.row_with_grad(0, &params, &x, &u, t, &mut row, &mut grad)
            .unwrap();
        let base: Vec<f64> = x
            .iter()
            .chain(&u)
            .chain(&params.p)
            .chain([&params.theta_p])
            .copied()
            .collect();
        let eval = |w: &[f64]| {
            let mut r = DcbfRow::default();
            let p = HocbfParams::new(vec![w[6], w[7]], w[8]);
            fast.row(0, &p, &w[..4], &w[4..6], t, &mut r).unwrap();
            (r.a, r.c)
        };
        for j in 0..9 {
            let h = 1e-6 * 1f64.max(base[j].abs());
            let (mut wp, mut wm) = (base.clone(), base.clone());
            wp[j] += h;
            wm[j] -= h;
            let ((ap, cp), (am, cm)) = (eval(&wp), eval(&wm));
            let fd_c = (cp - cm) / (2.0 * h);
            assert!(
                close(fd_c, grad.dc[j], 1e-5),
                "dc/dw{j}: fd {fd_c} vs {}",
                grad.dc[j]
            );
            for k in 0..2 {
                let fd_a = (ap[k] - am[k]) / (2.0 * h);
                assert!(
                    close(fd_a, grad.da[k * 9 + j], 1e-5),
                    "da{k}/dw{j}: fd {fd_a} vs {}",
                    grad.da[k * 9 + j]
                );
            }
        }
    }
}

/// A non-affine chain of integrators, `ẋ1 = x2, ẋ2 = x3, ẋ3 = tanh(u) + u³/10`: a position
/// barrier has relative degree 3.
#[derive(Clone, Copy, Debug)]
struct TripleIntegrator;

impl ControlSystem for TripleIntegrator {
    fn nx(&self) -> usize {
        3
    }
    fn nu(&self) -> usize {
        1
    }
    fn h<S: Real>(&self, x: &[S], u: &[S], xdot: &mut [S]) {
        xdot[0] = x[1].clone();
        xdot[1] = x[2].clone();
        xdot[2] = u[0].tanh() + u[0].powi(3) / 10.0;
    }
}

/// `b = x1 − (1 + 0.3 sin t)`: stay above a moving floor.
#[derive(Clone, Copy, Debug)]
struct MovingFloor;

impl Barrier for MovingFloor {
    fn b<S: Real>(&self, x: &[S], t: &S) -> S {
        x[0].clone() - (t.sin() * 0.3 + 1.0)
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn relative_degree_is_found_where_u_first_appears() {
    let disk = DiskBarrier::new(Obstacle::new(0.0, 0.0, 10.0), 15.5, 12.0);
    let rd = relative_degree(
        &Bicycle::default(),
        &disk,
        &[-30.0, 0.0, 0.05, 20.0],
        &[0.1, 0.5],
        0.0,
        5,
    );
    assert_eq!(rd, Ok(Some(2)));
    let rd = relative_degree(
        &SteeredUnicycle::default(),
        &disk,
        &[-30.0, 0.0, 0.05],
        &[20.0, 0.1],
        0.0,
        5,
    );
    assert_eq!(rd, Ok(Some(1)));
    let rd = relative_degree(
        &TripleIntegrator,
        &MovingFloor,
        &[2.0, 0.1, -0.2],
        &[0.3],
        0.5,
        6,
    );
    assert_eq!(rd, Ok(Some(3)));
    // A barrier that never sees u within the search.
    let rd = relative_degree(
        &TripleIntegrator,
        &MovingFloor,
        &[2.0, 0.1, -0.2],
        &[0.3],
        0.5,
        2,
    );
    assert_eq!(rd, Ok(None));
    // Building the chain with the wrong relative degree is an error naming where u appeared.
    let generic = GenericHocbf::new(Bicycle::default(), vec![disk]);
    let mut row = DcbfRow::default();
    let p3 = HocbfParams::new(vec![2.0, 2.0, 2.0], 2.0);
    let err = generic.row(
        0,
        &p3,
        &[-30.0, 0.0, 0.05, 20.0],
        &[0.1, 0.5],
        0.0,
        &mut row,
    );
    assert_eq!(err, Err(HocbfError::RelativeDegree { given: 3, found: 2 }));
}

/// Any relative degree: m = 1 (unicycle) and m = 3 (triple integrator, time-varying barrier)
/// against finite differences of the generic chain's own ψ along the flow.
#[wasm_bindgen_test(unsupported = test)]
fn generic_chain_for_relative_degree_one_and_three() {
    // m = 3: ψ4 = a·u̇ + c must equal dψ3/dt + ϑp ψ3 along x(t), u(t) = u0 + u̇ t.
    let chain = GenericHocbf::new(TripleIntegrator, vec![MovingFloor]);
    let params = HocbfParams::new(vec![1.5, 2.0, 2.5], 3.0);
    let (x0, u0, udot, t0) = ([2.0, 0.1, -0.2], 0.3, 0.7, 0.4);
    let state_at = |tau: f64| {
        // exact solution of the chain of integrators under u(t) = u0 + u̇ t by fine RK4
        let n = 400;
        let h = tau / n as f64;
        let f = |z: &[f64; 4]| {
            let u: f64 = z[3];
            [z[1], z[2], u.tanh() + u.powi(3) / 10.0, udot]
        };
        let mut z = [x0[0], x0[1], x0[2], u0];
        for _ in 0..n {
            let k1 = f(&z);
            let k2 = f(&std::array::from_fn(|i| z[i] + h / 2.0 * k1[i]));
            let k3 = f(&std::array::from_fn(|i| z[i] + h / 2.0 * k2[i]));
            let k4 = f(&std::array::from_fn(|i| z[i] + h * k3[i]));
            z = std::array::from_fn(|i| {
                z[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
        z
    };
    let psi_at = |tau: f64| {
        let z = state_at(tau);
        let mut r = DcbfRow::default();
        chain
            .row(0, &params, &z[..3], &z[3..], t0 + tau, &mut r)
            .unwrap();
        r
    };
    let eps = 1e-4;
    let (plus, minus, at) = (psi_at(eps), psi_at(-eps), psi_at(0.0));
    for i in 0..3 {
        let fd = (plus.psi[i] - minus.psi[i]) / (2.0 * eps) + params.p[i] * at.psi[i];
        assert!(
            close(fd, at.psi[i + 1], 1e-6),
            "m=3 psi{}: {fd} vs {}",
            i + 1,
            at.psi[i + 1]
        );
    }
    let fd = (plus.psi[3] - minus.psi[3]) / (2.0 * eps) + params.theta_p * at.psi[3];
    assert!(
        close(fd, at.psi_next(&[udot]), 1e-6),
        "m=3 psi4: {fd} vs {}",
        at.psi_next(&[udot])
    );

    // m = 1 for the unicycle: ψ1 = ḃ + p1 b depends on u; ψ2 = a·u̇ + c.
    let disk = DiskBarrier::new(Obstacle::new(0.0, 0.0, 10.0), 15.5, 12.0);
    let chain = GenericHocbf::new(SteeredUnicycle::default(), vec![disk]);
    let params = HocbfParams::new(vec![2.0], 2.0);
    let (x, u, udot) = ([-30.0, 1.0, 0.1], [18.0, 0.2], [1.5, -0.3]);
    let (mut row, mut grad) = (DcbfRow::default(), DcbfRowGrad::default());
    chain
        .row_with_grad(0, &params, &x, &u, 0.2, &mut row, &mut grad)
        .unwrap();
    assert_eq!(grad.n_vars, 3 + 2 + 1 + 1);
    let uni = SteeredUnicycle::default();
    let step = |tau: f64| {
        let n = 200;
        let h = tau / n as f64;
        let mut z = [x[0], x[1], x[2], u[0], u[1]];
        let f = |z: &[f64; 5]| {
            let mut d = [0.0; 3];
            uni.h(&z[..3], &z[3..], &mut d);
            [d[0], d[1], d[2], udot[0], udot[1]]
        };
        for _ in 0..n {
            let k1 = f(&z);
            let k2 = f(&std::array::from_fn(|i| z[i] + h / 2.0 * k1[i]));
            let k3 = f(&std::array::from_fn(|i| z[i] + h / 2.0 * k2[i]));
            let k4 = f(&std::array::from_fn(|i| z[i] + h * k3[i]));
            z = std::array::from_fn(|i| {
                z[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
        let mut r = DcbfRow::default();
        chain
            .row(0, &params, &z[..3], &z[3..], 0.2 + tau, &mut r)
            .unwrap();
        r.psi
    };
    let fd = (step(eps)[1] - step(-eps)[1]) / (2.0 * eps) + params.theta_p * row.psi[1];
    assert!(
        close(fd, row.psi_next(&udot), 1e-6),
        "m=1: {fd} vs {}",
        row.psi_next(&udot)
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn several_barriers_give_several_rows() {
    let disks = vec![
        DiskBarrier::new(Obstacle::new(0.0, 0.0, 10.0), 15.5, 12.0),
        DiskBarrier::new(Obstacle::new(60.0, 4.0, 8.0), 15.5, 12.0),
    ];
    let fast = BicycleDisk::new(Bicycle::default(), disks.clone());
    assert_eq!(fast.n_rows(), 2);
    let params = HocbfParams::new(vec![2.0, 2.0], 2.0);
    let (x, u) = ([-30.0, 1.0, 0.0, 20.0], [0.0, 0.0]);
    let mut rows = [DcbfRow::default(), DcbfRow::default()];
    for (k, r) in rows.iter_mut().enumerate() {
        fast.row(k, &params, &x, &u, 0.0, r).unwrap();
        let single = BicycleDisk::new(Bicycle::default(), vec![disks[k]]);
        let mut s = DcbfRow::default();
        single.row(0, &params, &x, &u, 0.0, &mut s).unwrap();
        assert_eq!(*r, s);
    }
    assert_ne!(rows[0], rows[1]);
    let mut r = DcbfRow::default();
    assert_eq!(
        fast.row(2, &params, &x, &u, 0.0, &mut r),
        Err(HocbfError::NoSuchBarrier { index: 2, count: 2 })
    );
}

type RowFn<'a> =
    dyn Fn(&HocbfParams, &[f64], &[f64], f64, &mut DcbfRow) -> Result<(), HocbfError> + 'a;

#[wasm_bindgen_test(unsupported = test)]
fn bad_input_is_a_typed_error() {
    let disk = DiskBarrier::new(Obstacle::new(0.0, 0.0, 10.0), 15.5, 12.0);
    let fast = BicycleDisk::new(Bicycle::default(), vec![disk]);
    let generic = GenericHocbf::new(Bicycle::default(), vec![disk]);
    let good = HocbfParams::new(vec![2.0, 2.0], 2.0);
    let mut r = DcbfRow::default();
    let x = [-30.0, 1.0, 0.0, 20.0];
    let u = [0.0, 0.0];
    let sources: [&RowFn; 2] = [
        &|p, x, u, t, r| fast.row(0, p, x, u, t, r),
        &|p, x, u, t, r| generic.row(0, p, x, u, t, r),
    ];
    for row in sources {
        assert!(matches!(
            row(&good, &x[..3], &u, 0.0, &mut r),
            Err(HocbfError::Dimension {
                what: "x",
                expected: 4,
                found: 3
            })
        ));
        assert!(matches!(
            row(&good, &x, &[0.0], 0.0, &mut r),
            Err(HocbfError::Dimension { what: "u", .. })
        ));
        assert!(matches!(
            row(&good, &[-30.0, f64::NAN, 0.0, 20.0], &u, 0.0, &mut r),
            Err(HocbfError::NonFinite {
                what: "x",
                index: 1
            })
        ));
        assert!(matches!(
            row(&good, &x, &[0.0, f64::INFINITY], 0.0, &mut r),
            Err(HocbfError::NonFinite {
                what: "u",
                index: 1
            })
        ));
        assert!(matches!(
            row(&good, &x, &u, f64::NAN, &mut r),
            Err(HocbfError::NonFinite { what: "t", .. })
        ));
        let neg = HocbfParams::new(vec![2.0, -1.0], 2.0);
        assert!(
            matches!(row(&neg, &x, &u, 0.0, &mut r), Err(HocbfError::NonPositiveGain { ref name, .. }) if name == "p2")
        );
        let zero_theta = HocbfParams::new(vec![2.0, 2.0], 0.0);
        assert!(
            matches!(row(&zero_theta, &x, &u, 0.0, &mut r), Err(HocbfError::NonPositiveGain { ref name, .. }) if name == "theta_p")
        );
        let nan_gain = HocbfParams::new(vec![f64::NAN, 2.0], 2.0);
        assert!(row(&nan_gain, &x, &u, 0.0, &mut r).is_err());
        assert_eq!(
            row(&HocbfParams::new(vec![], 2.0), &x, &u, 0.0, &mut r),
            Err(HocbfError::ZeroRelativeDegree)
        );
    }
}

/// The footprint's corner rows (relative degree 1, hand-derived) and the centre row equal the
/// generic chain's for the same point, values and gradients, at random points.
#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn item_rows_equal_the_generic_chain() {
    use dcbf_core::hocbf::{BarrierMode, BicycleItems, ItemBarrier};
    let cs = CaseStudy::default();
    let mut rng = SimRng::new(41);
    for mode in [BarrierMode::Disk, BarrierMode::Footprint] {
        for _ in 0..50 {
            let (x, u, obstacle, t) = random_point(&mut rng);
            let params = random_params(&mut rng);
            let fast = BicycleItems::new(&cs, mode, &[obstacle]);
            for (k, item) in fast.items.iter().enumerate() {
                let m = item.order();
                let generic = GenericHocbf::new(Bicycle::default(), vec![ItemBarrier(*item)]);
                let gp = HocbfParams::new(params.p[..m].to_vec(), params.theta_p);
                let (mut rf, mut rg) = (DcbfRow::default(), DcbfRow::default());
                let (mut gf, mut gg) = (DcbfRowGrad::default(), DcbfRowGrad::default());
                fast.row_with_grad(k, &params, &x, &u, t, &mut rf, &mut gf)
                    .unwrap();
                generic
                    .row_with_grad(0, &gp, &x, &u, t, &mut rg, &mut gg)
                    .unwrap();
                assert_eq!(rf.psi.len(), m + 1);
                for (a, b) in rf.psi.iter().zip(&rg.psi) {
                    assert!(close(*a, *b, 1e-10), "{mode:?} psi {a} vs {b}");
                }
                for (a, b) in rf.a.iter().zip(&rg.a).chain([(&rf.c, &rg.c)]) {
                    assert!(close(*a, *b, 1e-10), "{mode:?} row {a} vs {b}");
                }
                // Generic gradients are over (x, u, p1..pm, ϑ); the fast path's over (x, u, p1, p2, ϑ).
                let map = |j: usize| if j < 6 + m { j } else { 8 };
                for j in 0..gg.n_vars {
                    let jf = map(j);
                    assert!(close(gf.dc[jf], gg.dc[j], 1e-9), "{mode:?} dc[{j}]");
                    for kk in 0..2 {
                        assert!(
                            close(gf.da[kk * 9 + jf], gg.da[kk * gg.n_vars + j], 1e-9),
                            "{mode:?} da[{kk}][{j}]"
                        );
                    }
                }
                if m == 1 {
                    assert_eq!(
                        rf.a[1], 0.0,
                        "the acceleration reaches a corner one order later"
                    );
                    assert_eq!(gf.dc[7], 0.0);
                }
            }
        }
    }
}
