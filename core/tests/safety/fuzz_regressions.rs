//! Regression tests for what the fuzz targets (fuzz/, scripts/fuzz.sh) caught, each named after
//! the bug and holding the minimised input.

use dcbf_core::prelude::*;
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
