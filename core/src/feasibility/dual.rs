//! A small forward-mode dual number with `N` directions whose elementary functions come from
//! the pure-Rust `libm`, like the crate's `f64`: the certificate's values and rows decide the
//! trajectory, so they must be bit-identical natively and in wasm (`num-dual`'s functions call
//! the platform's `f64::sin`, which is not).

use crate::real::Real;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// `re + Σ_j eps_j ε_j` with `ε_i ε_j = 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dn<const N: usize> {
    /// The value.
    pub re: f64,
    /// The derivatives along the `N` directions.
    pub eps: [f64; N],
}

impl<const N: usize> Dn<N> {
    /// A constant.
    pub fn cst(re: f64) -> Self {
        Self { re, eps: [0.0; N] }
    }

    /// `re` with derivative `eps`.
    pub fn new(re: f64, eps: [f64; N]) -> Self {
        Self { re, eps }
    }

    /// The variable `j`: derivative 1 along direction `j`.
    pub fn var(re: f64, j: usize) -> Self {
        let mut eps = [0.0; N];
        eps[j] = 1.0;
        Self { re, eps }
    }

    #[inline]
    fn chain(self, f: f64, df: f64) -> Self {
        Self {
            re: f,
            eps: self.eps.map(|e| e * df),
        }
    }
}

impl<const N: usize> From<f64> for Dn<N> {
    fn from(re: f64) -> Self {
        Self::cst(re)
    }
}

impl<const N: usize> Add for Dn<N> {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self {
            re: self.re + o.re,
            eps: std::array::from_fn(|j| self.eps[j] + o.eps[j]),
        }
    }
}

impl<const N: usize> Sub for Dn<N> {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self {
            re: self.re - o.re,
            eps: std::array::from_fn(|j| self.eps[j] - o.eps[j]),
        }
    }
}

impl<const N: usize> Mul for Dn<N> {
    type Output = Self;
    #[inline]
    #[allow(clippy::suspicious_arithmetic_impl)] // the product rule
    fn mul(self, o: Self) -> Self {
        Self {
            re: self.re * o.re,
            eps: std::array::from_fn(|j| self.eps[j] * o.re + self.re * o.eps[j]),
        }
    }
}

impl<const N: usize> Div for Dn<N> {
    type Output = Self;
    #[inline]
    #[allow(clippy::suspicious_arithmetic_impl)] // the quotient rule
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.re;
        let q = self.re * inv;
        Self {
            re: q,
            eps: std::array::from_fn(|j| (self.eps[j] - q * o.eps[j]) * inv),
        }
    }
}

impl<const N: usize> Neg for Dn<N> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self {
            re: -self.re,
            eps: self.eps.map(|e| -e),
        }
    }
}

impl<const N: usize> Add<f64> for Dn<N> {
    type Output = Self;
    #[inline]
    fn add(self, o: f64) -> Self {
        Self {
            re: self.re + o,
            eps: self.eps,
        }
    }
}

impl<const N: usize> Sub<f64> for Dn<N> {
    type Output = Self;
    #[inline]
    fn sub(self, o: f64) -> Self {
        Self {
            re: self.re - o,
            eps: self.eps,
        }
    }
}

impl<const N: usize> Mul<f64> for Dn<N> {
    type Output = Self;
    #[inline]
    fn mul(self, o: f64) -> Self {
        Self {
            re: self.re * o,
            eps: self.eps.map(|e| e * o),
        }
    }
}

impl<const N: usize> Div<f64> for Dn<N> {
    type Output = Self;
    #[inline]
    fn div(self, o: f64) -> Self {
        let inv = 1.0 / o;
        Self {
            re: self.re * inv,
            eps: self.eps.map(|e| e * inv),
        }
    }
}

impl<const N: usize> Real for Dn<N> {
    #[inline]
    fn cst(value: f64) -> Self {
        Dn::cst(value)
    }
    #[inline]
    fn value(&self) -> f64 {
        self.re
    }
    #[inline]
    fn sin(&self) -> Self {
        let (s, c) = libm::sincos(self.re);
        self.chain(s, c)
    }
    #[inline]
    fn cos(&self) -> Self {
        let (s, c) = libm::sincos(self.re);
        self.chain(c, -s)
    }
    #[inline]
    fn tan(&self) -> Self {
        let t = libm::tan(self.re);
        self.chain(t, 1.0 + t * t)
    }
    #[inline]
    fn sqrt(&self) -> Self {
        let r = libm::sqrt(self.re);
        self.chain(r, 0.5 / r)
    }
    #[inline]
    fn exp(&self) -> Self {
        let e = libm::exp(self.re);
        self.chain(e, e)
    }
    #[inline]
    fn ln(&self) -> Self {
        self.chain(libm::log(self.re), 1.0 / self.re)
    }
    #[inline]
    fn tanh(&self) -> Self {
        let t = libm::tanh(self.re);
        self.chain(t, 1.0 - t * t)
    }
    #[inline]
    fn powi(&self, n: i32) -> Self {
        let p = libm::pow(self.re, n as f64);
        let dp = if n == 0 {
            0.0
        } else {
            n as f64 * libm::pow(self.re, (n - 1) as f64)
        };
        self.chain(p, dp)
    }
    #[inline]
    fn square(&self) -> Self {
        *self * *self
    }
    #[inline]
    fn sin_cos(&self) -> (Self, Self) {
        let (s, c) = libm::sincos(self.re);
        (self.chain(s, c), self.chain(c, -s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_of_a_composite_match_the_chain_rule() {
        let x = Dn::<2>::var(0.7, 0);
        let y = Dn::<2>::var(1.3, 1);
        let f = (x.sin() * y.exp() + x.tan() / y).ln() * 2.0 - x.cos().square();
        let (xv, yv) = (0.7_f64, 1.3_f64);
        let inner = xv.sin() * yv.exp() + xv.tan() / yv;
        let dfx = 2.0 * (xv.cos() * yv.exp() + (1.0 + xv.tan().powi(2)) / yv) / inner
            + 2.0 * xv.cos() * xv.sin();
        let dfy = 2.0 * (xv.sin() * yv.exp() - xv.tan() / (yv * yv)) / inner;
        assert!((f.eps[0] - dfx).abs() < 1e-12 && (f.eps[1] - dfy).abs() < 1e-12);
    }
}
