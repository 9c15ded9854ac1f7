//! The blend-shape matrix products: `v_posed = template + [betas, pose_feature] * blend` for a
//! batch, and its transpose for the gradient.
//!
//! The blend matrix `(NB + 207) x 3V` is by far the largest operand (17 MB for SMPL). At batch
//! 1 the products are memory-bound matrix-vector products, done here by hand, threaded over column tiles (forward) or rows (gradient), with
//! the inner loops compiled for AVX-512 or AVX2 when the CPU has them (runtime detection, so
//! the binary stays portable). Batches of 2 and more go to the `gemm` crate (register-blocked,
//! cache-tiled, threaded on rayon, runtime-dispatched).

use rayon::prelude::*;

/// From this batch size on, the products run on the `gemm` crate.
const GEMM_MIN_BATCH: usize = 2;
/// Column tile of the hand-written (batch 1) forward product, in floats.
const TILE: usize = 2048;
/// Rows per task of the hand-written (batch 1) gradient product.
const ROWS_PER_TASK: usize = 16;

/// `dst[b] += x[b] * m` for each of the `batch` rows: `x` is `batch x k`, `m` is `k x n`,
/// `dst` is `batch x n`, all row-major.
pub(crate) fn forward(batch: usize, k: usize, n: usize, x: &[f32], m: &[f32], dst: &mut [f32]) {
    debug_assert!(x.len() == batch * k && m.len() == k * n && dst.len() == batch * n);
    if batch == 0 {
        return;
    }
    if batch >= GEMM_MIN_BATCH {
        // SAFETY: the three slices hold exactly batch x k, k x n and batch x n f32 values
        // (checked above in debug builds, guaranteed by the callers), the strides describe
        // those row-major layouts, and dst does not alias x or m (distinct borrows).
        unsafe {
            gemm::gemm(
                batch,
                n,
                k,
                dst.as_mut_ptr(),
                1,
                n as isize,
                true,
                x.as_ptr(),
                1,
                k as isize,
                m.as_ptr(),
                1,
                n as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::Rayon(rayon::current_num_threads()),
            );
        }
        return;
    }
    // A matrix-vector product: one task per column tile, each streaming its k x TILE block.
    dst.par_chunks_mut(TILE).enumerate().for_each(|(t, row)| axpy_rows(row, x, m, n, t * TILE));
}

/// `out[b] = g[b] * m^T`: `g` is `batch x n`, `m` is `k x n`, `out` is `batch x k`.
pub(crate) fn backward(batch: usize, k: usize, n: usize, g: &[f32], m: &[f32], out: &mut [f32]) {
    debug_assert!(g.len() == batch * n && m.len() == k * n && out.len() == batch * k);
    if batch == 0 {
        return;
    }
    if batch >= GEMM_MIN_BATCH {
        // SAFETY: as in `forward`; the rhs is m read transposed (depth stride 1 along a row of
        // m, column stride n between rows of m), which stays inside m.
        unsafe {
            gemm::gemm(
                batch,
                k,
                n,
                out.as_mut_ptr(),
                1,
                k as isize,
                false,
                g.as_ptr(),
                1,
                n as isize,
                m.as_ptr(),
                n as isize,
                1,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::Rayon(rayon::current_num_threads()),
            );
        }
        return;
    }
    // A matrix-vector product with m^T: one dot product per row of m, rows split over tasks.
    out.par_chunks_mut(ROWS_PER_TASK).enumerate().for_each(|(t, o)| {
        for (i, oi) in o.iter_mut().enumerate() {
            let p = t * ROWS_PER_TASK + i;
            *oi = dot(&m[p * n..(p + 1) * n], g);
        }
    });
}

/// `row[j] += sum_p x[p] * m[p * ld + c0 + j]`.
fn axpy_rows(row: &mut [f32], x: &[f32], m: &[f32], ld: usize, c0: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked just above).
            return unsafe { axpy_rows_avx512(row, x, m, ld, c0) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { axpy_rows_avx2(row, x, m, ld, c0) };
        }
    }
    axpy_rows_generic(row, x, m, ld, c0);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn axpy_rows_avx512(row: &mut [f32], x: &[f32], m: &[f32], ld: usize, c0: usize) {
    axpy_rows_generic(row, x, m, ld, c0);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn axpy_rows_avx2(row: &mut [f32], x: &[f32], m: &[f32], ld: usize, c0: usize) {
    axpy_rows_generic(row, x, m, ld, c0);
}

#[inline(always)]
fn axpy_rows_generic(row: &mut [f32], x: &[f32], m: &[f32], ld: usize, c0: usize) {
    let w = row.len();
    let k = x.len();
    let seg = |p: usize| &m[p * ld + c0..p * ld + c0 + w];
    let mut p = 0;
    while p + 4 <= k {
        let (x0, x1, x2, x3) = (x[p], x[p + 1], x[p + 2], x[p + 3]);
        let (m0, m1, m2, m3) = (seg(p), seg(p + 1), seg(p + 2), seg(p + 3));
        for j in 0..w {
            row[j] += x0 * m0[j] + x1 * m1[j] + x2 * m2[j] + x3 * m3[j];
        }
        p += 4;
    }
    while p < k {
        let (xp, mp) = (x[p], seg(p));
        for j in 0..w {
            row[j] += xp * mp[j];
        }
        p += 1;
    }
}

/// Dot product of two equal-length slices.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked just above).
            return unsafe { dot_avx512(a, b) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { dot_avx2(a, b) };
        }
    }
    dot_generic(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn dot_avx512(a: &[f32], b: &[f32]) -> f32 {
    dot_generic(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_generic(a, b)
}

#[inline(always)]
fn dot_generic(a: &[f32], b: &[f32]) -> f32 {
    const L: usize = 64;
    let mut acc = [0.0f32; L];
    let ca = a.chunks_exact(L);
    let cb = b.chunks_exact(L);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..L {
            acc[i] += x[i] * y[i];
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    acc.iter().sum::<f32>() + tail
}
