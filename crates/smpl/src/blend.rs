//! The blend-shape matrix products: `v_posed = template + [betas, pose_feature] * blend` for a
//! batch, and its transpose for the gradient.
//!
//! The blend matrix `(NB + 207) x 3V` is by far the largest operand (17 MB for SMPL). Both
//! products are tiled over its columns (one tile = the coordinates of [`CHUNK`] vertices) and
//! threaded over tiles, so each part of the matrix is read from memory once per call whatever
//! the batch. The matrix is stored packed: tile by tile, and inside a tile in column blocks of
//! [`CB`] columns, each block `k x CB` contiguous, so the kernels stream it sequentially. The
//! batch-side operands (`v_posed` and its gradient) are tile-major (`[tile][sample][column]`,
//! each tile row padded to a multiple of [`CB`]) so every task owns one contiguous block.
//! Register-blocked kernels (6 samples x 64 columns in the forward product, 4 samples x 6 rows
//! in the gradient product) are compiled for AVX-512 or AVX2+FMA when the CPU has them
//! (runtime detection: the binary stays portable).

use rayon::prelude::*;

use crate::workspace::CHUNK;

/// Columns per tile: the three coordinates of [`CHUNK`] vertices.
pub(crate) const TILE: usize = 3 * CHUNK;
/// Columns per packed block (and register block of the forward kernel).
pub(crate) const CB: usize = 64;
/// Samples per register block.
const SB: usize = 4;
/// Samples per register block of the AVX-512 forward kernel (6 x 4 accumulators).
const SBF: usize = 6;
/// Lanes per accumulator of the gradient kernel.
const LANES: usize = 16;
/// Blend rows per register block of the gradient kernel.
const PB: usize = 6;

/// Real width of tile `t` of `n` columns.
pub(crate) fn tile_width(n: usize, t: usize) -> usize {
    (n - t * TILE).min(TILE)
}

/// Padded width of tile `t` (a multiple of [`CB`]).
fn tile_padded(n: usize, t: usize) -> usize {
    tile_width(n, t).div_ceil(CB) * CB
}

/// Number of tiles of `n` columns.
pub(crate) fn tiles(n: usize) -> usize {
    n.div_ceil(TILE)
}

/// Length of a padded `n`-column row (all tiles).
pub(crate) fn padded(n: usize) -> usize {
    let t = tiles(n);
    if t == 0 {
        0
    } else {
        (t - 1) * TILE + tile_padded(n, t - 1)
    }
}

/// Packs a row-major `k x n` matrix into the tiled block layout (zero padded).
pub(crate) fn pack(k: usize, n: usize, m: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0f32; k * padded(n)];
    for t in 0..tiles(n) {
        let (w, base) = (tile_width(n, t), k * t * TILE);
        for j in 0..w {
            let (cb, l) = (j / CB, j % CB);
            for p in 0..k {
                out[base + cb * k * CB + p * CB + l] = m[p * n + t * TILE + j];
            }
        }
    }
    out
}

/// Row `b` of tile `t` in a tile-major, padded `batch x n` array (real width only).
pub(crate) fn tile_row(a: &[f32], batch: usize, n: usize, t: usize, b: usize) -> &[f32] {
    let start = batch * t * TILE + b * tile_padded(n, t);
    &a[start..start + tile_width(n, t)]
}

/// Forward: tile-major `dst[t][b][j] = template[t TILE + j] + sum_p x[b][p] m[p][t TILE + j]`.
///
/// `x` is `batch x k`, `packed` the [`pack`]ed `k x n` matrix, `dst` has `batch * padded(n)`
/// values.
pub(crate) fn forward(
    batch: usize,
    k: usize,
    n: usize,
    x: &[f32],
    packed: &[f32],
    template: &[f32],
    dst: &mut [f32],
) {
    debug_assert!(x.len() == batch * k && packed.len() == k * padded(n));
    debug_assert!(dst.len() == batch * padded(n));
    if batch == 0 {
        return;
    }
    dst.par_chunks_mut(batch * TILE).enumerate().for_each(|(t, block)| {
        let (w, wp) = (tile_width(n, t), tile_padded(n, t));
        for row in block.chunks_exact_mut(wp) {
            row[..w].copy_from_slice(&template[t * TILE..t * TILE + w]);
            row[w..].fill(0.0);
        }
        let mt = &packed[k * t * TILE..k * (t * TILE + wp)];
        forward_tile(batch, k, x, mt, wp, block);
    });
}

/// Gradient, one tile: `part[b][p] = sum_j g[t][b][j] m[p][t TILE + j]` for tile `t`, with
/// `g_block` that tile's block of a tile-major, padded `batch x n` array (padding zero) and
/// `part` `batch x k`. Summing `part` over the tiles ([`sum_tiles`]) gives `g * m^T`.
pub(crate) fn backward_tile(
    batch: usize,
    k: usize,
    n: usize,
    t: usize,
    g_block: &[f32],
    packed: &[f32],
    part: &mut [f32],
) {
    let wp = tile_padded(n, t);
    debug_assert!(g_block.len() == batch * wp && part.len() == batch * k);
    let mt = &packed[k * t * TILE..k * (t * TILE + wp)];
    backward_tile_kernel(batch, k, g_block, mt, wp, part);
}

/// `out[b][p] = sum_t partial[t][b][p]`: `partial` is `tiles x batch x k`, `out` `batch x k`.
pub(crate) fn sum_tiles(batch: usize, k: usize, partial: &[f32], out: &mut [f32]) {
    out.par_chunks_mut(k).enumerate().for_each(|(b, o)| {
        o.fill(0.0);
        for part in partial.chunks_exact(batch * k) {
            for (oi, &pi) in o.iter_mut().zip(&part[b * k..(b + 1) * k]) {
                *oi += pi;
            }
        }
    });
}

/// Runs `$generic::<FMA>(args)` compiled for the best instruction set the CPU has.
macro_rules! dispatch {
    ($avx512:ident, $avx2:ident, $generic:ident, ($($arg:expr),*)) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: the CPU supports the features the function is compiled for.
                return unsafe { $avx512($($arg),*) };
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: as above.
                return unsafe { $avx2($($arg),*) };
            }
        }
        $generic::<false>($($arg),*)
    }};
}

/// Defines `fn $name(args)` running `$generic::<true>` compiled for AVX-512+FMA or AVX2+FMA
/// when the CPU has them (runtime detection), else the portable `$generic::<false>`.
macro_rules! multiversion {
    ($(#[$attr:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $generic:ident) => {
        $(#[$attr])*
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,fma")]
                fn avx512($($arg: $ty),*) {
                    $generic::<true>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    $generic::<true>($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU supports the features `avx512` is compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: as above, for `avx2`.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $generic::<false>($($arg),*)
        }
    };
}
pub(crate) use multiversion;

/// `a * b + c`, fused when the caller is compiled with FMA.
#[inline(always)]
pub(crate) fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

fn forward_tile(batch: usize, k: usize, x: &[f32], mt: &[f32], wp: usize, block: &mut [f32]) {
    dispatch!(
        forward_tile_avx512,
        forward_tile_avx2,
        forward_tile_generic,
        (batch, k, x, mt, wp, block)
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn forward_tile_avx512(
    batch: usize,
    k: usize,
    x: &[f32],
    mt: &[f32],
    wp: usize,
    block: &mut [f32],
) {
    for (cb, mb) in mt.chunks_exact(k * CB).enumerate() {
        let mut s = 0;
        while s + SBF <= batch {
            avx512::fwd_block::<SBF>(k, x, mb, wp, block, s, cb * CB);
            s += SBF;
        }
        while s < batch {
            avx512::fwd_block::<1>(k, x, mb, wp, block, s, cb * CB);
            s += 1;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_tile_avx2(batch: usize, k: usize, x: &[f32], mt: &[f32], wp: usize, block: &mut [f32]) {
    forward_tile_generic::<true>(batch, k, x, mt, wp, block);
}

/// One tile of the forward product; `block` is `batch x wp`, `mt` the tile's packed blocks.
#[inline(always)]
fn forward_tile_generic<const FMA: bool>(
    batch: usize,
    k: usize,
    x: &[f32],
    mt: &[f32],
    wp: usize,
    block: &mut [f32],
) {
    for (cb, mb) in mt.chunks_exact(k * CB).enumerate() {
        let mut s = 0;
        while s + SB <= batch {
            fwd_block::<FMA, SB>(k, x, mb, wp, block, s, cb * CB);
            s += SB;
        }
        while s < batch {
            fwd_block::<FMA, 1>(k, x, mb, wp, block, s, cb * CB);
            s += 1;
        }
    }
}

/// `S` samples from `s`, [`CB`] columns from `j`: accumulate over the `k` rows in registers.
#[inline(always)]
fn fwd_block<const FMA: bool, const S: usize>(
    k: usize,
    x: &[f32],
    mb: &[f32],
    wp: usize,
    block: &mut [f32],
    s: usize,
    j: usize,
) {
    let mut acc = [[0.0f32; CB]; S];
    for (q, a) in acc.iter_mut().enumerate() {
        a.copy_from_slice(&block[(s + q) * wp + j..(s + q) * wp + j + CB]);
    }
    let xs: [&[f32]; S] = std::array::from_fn(|q| &x[(s + q) * k..(s + q + 1) * k]);
    for (p, mv) in mb.chunks_exact(CB).enumerate() {
        for (q, a) in acc.iter_mut().enumerate() {
            let xq = xs[q][p];
            for l in 0..CB {
                a[l] = madd::<FMA>(xq, mv[l], a[l]);
            }
        }
    }
    for (q, a) in acc.iter().enumerate() {
        block[(s + q) * wp + j..(s + q) * wp + j + CB].copy_from_slice(a);
    }
}

fn backward_tile_kernel(
    batch: usize,
    k: usize,
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
) {
    dispatch!(
        backward_tile_avx512,
        backward_tile_avx2,
        backward_tile_generic,
        (batch, k, g, mt, wp, part)
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn backward_tile_avx512(
    batch: usize,
    k: usize,
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
) {
    let mut p = 0;
    while p + PB <= k {
        let mut s = 0;
        while s + SB <= batch {
            avx512::bwd_block::<SB, PB>(k, g, mt, wp, part, s, p);
            s += SB;
        }
        while s < batch {
            avx512::bwd_block::<1, PB>(k, g, mt, wp, part, s, p);
            s += 1;
        }
        p += PB;
    }
    while p < k {
        for s in 0..batch {
            avx512::bwd_block::<1, 1>(k, g, mt, wp, part, s, p);
        }
        p += 1;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn backward_tile_avx2(batch: usize, k: usize, g: &[f32], mt: &[f32], wp: usize, part: &mut [f32]) {
    backward_tile_generic::<true>(batch, k, g, mt, wp, part);
}

/// One tile of the gradient product: `part[b][p] = sum_{j < wp} g[b wp + j] m[p][j]`.
#[inline(always)]
fn backward_tile_generic<const FMA: bool>(
    batch: usize,
    k: usize,
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
) {
    let mut p = 0;
    while p + PB <= k {
        let mut s = 0;
        while s + SB <= batch {
            bwd_block::<FMA, SB, PB>(k, g, mt, wp, part, s, p);
            s += SB;
        }
        while s < batch {
            bwd_block::<FMA, 1, PB>(k, g, mt, wp, part, s, p);
            s += 1;
        }
        p += PB;
    }
    while p < k {
        for s in 0..batch {
            bwd_block::<FMA, 1, 1>(k, g, mt, wp, part, s, p);
        }
        p += 1;
    }
}

/// `S` samples from `s` times `P` blend rows from `p`, over the tile's `wp` columns.
#[inline(always)]
fn bwd_block<const FMA: bool, const S: usize, const P: usize>(
    k: usize,
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
    s: usize,
    p: usize,
) {
    let mut acc = [[[0.0f32; LANES]; P]; S];
    for (cb, mb) in mt.chunks_exact(k * CB).enumerate() {
        let rows = &mb[p * CB..(p + P) * CB];
        for h in 0..CB / LANES {
            let j = cb * CB + h * LANES;
            for (q, aq) in acc.iter_mut().enumerate() {
                let gv = &g[(s + q) * wp + j..(s + q) * wp + j + LANES];
                for (r, ar) in aq.iter_mut().enumerate() {
                    let mv = &rows[r * CB + h * LANES..r * CB + (h + 1) * LANES];
                    for l in 0..LANES {
                        ar[l] = madd::<FMA>(gv[l], mv[l], ar[l]);
                    }
                }
            }
        }
    }
    for (q, aq) in acc.iter().enumerate() {
        for (r, ar) in aq.iter().enumerate() {
            part[(s + q) * k + p + r] = ar.iter().sum();
        }
    }
}

/// Explicit AVX-512 register blocks (autovectorisation of the generic blocks is not reliable
/// enough for these two hot loops). Every access goes through a bounds-checked slice; only
/// the loads and stores themselves are `unsafe`.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{CB, LANES};
    use std::arch::x86_64::{
        __m512, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_reduce_add_ps, _mm512_set1_ps,
        _mm512_setzero_ps, _mm512_storeu_ps,
    };

    /// Loads 16 floats from the start of `a` (bounds-checked).
    #[inline(always)]
    fn load(a: &[f32]) -> __m512 {
        let a = &a[..LANES];
        // SAFETY: `a` holds 16 floats; callers are compiled with AVX-512F.
        unsafe { _mm512_loadu_ps(a.as_ptr()) }
    }

    #[inline(always)]
    fn store(a: &mut [f32], v: __m512) {
        let a = &mut a[..LANES];
        // SAFETY: as in `load`.
        unsafe { _mm512_storeu_ps(a.as_mut_ptr(), v) }
    }

    /// Forward block: samples `s .. s + S`, columns `j .. j + 64` of the tile.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    pub(super) fn fwd_block<const S: usize>(
        k: usize,
        x: &[f32],
        mb: &[f32],
        wp: usize,
        block: &mut [f32],
        s: usize,
        j: usize,
    ) {
        let mut acc = [[_mm512_setzero_ps(); 4]; S];
        for (q, a) in acc.iter_mut().enumerate() {
            for (i, ai) in a.iter_mut().enumerate() {
                *ai = load(&block[(s + q) * wp + j + LANES * i..]);
            }
        }
        let xs = &x[s * k..(s + S) * k];
        for (p, row) in mb.chunks_exact(CB).enumerate().take(k) {
            let m = [load(row), load(&row[16..]), load(&row[32..]), load(&row[48..])];
            for (q, a) in acc.iter_mut().enumerate() {
                let xq = _mm512_set1_ps(xs[q * k + p]);
                for i in 0..4 {
                    a[i] = _mm512_fmadd_ps(xq, m[i], a[i]);
                }
            }
        }
        for (q, a) in acc.iter().enumerate() {
            for (i, &ai) in a.iter().enumerate() {
                store(&mut block[(s + q) * wp + j + LANES * i..], ai);
            }
        }
    }

    /// Gradient block: samples `s .. s + S` times blend rows `p .. p + P` over the tile.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    pub(super) fn bwd_block<const S: usize, const P: usize>(
        k: usize,
        g: &[f32],
        mt: &[f32],
        wp: usize,
        part: &mut [f32],
        s: usize,
        p: usize,
    ) {
        let mut acc = [[_mm512_setzero_ps(); P]; S];
        for (cb, mb) in mt.chunks_exact(k * CB).enumerate() {
            let rows = &mb[p * CB..(p + P) * CB];
            for h in 0..CB / LANES {
                let m: [__m512; P] = std::array::from_fn(|r| load(&rows[r * CB + h * LANES..]));
                let j = cb * CB + h * LANES;
                for (q, aq) in acc.iter_mut().enumerate() {
                    let gv = load(&g[(s + q) * wp + j..]);
                    for r in 0..P {
                        aq[r] = _mm512_fmadd_ps(gv, m[r], aq[r]);
                    }
                }
            }
        }
        for (q, aq) in acc.iter().enumerate() {
            for (r, &ar) in aq.iter().enumerate() {
                part[(s + q) * k + p + r] = _mm512_reduce_add_ps(ar);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_products_match_naive() {
        let (k, n) = (13, 2 * TILE + 70);
        let m: Vec<f32> = (0..k * n).map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0).collect();
        let packed = pack(k, n, &m);
        let template: Vec<f32> = (0..n).map(|i| i as f32 * 1e-3).collect();
        for batch in [1, 3, 6, 7, 13] {
            let x: Vec<f32> = (0..batch * k).map(|i| ((i * 31) % 17) as f32 / 8.0 - 1.0).collect();
            let mut dst = vec![0.0; batch * padded(n)];
            forward(batch, k, n, &x, &packed, &template, &mut dst);
            for b in 0..batch {
                for t in 0..tiles(n) {
                    let row = tile_row(&dst, batch, n, t, b);
                    for (j, &got) in row.iter().enumerate() {
                        let c = t * TILE + j;
                        let want: f32 =
                            template[c] + (0..k).map(|p| x[b * k + p] * m[p * n + c]).sum::<f32>();
                        assert!((got - want).abs() < 1e-4, "b {b} col {c}: {got} vs {want}");
                    }
                }
            }
            // gradient: use dst as g, with zero padding
            let mut g = vec![0.0; batch * padded(n)];
            for b in 0..batch {
                for t in 0..tiles(n) {
                    let start = batch * t * TILE + b * tile_padded(n, t);
                    for j in 0..tile_width(n, t) {
                        g[start + j] = ((b * 13 + t * 7 + j) % 11) as f32 - 5.0;
                    }
                }
            }
            let mut partial = vec![0.0; tiles(n) * batch * k];
            let mut out = vec![0.0; batch * k];
            for (t, part) in partial.chunks_exact_mut(batch * k).enumerate() {
                let wp = tile_padded(n, t);
                let block = &g[batch * t * TILE..batch * (t * TILE + wp)];
                backward_tile(batch, k, n, t, block, &packed, part);
            }
            sum_tiles(batch, k, &partial, &mut out);
            for b in 0..batch {
                for p in 0..k {
                    let mut want = 0.0f64;
                    for t in 0..tiles(n) {
                        for (j, &gv) in tile_row(&g, batch, n, t, b).iter().enumerate() {
                            want += f64::from(gv) * f64::from(m[p * n + t * TILE + j]);
                        }
                    }
                    let got = f64::from(out[b * k + p]);
                    assert!((got - want).abs() < 1e-3, "b {b} row {p}: {got} vs {want}");
                }
            }
        }
    }

    /// The portable and AVX2 kernels (never dispatched on an AVX-512 machine) agree with the
    /// dispatched ones.
    #[test]
    fn every_kernel_variant_agrees() {
        let (k, n) = (17, TILE + 200);
        let m: Vec<f32> = (0..k * n).map(|i| ((i * 7919) % 103) as f32 / 50.0 - 1.0).collect();
        let packed = pack(k, n, &m);
        for batch in [1, 5, 9] {
            let x: Vec<f32> = (0..batch * k).map(|i| ((i * 31) % 19) as f32 / 9.0 - 1.0).collect();
            for t in 0..tiles(n) {
                let wp = tile_padded(n, t);
                let mt = &packed[k * t * TILE..k * (t * TILE + wp)];
                let init: Vec<f32> = (0..batch * wp).map(|i| (i % 5) as f32).collect();
                let mut want = init.clone();
                forward_tile(batch, k, &x, mt, wp, &mut want);
                let mut got = init.clone();
                forward_tile_generic::<false>(batch, k, &x, mt, wp, &mut got);
                let close =
                    |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(p, q)| (p - q).abs() < 1e-4);
                assert!(close(&got, &want), "generic forward, batch {batch} tile {t}");
                let mut want_g = vec![0.0; batch * k];
                backward_tile_kernel(batch, k, &init, mt, wp, &mut want_g);
                let mut got_g = vec![0.0; batch * k];
                backward_tile_generic::<false>(batch, k, &init, mt, wp, &mut got_g);
                let rel = |a: &[f32], b: &[f32]| {
                    a.iter()
                        .zip(b)
                        .all(|(p, q)| (p - q).abs() <= 1e-5 * (1.0 + q.abs()) * wp as f32)
                };
                assert!(rel(&got_g, &want_g), "generic backward, batch {batch} tile {t}");
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    let mut got = init.clone();
                    // SAFETY: AVX2 and FMA detected just above.
                    unsafe { forward_tile_avx2(batch, k, &x, mt, wp, &mut got) };
                    assert!(close(&got, &want), "avx2 forward, batch {batch} tile {t}");
                    let mut got_g = vec![0.0; batch * k];
                    // SAFETY: as above.
                    unsafe { backward_tile_avx2(batch, k, &init, mt, wp, &mut got_g) };
                    assert!(rel(&got_g, &want_g), "avx2 backward, batch {batch} tile {t}");
                }
            }
        }
    }
}
