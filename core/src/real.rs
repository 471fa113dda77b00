//! The scalar type every system and barrier is written over.
//!
//! A system `ẋ = h(x, u)` and a barrier `b(x, t)` are written once, generic over [`Real`]. The
//! same code then runs on `f64` (simulation), on `num-dual`'s forward-mode dual numbers (first and
//! second derivatives with respect to any set of inputs) and on [`crate::taylor::Taylor`]
//! polynomials (time derivatives along the flow, to any order). That is how the HOCBF chain
//! `ψ0 … ψ(m+1)` is obtained for any system without hand-written derivatives.
//!
//! On `f64` the elementary functions come from the pure-Rust `libm` crate rather than the
//! platform's C library, so that a simulation gives bit-identical results natively and in wasm.

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, Scalar};
use num_dual::{Dual, Dual2, Dual2Vec, DualNum, DualStruct, DualVec, HyperDual};
use std::fmt::Debug;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A real scalar: `f64`, a `num-dual` number over `f64`, or a Taylor polynomial of those.
///
/// Only the operations the dynamics and barriers of this crate need; add a method here (and to
/// the implementations) if a new system needs another elementary function.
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
    /// `(sin x, cos x)`.
    fn sin_cos(&self) -> (Self, Self) {
        (self.sin(), self.cos())
    }
}

impl Real for f64 {
    #[inline]
    fn cst(value: f64) -> Self {
        value
    }
    #[inline]
    fn value(&self) -> f64 {
        *self
    }
    #[inline]
    fn sin(&self) -> Self {
        libm::sin(*self)
    }
    #[inline]
    fn cos(&self) -> Self {
        libm::cos(*self)
    }
    #[inline]
    fn tan(&self) -> Self {
        libm::tan(*self)
    }
    #[inline]
    fn sqrt(&self) -> Self {
        libm::sqrt(*self)
    }
    #[inline]
    fn exp(&self) -> Self {
        libm::exp(*self)
    }
    #[inline]
    fn ln(&self) -> Self {
        libm::log(*self)
    }
    #[inline]
    fn tanh(&self) -> Self {
        libm::tanh(*self)
    }
    #[inline]
    fn powi(&self, n: i32) -> Self {
        libm::pow(*self, n as f64)
    }
    #[inline]
    fn sin_cos(&self) -> (Self, Self) {
        libm::sincos(*self)
    }
}

/// `Real` for a `num-dual` type through its `DualNum` implementation.
macro_rules! real_via_dual_num {
    () => {
        #[inline]
        fn cst(value: f64) -> Self {
            Self::from(value)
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
    };
}

impl<T: DualNum<Primitive = f64>> Real for Dual<T> {
    real_via_dual_num!();
}

impl<T: DualNum<Primitive = f64>> Real for Dual2<T> {
    real_via_dual_num!();
}

impl<T: DualNum<Primitive = f64>> Real for HyperDual<T> {
    real_via_dual_num!();
}

impl<T: DualNum<Primitive = f64> + Scalar, D: Dim> Real for DualVec<T, D>
where
    DefaultAllocator: Allocator<D>,
    DualVec<T, D>: DualNum<Primitive = f64>,
{
    real_via_dual_num!();
}

impl<T: DualNum<Primitive = f64> + Scalar, D: Dim> Real for Dual2Vec<T, D>
where
    DefaultAllocator: Allocator<nalgebra::U1, D> + Allocator<D, D>,
    Dual2Vec<T, D>: DualNum<Primitive = f64>,
{
    real_via_dual_num!();
}
