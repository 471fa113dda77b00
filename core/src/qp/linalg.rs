//! Small dense linear algebra shared by the QP solvers and the backward pass.

/// `a · b`.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves the row-major `k × k` system in place (partial pivoting); `false` if singular.
pub(crate) fn gauss_solve(mat: &mut [f64], k: usize, v: &mut [f64]) -> bool {
    for c in 0..k {
        let piv = (c..k).fold(c, |p, r| {
            if mat[r * k + c].abs() > mat[p * k + c].abs() {
                r
            } else {
                p
            }
        });
        if mat[piv * k + c].is_nan() || mat[piv * k + c].abs() <= 1e-12 {
            return false;
        }
        for j in 0..k {
            mat.swap(c * k + j, piv * k + j);
        }
        v.swap(c, piv);
        for r in c + 1..k {
            let f = mat[r * k + c] / mat[c * k + c];
            for j in c..k {
                mat[r * k + j] -= f * mat[c * k + j];
            }
            v[r] -= f * v[c];
        }
    }
    for c in (0..k).rev() {
        let tail: f64 = (c + 1..k).map(|j| mat[c * k + j] * v[j]).sum();
        v[c] = (v[c] - tail) / mat[c * k + c];
    }
    v.iter().all(|x| x.is_finite())
}
