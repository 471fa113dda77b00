//! The scalar type every system and barrier is written over.
//!
//! A system `ẋ = h(x, u)` and a barrier `b(x, t)` are written once, generic over [`Real`]. The
//! same code then runs on `f64` (simulation), on `num-dual`'s forward-mode dual numbers (first and
//! second derivatives with respect to any set of inputs) and on [`crate::taylor::Taylor`]
//! polynomials (time derivatives along the flow, to any order). That is how the HOCBF chain
//! `ψ0 … ψ(m+1)` is obtained for any system without hand-written derivatives.

use num_dual::{DualNum, DualStruct};
use std::fmt::Debug;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A real scalar: `f64`, any `num-dual` number over `f64`, or a Taylor polynomial of those.
///
/// Only the operations the dynamics and barriers of this crate need; add a method here (and to
/// the two implementations) if a new system needs another elementary function.
pub trait Real:
    Clone
    + Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + 'static
{
    /// A constant (all derivative parts zero).
    fn cst(value: f64) -> Self;
    /// The real (value) part.
    fn value(&self) -> f64;
    /// `sin x`.
    fn sin(&self) -> Self;
    /// `cos x`.
    fn cos(&self) -> Self;
    /// `tan x`.
    fn tan(&self) -> Self;
    /// `√x`.
    fn sqrt(&self) -> Self;
    /// `eˣ`.
    fn exp(&self) -> Self;
    /// `ln x`.
    fn ln(&self) -> Self;
    /// `tanh x`.
    fn tanh(&self) -> Self;
    /// `xⁿ` for an integer `n`.
    fn powi(&self, n: i32) -> Self;
    /// `x²`.
    fn square(&self) -> Self {
        self.clone() * self.clone()
    }
}

impl<T: DualNum<Primitive = f64>> Real for T {
    #[inline]
    fn cst(value: f64) -> Self {
        T::from(value)
    }
    #[inline]
    fn value(&self) -> f64 {
        DualStruct::re(self)
    }
    #[inline]
    fn sin(&self) -> Self {
        DualNum::sin(self)
    }
    #[inline]
    fn cos(&self) -> Self {
        DualNum::cos(self)
    }
    #[inline]
    fn tan(&self) -> Self {
        DualNum::tan(self)
    }
    #[inline]
    fn sqrt(&self) -> Self {
        DualNum::sqrt(self)
    }
    #[inline]
    fn exp(&self) -> Self {
        DualNum::exp(self)
    }
    #[inline]
    fn ln(&self) -> Self {
        DualNum::ln(self)
    }
    #[inline]
    fn tanh(&self) -> Self {
        DualNum::tanh(self)
    }
    #[inline]
    fn powi(&self, n: i32) -> Self {
        DualNum::powi(self, n)
    }
}
