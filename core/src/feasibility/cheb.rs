//! Chebyshev series on an interval, generic over [`Real`]: interpolation at the Chebyshev–Lobatto
//! points, exact integration of the series, Clenshaw evaluation. The backup manoeuvre's steering
//! ramp is integrated with it (spectrally accurate for its smooth integrands, and a smooth
//! function of the interval's ends, so dual numbers differentiate through it).

use crate::real::Real;

/// Number of Chebyshev–Lobatto intervals (`N + 1` points).
pub const N: usize = 12;

/// `cos(π j / N)` for `j = 0..=N` (the Lobatto points on `[−1, 1]`, from 1 down to −1).
pub fn nodes() -> [f64; N + 1] {
    std::array::from_fn(|j| libm::cos(std::f64::consts::PI * j as f64 / N as f64))
}

/// `cos(π j k / N)` for `j, k = 0..=N`.
fn cos_table() -> &'static [[f64; N + 1]; N + 1] {
    use std::sync::OnceLock;
    static TABLE: OnceLock<[[f64; N + 1]; N + 1]> = OnceLock::new();
    TABLE.get_or_init(|| {
        std::array::from_fn(|j| {
            std::array::from_fn(|k| {
                libm::cos(std::f64::consts::PI * ((j * k) % (2 * N)) as f64 / N as f64)
            })
        })
    })
}

/// The Chebyshev coefficients `c_k` of the interpolant of `values` (at [`nodes`]):
/// `f(x) = Σ_k c_k T_k(x)`.
pub fn coefficients<S: Real>(values: &[S; N + 1]) -> [S; N + 1] {
    let table = cos_table();
    std::array::from_fn(|k| {
        let mut acc = S::cst(0.0);
        for (j, v) in values.iter().enumerate() {
            let w = if j == 0 || j == N { 0.5 } else { 1.0 };
            acc = acc + v.clone() * (w * table[j][k]);
        }
        let scale = if k == 0 || k == N {
            1.0 / N as f64
        } else {
            2.0 / N as f64
        };
        acc * scale
    })
}

/// The coefficients of `F(x) = ∫_{−1}^{x} f(s) ds · half` (`half` the interval's half-length,
/// so that `F` is the integral in the interval's own variable).
pub fn integral<S: Real>(c: &[S; N + 1], half: &S) -> [S; N + 1] {
    let mut out: [S; N + 1] = std::array::from_fn(|_| S::cst(0.0));
    // Interpolant of degree N; its integral has degree N + 1, truncated (the coefficient of
    // T_{N+1} is c_N / (2(N + 1)), below the interpolation error for the smooth integrands here).
    for k in 1..=N {
        let prev = c[k - 1].clone() * if k == 1 { 2.0 } else { 1.0 };
        let next = if k < N { c[k + 1].clone() } else { S::cst(0.0) };
        out[k] = (prev - next) / (2.0 * k as f64);
    }
    // F(−1) = 0: T_k(−1) = (−1)^k.
    let mut at_minus_one = S::cst(0.0);
    for (k, v) in out.iter().enumerate().skip(1) {
        at_minus_one = if k % 2 == 0 {
            at_minus_one + v.clone()
        } else {
            at_minus_one - v.clone()
        };
    }
    out[0] = -at_minus_one;
    for v in out.iter_mut() {
        *v = v.clone() * half.clone();
    }
    out
}

/// `Σ_k c_k T_k(x)` by Clenshaw's recurrence.
pub fn eval<S: Real>(c: &[S; N + 1], x: &S) -> S {
    let (mut b1, mut b2) = (S::cst(0.0), S::cst(0.0));
    for k in (1..=N).rev() {
        let b0 = c[k].clone() + x.clone() * b1.clone() * 2.0 - b2;
        b2 = b1;
        b1 = b0;
    }
    c[0].clone() + x.clone() * b1 - b2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_smooth_functions_to_rounding() {
        // ∫_{a}^{τ} cos(3 s) ds on [a, b] = [0.2, 0.7] (a piece of the steering transient).
        let (a, b) = (0.2_f64, 0.7_f64);
        let half = 0.5 * (b - a);
        let x = nodes();
        let vals: [f64; N + 1] = std::array::from_fn(|j| (3.0 * (a + half * (1.0 + x[j]))).cos());
        let c = coefficients(&vals);
        let ic = integral(&c, &half);
        for tau in [0.2, 0.35, 0.5, 0.61, 0.7] {
            let xi = (2.0 * tau - a - b) / (b - a);
            let want = ((3.0 * tau).sin() - (3.0 * a).sin()) / 3.0;
            assert!((eval(&ic, &xi) - want).abs() < 1e-12, "{tau}");
            let f = eval(&c, &xi);
            assert!((f - (3.0 * tau).cos()).abs() < 1e-12);
        }
    }
}
