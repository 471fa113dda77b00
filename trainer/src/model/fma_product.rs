//! Matrix products with candle's rounding, without its per-call packing: the network op's
//! products at batch sizes where they are a training step's largest cost.
//!
//! candle multiplies f64 matrices with the `gemm` crate. On a CPU with FMA, `gemm`'s main path
//! (every shape except a few small ones, see [`gemm_main_path`]) computes each element of
//! `C = A·B` as one chain of fused multiply-adds over `k`, in order and from zero, whatever
//! its blocking and packing: `c = fma(a₀, b₀, 0)`, then `c = fma(aₖ, bₖ, c)`, then stores
//! `1·c`. [`product`] computes the same chain with the `B` operand read in place, so its
//! results are those of candle's matmul bit for bit. As each vector lane holds one element's
//! chain, the lanes' width does not change a result: where the CPU has AVX-512, [`product`]
//! uses it (candle's `gemm` is built for AVX2 only), in tiles of 5 rows by 32 columns; with
//! AVX2 + FMA, 4 rows by 12. Where `gemm` would take another path (a horizontal kernel for
//! small outputs, `gevv` for `k ≤ 2`, matrix-vector products), or where the CPU has no FMA
//! (then `gemm` rounds the products separately), [`product`] declines and the caller keeps
//! candle's matmul. The tests hold both kernels equal to candle's matmul bit for bit over
//! shapes on both sides of every dispatch rule.

/// How a product's elements reach the output.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Store<'a> {
    /// `c = Σ`.
    Write,
    /// `c = Σ + bias[j]`, a row vector added after the product.
    AddRow(&'a [f64]),
    /// `c = c + Σ`, the product added to what the output holds.
    Accumulate,
}

/// The left operand: element `(i, k)` at `data[offset + i·rs + k·cs]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Strided<'a> {
    pub data: &'a [f64],
    pub offset: usize,
    pub rs: usize,
    pub cs: usize,
}

/// Whether candle's matmul of an (m, k) by (k, n) product, with the operands' strides
/// (column stride, row stride) as candle hands them to `gemm` and a row-major output, runs
/// `gemm`'s main path: one FMA chain per element over all of `k`. Conservative: a shape this
/// says no to is left to candle, which is always exact.
pub(crate) fn gemm_main_path(
    (m, n, k): (usize, usize, usize),
    lhs_cs: usize,
    rhs_rs: usize,
) -> bool {
    // `gemm` swaps the operands for a row-major output (n > 1), which swaps the roles of the
    // two strides below: the horizontal kernel's condition reads the same either way. Below 2
    // rows or columns it runs a matrix-vector product, for k ≤ 2 `gevv`, above 512 it splits k.
    let horizontal = lhs_cs == 1 && rhs_rs == 1 && m * n <= 16 * 16;
    m >= 2 && n >= 2 && (3..=512).contains(&k) && !horizontal
}

/// The instructions [`product`] may use: the best the CPU has, or AVX2 + FMA even where it
/// has AVX-512 (so that the tests check both kernels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Isa {
    Best,
    #[cfg_attr(not(test), allow(dead_code))]
    Avx2,
}

/// `C (m, n) = A (m, k) · B (k, n)` into the row-major `out` as `store` says, each element one
/// FMA chain over `k` from zero, with the instructions `isa` allows; `b` is row-major with row
/// stride `b_rs`, its `n` columns contiguous. `None` (and `out` untouched) where this CPU has
/// no FMA; the caller then uses candle's matmul. Operands too short for the shape are an error.
pub(crate) fn product(
    isa: Isa,
    (m, n, k): (usize, usize, usize),
    a: Strided<'_>,
    b: &[f64],
    b_rs: usize,
    out: &mut [f64],
    store: Store<'_>,
) -> Result<Option<()>, String> {
    if m == 0 || n == 0 || k == 0 {
        return Err(format!("an empty product ({m}, {k}) · ({k}, {n})"));
    }
    let a_last = a.offset + (m - 1) * a.rs + (k - 1) * a.cs;
    let b_last = (k - 1) * b_rs + n - 1;
    let row_ok = match store {
        Store::AddRow(r) => r.len() == n,
        _ => true,
    };
    if a_last >= a.data.len() || b_last >= b.len() || out.len() != m * n || !row_ok || b_rs < n {
        return Err(format!(
            "operands too short for ({m}, {k}) · ({k}, {n}): a {} (needs {}), b {} (needs {}), \
             out {}",
            a.data.len(),
            a_last + 1,
            b.len(),
            b_last + 1,
            out.len()
        ));
    }
    #[cfg(target_arch = "x86_64")]
    {
        // The lanes' width and the tile's shape do not change a sum: each lane is one
        // element's chain. AVX-512's 32 registers hold 5 × 4 accumulators, AVX2's 16 hold 4 × 3.
        let product = x86::Product {
            n,
            k,
            rows: m,
            a,
            b,
            b_rs,
            out,
            store,
        };
        if let Some(simd) = pulp::x86::V4::try_new().filter(|_| isa == Isa::Best) {
            pulp::Simd::vectorize(simd, x86::Tiles::<5, 4>(product));
            return Ok(Some(()));
        }
        if let Some(simd) = pulp::x86::V3::try_new() {
            pulp::Simd::vectorize(simd, x86::Tiles::<4, 3>(product));
            return Ok(Some(()));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (isa, a, b, out, store);
    Ok(None)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use pulp::{Simd, WithSimd};

    use super::{Store, Strided};

    /// One product for the AVX2 + FMA or AVX-512 kernel. `a` is read in place: a tile's rows
    /// are as many streams along `k`.
    pub(super) struct Product<'a> {
        pub n: usize,
        pub k: usize,
        pub rows: usize,
        pub a: Strided<'a>,
        pub b: &'a [f64],
        pub b_rs: usize,
        pub out: &'a mut [f64],
        pub store: Store<'a>,
    }

    /// A product in tiles of `R` rows by up to `V` vectors of columns.
    pub(super) struct Tiles<'a, const R: usize, const V: usize>(pub Product<'a>);

    impl<const R: usize, const V: usize> WithSimd for Tiles<'_, R, V> {
        type Output = ();

        #[inline(always)]
        fn with_simd<S: Simd>(mut self, simd: S) {
            // Column tiles outside, row blocks inside: a tile's panel of `b` stays close
            // while every row block reads it. `R·V` accumulators, `V` loads and a broadcast
            // fill the registers.
            let (n, lanes) = (self.0.n, lanes::<S>());
            let mut j = 0;
            while j + V * lanes <= n {
                self.columns::<S, V, true>(simd, j, V * lanes);
                j += V * lanes;
            }
            match (n - j) / lanes {
                3 => self.columns::<S, 3, true>(simd, j, 3 * lanes),
                2 => self.columns::<S, 2, true>(simd, j, 2 * lanes),
                1 => self.columns::<S, 1, true>(simd, j, lanes),
                _ => {}
            }
            j += (n - j) / lanes * lanes;
            if j < n {
                self.columns::<S, 1, false>(simd, j, n - j);
            }
        }
    }

    impl<const R: usize, const VMAX: usize> Tiles<'_, R, VMAX> {
        /// Columns `j..j + width` (`width` = `V` vectors when `FULL`, fewer otherwise) of
        /// every row.
        #[inline(always)]
        fn columns<S: Simd, const V: usize, const FULL: bool>(
            &mut self,
            simd: S,
            j: usize,
            width: usize,
        ) {
            let (k, n, lanes) = (self.0.k, self.0.n, lanes::<S>());
            for first in (0..self.0.rows).step_by(R) {
                let a = (self.0.a, first, self.0.rows);
                let acc = tile::<S, R, V, FULL>(simd, a, &self.0.b[j..], self.0.b_rs, k, width);
                for (r, sums) in acc.iter().enumerate().take(self.0.rows - first) {
                    let dst = &mut self.0.out[(first + r) * n + j..][..width];
                    let value = |v: usize, sum: S::f64s, dst: &[f64]| match self.0.store {
                        Store::Write => sum,
                        Store::AddRow(bias) => {
                            simd.add_f64s(sum, load::<S, FULL>(simd, &bias[j..], v, width))
                        }
                        Store::Accumulate => {
                            simd.add_f64s(load::<S, FULL>(simd, dst, v, width), sum)
                        }
                    };
                    if FULL {
                        for (v, sum) in sums.iter().enumerate() {
                            let x = value(v, *sum, dst);
                            S::as_mut_simd_f64s(&mut dst[v * lanes..][..lanes]).0[0] = x;
                        }
                    } else {
                        for (v, sum) in sums.iter().enumerate() {
                            let x = value(v, *sum, dst);
                            let part =
                                &mut dst[(v * lanes).min(width)..width.min(v * lanes + lanes)];
                            simd.partial_store_f64s(part, x);
                        }
                    }
                }
            }
        }
    }

    /// f64 lanes of a vector.
    #[inline(always)]
    fn lanes<S: Simd>() -> usize {
        core::mem::size_of::<S::f64s>() / core::mem::size_of::<f64>()
    }

    /// The `v`-th vector of `row[..width]`, the lanes past `width` zero.
    #[inline(always)]
    fn load<S: Simd, const FULL: bool>(simd: S, row: &[f64], v: usize, width: usize) -> S::f64s {
        let lanes = lanes::<S>();
        if FULL {
            S::as_simd_f64s(&row[v * lanes..][..lanes]).0[0]
        } else {
            simd.partial_load_f64s(&row[(v * lanes).min(width)..width.min(v * lanes + lanes)])
        }
    }

    /// Rows `first..first + R` of the `rows` of `a` by `V` vectors of columns: each
    /// accumulator one FMA chain over `k`, from zero, in order. Past the last row the tile
    /// repeats it (what it computes there is not stored).
    #[inline(always)]
    fn tile<S: Simd, const R: usize, const V: usize, const FULL: bool>(
        simd: S,
        (a, first, rows): (Strided<'_>, usize, usize),
        b: &[f64],
        b_rs: usize,
        k: usize,
        width: usize,
    ) -> [[S::f64s; V]; R] {
        let zero = simd.splat_f64s(0.0);
        let mut acc = [[zero; V]; R];
        let starts: [usize; R] =
            core::array::from_fn(|r| a.offset + (first + r).min(rows - 1) * a.rs);
        for kk in 0..k {
            let row = &b[kk * b_rs..];
            let bv: [S::f64s; V] = core::array::from_fn(|v| load::<S, FULL>(simd, row, v, width));
            let at = kk * a.cs;
            for (sums, start) in acc.iter_mut().zip(starts) {
                let a = simd.splat_f64s(a.data[start + at]);
                for (sum, b) in sums.iter_mut().zip(&bv) {
                    *sum = simd.mul_add_f64s(a, *b, *sum);
                }
            }
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::backend::BackendStorage;
    use candle_core::{CpuStorage, Layout};
    use dcbf_core::rng::SimRng;

    /// Full-precision values of mixed magnitude and sign, so that a product rounded apart from
    /// its sum, or a sum taken in another order, shows in the bits.
    fn random(len: usize, rng: &mut SimRng) -> Vec<f64> {
        (0..len)
            .map(|_| rng.uniform(-1.0, 1.0) * 10f64.powi((rng.next_u64() % 7) as i32 - 3))
            .collect()
    }

    fn candle(
        (m, n, k): (usize, usize, usize),
        a: &[f64],
        a_layout: &Layout,
        b: &[f64],
        b_layout: &Layout,
    ) -> Vec<f64> {
        let a = CpuStorage::F64(a.to_vec());
        let b = CpuStorage::F64(b.to_vec());
        match a.matmul(&b, (1, m, n, k), a_layout, b_layout).unwrap() {
            CpuStorage::F64(v) => v,
            _ => unreachable!(),
        }
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The three products the network op makes, on both sides of every dispatch rule: each
    /// shape `gemm_main_path` accepts is candle's matmul bit for bit, through every store,
    /// with the AVX-512 kernel (where the CPU has it) and the AVX2 one.
    #[test]
    fn the_fma_chain_is_candles_matmul_to_the_last_bit() {
        for isa in [Isa::Best, Isa::Avx2] {
            same_bits_as_candle(isa);
        }
    }

    fn same_bits_as_candle(isa: Isa) {
        let mut rng = SimRng::new(3);
        let dims = [1usize, 2, 3, 4, 5, 7, 13, 16, 20, 64, 128, 200];
        let mut accepted = 0;
        let mut declined = 0;
        for &m in &dims {
            for &n in &dims {
                for &k in &[1usize, 2, 3, 4, 16, 20, 128, 256] {
                    // x (m, k) · wᵀ: w (n, k) row-major, read transposed by candle, and by
                    // the kernel from a transposed copy (the forward pass).
                    let x = random(m * k, &mut rng);
                    let w = random(n * k, &mut rng);
                    let w_t = Layout::contiguous((n, k)).transpose(0, 1).unwrap();
                    let want = candle((m, n, k), &x, &Layout::contiguous((m, k)), &w, &w_t);
                    let mut wt = vec![0.0; k * n];
                    for r in 0..n {
                        for c in 0..k {
                            wt[c * n + r] = w[r * k + c];
                        }
                    }
                    let a = Strided {
                        data: &x,
                        offset: 0,
                        rs: k,
                        cs: 1,
                    };
                    if gemm_main_path((m, n, k), 1, 1) {
                        let bias = random(n, &mut rng);
                        let mut out = vec![f64::NAN; m * n];
                        let done =
                            product(isa, (m, n, k), a, &wt, n, &mut out, Store::Write).unwrap();
                        if done.is_none() {
                            return; // no FMA here: nothing to compare
                        }
                        assert_eq!(
                            bits(&out),
                            bits(&want),
                            "{isa:?}: x·wᵀ ({m}, {k}) · ({k}, {n})"
                        );
                        product(isa, (m, n, k), a, &wt, n, &mut out, Store::AddRow(&bias)).unwrap();
                        let with_bias: Vec<f64> = want
                            .chunks_exact(n)
                            .flat_map(|row| row.iter().zip(&bias).map(|(v, c)| v + c))
                            .collect();
                        assert_eq!(bits(&out), bits(&with_bias), "with a bias row");
                        accepted += 1;
                    } else {
                        declined += 1;
                    }
                    // xᵀ (m, k) · g (k, n) for x (k, m) row-major: a weight gradient,
                    // accumulated.
                    let xr = random(k * m, &mut rng);
                    let g = random(k * n, &mut rng);
                    let x_t = Layout::contiguous((k, m)).transpose(0, 1).unwrap();
                    let want = candle((m, n, k), &xr, &x_t, &g, &Layout::contiguous((k, n)));
                    if gemm_main_path((m, n, k), m, n) {
                        let start = random(m * n, &mut rng);
                        let mut out = start.clone();
                        let a = Strided {
                            data: &xr,
                            offset: 0,
                            rs: 1,
                            cs: m,
                        };
                        product(isa, (m, n, k), a, &g, n, &mut out, Store::Accumulate).unwrap();
                        let sum: Vec<f64> = start.iter().zip(&want).map(|(s, w)| s + w).collect();
                        assert_eq!(bits(&out), bits(&sum), "xᵀ·g ({m}, {k}) · ({k}, {n})");
                        accepted += 1;
                    } else {
                        declined += 1;
                    }
                    // g (m, k) · W[:, 2..2+n] for W (k, n + 3) row-major: an input gradient
                    // through a block of columns, as the first layer's state columns.
                    let wide = random(k * (n + 3), &mut rng);
                    let cols = Layout::contiguous((k, n + 3)).narrow(1, 2, n).unwrap();
                    let want = candle((m, n, k), &x, &Layout::contiguous((m, k)), &wide, &cols);
                    if gemm_main_path((m, n, k), 1, n + 3) {
                        let mut out = vec![0.0; m * n];
                        product(isa, (m, n, k), a, &wide[2..], n + 3, &mut out, Store::Write)
                            .unwrap();
                        assert_eq!(
                            bits(&out),
                            bits(&want),
                            "g·W[:, 2..] ({m}, {k}) · ({k}, {n})"
                        );
                        accepted += 1;
                    } else {
                        declined += 1;
                    }
                }
            }
        }
        // Both sides of the rules were exercised.
        assert!(
            accepted > 1000 && declined > 300,
            "{isa:?}: {accepted} / {declined}"
        );
    }

    #[test]
    fn short_operands_are_an_error_not_a_read_past_the_end() {
        let a = [1.0; 6];
        let b = [1.0; 6];
        let mut out = [0.0; 4];
        let s = Strided {
            data: &a,
            offset: 0,
            rs: 3,
            cs: 1,
        };
        // (2, 3) · (3, 2) fits; (2, 4) · (4, 2) does not.
        assert!(product(Isa::Best, (2, 2, 3), s, &b, 2, &mut out, Store::Write).is_ok());
        let e = product(Isa::Best, (2, 2, 4), s, &b, 2, &mut out, Store::Write).unwrap_err();
        assert!(e.contains("too short"), "{e}");
        let e = product(
            Isa::Best,
            (2, 2, 3),
            s,
            &b,
            2,
            &mut out,
            Store::AddRow(&[1.0]),
        )
        .unwrap_err();
        assert!(e.contains("too short"), "{e}");
        assert!(product(Isa::Best, (0, 2, 3), s, &b, 2, &mut out, Store::Write).is_err());
    }
}
