//! Regression tests for what the fuzz targets (fuzz/, scripts/fuzz.sh) caught, each named after
//! the bug and holding the minimised input.

use dcbf_core::filter::FilterError;
use dcbf_core::hocbf::HocbfError;
use dcbf_core::policy::{Kind, ModelConfig, Policy, PolicyError};
use dcbf_core::prelude::*;
use dcbf_core::qp::QpError;
use dcbf_core::scenario::{parse_scenarios, ScenarioError};
use wasm_bindgen_test::wasm_bindgen_test;

/// fuzz target `scenario_parser`: a finite but huge coordinate overflowed `b` to `+∞`, which
/// "met" `b > 0, ψ1 ≥ 0, ψ2 ≥ 0`, so the file was accepted with a dCBF row `c = +∞` that every
/// QP rejects. The preconditions now require a finite chain and row.
#[wasm_bindgen_test(unsupported = test)]
fn scenario_whose_barrier_overflows_to_infinity_is_rejected() {
    let cs = CaseStudy::default();
    for file in [
        r#"{"scenarios": [{"ego": {"px": -1e300, "py": 5e-324}, "obstacle": {}}]}"#,
        r#"{"scenarios": [{"ego": {"px": 42, "py": -1e300, "v": 21}}]}"#,
        r#"{"scenarios": [{"ego": {"px": -30, "py": 0}, "extra_obstacles": [{"x": 1e300}]}]}"#,
    ] {
        match parse_scenarios(file.as_bytes(), &cs) {
            Err(ScenarioError::Entry { index: 0, reason }) => {
                assert!(reason.contains("overflows"), "{file}: {reason}")
            }
            other => panic!("{file}: expected an entry error, got {other:?}"),
        }
    }
    // A start far out but within range is still accepted.
    let ok = r#"{"scenarios": [{"ego": {"px": -1e6, "py": 0}}]}"#;
    assert_eq!(parse_scenarios(ok.as_bytes(), &cs).map(|s| s.len()), Ok(1));
}

/// fuzz target `model_loader`: `forward` on a finite input returned `Ok` with `y = [NaN, NaN]`
/// and `ϑp = +∞` (the shipped model, a few inputs at `3e38`, f32 overflow inside the network).
/// Minimised: one input, no hidden layer, `input_std = 1e-3`, input `3e38` (normalised to
/// `+∞`). A non-finite output is now `PolicyError::NonFiniteOutput`, on both forward paths, and
/// the policy stays usable.
#[wasm_bindgen_test(unsupported = test)]
fn policy_output_that_overflows_f32_is_a_typed_error() {
    let mut config = ModelConfig::default_shape(Kind::Node);
    config.layers = vec![1, 2];
    config.input_mean = vec![0.0];
    config.input_std = vec![1e-3];
    let mut policy = Policy::random(config, 0).unwrap();
    let err = policy.forward(&[3.0e38]).unwrap_err();
    assert_eq!(
        err,
        PolicyError::NonFiniteOutput {
            output: "y[0]".into()
        }
    );
    policy.set_prefix(&[]).unwrap();
    let err = policy.forward_with_prefix(&[3.0e38]).unwrap_err();
    assert!(
        matches!(err, PolicyError::NonFiniteOutput { .. }),
        "{err:?}"
    );
    let out = policy.forward(&[1.0]).unwrap();
    assert!(out.y.iter().chain([&out.theta_p]).all(|v| v.is_finite()));
}

/// fuzz target `qp_layer`: `DcbfFilter::filter` with no barrier and an empty `u` panicked
/// (index out of bounds): only the row source checked `x` and `u`, and with no barrier it is
/// never asked. Bounds with fewer entries than controls panicked the same way. Both are now
/// typed errors, and the filter works afterwards.
#[wasm_bindgen_test(unsupported = test)]
fn filter_without_barriers_checks_u_and_the_bounds() {
    let cs = CaseStudy::default();
    let rows = BicycleDisk::new(cs.bicycle(), Vec::new());
    let mut f = DcbfFilter::new(rows, cs.bounds(), cs.params());
    let x = [2.2e-308, -4.94, 0.17, -13.4];
    let y = [5.1, 2.6];
    let err = f.filter(&x, &[], 1e12, &y).unwrap_err();
    let expected = HocbfError::Dimension {
        what: "u",
        expected: 2,
        found: 0,
    };
    assert_eq!(err, FilterError::Hocbf(expected));
    let err = f.filter(&x[..3], &[0.0, 0.0], 0.0, &y).unwrap_err();
    assert!(matches!(
        err,
        FilterError::Hocbf(HocbfError::Dimension { what: "x", .. })
    ));
    f.bounds.upper.pop();
    let err = f.filter(&x, &[0.0, 0.0], 0.0, &y).unwrap_err();
    assert!(matches!(err, FilterError::Bounds { .. }), "{err:?}");
    f.bounds = cs.bounds();
    f.filter(&x, &[0.0, 0.0], 0.0, &y).unwrap();
    assert_eq!(f.solution.status, QpStatus::Solved);
}

/// fuzz target `qp_layer`: hard rows that contradict each other (`Σŷ ≤ −1.1606` against
/// `Σŷ ≥ −1.1186`, written with nearly parallel neighbours) made Clarabel stop "almost solved" at
/// a point with `|ŷ| ≈ 10⁶`, no active set reproduced it, and `ClarabelQp` returned that point
/// as `Solved` although it violates row 6 by 20. An unpolishable point that is not feasible is
/// now treated like a stall: the relaxation decides, and finds the hard rows infeasible, as the
/// dense solver does.
#[wasm_bindgen_test(unsupported = test)]
fn clarabel_does_not_report_an_infeasible_point_as_solved() {
    let a = 8.352941176470587;
    let c = -8.03921568627451;
    #[rustfmt::skip]
    let g = [
        a, a, a,
        a, a, a,
        a, a, a,
        -1.2565804531929494, -7.975432974746319, c,
        -8.041657129777981, c, c,
        c, -6.554818036163882, c,
        -8.038605325398642, c, c,
        c, c, c,
    ];
    let h = [
        -9.694209201190203,
        -9.694209201190203,
        -9.694209201190203,
        c,
        c,
        c,
        c,
        8.992294193942168,
    ];
    let mut kinds = [RowKind::Hard; 8];
    kinds[1] = RowKind::Safety;
    let p = QpProblem {
        weights: &[9.18470588235294, 9.156003662165254, 9.18470588235294],
        y: &[a, a, a],
        g: &g,
        h: &h,
        kinds: &kinds,
    };
    let mut sol = QpSolution::new();
    let dense = DenseQp::new().solve(&p, &mut sol);
    assert!(
        matches!(dense, Err(QpError::HardRowsInfeasible { .. })),
        "{dense:?}"
    );
    let mut sol = QpSolution::new();
    let clarabel = ClarabelQp::new().solve(&p, &mut sol);
    assert!(
        matches!(clarabel, Err(QpError::HardRowsInfeasible { .. })),
        "{clarabel:?}: {sol:?}"
    );
}
