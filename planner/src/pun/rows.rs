//! A dense layer over a few rows without `matrixmultiply`'s packing.
//!
//! `sgemm` copies the whole weight matrix into its packed layout on every call. At one to a few
//! rows (the learned value scoring one state after a placement, thousands of times a
//! decision) that copy costs more than the products: in a profile of `pun-search` it was 15 %
//! of the time, and the kernel's masked edge tiles most of the rest. [`add_rows`] computes the
//! same sums in the same order as `matrixmultiply` 0.3.11 does on x86-64:
//! the depth cut in blocks of [`KC`], each block's products accumulated from zero by fused
//! multiply-adds in depth order (where the CPU has FMA; else a multiply, then an add, as its
//! kernels without FMA do), and each block's sum added to the output once. So the result is
//! bit for bit the `gemm` result and a search decides exactly as before (the unit test checks
//! the bits).

/// `matrixmultiply`'s depth block for f32 (`S_KC`, 256 by default).
pub const KC: usize = 256;

/// At most this many rows go through [`add_rows`]; more go through `gemm`.
pub const SMALL_ROWS: usize = 4;

/// Output columns accumulated at once (one stack buffer).
const COLS: usize = 64;

/// `out[r] += x[r] · W` for every row `r`: `x` is `[rows][k]`, `w` `[k][n]` row-major, `out`
/// `[rows][n]` (already holding the bias).
pub fn add_rows(x: &[f32], w: &[f32], (k, n): (usize, usize), out: &mut [f32]) {
    if k == 0 || n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        // Compiled with AVX2 and FMA: `mul_add` is one fused instruction, as in the kernel.
        simd.vectorize(|| add_rows_with(x, w, (k, n), out, f32::mul_add));
        return;
    }
    // `matrixmultiply`'s kernels without FMA multiply, then add.
    add_rows_with(x, w, (k, n), out, |a, b, c| a * b + c);
}

/// [`add_rows`] with `fma(a, b, c)` as the step of each product's sum.
#[inline(always)]
fn add_rows_with(
    x: &[f32],
    w: &[f32],
    (k, n): (usize, usize),
    out: &mut [f32],
    fma: impl Fn(f32, f32, f32) -> f32 + Copy,
) {
    for (xr, or) in x.chunks_exact(k).zip(out.chunks_exact_mut(n)) {
        for (c, oc) in or.chunks_mut(COLS).enumerate() {
            let (j0, nj) = (c * COLS, oc.len());
            let mut p0 = 0;
            while p0 < k {
                let p1 = (p0 + KC).min(k);
                let mut acc = [0.0f32; COLS];
                let acc = &mut acc[..nj];
                for (p, &xp) in xr.iter().enumerate().take(p1).skip(p0) {
                    let wr = &w[p * n + j0..p * n + j0 + nj];
                    for (a, &wv) in acc.iter_mut().zip(wr) {
                        *a = fma(xp, wv, *a);
                    }
                }
                for (o, &a) in oc.iter_mut().zip(acc.iter()) {
                    *o += a;
                }
                p0 = p1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Same sums as `gemm`, bit for bit on x86-64 (with or without FMA, as `matrixmultiply`
    /// chooses alike), within rounding elsewhere; shapes across the depth block and the column
    /// chunk.
    #[test]
    fn add_rows_matches_gemm() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // Bit for bit on x86-64: with FMA both fuse, without it both multiply, then add.
        let exact = cfg!(target_arch = "x86_64");
        for &(rows, k, n) in &[
            (1, 5, 3),
            (1, 300, 70),
            (2, 256, 64),
            (3, 513, 129),
            (4, 112, 256),
        ] {
            let x: Vec<f32> = (0..rows * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let w: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let bias: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut want: Vec<f32> = bias.iter().copied().cycle().take(rows * n).collect();
            let mut got = want.clone();
            crate::pun::net::gemm((rows, k, n), &x, (k, 1), &w, (n, 1), 1.0, &mut want, (n, 1));
            add_rows(&x, &w, (k, n), &mut got);
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                if exact {
                    assert_eq!(
                        g.to_bits(),
                        w.to_bits(),
                        "{rows}×{k}×{n} at {i}: {g} vs {w}"
                    );
                } else {
                    assert!(
                        (g - w).abs() <= 1e-4 * (1.0 + w.abs()),
                        "{rows}×{k}×{n} at {i}"
                    );
                }
            }
        }
    }
}
