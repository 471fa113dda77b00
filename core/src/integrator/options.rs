//! Options of the adaptive Dormand–Prince integrator.

use super::error::IntegrateError;

/// Options of [`crate::integrator::Method::Dopri5`].
///
/// The step-size controller is Hairer's PI controller of `dopri5.f`
/// (HNW I, §II.4, and Gustafsson, Lundh & Söderlind, BIT 28 (1988)):
/// `h_new = h / clamp(err^(1/5 − 0.75·beta) / err_old^beta / safety,
/// 1/fac_max, 1/fac_min)`; with `beta = 0` it is the classical
/// `h_new = h·min(fac_max, max(fac_min, safety·err^(−1/5)))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dopri5Options {
    /// Relative tolerance, > 0. Typical: 1e-3 (coarse) … 1e-10 (tight).
    pub rtol: f64,
    /// Absolute tolerance, ≥ 0; the error of component `i` is measured
    /// against `atol + rtol·max(|y_i|, |y_new,i|)`. Typical: 1e-4 … 1e-12.
    pub atol: f64,
    /// First trial step, > 0; `None` selects it automatically with Hairer's
    /// `hinit` (one extra right-hand-side evaluation).
    pub h_init: Option<f64>,
    /// Smallest step the controller may ask for, ≥ 0 (the last step, clipped
    /// to hit `t1`, may be shorter). Typical: 0.
    pub h_min: f64,
    /// Largest step, > 0 (may be `f64::INFINITY`; the span `t1 − t0` bounds
    /// it anyway). Typical: infinity, or the time scale of the inputs.
    pub h_max: f64,
    /// Maximum number of attempted (accepted + rejected) steps per call, ≥ 1.
    /// Typical: 1e3 … 1e5.
    pub max_steps: usize,
    /// Safety factor applied to the optimal step, in (0, 1]. Typical: 0.8 … 0.9.
    pub safety: f64,
    /// Smallest allowed ratio `h_new / h`, in (0, 1]. Typical: 0.2.
    pub fac_min: f64,
    /// Largest allowed ratio `h_new / h`, ≥ 1. Typical: 5 … 10.
    pub fac_max: f64,
    /// Weight of the previous error in the PI controller, in [0, 0.2).
    /// 0 gives the classical (I) controller; `dopri5.f` uses 0.04, and up to
    /// 0.08 damps oscillating step sizes further.
    pub beta: f64,
}

impl Default for Dopri5Options {
    /// `rtol = 1e-4`, `atol = 1e-6`: the loosest tolerances that keep the
    /// filtered bicycle's `b ≥ −1e-3 m²` at every 0.01 s sample under an
    /// adversarial reference (measured by `trainer audit`: 1e-3/1e-4, the
    /// peer set-up's values, dips to −9e-3; 1e-4/1e-6 to −4e-4 for 7 % more
    /// right-hand-side evaluations). `safety = 0.9`, `fac_min = 0.2`, `fac_max = 10`
    /// (torchdiffeq's and `dopri5.f`'s), `beta = 0.04` (`dopri5.f`),
    /// automatic first step, no `h_min`, no `h_max`, `max_steps = 100_000`
    /// (`dopri5.f`'s `NMAX`).
    fn default() -> Self {
        Self {
            rtol: 1e-4,
            atol: 1e-6,
            h_init: None,
            h_min: 0.0,
            h_max: f64::INFINITY,
            max_steps: 100_000,
            safety: 0.9,
            fac_min: 0.2,
            fac_max: 10.0,
            beta: 0.04,
        }
    }
}

impl Dopri5Options {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), IntegrateError> {
        let bad = |what: &str| Err(IntegrateError::invalid(what));
        if !(self.rtol.is_finite() && self.rtol > 0.0) {
            return bad("rtol must be finite and > 0");
        }
        if !(self.atol.is_finite() && self.atol >= 0.0) {
            return bad("atol must be finite and >= 0");
        }
        if let Some(h) = self.h_init {
            if !(h.is_finite() && h > 0.0) {
                return bad("h_init must be finite and > 0");
            }
        }
        if !(self.h_min.is_finite() && self.h_min >= 0.0) {
            return bad("h_min must be finite and >= 0");
        }
        if !(self.h_max > 0.0 && self.h_max >= self.h_min) {
            return bad("h_max must be > 0 and >= h_min");
        }
        if self.max_steps == 0 {
            return bad("max_steps must be >= 1");
        }
        if !(self.safety > 0.0 && self.safety <= 1.0) {
            return bad("safety must be in (0, 1]");
        }
        if !(self.fac_min > 0.0 && self.fac_min <= 1.0) {
            return bad("fac_min must be in (0, 1]");
        }
        if !(self.fac_max.is_finite() && self.fac_max >= 1.0) {
            return bad("fac_max must be finite and >= 1");
        }
        if !(self.beta >= 0.0 && self.beta < 0.2) {
            return bad("beta must be in [0, 0.2)");
        }
        Ok(())
    }
}
