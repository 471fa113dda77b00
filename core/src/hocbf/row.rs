use super::error::{check_vec, HocbfError};
use super::params::HocbfParams;

/// One dCBF row `ψ(m+1) = a · u̇ + c ≥ 0`, with the chain's values.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DcbfRow {
    /// `ψ0 … ψm` at the point (`ψ0 = b`).
    pub psi: Vec<f64>,
    /// `a = ∂ψm/∂u`, one entry per control.
    pub a: Vec<f64>,
    /// `c = ∂ψm/∂x · h(x, u) + ∂ψm/∂t + ϑp ψm`.
    pub c: f64,
}

impl DcbfRow {
    /// `ψ(m+1)` for a given `u̇`.
    pub fn psi_next(&self, udot: &[f64]) -> f64 {
        self.a.iter().zip(udot).map(|(a, d)| a * d).sum::<f64>() + self.c
    }
}

/// Gradients of a dCBF row with respect to `w = (x, u, p1..pm, ϑp)` (in that order).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DcbfRowGrad {
    /// Number of variables in `w`.
    pub n_vars: usize,
    /// `∂a_k/∂w_j` at `da[k * n_vars + j]`.
    pub da: Vec<f64>,
    /// `∂c/∂w_j`.
    pub dc: Vec<f64>,
}

impl DcbfRowGrad {
    pub(crate) fn reset(&mut self, nu: usize, n_vars: usize) {
        self.n_vars = n_vars;
        self.da.clear();
        self.da.resize(nu * n_vars, 0.0);
        self.dc.clear();
        self.dc.resize(n_vars, 0.0);
    }
}

/// Something that produces dCBF rows for a state: the seam between the safety maths and the QP.
///
/// Several barriers (several obstacles) give several rows, indexed `0..n_rows()`.
pub trait RowSource {
    /// State dimension.
    fn nx(&self) -> usize;
    /// Control dimension.
    fn nu(&self) -> usize;
    /// Number of barriers, hence of dCBF rows.
    fn n_rows(&self) -> usize;
    /// Checks the inputs of [`Self::row`] once, at the boundary: valid gains, `x` and `u` of the
    /// right lengths and finite, `t` finite, `k` an existing row.
    fn check_point(
        &self,
        k: usize,
        params: &HocbfParams,
        x: &[f64],
        u: &[f64],
        t: f64,
    ) -> Result<(), HocbfError> {
        params.validate()?;
        check_vec("x", x, self.nx())?;
        check_vec("u", u, self.nu())?;
        check_vec("t", &[t], 1)?;
        if k >= self.n_rows() {
            return Err(HocbfError::NoSuchBarrier {
                index: k,
                count: self.n_rows(),
            });
        }
        Ok(())
    }
    /// Row `k` at `(x, u, t)`.
    fn row(
        &self,
        k: usize,
        params: &HocbfParams,
        x: &[f64],
        u: &[f64],
        t: f64,
        out: &mut DcbfRow,
    ) -> Result<(), HocbfError>;
    /// Row `k` at `(x, u, t)` and its gradients with respect to `(x, u, p, ϑp)`.
    fn row_with_grad(
        &self,
        k: usize,
        params: &HocbfParams,
        x: &[f64],
        u: &[f64],
        t: f64,
        out: &mut DcbfRow,
        grad: &mut DcbfRowGrad,
    ) -> Result<(), HocbfError>;
}
