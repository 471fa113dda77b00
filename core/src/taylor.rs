//! Truncated Taylor polynomials: time derivatives along a flow, to any order.
//!
//! `Taylor { c }` represents `c₀ + c₁τ + c₂τ² + …` truncated at the length of its longest operand.
//! The coefficients are themselves [`Real`] (typically `num-dual` numbers), so one evaluation gives
//! the derivatives `dʲb/dτʲ` along the flow *and* their derivatives with respect to the state,
//! the control and the gains. Constants have length 1 and broadcast.
//!
//! The recurrences are the standard ones of Taylor-mode automatic differentiation (Griewank &
//! Walther, *Evaluating Derivatives*, 2nd ed., §13.2, Table 13.1).

use crate::real::Real;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A truncated Taylor series with coefficients in `D`.
#[derive(Clone, Debug)]
pub struct Taylor<D> {
    /// Taylor coefficients `c_k = (1/k!) dᵏf/dτᵏ`.
    pub c: Vec<D>,
}

impl<D: Real> Taylor<D> {
    /// A constant series.
    pub fn constant(value: D) -> Self {
        Self { c: vec![value] }
    }

    /// The series `value + τ` (the independent variable) carried to `order`.
    ///
    /// Series are truncated at their longest operand, so a variable must carry the full order:
    /// `sin(t0 + τ)` of a length-2 series would lose every derivative past the first.
    pub fn variable(value: D, order: usize) -> Self {
        let mut c = vec![D::cst(0.0); order.max(1) + 1];
        c[0] = value;
        c[1] = D::cst(1.0);
        Self { c }
    }

    /// Coefficient `k`, zero past the stored length.
    #[inline]
    pub fn coeff(&self, k: usize) -> D {
        self.c.get(k).cloned().unwrap_or_else(|| D::cst(0.0))
    }

    /// The `k`-th derivative `dᵏf/dτᵏ = k! c_k` at `τ = 0`.
    pub fn derivative(&self, k: usize) -> D {
        let factorial: f64 = (1..=k).map(|i| i as f64).product();
        self.coeff(k) * factorial
    }

    /// Every coefficient times `factor`.
    pub fn scale(&self, factor: &D) -> Self {
        self.map_coeffs(|a| a.clone() * factor.clone())
    }

    fn len(&self) -> usize {
        self.c.len()
    }

    fn map_coeffs(&self, f: impl Fn(&D) -> D) -> Self {
        Self {
            c: self.c.iter().map(f).collect(),
        }
    }

    /// `sin` and `cos` together: `s_k = (1/k) Σ j a_j c_{k−j}`, `c_k = −(1/k) Σ j a_j s_{k−j}`.
    fn sin_cos(&self) -> (Self, Self) {
        let n = self.len();
        let mut s = Vec::with_capacity(n);
        let mut c = Vec::with_capacity(n);
        s.push(self.c[0].sin());
        c.push(self.c[0].cos());
        for k in 1..n {
            let mut sk = D::cst(0.0);
            let mut ck = D::cst(0.0);
            for j in 1..=k {
                let ja = self.c[j].clone() * j as f64;
                sk = sk + ja.clone() * c[k - j].clone();
                ck = ck - ja * s[k - j].clone();
            }
            s.push(sk / k as f64);
            c.push(ck / k as f64);
        }
        (Self { c: s }, Self { c })
    }
}

impl<D: Real> Add for Taylor<D> {
    type Output = Self;
    fn add(self, rhs: Self) -> Self {
        let n = self.len().max(rhs.len());
        Self {
            c: (0..n).map(|k| self.coeff(k) + rhs.coeff(k)).collect(),
        }
    }
}

impl<D: Real> Sub for Taylor<D> {
    type Output = Self;
    fn sub(self, rhs: Self) -> Self {
        let n = self.len().max(rhs.len());
        Self {
            c: (0..n).map(|k| self.coeff(k) - rhs.coeff(k)).collect(),
        }
    }
}

impl<D: Real> Mul for Taylor<D> {
    type Output = Self;
    /// Cauchy product `c_k = Σ_{j≤k} a_j b_{k−j}`, truncated at the longer operand.
    fn mul(self, rhs: Self) -> Self {
        if rhs.len() == 1 {
            return self.scale(&rhs.c[0]);
        }
        if self.len() == 1 {
            return rhs.scale(&self.c[0]);
        }
        let n = self.len().max(rhs.len());
        let c = (0..n)
            .map(|k| {
                let lo = k.saturating_sub(rhs.len() - 1);
                let hi = k.min(self.len() - 1);
                (lo..=hi).fold(D::cst(0.0), |acc, j| {
                    acc + self.c[j].clone() * rhs.c[k - j].clone()
                })
            })
            .collect();
        Self { c }
    }
}

impl<D: Real> Div for Taylor<D> {
    type Output = Self;
    /// `c_k = (a_k − Σ_{j<k} c_j b_{k−j}) / b_0`.
    fn div(self, rhs: Self) -> Self {
        if rhs.len() == 1 {
            let r = rhs.c[0].clone();
            return self.map_coeffs(|a| a.clone() / r.clone());
        }
        let n = self.len().max(rhs.len());
        let mut c: Vec<D> = Vec::with_capacity(n);
        for k in 0..n {
            let mut ck = self.coeff(k);
            for j in k.saturating_sub(rhs.len() - 1)..k {
                ck = ck - c[j].clone() * rhs.c[k - j].clone();
            }
            c.push(ck / rhs.c[0].clone());
        }
        Self { c }
    }
}

impl<D: Real> Neg for Taylor<D> {
    type Output = Self;
    fn neg(self) -> Self {
        self.map_coeffs(|a| -a.clone())
    }
}

impl<D: Real> Add<f64> for Taylor<D> {
    type Output = Self;
    fn add(mut self, rhs: f64) -> Self {
        self.c[0] = self.c[0].clone() + rhs;
        self
    }
}

impl<D: Real> Sub<f64> for Taylor<D> {
    type Output = Self;
    fn sub(mut self, rhs: f64) -> Self {
        self.c[0] = self.c[0].clone() - rhs;
        self
    }
}

impl<D: Real> Mul<f64> for Taylor<D> {
    type Output = Self;
    fn mul(self, rhs: f64) -> Self {
        self.map_coeffs(|a| a.clone() * rhs)
    }
}

impl<D: Real> Div<f64> for Taylor<D> {
    type Output = Self;
    fn div(self, rhs: f64) -> Self {
        self.map_coeffs(|a| a.clone() / rhs)
    }
}

impl<D: Real> Real for Taylor<D> {
    fn cst(value: f64) -> Self {
        Self::constant(D::cst(value))
    }

    fn value(&self) -> f64 {
        self.c[0].value()
    }

    fn sin(&self) -> Self {
        self.sin_cos().0
    }

    fn cos(&self) -> Self {
        self.sin_cos().1
    }

    fn tan(&self) -> Self {
        let (s, c) = self.sin_cos();
        s / c
    }

    /// `r_0 = √a_0`, `r_k = (a_k − Σ_{0<j<k} r_j r_{k−j}) / (2 r_0)`.
    fn sqrt(&self) -> Self {
        let n = self.len();
        let mut r: Vec<D> = Vec::with_capacity(n);
        r.push(self.c[0].sqrt());
        for k in 1..n {
            let mut rk = self.c[k].clone();
            for j in 1..k {
                rk = rk - r[j].clone() * r[k - j].clone();
            }
            r.push(rk / (r[0].clone() * 2.0));
        }
        Self { c: r }
    }

    /// `e_0 = exp a_0`, `e_k = (1/k) Σ_{j=1..k} j a_j e_{k−j}`.
    fn exp(&self) -> Self {
        let n = self.len();
        let mut e: Vec<D> = Vec::with_capacity(n);
        e.push(self.c[0].exp());
        for k in 1..n {
            let ek = (1..=k).fold(D::cst(0.0), |acc, j| {
                acc + self.c[j].clone() * e[k - j].clone() * j as f64
            });
            e.push(ek / k as f64);
        }
        Self { c: e }
    }

    /// `l_0 = ln a_0`, `l_k = (a_k − (1/k) Σ_{0<j<k} j l_j a_{k−j}) / a_0`.
    fn ln(&self) -> Self {
        let n = self.len();
        let mut l: Vec<D> = Vec::with_capacity(n);
        l.push(self.c[0].ln());
        for k in 1..n {
            let s = (1..k).fold(D::cst(0.0), |acc, j| {
                acc + l[j].clone() * self.c[k - j].clone() * j as f64
            });
            l.push((self.c[k].clone() - s / k as f64) / self.c[0].clone());
        }
        Self { c: l }
    }

    fn tanh(&self) -> Self {
        // tanh x = 1 − 2 / (e^{2x} + 1)
        let e2 = (self.clone() * 2.0).exp();
        -(Self::cst(2.0) / (e2 + 1.0)) + 1.0
    }

    fn powi(&self, n: i32) -> Self {
        if n < 0 {
            return Self::cst(1.0) / self.powi(-n);
        }
        let mut result = Self::cst(1.0);
        let mut base = self.clone();
        let mut e = n as u32;
        while e > 0 {
            if e & 1 == 1 {
                result = result * base.clone();
            }
            base = base.clone() * base;
            e >>= 1;
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Taylor coefficients of f(t0 + τ) against the known derivatives of each elementary function.
    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn elementary_functions_match_known_derivatives() {
        let t0 = 0.7_f64;
        let x = Taylor {
            c: vec![t0, 1.0, 0.0, 0.0, 0.0],
        };
        let cases: Vec<(Taylor<f64>, [f64; 4])> = vec![
            (x.sin(), [t0.sin(), t0.cos(), -t0.sin(), -t0.cos()]),
            (x.cos(), [t0.cos(), -t0.sin(), -t0.cos(), t0.sin()]),
            (x.exp(), [t0.exp(); 4]),
            (
                x.ln(),
                [t0.ln(), 1.0 / t0, -1.0 / t0.powi(2), 2.0 / t0.powi(3)],
            ),
            (
                x.sqrt(),
                [
                    t0.sqrt(),
                    0.5 * t0.powf(-0.5),
                    -0.25 * t0.powf(-1.5),
                    0.375 * t0.powf(-2.5),
                ],
            ),
            (x.tan(), {
                let (t, s2) = (t0.tan(), 1.0 / t0.cos().powi(2));
                [t, s2, 2.0 * s2 * t, 2.0 * s2 * (s2 + 2.0 * t * t)]
            }),
            (x.powi(3), [t0.powi(3), 3.0 * t0 * t0, 6.0 * t0, 6.0]),
            (
                x.powi(-1),
                [
                    1.0 / t0,
                    -1.0 / t0.powi(2),
                    2.0 / t0.powi(3),
                    -6.0 / t0.powi(4),
                ],
            ),
        ];
        for (i, (series, expected)) in cases.iter().enumerate() {
            for (k, e) in expected.iter().enumerate() {
                let got = series.derivative(k);
                assert!(
                    (got - e).abs() <= 1e-12 * (1.0 + e.abs()),
                    "case {i} order {k}: {got} vs {e}"
                );
            }
        }
        let th = x.tanh();
        let t = t0.tanh();
        let s = 1.0 - t * t;
        assert!((th.derivative(1) - s).abs() < 1e-12);
        assert!((th.derivative(2) + 2.0 * t * s).abs() < 1e-12);
    }

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn product_and_quotient_rules() {
        let x = Taylor::<f64> {
            c: vec![2.0, 1.0, 0.0, 0.0],
        };
        let f = x.clone() * x.clone() * x.clone(); // x³
        let g = f.clone() / x.clone(); // x²
        assert!((g.derivative(0) - 4.0).abs() < 1e-14);
        assert!((g.derivative(1) - 4.0).abs() < 1e-14);
        assert!((g.derivative(2) - 2.0).abs() < 1e-14);
        assert!(g.derivative(3).abs() < 1e-14);
        let h = Taylor::<f64>::cst(3.0) + x.clone() * 2.0 - 1.0;
        assert!((h.derivative(0) - 6.0).abs() < 1e-14 && (h.derivative(1) - 2.0).abs() < 1e-14);
    }
}
