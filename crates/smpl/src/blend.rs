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
//!
//! Exact zero skipping: [`pack`] drops, per tile, every group of rows (one joint's 9 pose
//! features) that is exactly zero over the whole tile, and records the kept rows. The
//! kernels run over the kept rows only, in the same (ascending) order with the same
//! per-row summation over the tile's columns, so the result equals the dense product bit
//! for bit: a skipped term is `x * 0` added to a sum (which leaves it unchanged for finite
//! `x`), and a skipped gradient row is exactly `+0`. Dense models (real SMPL) keep every row
//! and run exactly as before.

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

/// A `k x n` matrix packed tile by tile, keeping per tile only the row groups that are not
/// all zero there.
///
/// Tile `t` holds `kt = rows(t).len()` rows: its data is `kt * tile_padded(n, t)` values, in
/// column blocks of [`CB`] columns, each block `kt x CB` contiguous (row `i` of a block is
/// matrix row `rows(t)[i]`), zero padded.
#[derive(Debug, Clone)]
pub(crate) struct Packed {
    /// All tiles' packed values.
    data: Vec<f32>,
    /// All tiles' kept rows, ascending within a tile.
    rows: Vec<u32>,
    /// `row_start[t]..row_start[t + 1]` index `rows` for tile `t`.
    row_start: Vec<usize>,
    /// `data_start[t]..data_start[t + 1]` index `data` for tile `t`.
    data_start: Vec<usize>,
}

impl Packed {
    /// Kept rows of tile `t`.
    fn rows(&self, t: usize) -> &[u32] {
        &self.rows[self.row_start[t]..self.row_start[t + 1]]
    }

    /// Packed values of tile `t`.
    fn tile(&self, t: usize) -> &[f32] {
        &self.data[self.data_start[t]..self.data_start[t + 1]]
    }

    /// Number of stored matrix values (padding included).
    #[cfg(test)]
    pub(crate) fn stored(&self) -> usize {
        self.data.len()
    }
}

/// Packs a row-major `k x n` matrix into the tiled block layout (zero padded).
///
/// Rows `0..keep` are always kept; the rows after them form groups of `group` rows (the last
/// possibly shorter), and a group is kept in a tile unless all its values in that tile are
/// exactly zero. `keep = k` keeps everything (the dense layout).
pub(crate) fn pack(k: usize, n: usize, m: &[f32], keep: usize, group: usize) -> Packed {
    debug_assert!(m.len() == k * n && group > 0);
    let mut packed =
        Packed { data: Vec::new(), rows: Vec::new(), row_start: vec![0], data_start: vec![0] };
    for t in 0..tiles(n) {
        let (w, wp, c0) = (tile_width(n, t), tile_padded(n, t), t * TILE);
        let first = packed.rows.len();
        packed.rows.extend((0..keep.min(k)).map(|p| p as u32));
        let mut g = keep.min(k);
        while g < k {
            let end = (g + group).min(k);
            if (g..end).any(|p| m[p * n + c0..p * n + c0 + w].iter().any(|&v| v != 0.0)) {
                packed.rows.extend((g..end).map(|p| p as u32));
            }
            g = end;
        }
        let rows = &packed.rows[first..];
        let (kt, base) = (rows.len(), packed.data.len());
        packed.data.resize(base + kt * wp, 0.0);
        for (i, &p) in rows.iter().enumerate() {
            let src = &m[p as usize * n + c0..p as usize * n + c0 + w];
            for (j, &v) in src.iter().enumerate() {
                packed.data[base + (j / CB) * kt * CB + i * CB + j % CB] = v;
            }
        }
        packed.row_start.push(packed.rows.len());
        packed.data_start.push(packed.data.len());
    }
    packed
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
    packed: &Packed,
    template: &[f32],
    dst: &mut [f32],
) {
    debug_assert!(x.len() == batch * k && packed.row_start.len() == tiles(n) + 1);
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
        let rows = packed.rows(t);
        if !rows.is_empty() {
            forward_tile(batch, k, rows, x, packed.tile(t), wp, block);
        }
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
    packed: &Packed,
    part: &mut [f32],
) {
    let wp = tile_padded(n, t);
    debug_assert!(g_block.len() == batch * wp && part.len() == batch * k);
    let rows = packed.rows(t);
    if rows.len() < k {
        // Skipped rows are exactly zero in this tile: their products are exactly +0.
        part.fill(0.0);
    }
    if !rows.is_empty() {
        backward_tile_kernel(batch, k, rows, g_block, packed.tile(t), wp, part);
    }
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

/// One tile of the forward product over the kept `rows` (`mt` holds `rows.len()` rows).
fn forward_tile(
    batch: usize,
    k: usize,
    rows: &[u32],
    x: &[f32],
    mt: &[f32],
    wp: usize,
    block: &mut [f32],
) {
    dispatch!(
        forward_tile_avx512,
        forward_tile_avx2,
        forward_tile_generic,
        (batch, k, rows, x, mt, wp, block)
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn forward_tile_avx512(
    batch: usize,
    k: usize,
    rows: &[u32],
    x: &[f32],
    mt: &[f32],
    wp: usize,
    block: &mut [f32],
) {
    for (cb, mb) in mt.chunks_exact(rows.len() * CB).enumerate() {
        let mut s = 0;
        while s + SBF <= batch {
            avx512::fwd_block::<SBF>(k, rows, x, mb, wp, block, s, cb * CB);
            s += SBF;
        }
        while s < batch {
            avx512::fwd_block::<1>(k, rows, x, mb, wp, block, s, cb * CB);
            s += 1;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_tile_avx2(
    batch: usize,
    k: usize,
    rows: &[u32],
    x: &[f32],
    mt: &[f32],
    wp: usize,
    block: &mut [f32],
) {
    forward_tile_generic::<true>(batch, k, rows, x, mt, wp, block);
}

/// One tile of the forward product; `block` is `batch x wp`, `mt` the tile's packed blocks.
#[inline(always)]
fn forward_tile_generic<const FMA: bool>(
    batch: usize,
    k: usize,
    rows: &[u32],
    x: &[f32],
    mt: &[f32],
    wp: usize,
    block: &mut [f32],
) {
    for (cb, mb) in mt.chunks_exact(rows.len() * CB).enumerate() {
        let mut s = 0;
        while s + SB <= batch {
            fwd_block::<FMA, SB>(k, rows, x, mb, wp, block, s, cb * CB);
            s += SB;
        }
        while s < batch {
            fwd_block::<FMA, 1>(k, rows, x, mb, wp, block, s, cb * CB);
            s += 1;
        }
    }
}

/// `S` samples from `s`, [`CB`] columns from `j`: accumulate over the kept rows in registers.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fwd_block<const FMA: bool, const S: usize>(
    k: usize,
    rows: &[u32],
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
    for (&p, mv) in rows.iter().zip(mb.chunks_exact(CB)) {
        for (q, a) in acc.iter_mut().enumerate() {
            let xq = xs[q][p as usize];
            for l in 0..CB {
                a[l] = madd::<FMA>(xq, mv[l], a[l]);
            }
        }
    }
    for (q, a) in acc.iter().enumerate() {
        block[(s + q) * wp + j..(s + q) * wp + j + CB].copy_from_slice(a);
    }
}

/// One tile of the gradient product for the kept `rows` (`mt` holds `rows.len()` rows):
/// writes `part[b][rows[i]]` only.
fn backward_tile_kernel(
    batch: usize,
    k: usize,
    rows: &[u32],
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
) {
    dispatch!(
        backward_tile_avx512,
        backward_tile_avx2,
        backward_tile_generic,
        (batch, k, rows, g, mt, wp, part)
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn backward_tile_avx512(
    batch: usize,
    k: usize,
    rows: &[u32],
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
) {
    let kt = rows.len();
    let mut p = 0;
    while p + PB <= kt {
        let mut s = 0;
        while s + SB <= batch {
            avx512::bwd_block::<SB, PB>(k, rows, g, mt, wp, part, s, p);
            s += SB;
        }
        while s < batch {
            avx512::bwd_block::<1, PB>(k, rows, g, mt, wp, part, s, p);
            s += 1;
        }
        p += PB;
    }
    while p < kt {
        for s in 0..batch {
            avx512::bwd_block::<1, 1>(k, rows, g, mt, wp, part, s, p);
        }
        p += 1;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn backward_tile_avx2(
    batch: usize,
    k: usize,
    rows: &[u32],
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
) {
    backward_tile_generic::<true>(batch, k, rows, g, mt, wp, part);
}

/// One tile of the gradient product: `part[b][rows[i]] = sum_{j < wp} g[b wp + j] mt_i[j]`.
#[inline(always)]
fn backward_tile_generic<const FMA: bool>(
    batch: usize,
    k: usize,
    rows: &[u32],
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
) {
    let kt = rows.len();
    let mut p = 0;
    while p + PB <= kt {
        let mut s = 0;
        while s + SB <= batch {
            bwd_block::<FMA, SB, PB>(k, rows, g, mt, wp, part, s, p);
            s += SB;
        }
        while s < batch {
            bwd_block::<FMA, 1, PB>(k, rows, g, mt, wp, part, s, p);
            s += 1;
        }
        p += PB;
    }
    while p < kt {
        for s in 0..batch {
            bwd_block::<FMA, 1, 1>(k, rows, g, mt, wp, part, s, p);
        }
        p += 1;
    }
}

/// `S` samples from `s` times `P` kept rows from index `p` of `rows`, over the tile's `wp`
/// columns.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn bwd_block<const FMA: bool, const S: usize, const P: usize>(
    k: usize,
    rows_kept: &[u32],
    g: &[f32],
    mt: &[f32],
    wp: usize,
    part: &mut [f32],
    s: usize,
    p: usize,
) {
    let mut acc = [[[0.0f32; LANES]; P]; S];
    for (cb, mb) in mt.chunks_exact(rows_kept.len() * CB).enumerate() {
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
            part[(s + q) * k + rows_kept[p + r] as usize] = ar.iter().sum();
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

    /// Forward block: samples `s .. s + S`, columns `j .. j + 64` of the tile, kept `rows`.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn fwd_block<const S: usize>(
        k: usize,
        rows: &[u32],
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
        for (&p, row) in rows.iter().zip(mb.chunks_exact(CB)) {
            let m = [load(row), load(&row[16..]), load(&row[32..]), load(&row[48..])];
            for (q, a) in acc.iter_mut().enumerate() {
                let xq = _mm512_set1_ps(xs[q * k + p as usize]);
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

    /// Gradient block: samples `s .. s + S` times kept rows `rows_kept[p .. p + P]` over the
    /// tile.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn bwd_block<const S: usize, const P: usize>(
        k: usize,
        rows_kept: &[u32],
        g: &[f32],
        mt: &[f32],
        wp: usize,
        part: &mut [f32],
        s: usize,
        p: usize,
    ) {
        let mut acc = [[_mm512_setzero_ps(); P]; S];
        for (cb, mb) in mt.chunks_exact(rows_kept.len() * CB).enumerate() {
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
                part[(s + q) * k + rows_kept[p + r] as usize] = _mm512_reduce_add_ps(ar);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `k x n` pseudo-random matrix (`k = keep + whole groups of 9 + a short group of 3`)
    /// with exact zero blocks: rows after `keep` in groups of 9, group `g` zero in tile `t`
    /// when `(g + t) % 3 != 0`, every group zero in tile 1, and also the shape rows zero in
    /// tile 2 (kept anyway). Group 1 in tile 0 is zero except one value (must be kept).
    fn sparse_matrix(keep: usize, groups: usize, n: usize) -> (usize, Vec<f32>) {
        let k = keep + 9 * groups + 3;
        let mut m: Vec<f32> =
            (0..k * n).map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0 + 1e-3).collect();
        for p in 0..k {
            for c in 0..n {
                let t = c / TILE;
                let zero = if p < keep {
                    t == 2
                } else {
                    let g = (p - keep) / 9;
                    !(g + t).is_multiple_of(3) || t == 1 || (g == 1 && t == 0)
                };
                if zero {
                    m[p * n + c] = 0.0;
                }
            }
        }
        m[(keep + 9 + 4) * n + 77] = 0.5;
        (k, m)
    }

    /// Skipping the exact zero blocks changes no result: the sparse-packed forward and
    /// gradient products equal the dense-packed ones exactly, and both match the naive
    /// product; the sparse packing stores less.
    #[test]
    fn zero_block_skipping_is_exact() {
        let (keep, n) = (4, 4 * TILE + 100);
        let (k, m) = sparse_matrix(keep, 5, n);
        let dense = pack(k, n, &m, k, 1);
        let sparse = pack(k, n, &m, keep, 9);
        assert!(sparse.stored() * 2 < dense.stored(), "{} vs {}", sparse.stored(), dense.stored());
        assert_eq!(sparse.rows(1), &[0, 1, 2, 3], "tile 1 keeps only the shape rows");
        assert!(sparse.rows(0).contains(&(keep as u32 + 9)), "a single nonzero keeps its group");
        assert!(!sparse.rows(0).contains(&(keep as u32 + 18)), "zero group 2 dropped in tile 0");
        let template: Vec<f32> = (0..n).map(|i| (i % 13) as f32 * 1e-2 - 0.05).collect();
        for batch in [1, 4, 6, 7, 13] {
            let x: Vec<f32> = (0..batch * k).map(|i| ((i * 31) % 17) as f32 / 8.0 - 1.03).collect();
            let mut want = vec![0.0; batch * padded(n)];
            forward(batch, k, n, &x, &dense, &template, &mut want);
            let mut got = vec![1.0; batch * padded(n)];
            forward(batch, k, n, &x, &sparse, &template, &mut got);
            assert!(got == want, "sparse forward differs from dense, batch {batch}");
            for b in 0..batch {
                for t in 0..tiles(n) {
                    for (j, &v) in tile_row(&got, batch, n, t, b).iter().enumerate() {
                        let c = t * TILE + j;
                        let naive = f64::from(template[c])
                            + (0..k)
                                .map(|p| f64::from(x[b * k + p]) * f64::from(m[p * n + c]))
                                .sum::<f64>();
                        assert!((f64::from(v) - naive).abs() < 1e-4, "b {b} col {c}");
                    }
                }
            }
            let g: Vec<f32> =
                (0..batch * padded(n)).map(|i| ((i * 37) % 23) as f32 / 11.0 - 1.0).collect();
            let grad = |packed: &Packed| {
                let mut partial = vec![7.0; tiles(n) * batch * k];
                for (t, part) in partial.chunks_exact_mut(batch * k).enumerate() {
                    let block = &g[batch * t * TILE..batch * (t * TILE + tile_padded(n, t))];
                    backward_tile(batch, k, n, t, block, packed, part);
                }
                let mut out = vec![0.0; batch * k];
                sum_tiles(batch, k, &partial, &mut out);
                (partial, out)
            };
            let (want_part, want_g) = grad(&dense);
            let (got_part, got_g) = grad(&sparse);
            assert!(got_part == want_part, "sparse tile gradients differ, batch {batch}");
            assert!(got_g == want_g, "sparse gradient differs from dense, batch {batch}");
            for b in 0..batch {
                for p in 0..k {
                    let mut naive = 0.0f64;
                    for c in 0..n {
                        let (t, j) = (c / TILE, c % TILE);
                        let gv = g[batch * t * TILE + b * tile_padded(n, t) + j];
                        naive += f64::from(gv) * f64::from(m[p * n + c]);
                    }
                    let v = f64::from(got_g[b * k + p]);
                    assert!((v - naive).abs() < 1e-3 * (1.0 + naive.abs()), "b {b} row {p}");
                }
            }
        }
    }

    #[test]
    fn packed_products_match_naive() {
        let (k, n) = (13, 2 * TILE + 70);
        let m: Vec<f32> = (0..k * n).map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0).collect();
        let packed = pack(k, n, &m, k, 1);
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
        let (ks, ms) = sparse_matrix(2, 3, 3 * TILE + 10);
        for (k, n, packed) in
            [(k, n, pack(k, n, &m, k, 1)), (ks, 3 * TILE + 10, pack(ks, 3 * TILE + 10, &ms, 2, 9))]
        {
            for batch in [1, 5, 9] {
                let x: Vec<f32> =
                    (0..batch * k).map(|i| ((i * 31) % 19) as f32 / 9.0 - 1.0).collect();
                for t in 0..tiles(n) {
                    let wp = tile_padded(n, t);
                    let (rows, mt) = (packed.rows(t), packed.tile(t));
                    let init: Vec<f32> = (0..batch * wp).map(|i| (i % 5) as f32).collect();
                    let mut want = init.clone();
                    forward_tile(batch, k, rows, &x, mt, wp, &mut want);
                    let mut got = init.clone();
                    forward_tile_generic::<false>(batch, k, rows, &x, mt, wp, &mut got);
                    let close =
                        |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(p, q)| (p - q).abs() < 1e-4);
                    assert!(close(&got, &want), "generic forward, batch {batch} tile {t}");
                    let mut want_g = vec![0.0; batch * k];
                    backward_tile_kernel(batch, k, rows, &init, mt, wp, &mut want_g);
                    let mut got_g = vec![0.0; batch * k];
                    backward_tile_generic::<false>(batch, k, rows, &init, mt, wp, &mut got_g);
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
                        unsafe { forward_tile_avx2(batch, k, rows, &x, mt, wp, &mut got) };
                        assert!(close(&got, &want), "avx2 forward, batch {batch} tile {t}");
                        let mut got_g = vec![0.0; batch * k];
                        // SAFETY: as above.
                        unsafe { backward_tile_avx2(batch, k, rows, &init, mt, wp, &mut got_g) };
                        assert!(rel(&got_g, &want_g), "avx2 backward, batch {batch} tile {t}");
                    }
                }
            }
        }
    }
}
