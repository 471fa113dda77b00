//! `SafetyFilter`: the case study's dCBF filter alone, for one preceding vehicle.

use dcbf_core::filter::DcbfFilter;
use dcbf_core::hocbf::BicycleDisk;
use dcbf_core::prelude::{CaseStudy, QpStatus};
use serde::Serialize;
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
    /// `u = (δ, a)`, time `t` and reference `y` (`FilterAnswer`): `{yhat: [δ̇, ȧ], relaxed,
    /// slack}` (slack 0 when the QP was solved as posed).
    #[wasm_bindgen(unchecked_return_type = "FilterAnswer")]
    pub fn filter(&mut self, x: &[f64], u: &[f64], t: f64, y: &[f64]) -> Result<JsValue, JsError> {
        let answer = self.filter_rates(x, u, t, y)?;
        crate::readings::to_js(&answer, "the filter's answer")
    }

    /// `ψ0 = b`, `ψ1`, `ψ2` of the last call (in the order of the chain).
    pub fn psi(&self) -> Vec<f64> {
        self.inner
            .last_rows
            .first()
            .map(|r| r.psi.clone())
            .unwrap_or_default()
    }
}

impl SafetyFilter {
    /// What [`Self::filter`] hands to JavaScript, from Rust.
    pub fn filter_rates(
        &mut self,
        x: &[f64],
        u: &[f64],
        t: f64,
        y: &[f64],
    ) -> Result<FilterAnswer, JsError> {
        self.inner
            .filter(x, u, t, y)
            .map_err(|e| JsError::new(&e.to_string()))?;
        let s = &self.inner.solution;
        let slack = match s.status {
            QpStatus::Solved => None,
            QpStatus::Relaxed { slack } => Some(slack),
        };
        Ok(FilterAnswer {
            yhat: [s.yhat[0], s.yhat[1]],
            relaxed: slack.is_some(),
            slack: slack.unwrap_or(0.0),
        })
    }
}

/// The filter's answer ([`SafetyFilter::filter`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FilterAnswer {
    /// `u̇* = (δ̇, ȧ)`.
    pub yhat: [f64; 2],
    /// Whether the QP had to be relaxed.
    pub relaxed: bool,
    /// The relaxation's slack (0 when solved as posed).
    pub slack: f64,
}
