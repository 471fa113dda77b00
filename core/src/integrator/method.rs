//! The integration method as data.

use super::error::IntegrateError;
use super::options::Dopri5Options;

/// Which integrator to run. `substeps` is the number of equal fixed steps
/// per call of [`crate::integrator::Integrator::integrate`], ≥ 1.
///
/// Discretisation is part of the safety guarantee, which holds in continuous
/// time. Under an adversarial reference, one RK4 step per 0.1 s period (the
/// paper's fixed-step setting) lets the filtered bicycle dip to `b ≈ −0.8 m²`.
/// [`Method::SAFE_FIXED`] (20 sub-steps of 5 ms) is the fixed-step mode that
/// keeps the guarantee's margins: with the paper's QP 10 sub-steps already keep
/// `b ≥ −1e-3 m²`, but the feasibility layer's certificate is stiffer (its rows
/// follow the backup law's fast steering transient), and at 10 sub-steps the
/// integration error carried it below the rows' floor often enough that a QP
/// relaxed in 15 of the soak's 10,080 fixed-step episodes (both barrier modes;
/// 3 at 20 sub-steps, all in footprint mode, 1 once the closed loop redoes a
/// period with a relaxed step on a finer grid, see
/// [`crate::safety::Safety::integrator`], and 0 once the cruising backup laws fixed
/// their target speed away from the vehicles'). `trainer audit --solver abm --substeps N`
/// measures the trade-off for any `N`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Adaptive Dormand–Prince 5(4) with dense output (HNW I, §II.4–II.6).
    Dopri5(Dopri5Options),
    /// Classical RK4 with `substeps` equal steps; cubic Hermite dense output.
    Rk4 {
        /// Number of equal steps per call, ≥ 1.
        substeps: usize,
    },
    /// Kutta's 3/8-rule RK4 with `substeps` equal steps; cubic Hermite dense output.
    /// With one step per 0.1 s period this is what torchdiffeq's `fixed_adams` does when
    /// called once per period (see [`Method::AdamsBashforthMoulton`]): the paper's
    /// fixed-step setting as it ran.
    Rk38 {
        /// Number of equal steps per call, ≥ 1.
        substeps: usize,
    },
    /// Explicit Euler with `substeps` equal steps; linear dense output.
    Euler {
        /// Number of equal steps per call, ≥ 1.
        substeps: usize,
    },
    /// 4th-order Adams–Bashforth–Moulton PECE with `substeps` equal steps,
    /// the first three of each call done with classical RK4 (the history is
    /// not carried across calls); cubic Hermite dense output.
    ///
    /// Against torchdiffeq's `fixed_adams` (read from its source,
    /// `torchdiffeq/_impl/fixed_adams.py` and `rk_common.py`): torchdiffeq builds a
    /// new solver, with an empty history, at every `odeint` call, steps on the
    /// output grid unless `step_size` is given, and takes an RK4 step while the
    /// history holds fewer than three derivatives — Kutta's 3/8 rule
    /// (`rk4_alt_step_func`, also what its `rk4` method runs), not the classical
    /// tableau used here. From the third step on it predicts with Adams–Bashforth of
    /// the order the history allows (up to 11) and iterates the Adams–Moulton
    /// corrector up to 4 times until it converges to `rtol`/`atol`. Called once per
    /// 0.1 s period with the period's two ends as its grid, `fixed_adams` is therefore
    /// exactly one 3/8-rule RK4 step per period, which is [`Method::Rk38`] with one
    /// step (`trainer eval`'s `fixed_adams` row). Here the order stays 4, the corrector
    /// is applied once, and `substeps ≤ 3` takes only classical RK4 steps.
    AdamsBashforthMoulton {
        /// Number of equal steps per call, ≥ 1.
        substeps: usize,
    },
}

impl Method {
    /// The fixed-step mode for the case study's guarantee with the feasibility
    /// layer: 4th-order Adams–Bashforth–Moulton with 20 sub-steps per 0.1 s
    /// period.
    pub const SAFE_FIXED: Method = Method::AdamsBashforthMoulton { substeps: 20 };

    /// The method a name gives: `dopri5` (default options) or `<rk4|rk38|abm|euler>x<N>`, `N ≥ 1`
    /// steps per call (`abmx20` is [`Method::SAFE_FIXED`]); the error says what was expected.
    pub fn parse(name: &str) -> Result<Method, String> {
        if name == "dopri5" {
            return Ok(Method::Dopri5(Dopri5Options::default()));
        }
        let bad =
            || format!("{name:?}: expected dopri5 or <rk4|rk38|abm|euler>x<steps> (e.g. rk4x1)");
        let (kind, n) = name.split_once('x').ok_or_else(bad)?;
        let substeps: usize = n.parse().map_err(|_| bad())?;
        if substeps == 0 {
            return Err(format!("{name:?}: at least one step per call"));
        }
        match kind {
            "rk4" => Ok(Method::Rk4 { substeps }),
            "rk38" => Ok(Method::Rk38 { substeps }),
            "abm" => Ok(Method::AdamsBashforthMoulton { substeps }),
            "euler" => Ok(Method::Euler { substeps }),
            _ => Err(bad()),
        }
    }

    /// Its name, as [`Self::parse`] reads it (`dopri5`, whatever its options, or `rk4x10`, ...).
    pub fn name(&self) -> String {
        match self {
            Self::Dopri5(_) => "dopri5".into(),
            Self::Rk4 { substeps } => format!("rk4x{substeps}"),
            Self::Rk38 { substeps } => format!("rk38x{substeps}"),
            Self::Euler { substeps } => format!("eulerx{substeps}"),
            Self::AdamsBashforthMoulton { substeps } => format!("abmx{substeps}"),
        }
    }

    /// Checks the options of the method.
    pub fn validate(&self) -> Result<(), IntegrateError> {
        match self {
            Self::Dopri5(options) => options.validate(),
            Self::Rk4 { substeps }
            | Self::Rk38 { substeps }
            | Self::Euler { substeps }
            | Self::AdamsBashforthMoulton { substeps } => {
                if *substeps == 0 {
                    Err(IntegrateError::invalid("substeps must be >= 1"))
                } else {
                    Ok(())
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_to_their_methods() {
        for m in [
            Method::Dopri5(Dopri5Options::default()),
            Method::Rk4 { substeps: 1 },
            Method::Rk38 { substeps: 3 },
            Method::Euler { substeps: 100 },
            Method::SAFE_FIXED,
        ] {
            assert_eq!(Method::parse(&m.name()), Ok(m));
        }
        assert_eq!(Method::SAFE_FIXED.name(), "abmx20");
        for bad in [
            "",
            "rk4",
            "rk4x0",
            "rk4x-1",
            "x3",
            "midpointx2",
            "rk4x1.5",
            "Dopri5",
        ] {
            assert!(Method::parse(bad).is_err(), "{bad}");
        }
        assert!(Method::parse("rk4x0")
            .unwrap_err()
            .contains("at least one step"));
    }
}
