//! The problem data (a borrowed view), its validation and the row preprocessing
//! shared by both solvers.

use super::{QpError, QpSolution};

/// Whether a row may be loosened when the rows are jointly infeasible.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowKind {
    /// A safety (CBF) row: loosened by the common slack `s*` when infeasible.
    Safety,
    /// A hard row (control bound): never loosened.
    Hard,
}

/// `minimise ½ (ŷ − y)ᵀ H (ŷ − y)  subject to  G ŷ ≤ h`, with `H = diag(weights)`.
///
/// Row `i` reads `Σ_j g[i*n + j] ŷ_j ≤ h[i]`.
#[derive(Clone, Copy, Debug)]
pub struct QpProblem<'a> {
    /// Diagonal of `H` (length `n`, every entry finite and `> 0`).
    pub weights: &'a [f64],
    /// The reference `y` (length `n`).
    pub y: &'a [f64],
    /// `G`, row-major, length `r * n`.
    pub g: &'a [f64],
    /// `h` (length `r`).
    pub h: &'a [f64],
    /// Kind of each row (length `r`).
    pub kinds: &'a [RowKind],
}

/// A QP that owns its data, for a caller that builds its rows (tests, fuzz targets, benches, the
/// Python package's batches), viewed as a [`QpProblem`] to solve.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OwnedQp {
    /// Diagonal of `H`.
    pub weights: Vec<f64>,
    /// The reference `y`.
    pub y: Vec<f64>,
    /// `G`, row-major.
    pub g: Vec<f64>,
    /// `h`.
    pub h: Vec<f64>,
    /// Kind of each row.
    pub kinds: Vec<RowKind>,
}

impl OwnedQp {
    /// The problem `minimise ½ (ŷ − y)ᵀ diag(weights) (ŷ − y)` with no rows yet.
    pub fn new(weights: Vec<f64>, y: Vec<f64>) -> Self {
        Self {
            weights,
            y,
            ..Self::default()
        }
    }

    /// Adds the row `g · ŷ ≤ h` of kind `kind`.
    pub fn push_row(&mut self, g: &[f64], h: f64, kind: RowKind) {
        self.g.extend_from_slice(g);
        self.h.push(h);
        self.kinds.push(kind);
    }

    /// The borrowed view the solvers take.
    pub fn view(&self) -> QpProblem<'_> {
        QpProblem {
            weights: &self.weights,
            y: &self.y,
            g: &self.g,
            h: &self.h,
            kinds: &self.kinds,
        }
    }

    /// Number of variables.
    pub fn n(&self) -> usize {
        self.weights.len()
    }

    /// Row `i` of `G`.
    pub fn row(&self, i: usize) -> &[f64] {
        let n = self.n();
        &self.g[i * n..(i + 1) * n]
    }
}

/// A QP solver: fills `out` (resizing its vectors in place) or returns a typed error.
pub trait QpSolver {
    /// Solves `p`, relaxing the `Safety` rows when the rows are jointly infeasible.
    fn solve(&mut self, p: &QpProblem<'_>, out: &mut QpSolution) -> Result<(), QpError>;
}

/// Right-hand-side loosening used in phase 2 of the relaxation, for a minimal slack `s*`:
/// `s*·(1 + 1e-6) + 1e-9`.
///
/// At exactly `s*` the loosened polytope is typically a single point (or a face of
/// measure zero), which the dense solver may misjudge by one rounding error and on
/// which an interior-point method stalls (a margin of `1e-9·s*` still makes Clarabel
/// stall); this margin keeps phase 2 strictly feasible with a usable interior, at the
/// price of a `ŷ` that is `O(1e-6·s*)` from the exact lexicographic one. Both solvers use it, so they agree; the reported
/// slack is `s*` itself.
pub fn loosened_slack(slack: f64) -> f64 {
    slack * (1.0 + 1e-6) + 1e-9
}

impl QpProblem<'_> {
    /// Number of variables `n`.
    pub fn n(&self) -> usize {
        self.weights.len()
    }

    /// Number of rows `r`.
    pub fn rows(&self) -> usize {
        self.h.len()
    }

    /// Row `i` of `G` (requires a validated problem).
    pub(crate) fn row(&self, i: usize) -> &[f64] {
        let n = self.n();
        &self.g[i * n..(i + 1) * n]
    }

    /// Checks lengths, finiteness and positivity of the weights.
    pub fn validate(&self) -> Result<(), QpError> {
        let n = self.n();
        if n == 0 {
            return Err(QpError::NoVariables);
        }
        let r = self.rows();
        check_len("y", n, self.y.len())?;
        check_len("kinds", r, self.kinds.len())?;
        check_len("g", r.saturating_mul(n), self.g.len())?;
        check_finite("weights", self.weights)?;
        check_finite("y", self.y)?;
        check_finite("g", self.g)?;
        check_finite("h", self.h)?;
        match self.weights.iter().position(|&w| w <= 0.0) {
            Some(index) => Err(QpError::NonPositiveWeight {
                index,
                value: self.weights[index],
            }),
            None => Ok(()),
        }
    }
}

pub(crate) fn check_len(what: &'static str, expected: usize, found: usize) -> Result<(), QpError> {
    if expected == found {
        Ok(())
    } else {
        Err(QpError::Dimension {
            what,
            expected,
            found,
        })
    }
}

pub(crate) fn check_finite(what: &'static str, v: &[f64]) -> Result<(), QpError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(QpError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// How a row enters the solvers after normalisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum RowClass {
    /// `out · x ≤ b` with `‖out‖ = 1`; the original row is `out / sigma` (so that
    /// an original multiplier is `λ = σ μ` for a normalised one `μ`).
    Regular { b: f64, sigma: f64 },
    /// Always satisfied: a zero row with `h ≥ 0` (or an infinitely far half-space).
    Ignored,
    /// Never satisfied as posed: a zero row with `h < 0` (or normalised `b = −∞`).
    Unsatisfiable,
}

/// Normalises the row `Σ_j g_j col_j x_j ≤ h` (with `col_j = 1` when `col` is `None`)
/// to unit Euclidean norm, writing the normalised coefficients into `out`.
///
/// Magnitudes are pre-scaled by their maximum, so rows of norm up to `f64::MAX`
/// neither overflow nor underflow.
pub(crate) fn normalise_row(g: &[f64], h: f64, col: Option<&[f64]>, out: &mut [f64]) -> RowClass {
    let m0 = g.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if m0 == 0.0 {
        out.iter_mut().for_each(|o| *o = 0.0);
        return if h >= 0.0 {
            RowClass::Ignored
        } else {
            RowClass::Unsatisfiable
        };
    }
    for (j, (o, &v)) in out.iter_mut().zip(g).enumerate() {
        *o = (v / m0) * col.map_or(1.0, |c| c[j]);
    }
    let m1 = out.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let unit = out.iter().map(|v| (v / m1) * (v / m1)).sum::<f64>().sqrt();
    out.iter_mut().for_each(|o| *o = (*o / m1) / unit);
    let nrm = m1 * unit;
    let b = (h / m0) / nrm;
    if b == f64::INFINITY {
        RowClass::Ignored
    } else if b == f64::NEG_INFINITY {
        RowClass::Unsatisfiable
    } else {
        RowClass::Regular {
            b,
            sigma: 1.0 / (m0 * nrm),
        }
    }
}

/// Scale of the objective: `max_j H_jj`. Both solvers minimise the objective divided by
/// it (same minimiser) and multiply the multipliers back.
pub(crate) fn weight_scale(weights: &[f64]) -> f64 {
    weights.iter().fold(0.0_f64, |m, &w| m.max(w))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn normalise_scales_huge_rows_without_overflow() {
        let mut out = [0.0; 2];
        let c = normalise_row(&[1e300, 1e300], 1e300, None, &mut out);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((out[0] - s).abs() < 1e-15 && (out[1] - s).abs() < 1e-15);
        match c {
            RowClass::Regular { b, sigma } => {
                assert!((b - s).abs() < 1e-15);
                assert!((sigma * 1e300 - s).abs() < 1e-15);
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn zero_rows_are_classified_by_the_sign_of_h() {
        let mut out = [0.0; 2];
        assert_eq!(
            normalise_row(&[0.0, 0.0], 0.0, None, &mut out),
            RowClass::Ignored
        );
        assert_eq!(
            normalise_row(&[0.0, 0.0], -1e-300, None, &mut out),
            RowClass::Unsatisfiable
        );
    }

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn validate_names_the_array() {
        let w = [1.0, 1.0];
        let p = QpProblem {
            weights: &w,
            y: &[0.0, 0.0],
            g: &[1.0, 0.0, 0.0],
            h: &[1.0],
            kinds: &[RowKind::Safety],
        };
        assert_eq!(
            p.validate(),
            Err(QpError::Dimension {
                what: "g",
                expected: 2,
                found: 3
            })
        );
    }
}
