//! `SafetyFilter`: the case study's dCBF filter alone, for one preceding vehicle.

use dcbf_core::filter::DcbfFilter;
use dcbf_core::hocbf::BicycleDisk;
use dcbf_core::prelude::{CaseStudy, QpStatus};
use wasm_bindgen::prelude::*;

/// The case study's dCBF safety filter for one preceding vehicle.
#[wasm_bindgen]
#[derive(Debug)]
pub struct SafetyFilter {
    inner: DcbfFilter<BicycleDisk>,
}

#[wasm_bindgen]
impl SafetyFilter {
    /// A filter around a preceding vehicle at `(x, y)` at `t = 0` moving at `speed` along +x,
    /// with the case study's gains and bounds, and `thetaP` as the dCBF gain.
    #[wasm_bindgen(constructor)]
    pub fn new(x: f64, y: f64, speed: f64, theta_p: f64) -> Result<SafetyFilter, JsError> {
        if ![x, y, speed].iter().all(|v| v.is_finite()) {
            return Err(JsError::new(
                "obstacle position and speed must be finite numbers",
            ));
        }
        let cs = CaseStudy {
            theta_p,
            ..CaseStudy::default()
        };
        cs.validate().map_err(|e| JsError::new(&e.to_string()))?;
        let disk = cs.disk(cs.obstacle(x, y, speed));
        Ok(Self {
            inner: DcbfFilter::new(
                BicycleDisk::new(cs.bicycle(), vec![disk]),
                cs.bounds(),
                cs.params(),
            ),
        })
    }

    /// The filtered control rate `u̇*` for the ego state `x = (px, py, θ, v)`, controls
    /// `u = (δ, a)`, time `t` and reference `y`; returns `[δ̇, ȧ, slack]` (slack 0 when the QP
    /// was feasible).
    pub fn filter(&mut self, x: &[f64], u: &[f64], t: f64, y: &[f64]) -> Result<Vec<f64>, JsError> {
        self.inner
            .filter(x, u, t, y)
            .map_err(|e| JsError::new(&e.to_string()))?;
        let s = &self.inner.solution;
        let slack = match s.status {
            QpStatus::Solved => 0.0,
            QpStatus::Relaxed { slack } => slack,
        };
        Ok(vec![s.yhat[0], s.yhat[1], slack])
    }

    /// `ψ0 = b`, `ψ1`, `ψ2` of the last call.
    pub fn psi(&self) -> Vec<f64> {
        self.inner
            .last_rows
            .first()
            .map(|r| r.psi.clone())
            .unwrap_or_default()
    }
}
