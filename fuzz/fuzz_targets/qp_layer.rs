//! The QP layer on arbitrary problems: `DenseQp` and `ClarabelQp` through `QpSolver`, then
//! `qp::backward` on what the solver returned; and `DcbfFilter<BicycleDisk>` on arbitrary states,
//! controls, gains, times, references, obstacles and bounds. Numbers include NaN, the
//! infinities, `±1e300`, `±1e-300`, subnormals and `f64::MAX`; rows include zero, duplicated,
//! opposite and rescaled ones.
//!
//! Properties: no panic; no hang (run with `-timeout`); a solution whose status is `Solved` or
//! `Relaxed` holds only finite numbers, `λ ≥ 0` and a finite `s* ≥ 0`; on a well-scaled problem
//! (every number in a moderate range) a `Solved` point satisfies every row and a `Relaxed` one
//! every hard row and every loosened safety row, with `H(ŷ − y) + Gᵀλ = 0`, within a tolerance,
//! and when both solvers say `Solved` the dense point is optimal (Clarabel's may not beat it
//! beyond the duality bound) and Clarabel's is within `1e-3` of it; a filtered control rate of a
//! well-scaled state satisfies the dCBF rows (`Solved`) and always the control-bound rows.
#![no_main]

use arbitrary::{Result, Unstructured};
use dcbf_core::barrier::DiskBarrier;
use dcbf_core::filter::{ControlBounds, DcbfFilter};
use dcbf_core::hocbf::{BicycleDisk, DcbfRow, DcbfRowGrad, HocbfParams, RowSource};
use dcbf_core::obstacle::Obstacle;
use dcbf_core::qp::{
    backward, loosened_slack, ClarabelQp, DenseQp, OwnedQp, QpGrad, QpSolution, QpSolver,
    QpStatus, RowKind,
};
use dcbf_core::system::Bicycle;
use dcbf_fuzz::{any_f64, f64_in, finite_f64};
use libfuzzer_sys::fuzz_target;

/// A number of a well-scaled problem (`|v| ≤ 10`, often a round one so rows coincide) or any
/// number at all.
fn value(u: &mut Unstructured<'_>, well: bool) -> Result<f64> {
    if well {
        Ok(if u.ratio(1u8, 4)? {
            f64::from(u.int_in_range(-4i8..=4)?)
        } else {
            f64_in_plain(u, -10.0, 10.0)?
        })
    } else {
        any_f64(u, 10.0)
    }
}

fn f64_in_plain(u: &mut Unstructured<'_>, lo: f64, hi: f64) -> Result<f64> {
    let t = f64::from(u.arbitrary::<u16>()?) / f64::from(u16::MAX);
    Ok(lo + (hi - lo) * t)
}

/// Lengths, usually consistent.
fn len(u: &mut Unstructured<'_>, right: usize) -> Result<usize> {
    Ok(if u.ratio(1u8, 40)? {
        u.int_in_range(0..=right + 1)?
    } else {
        right
    })
}

fn problem(u: &mut Unstructured<'_>, well: bool) -> Result<OwnedQp> {
    let n = if u.ratio(1u8, 40)? {
        *u.choose(&[0, 9])?
    } else if u.ratio(1u8, 4)? {
        u.int_in_range(5..=8)?
    } else {
        u.int_in_range(1..=4)?
    };
    let r = u.int_in_range(0..=12)?;
    let w = (0..len(u, n)?)
        .map(|_| {
            if well {
                f64_in_plain(u, 0.1, 10.0)
            } else if u.ratio(1u8, 2)? {
                f64_in(u, 1e-3, 1e3)
            } else {
                any_f64(u, 100.0)
            }
        })
        .collect::<Result<Vec<_>>>()?;
    let y = (0..len(u, n)?)
        .map(|_| value(u, well))
        .collect::<Result<Vec<_>>>()?;
    let mut g: Vec<f64> = Vec::with_capacity(r * n);
    let mut h = Vec::with_capacity(r);
    for i in 0..r {
        match u.int_in_range(0u8..=9)? {
            // A copy, the opposite or a rescaled copy of an earlier row.
            0 | 1 if i > 0 => {
                let j = u.int_in_range(0..=i - 1)?;
                let factor: f64 = if well {
                    *u.choose(&[1.0, -1.0, 2.0])?
                } else {
                    *u.choose(&[1.0, -1.0, 1e-8, 1e8, 2.0])?
                };
                for k in 0..n {
                    g.push(factor * g[j * n + k]);
                }
                h.push(if u.ratio(1u8, 2)? {
                    factor * h[j]
                } else {
                    value(u, well)?
                });
            }
            2 => {
                g.extend(std::iter::repeat_n(0.0, n));
                h.push(value(u, well)?);
            }
            _ => {
                for _ in 0..n {
                    g.push(if u.ratio(1u8, 4)? {
                        0.0
                    } else {
                        value(u, well)?
                    });
                }
                h.push(value(u, well)?);
            }
        }
    }
    let gl = len(u, g.len())?;
    g.resize(gl, 1.0);
    let hl = len(u, h.len())?;
    h.resize(hl, 1.0);
    let kinds = (0..len(u, r)?)
        .map(|_| {
            Ok(if u.arbitrary::<bool>()? {
                RowKind::Safety
            } else {
                RowKind::Hard
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(OwnedQp { weights: w, y, g, h, kinds })
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn objective(p: &OwnedQp, yhat: &[f64]) -> f64 {
    p.weights.iter()
        .zip(yhat.iter().zip(&p.y))
        .map(|(w, (a, b))| 0.5 * w * (a - b) * (a - b))
        .sum()
}

/// What every solver answer must satisfy: finite numbers, sizes, `λ ≥ 0`, `s* ≥ 0`.
fn check_solution(name: &str, p: &OwnedQp, sol: &QpSolution) {
    let (n, r) = (p.weights.len(), p.h.len());
    assert_eq!(sol.yhat.len(), n, "{name}: yhat length");
    assert_eq!(sol.lambda.len(), r, "{name}: lambda length");
    assert!(
        sol.yhat.iter().chain(&sol.lambda).all(|v| v.is_finite()),
        "{name}: non-finite number in a {:?} solution: {sol:?} of {p:?}",
        sol.status
    );
    assert!(
        sol.lambda.iter().all(|&l| l >= 0.0),
        "{name}: negative multiplier {sol:?}"
    );
    if let QpStatus::Relaxed { slack } = sol.status {
        assert!(
            slack.is_finite() && slack >= 0.0,
            "{name}: slack {slack} of {p:?}"
        );
    }
}

/// On a well-scaled problem: primal feasibility (of the loosened rows when relaxed) to `tol`
/// and stationarity `H(ŷ − y) + Gᵀλ = 0` to `100 tol`, both relative to the terms' sizes (an
/// interior-point method earns a looser `tol` than the exact active-set one).
fn check_kkt(name: &str, p: &OwnedQp, sol: &QpSolution, tol: f64) {
    let n = p.weights.len();
    let shift = match sol.status {
        QpStatus::Solved => 0.0,
        QpStatus::Relaxed { slack } => loosened_slack(slack),
    };
    let yn = norm(&sol.yhat);
    for i in 0..p.h.len() {
        let row = &p.g[i * n..(i + 1) * n];
        let rhs = p.h[i]
            + if p.kinds[i] == RowKind::Safety {
                shift
            } else {
                0.0
            };
        let lhs = dot(row, &sol.yhat);
        let tol = tol * (1.0 + rhs.abs() + norm(row) * yn);
        assert!(
            lhs <= rhs + tol,
            "{name}: {:?} point violates row {i}: {lhs} > {rhs} (+{tol})\n{p:?}\n{sol:?}",
            sol.status
        );
    }
    let lam_scale = sol.lambda.iter().fold(0.0_f64, |m, l| m.max(l.abs()));
    for j in 0..n {
        let gt_l: f64 = (0..p.h.len()).map(|i| p.g[i * n + j] * sol.lambda[i]).sum();
        let res = p.weights[j] * (sol.yhat[j] - p.y[j]) + gt_l;
        let scale = 1.0 + p.weights[j] * (sol.yhat[j].abs() + p.y[j].abs()) + 10.0 * lam_scale;
        assert!(
            res.abs() <= 100.0 * tol * scale,
            "{name}: stationarity residual {res} in component {j}\n{p:?}\n{sol:?}"
        );
    }
}

/// The dense solver's `Solved` point is optimal: by convexity and its KKT conditions, every
/// point `z` has `f(z) ≥ f(ŷ) − Σ λᵢ (Gᵢz − hᵢ)⁺` (up to ŷ's complementarity residual), so
/// Clarabel's point may not beat it by more than that. Clarabel in turn must be close to
/// optimal (interior point on a near-degenerate problem: `1e-3` relative).
fn check_optimal(p: &OwnedQp, dense: &QpSolution, clarabel: &QpSolution) {
    let n = p.weights.len();
    let (fd, fc) = (objective(p, &dense.yhat), objective(p, &clarabel.yhat));
    let mut bound = 1e-7 * (1.0 + fd.abs());
    for i in 0..p.h.len() {
        let row = &p.g[i * n..(i + 1) * n];
        let viol_c = (dot(row, &clarabel.yhat) - p.h[i]).max(0.0);
        let slack_d = (dot(row, &dense.yhat) - p.h[i]).abs();
        bound += dense.lambda[i] * (viol_c + slack_d);
    }
    assert!(
        fd <= fc + bound,
        "dense Solved point is not optimal: f = {fd}, clarabel's feasible point f = {fc} \
         (bound {bound})\n{p:?}\n{dense:?}\n{clarabel:?}"
    );
    assert!(
        fc <= fd + 1e-3 * (1.0 + fd.abs()),
        "clarabel's Solved point is far from optimal: {fc} vs the dense solver's {fd}\n{p:?}\n{dense:?}\n{clarabel:?}"
    );
}

fn qp(u: &mut Unstructured<'_>) -> Result<()> {
    let well = u.arbitrary::<bool>()?;
    let p = problem(u, well)?;
    if dcbf_fuzz::verbose() {
        eprintln!("qp_layer problem: {p:?}");
    }
    let view = p.view();
    let mut dense = DenseQp::new();
    let mut sol = QpSolution::new();
    let dense_ok = dense.solve(&view, &mut sol).is_ok();
    if dcbf_fuzz::verbose() {
        eprintln!("qp_layer dense: {:?}", dense_ok.then_some(sol.status));
    }
    if dense_ok {
        check_solution("dense", &p, &sol);
        if well {
            check_kkt("dense", &p, &sol, 1e-9);
        }
        // Solving again with the warmed-up solver gives the same answer.
        let mut again = QpSolution::new();
        dense
            .solve(&view, &mut again)
            .expect("the same problem solves again");
        assert_eq!(
            again.yhat, sol.yhat,
            "dense solver depends on its previous call"
        );
        let grad: Vec<f64> = (0..p.weights.len())
            .map(|_| finite_f64(u, 10.0))
            .collect::<Result<_>>()?;
        let mut out = QpGrad::new();
        if backward(&view, &sol, &grad, &mut out).is_ok() {
            for v in out
                .dy
                .iter()
                .chain(&out.dg)
                .chain(&out.dh)
                .chain(&out.dweights)
            {
                assert!(
                    v.is_finite(),
                    "backward returned Ok with a non-finite gradient"
                );
            }
        }
    }
    // Clarabel is slower: only small problems, and only some of them.
    if p.weights.len() <= 4 && p.h.len() <= 8 && u.ratio(1u8, 2)? {
        let mut clarabel = ClarabelQp::new();
        let mut csol = QpSolution::new();
        if clarabel.solve(&view, &mut csol).is_ok() {
            check_solution("clarabel", &p, &csol);
            if well {
                check_kkt("clarabel", &p, &csol, 1e-6);
                if dense_ok && sol.status == QpStatus::Solved && csol.status == QpStatus::Solved {
                    check_optimal(&p, &sol, &csol);
                }
            }
        }
    }
    Ok(())
}

/// A number in the case study's range `[lo, hi]` (well-scaled) or anything.
fn num(u: &mut Unstructured<'_>, well: bool, lo: f64, hi: f64) -> Result<f64> {
    if well {
        f64_in_plain(u, lo, hi)
    } else if u.ratio(1u8, 2)? {
        f64_in(u, lo, hi)
    } else {
        any_f64(u, hi.abs().max(lo.abs()))
    }
}

fn vec_of(
    u: &mut Unstructured<'_>,
    right: usize,
    well: bool,
    lo: f64,
    hi: f64,
) -> Result<Vec<f64>> {
    let n = if well { right } else { len(u, right)? };
    (0..n).map(|_| num(u, well, lo, hi)).collect()
}

fn filter(u: &mut Unstructured<'_>) -> Result<()> {
    let well = u.arbitrary::<bool>()?;
    let bicycle = Bicycle {
        wheelbase: num(u, well, 1.0, 5.0)?,
    };
    let k = if well {
        u.int_in_range(1..=3)?
    } else {
        u.int_in_range(0..=3)?
    };
    let mut disks = Vec::with_capacity(k);
    for _ in 0..k {
        let mut o = Obstacle::new(
            num(u, well, -30.0, 30.0)?,
            num(u, well, -2.0, 2.0)?,
            num(u, well, 0.0, 15.0)?,
        );
        o.vy = num(u, well, -1.0, 1.0)?;
        let radius = num(u, well, 1.0, 20.0)?;
        let y_offset = num(u, well, 0.0, 15.0)?;
        disks.push(DiskBarrier::new(o, radius, y_offset));
    }
    let rows = BicycleDisk::new(bicycle, disks);
    let p = vec_of(u, 2, well, 0.5, 4.0)?;
    let params = HocbfParams::new(p, num(u, well, 0.5, 4.0)?);
    let delta = num(u, well, 0.1, 0.6)?;
    let accel = num(u, well, 1.0, 5.0)?;
    let mut bounds = ControlBounds {
        lower: vec![-delta, -accel],
        upper: vec![delta, accel],
        gain: num(u, well, 0.5, 5.0)?,
        margin: num(u, well, 0.0, 0.4)?,
    };
    if !well && u.ratio(1u8, 8)? {
        bounds.lower = vec_of(u, 2, false, -1.0, 0.0)?;
        bounds.upper = vec_of(u, 2, false, 0.0, 1.0)?;
    }
    let mut f = DcbfFilter::new(rows, bounds, params);
    if !well && u.ratio(1u8, 8)? {
        f.weights = vec_of(u, 2, false, 0.1, 10.0)?;
    }
    let x = vec![
        num(u, well, -40.0, 40.0)?,
        num(u, well, -3.0, 8.0)?,
        num(u, well, -0.6, 0.6)?,
        num(u, well, 0.0, 25.0)?,
    ];
    let mut x = x;
    if !well {
        x.truncate(len(u, 4)?);
    }
    let mut uu = vec![
        num(u, well, -delta.abs(), delta.abs())?,
        num(u, well, -accel.abs(), accel.abs())?,
    ];
    if !well {
        uu.truncate(len(u, 2)?);
    }
    let t = num(u, well, 0.0, 10.0)?;
    let y = vec_of(u, 2, well, -20.0, 20.0)?;
    if dcbf_fuzz::verbose() {
        eprintln!(
            "qp_layer filter input: {:?} {:?} {:?} x {x:?} u {uu:?} t {t} y {y:?}",
            f.rows, f.bounds, f.params
        );
    }
    let result = f.filter(&x, &uu, t, &y);
    if dcbf_fuzz::verbose() {
        eprintln!(
            "qp_layer filter: {:?}",
            result.as_ref().map(|_| f.solution.status)
        );
    }
    if result.is_ok() {
        let sol = &f.solution;
        assert!(
            sol.yhat.iter().chain(&sol.lambda).all(|v| v.is_finite()),
            "filter: non-finite number in a {:?} solution {sol:?}",
            sol.status
        );
        if let QpStatus::Relaxed { slack } = sol.status {
            assert!(slack.is_finite() && slack >= 0.0, "filter: slack {slack}");
        }
        if well {
            let b = &f.bounds;
            for i in 0..2 {
                let (hi, lo) = (b.gain * (b.upper[i] - uu[i]), b.gain * (uu[i] - b.lower[i]));
                let tol = 1e-7 * (1.0 + hi.abs() + lo.abs() + sol.yhat[i].abs());
                assert!(
                    sol.yhat[i] <= hi + tol && -sol.yhat[i] <= lo + tol,
                    "filter: control-bound row {i} violated: {:?} (x {x:?}, u {uu:?})",
                    sol.yhat
                );
            }
            if sol.status == QpStatus::Solved {
                for row in &f.last_rows {
                    let v = row.psi_next(&sol.yhat);
                    let scale = row.c.abs() + norm(&row.a) * norm(&sol.yhat);
                    assert!(
                        v >= -1e-7 * (1.0 + scale),
                        "filter: dCBF row violated by a Solved rate: {v} ({row:?}, {sol:?})"
                    );
                }
            }
        }
    }
    // The row's gradients on the same point must not panic either.
    let (mut row, mut grad) = (DcbfRow::default(), DcbfRowGrad::default());
    for k in 0..f.rows.n_rows() {
        let _ = f
            .rows
            .row_with_grad(k, &f.params, &x, &uu, t, &mut row, &mut grad);
    }
    Ok(())
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let mut u = Unstructured::new(rest);
    let _ = if mode % 2 == 0 {
        qp(&mut u)
    } else {
        filter(&mut u)
    };
});
