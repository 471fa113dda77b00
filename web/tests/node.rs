//! The bindings under wasm32 in Node (and natively): construction, filtering, bad input.

use dcbf_web::SafetyFilter;
use wasm_bindgen_test::wasm_bindgen_test;

#[wasm_bindgen_test(unsupported = test)]
fn filters_and_reports_the_chain() {
    let mut f = SafetyFilter::new(0.0, 0.0, 10.0, 2.0).ok().unwrap();
    let out = f
        .filter(&[-30.0, 0.0, 0.0, 20.0], &[0.0, 0.0], 0.0, &[0.0, 4.0])
        .ok()
        .unwrap();
    assert_eq!(out.len(), 3);
    assert!(out.iter().all(|v| v.is_finite()));
    // The bound row ȧ ≤ k (a_max − a) = 4 holds.
    assert!(out[1] <= 4.0 + 1e-9);
    let psi = f.psi();
    assert_eq!(psi.len(), 3);
    assert!(psi[0] > 0.0);
}

#[cfg(target_arch = "wasm32")]
#[wasm_bindgen_test]
fn bad_input_is_a_js_error_and_the_filter_stays_usable() {
    let mut f = SafetyFilter::new(0.0, 0.0, 10.0, 2.0).ok().unwrap();
    assert!(f
        .filter(&[-30.0, f64::NAN, 0.0, 20.0], &[0.0, 0.0], 0.0, &[0.0, 0.0])
        .is_err());
    assert!(f
        .filter(&[-30.0, 0.0, 0.0], &[0.0, 0.0], 0.0, &[0.0, 0.0])
        .is_err());
    assert!(f
        .filter(
            &[-30.0, 0.0, 0.0, 20.0],
            &[0.0, 0.0],
            0.0,
            &[f64::INFINITY, 0.0]
        )
        .is_err());
    assert!(SafetyFilter::new(f64::NAN, 0.0, 10.0, 2.0).is_err());
    assert!(SafetyFilter::new(0.0, 0.0, 10.0, -1.0).is_err());
    assert!(f
        .filter(&[-30.0, 0.0, 0.0, 20.0], &[0.0, 0.0], 0.0, &[0.0, 0.0])
        .is_ok());
}
