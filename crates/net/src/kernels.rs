//! Raw-slice compute kernels (f32, NHWC activations), threaded with rayon, GEMM by `gemm`.
//!
//! Layouts: an activation of `rows = batch * height * width` pixels and `c` channels is stored
//! row-major as `rows x c` (NHWC). A convolution weight is `co x (k * k * ci)` with the column
//! index `(kh * k + kw) * ci + c` (shape `(co, kh, kw, ci)`). A dense weight is `out x in`.
//! The dfdx tape ops in `ops.rs` and the inference path both call these functions.

use rayon::prelude::*;

/// Number of threads GEMM and the chunked loops use.
fn threads() -> usize {
    rayon::current_num_threads().max(1)
}

/// Runs `f` on a thread of rayon's global pool (inline when already on one). The kernels' many
/// parallel loops (and GEMM's per-block ones) then start from a pool thread, which pushes work
/// to its own queue for the others to steal, instead of each loop being injected from outside,
/// and the serial work between them no longer shares the cores with the pool's spinning
/// threads: 3-8 % of a `paper` training step on 2 cores. Only work that keeps dfdx's tape on
/// one thread can move (the tape is not `Send`): a whole supervised step, inference, Adam; on
/// the external-gradient path, each op's kernels (one call per op and direction).
pub(crate) fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

/// `dst (m x n, row stride dst_rs) = [dst +] lhs * rhs` with explicit strides (row, column).
///
/// Safety contract (checked by the callers' slice lengths): every index the strides reach is in
/// bounds of the given slices.
#[allow(clippy::too_many_arguments)]
fn gemm_f32(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_s: (usize, usize),
    accumulate: bool,
    lhs: &[f32],
    lhs_s: (usize, usize),
    rhs: &[f32],
    rhs_s: (usize, usize),
) {
    gemm_f32_with(m, n, k, dst, dst_s, accumulate, lhs, lhs_s, rhs, rhs_s, true);
}

/// [`gemm_f32`], single-threaded when `threaded == false`.
#[allow(clippy::too_many_arguments)]
fn gemm_f32_with(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
    threaded: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                for c in 0..n {
                    dst[r * dst_rs + c * dst_cs] = 0.0;
                }
            }
        }
        return;
    }
    let last = |rs: usize, cs: usize, rows: usize, cols: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(last(dst_rs, dst_cs, m, n) < dst.len(), "gemm dst out of bounds");
    assert!(last(lhs_rs, lhs_cs, m, k) < lhs.len(), "gemm lhs out of bounds");
    assert!(last(rhs_rs, rhs_cs, k, n) < rhs.len(), "gemm rhs out of bounds");
    let par = if !threaded || m * n * k < 64 * 64 * 64 {
        gemm::Parallelism::None
    } else {
        gemm::Parallelism::Rayon(threads())
    };
    // SAFETY: the asserts above bound every element the strided views reach; the slices do not
    // alias (dst is a unique borrow).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// Geometry of one 2D convolution on an NHWC batch (square kernel, zero padding `k / 2`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvGeom {
    /// Batch size.
    pub batch: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Input channels.
    pub ci: usize,
    /// Output channels.
    pub co: usize,
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub s: usize,
}

impl ConvGeom {
    /// Zero padding on each side.
    pub fn pad(&self) -> usize {
        self.k / 2
    }
    /// Output height.
    pub fn ho(&self) -> usize {
        (self.h + 2 * self.pad() - self.k) / self.s + 1
    }
    /// Output width.
    pub fn wo(&self) -> usize {
        (self.w + 2 * self.pad() - self.k) / self.s + 1
    }
    /// Length of one im2col row (`k * k * ci`).
    pub fn kkc(&self) -> usize {
        self.k * self.k * self.ci
    }
    /// Output pixels over the batch.
    pub fn out_rows(&self) -> usize {
        self.batch * self.ho() * self.wo()
    }
    /// Input element count.
    pub fn in_len(&self) -> usize {
        self.batch * self.h * self.w * self.ci
    }
    /// Output element count.
    pub fn out_len(&self) -> usize {
        self.out_rows() * self.co
    }
    /// Weight element count.
    pub fn w_len(&self) -> usize {
        self.co * self.kkc()
    }
}

/// Fills `col` (`out_rows x kkc`) with the input patches of every output pixel.
pub(crate) fn im2col(g: &ConvGeom, x: &[f32], col: &mut [f32]) {
    let (ho, wo, kkc, ci, k, s, pad) = (g.ho(), g.wo(), g.kkc(), g.ci, g.k, g.s, g.pad());
    let (h, w) = (g.h, g.w);
    col[..g.out_rows() * kkc].par_chunks_mut(wo * kkc).enumerate().for_each(|(row_idx, rows)| {
        let b = row_idx / ho;
        let oy = row_idx % ho;
        let img = &x[b * h * w * ci..(b + 1) * h * w * ci];
        for ox in 0..wo {
            let dst = &mut rows[ox * kkc..(ox + 1) * kkc];
            for kh in 0..k {
                let iy = (oy * s + kh) as isize - pad as isize;
                let seg = &mut dst[kh * k * ci..(kh + 1) * k * ci];
                if iy < 0 || iy >= h as isize {
                    seg.fill(0.0);
                    continue;
                }
                let iy = iy as usize;
                let ix0 = (ox * s) as isize - pad as isize;
                // Contiguous run of valid kw positions.
                let lo = (-ix0).max(0) as usize;
                let hi = ((w as isize - ix0).min(k as isize)).max(0) as usize;
                seg[..lo * ci].fill(0.0);
                if hi > lo {
                    let src0 = (iy * w + (ix0 + lo as isize) as usize) * ci;
                    seg[lo * ci..hi * ci].copy_from_slice(&img[src0..src0 + (hi - lo) * ci]);
                }
                seg[hi.max(lo) * ci..].fill(0.0);
            }
        }
    });
}

/// Sums the patch gradients `dcol` back onto the input gradient: `dx += col2im(dcol)`.
/// Parallel over input rows (a gather, so no write conflicts). For one kernel row `kh`, the
/// patch of output pixel `ox` covers a contiguous run of input pixels, so each step is one
/// vector add of up to `k * ci` values, as in [`im2col`]. Output pixels run from right to left
/// so that every input value receives its terms in increasing `kw` within each `kh`.
pub(crate) fn col2im_add(g: &ConvGeom, dcol: &[f32], dx: &mut [f32]) {
    let (ho, wo, kkc, ci, k, s, pad) = (g.ho(), g.wo(), g.kkc(), g.ci, g.k, g.s, g.pad());
    let (h, w) = (g.h, g.w);
    dx[..g.in_len()].par_chunks_mut(w * ci).enumerate().for_each(|(row_idx, dst_row)| {
        let b = row_idx / h;
        let iy = row_idx % h;
        for kh in 0..k {
            let ty = iy + pad;
            if ty < kh || !(ty - kh).is_multiple_of(s) {
                continue;
            }
            let oy = (ty - kh) / s;
            if oy >= ho {
                continue;
            }
            for ox in (0..wo).rev() {
                let ix0 = (ox * s) as isize - pad as isize;
                // The kw positions that land inside the row.
                let lo = (-ix0).max(0) as usize;
                let hi = ((w as isize - ix0).min(k as isize)).max(0) as usize;
                if hi <= lo {
                    continue;
                }
                let src = ((b * ho + oy) * wo + ox) * kkc + kh * k * ci;
                let dst = (ix0 + lo as isize) as usize * ci;
                let n = (hi - lo) * ci;
                for (d, v) in
                    dst_row[dst..dst + n].iter_mut().zip(&dcol[src + lo * ci..src + hi * ci])
                {
                    *d += *v;
                }
            }
        }
    });
}

/// Convolution forward: `y (out_rows x co) = im2col(x) * w^T`. `col` is scratch space of at
/// least `out_rows * kkc`.
pub(crate) fn conv_forward(g: &ConvGeom, x: &[f32], w: &[f32], col: &mut [f32], y: &mut [f32]) {
    im2col(g, x, col);
    let (r, kkc, co) = (g.out_rows(), g.kkc(), g.co);
    if r <= STREAMING_MAX_ROWS {
        // Few output pixels (late layers at small batch): stream the weights unpacked.
        crate::smallm::gemm_nt(r, co, kkc, col, kkc, w, kkc, y, co, false);
    } else if r <= FWD_SPLIT_ROWS_PER_CHANNEL * co && threads() > 1 {
        // The weights outweigh the patches: each thread packs its own output channels' weights.
        gemm_split_n(r, co, kkc, y, col, (kkc, 1), w, (1, kkc), threads());
    } else {
        gemm_f32(r, co, kkc, y, (co, 1), false, col, (kkc, 1), w, (1, kkc));
    }
}

/// Up to this many rows (output pixels of a convolution, samples of a dense layer) the forward
/// product uses the weight-streaming kernel of `smallm.rs` instead of the packing GEMM
/// (measured crossover on the `paper` shapes: streaming is 2.5-4x faster at 1-16 rows, even at
/// 64 and 1.5-3x slower from 256 rows).
pub(crate) const STREAMING_MAX_ROWS: usize = 64;

/// [`conv_forward`] splits the output channels over the threads up to this many output pixels
/// per channel (measured on the `paper` shapes at batch 8: the split is 1.3-1.8x faster at
/// 128-512 pixels for 512-1024 channels, even at 2048 pixels for 256, slower at 8192 for 128).
const FWD_SPLIT_ROWS_PER_CHANNEL: usize = 2;

/// Convolution backward from the forward's patches `col` (`im2col` of the input). Writes
/// (`dw.1 == false`) or adds (`true`) the weight gradient into `dw.0` and adds the input
/// gradient (when given) into `dx`. `dcol` is scratch of at least `out_rows * kkc`.
pub(crate) fn conv_backward(
    g: &ConvGeom,
    col: &[f32],
    w: &[f32],
    dy: &[f32],
    dw: (&mut [f32], bool),
    dx: Option<&mut [f32]>,
    dcol: &mut [f32],
) {
    let (r, kkc, co) = (g.out_rows(), g.kkc(), g.co);
    conv_dw(g, col, dy, dw);
    if let Some(dx) = dx {
        // dcol (r x kkc) = dY (r x co) * W (co x kkc)
        gemm_f32(r, kkc, co, dcol, (kkc, 1), false, dy, (co, 1), w, (kkc, 1));
        col2im_add(g, dcol, dx);
    }
}

/// Weight gradient of a convolution: `dw.0 (co x kkc) [+]= dY^T (co x r) * col (r x kkc)`
/// (accumulate when `dw.1`). When the product has many rows `r` (its depth) and a small output,
/// one GEMM call would synchronise its threads once per depth block over a tiny output; instead
/// the rows are split into one contiguous range per thread, each summed by a single-threaded
/// GEMM into its own buffer (the first range straight into `dw.0`), and the partial sums are
/// added afterwards (a different, fixed summation order over the rows).
pub(crate) fn conv_dw(g: &ConvGeom, col: &[f32], dy: &[f32], dw: (&mut [f32], bool)) {
    let (r, kkc, co) = (g.out_rows(), g.kkc(), g.co);
    let nt = threads();
    if nt < 2 || r < DW_SPLIT_MIN_ROWS || co * kkc > DW_SPLIT_MAX_OUT {
        gemm_f32(co, kkc, r, dw.0, (kkc, 1), dw.1, dy, (1, co), col, (kkc, 1));
    } else {
        gemm_split_k(co, kkc, r, dw, dy, (1, co), col, (kkc, 1), nt);
    }
}

/// `dst.0 (m x n, row-major) [+]= lhs (m x k) * rhs (k x n)` (accumulate when `dst.1`), strided
/// operands as in [`gemm_f32`], the depth `k` split into `parts` contiguous ranges computed in
/// parallel by single-threaded GEMMs (the first into `dst.0`, the others into fresh buffers),
/// then summed.
#[allow(clippy::too_many_arguments)]
fn gemm_split_k(
    m: usize,
    n: usize,
    k: usize,
    dst: (&mut [f32], bool),
    lhs: &[f32],
    (lrs, lcs): (usize, usize),
    rhs: &[f32],
    (rrs, rcs): (usize, usize),
    parts: usize,
) {
    let (first, acc) = dst;
    let out = m * n;
    let per = k.div_ceil(parts.max(1));
    let mut rest: Vec<Vec<f32>> = (1..parts).map(|_| vec![0.0f32; out]).collect();
    let one = |t: usize, d: &mut [f32], acc: bool| {
        let (lo, hi) = ((t * per).min(k), ((t + 1) * per).min(k));
        let (l, r) = (&lhs[(lo * lcs).min(lhs.len())..], &rhs[(lo * rrs).min(rhs.len())..]);
        gemm_f32_with(m, n, hi - lo, d, (n, 1), acc, l, (lrs, lcs), r, (rrs, rcs), false);
    };
    rayon::join(
        || one(0, &mut first[..out], acc),
        || rest.par_iter_mut().enumerate().for_each(|(t, p)| one(t + 1, p, false)),
    );
    const CH: usize = 1 << 14;
    first[..out].par_chunks_mut(CH).enumerate().for_each(|(ch, d)| {
        let (off, len) = (ch * CH, d.len());
        for p in &rest {
            for (d, v) in d.iter_mut().zip(&p[off..off + len]) {
                *d += *v;
            }
        }
    });
}

/// `dst (m x n, row-major) = lhs (m x k) * rhs (k x n)`, strided operands as in [`gemm_f32`],
/// the columns `n` split into `parts` ranges computed in parallel by single-threaded GEMMs into
/// private buffers, then copied into place. Each thread packs only its own slice of `rhs`: one
/// threaded GEMM call packs a narrow, deep left operand (the transposed problem's) on the calling
/// thread alone, which for the late `paper` convolutions means 13M weights packed serially.
#[allow(clippy::too_many_arguments)]
fn gemm_split_n(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    lhs: &[f32],
    lhs_s: (usize, usize),
    rhs: &[f32],
    (rrs, rcs): (usize, usize),
    parts: usize,
) {
    let per = n.div_ceil(parts.max(1));
    let mut blocks: Vec<Vec<f32>> = (0..n.div_ceil(per.max(1))).map(|_| Vec::new()).collect();
    blocks.par_iter_mut().enumerate().for_each(|(t, out)| {
        let (lo, hi) = (t * per, ((t + 1) * per).min(n));
        *out = vec![0.0f32; m * (hi - lo)];
        let r = &rhs[(lo * rcs).min(rhs.len())..];
        gemm_f32_with(m, hi - lo, k, out, (hi - lo, 1), false, lhs, lhs_s, r, (rrs, rcs), false);
    });
    dst[..m * n].par_chunks_mut(n).enumerate().for_each(|(row, d)| {
        for (t, b) in blocks.iter().enumerate() {
            let (lo, hi) = (t * per, ((t + 1) * per).min(n));
            d[lo..hi].copy_from_slice(&b[row * (hi - lo)..(row + 1) * (hi - lo)]);
        }
    });
}

/// [`conv_dw`] splits its rows over the threads from this many rows.
const DW_SPLIT_MIN_ROWS: usize = 4096;
/// ... and up to this many weight elements (the size of each thread's partial sum).
const DW_SPLIT_MAX_OUT: usize = 1 << 21;

/// Dense layer forward: `y (b x o) = x (b x i) * w^T + bias`, then LeakyReLU when `slope` is
/// given.
#[allow(clippy::too_many_arguments)]
pub(crate) fn dense_forward(
    b: usize,
    i: usize,
    o: usize,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    slope: Option<f32>,
    y: &mut [f32],
) {
    for s in 0..b {
        y[s * o..(s + 1) * o].copy_from_slice(&bias[..o]);
    }
    if b <= DENSE_STREAMING_MAX_BATCH.load(std::sync::atomic::Ordering::Relaxed) {
        // Small batch: stream the weight rows once (no packing), threads over the outputs.
        crate::smallm::gemm_nt(b, o, i, x, i, w, i, y, o, true);
    } else {
        gemm_f32(b, o, i, y, (o, 1), true, x, (i, 1), w, (1, i));
    }
    if let Some(a) = slope {
        y[..b * o].par_chunks_mut(4096).for_each(|c| {
            for v in c {
                *v *= lrelu_gain(*v, a);
            }
        });
    }
}

/// Largest batch for which [`dense_forward`] uses the weight-streaming kernel (a setting only so
/// that the timing test can compare both kernels; [`STREAMING_MAX_ROWS`] by default).
pub(crate) static DENSE_STREAMING_MAX_BATCH: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(STREAMING_MAX_ROWS);

/// Dense layer backward. `y` is the layer output (after the activation, used for its sign) and
/// `dy` its gradient; writes (`dw.1 == false`) or adds (`true`) the weight gradient into `dw.0`
/// (o x i), adds into `db`, and into `dx` (b x i) when given.
#[allow(clippy::too_many_arguments)]
pub(crate) fn dense_backward(
    b: usize,
    i: usize,
    o: usize,
    x: &[f32],
    w: &[f32],
    y: &[f32],
    slope: Option<f32>,
    dy: &[f32],
    dw: (&mut [f32], bool),
    db: &mut [f32],
    dx: Option<&mut [f32]>,
) {
    let dz: std::borrow::Cow<[f32]> = match slope {
        Some(a) => dy[..b * o]
            .iter()
            .zip(&y[..b * o])
            .map(|(g, v)| *g * lrelu_gain(*v, a))
            .collect::<Vec<f32>>()
            .into(),
        None => std::borrow::Cow::Borrowed(&dy[..b * o]),
    };
    for s in 0..b {
        for (d, v) in db.iter_mut().zip(&dz[s * o..(s + 1) * o]) {
            *d += *v;
        }
    }
    // dW (o x i) [+]= dZ^T (o x b) * x (b x i)
    gemm_f32(o, i, b, dw.0, (i, 1), dw.1, &dz, (1, o), x, (i, 1));
    if let Some(dx) = dx {
        // dx (b x i) += dZ (b x o) * W (o x i)
        gemm_f32(b, i, o, dx, (i, 1), true, &dz, (o, 1), w, (i, 1));
    }
}

/// Per-channel sums over row chunks, combined in f64: returns `sum_r f(row)[c]` for each `c`.
fn channel_reduce<F>(rows: usize, c: usize, nout: usize, f: F) -> Vec<f64>
where
    F: Fn(usize, &mut [f64]) + Sync,
{
    let chunk = rows.div_ceil(threads() * 4).max(1);
    let nchunks = rows.div_ceil(chunk);
    let partial: Vec<Vec<f64>> = (0..nchunks)
        .into_par_iter()
        .map(|ch| {
            let mut acc = vec![0.0f64; c * nout];
            for r in ch * chunk..((ch + 1) * chunk).min(rows) {
                f(r, &mut acc);
            }
            acc
        })
        .collect();
    let mut out = vec![0.0f64; c * nout];
    for p in partial {
        for (o, v) in out.iter_mut().zip(p) {
            *o += v;
        }
    }
    out
}

/// Per-channel statistics of one BatchNorm call: the mean and 1/sqrt(var + eps) it normalised
/// with, and the biased batch variance (for the running statistics).
#[derive(Clone, Debug)]
pub(crate) struct BnStats {
    /// Mean per channel.
    pub mean: Vec<f32>,
    /// 1 / sqrt(var + eps) per channel.
    pub inv_std: Vec<f32>,
    /// Biased batch variance per channel (empty when running statistics were used).
    pub batch_var: Vec<f32>,
}

/// Batch mean and biased variance per channel of `x` (`rows x c`), two passes for accuracy.
pub(crate) fn batch_stats(rows: usize, c: usize, x: &[f32], eps: f32) -> BnStats {
    let sums = channel_reduce(rows, c, 1, |r, acc| {
        for (a, v) in acc.iter_mut().zip(&x[r * c..(r + 1) * c]) {
            *a += *v as f64;
        }
    });
    let mean: Vec<f64> = sums.iter().map(|s| s / rows as f64).collect();
    let sq = channel_reduce(rows, c, 1, |r, acc| {
        for ((a, v), m) in acc.iter_mut().zip(&x[r * c..(r + 1) * c]).zip(&mean) {
            let d = *v as f64 - m;
            *a += d * d;
        }
    });
    let var: Vec<f64> = sq.iter().map(|s| s / rows as f64).collect();
    BnStats {
        mean: mean.iter().map(|m| *m as f32).collect(),
        inv_std: var.iter().map(|v| (1.0 / (v + eps as f64).sqrt()) as f32).collect(),
        batch_var: var.iter().map(|v| *v as f32).collect(),
    }
}

/// The per-channel affine map of BatchNorm: `gamma * (x - mean) * inv_std + beta = a * x + shift`.
fn fold_affine(mean: &[f32], inv_std: &[f32], gamma: &[f32], beta: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let a: Vec<f32> = gamma.iter().zip(inv_std).map(|(g, s)| g * s).collect();
    let shift = beta.iter().zip(mean).zip(&a).map(|((b, m), a)| b - a * m).collect();
    (a, shift)
}

/// The LeakyReLU's derivative at `z`: 1 above zero, `slope` otherwise. Written as a product
/// factor so that the loops compile to vector selects: a branch on the sign mispredicts on half
/// the values of a real layer and made the BatchNorm passes 4x slower than on sorted data.
#[inline(always)]
fn lrelu_gain(z: f32, slope: f32) -> f32 {
    if z > 0.0 {
        1.0
    } else {
        slope
    }
}

/// LeakyReLU of the BatchNorm affine map, one element.
#[inline(always)]
fn affine_lrelu(x: f32, a: f32, shift: f32, slope: f32) -> f32 {
    let z = a * x + shift;
    z * lrelu_gain(z, slope)
}

/// Rows per task of the element-wise BatchNorm loops (about 16 K values).
fn bn_rows_per_task(c: usize) -> usize {
    (16384 / c).max(1)
}

/// Fused BatchNorm + LeakyReLU forward: `y = lrelu(gamma * (x - mean) * inv_std + beta)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn bn_lrelu_forward(
    rows: usize,
    c: usize,
    x: &[f32],
    mean: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
    beta: &[f32],
    slope: f32,
    y: &mut [f32],
) {
    let (a, sh) = fold_affine(mean, inv_std, gamma, beta);
    let (a, sh) = (&a[..c], &sh[..c]);
    let per = bn_rows_per_task(c) * c;
    y[..rows * c].par_chunks_mut(per).zip(x[..rows * c].par_chunks(per)).for_each(|(ys, xs)| {
        for (yr, xr) in ys.chunks_exact_mut(c).zip(xs.chunks_exact(c)) {
            for ((y, x), (a, sh)) in yr.iter_mut().zip(xr).zip(a.iter().zip(sh)) {
                *y = affine_lrelu(*x, *a, *sh, slope);
            }
        }
    });
}

/// [`bn_lrelu_forward`] in place (`y` holds the input and receives the output; same values).
#[allow(clippy::too_many_arguments)]
pub(crate) fn bn_lrelu_inplace(
    rows: usize,
    c: usize,
    y: &mut [f32],
    mean: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
    beta: &[f32],
    slope: f32,
) {
    let (a, sh) = fold_affine(mean, inv_std, gamma, beta);
    let (a, sh) = (&a[..c], &sh[..c]);
    y[..rows * c].par_chunks_mut(bn_rows_per_task(c) * c).for_each(|ys| {
        for yr in ys.chunks_exact_mut(c) {
            for (y, (a, sh)) in yr.iter_mut().zip(a.iter().zip(sh)) {
                *y = affine_lrelu(*y, *a, *sh, slope);
            }
        }
    });
}

/// Fused BatchNorm + LeakyReLU backward. With `batch_stats` the mean and variance are functions
/// of `x` (training mode); otherwise they are constants (frozen running statistics). Adds into
/// `dgamma` / `dbeta` (`dparams`) and writes the input gradient `dx`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn bn_lrelu_backward(
    rows: usize,
    c: usize,
    x: &[f32],
    (mean, inv_std): (&[f32], &[f32]),
    (gamma, beta): (&[f32], &[f32]),
    slope: f32,
    batch_stats: bool,
    dy: &[f32],
    (dgamma, dbeta): (&mut [f32], &mut [f32]),
    dx: &mut [f32],
) {
    // Per channel: z = a * x + shift (the pre-activation), xhat = (x - mean) * inv_std.
    let (a, shift) = fold_affine(mean, inv_std, gamma, beta);
    let sums = channel_reduce(rows, c, 2, |r, acc| {
        let (s_dz, s_dzx) = acc.split_at_mut(c);
        let (xr, gr) = (&x[r * c..(r + 1) * c], &dy[r * c..(r + 1) * c]);
        for (((((s1, s2), x), g), (a, sh)), (m, is)) in s_dz
            .iter_mut()
            .zip(s_dzx.iter_mut())
            .zip(xr)
            .zip(gr)
            .zip(a.iter().zip(&shift))
            .zip(mean.iter().zip(inv_std))
        {
            let z = a * x + sh;
            let dz = g * lrelu_gain(z, slope);
            *s1 += dz as f64;
            *s2 += (dz * ((x - m) * is)) as f64;
        }
    });
    let (sum_dz, sum_dzx) = sums.split_at(c);
    for j in 0..c {
        dbeta[j] += sum_dz[j] as f32;
        dgamma[j] += sum_dzx[j] as f32;
    }
    let n = rows as f64;
    // dx = a * (dz - mean(dz) - xhat * mean(dz * xhat)) with batch statistics, a * dz otherwise.
    let (mdz, mdzx): (Vec<f32>, Vec<f32>) = if batch_stats {
        (
            sum_dz.iter().map(|s| (s / n) as f32).collect(),
            sum_dzx.iter().map(|s| (s / n) as f32).collect(),
        )
    } else {
        (vec![0.0; c], vec![0.0; c])
    };
    let rows_per = bn_rows_per_task(c);
    dx[..rows * c].par_chunks_mut(rows_per * c).enumerate().for_each(|(ch, dxs)| {
        for (k, dxr) in dxs.chunks_exact_mut(c).enumerate() {
            let r = ch * rows_per + k;
            let (xr, gr) = (&x[r * c..(r + 1) * c], &dy[r * c..(r + 1) * c]);
            for ((((d, x), g), (a, sh)), ((m, is), (m1, m2))) in dxr
                .iter_mut()
                .zip(xr)
                .zip(gr)
                .zip(a.iter().zip(&shift))
                .zip(mean.iter().zip(inv_std).zip(mdz.iter().zip(&mdzx)))
            {
                let z = a * x + sh;
                let dz = g * lrelu_gain(z, slope);
                *d = a * (dz - m1 - (x - m) * is * m2);
            }
        }
    });
}

/// Adam update (PyTorch semantics: bias-corrected moments, `eps` outside the square root,
/// decoupled-free L2 weight decay added to the gradient).
#[allow(clippy::too_many_arguments)]
pub(crate) fn adam_update(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    lr: f32,
    betas: (f32, f32),
    eps: f32,
    weight_decay: f32,
    t: u64,
) {
    let (b1, b2) = betas;
    let bc1 = 1.0 - b1.powi(t.min(i32::MAX as u64) as i32);
    let bc2 = 1.0 - b2.powi(t.min(i32::MAX as u64) as i32);
    let step = lr / bc1;
    let bc2s = bc2.sqrt();
    const CH: usize = 8192;
    p.par_chunks_mut(CH)
        .zip(g.par_chunks(CH))
        .zip(m.par_chunks_mut(CH).zip(v.par_chunks_mut(CH)))
        .for_each(|((p, g), (m, v))| {
            // Zipped iterators (no index bounds checks), so the loop vectorises.
            for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                let gi = *g + weight_decay * *p;
                *m = b1 * *m + (1.0 - b1) * gi;
                *v = b2 * *v + (1.0 - b2) * gi * gi;
                *p -= step * *m / (v.sqrt() / bc2s + eps);
            }
        });
}

#[cfg(test)]
pub(crate) mod reference {
    //! Naive f64 references for the tests.

    /// Direct convolution, NHWC input, weights `(co, kh, kw, ci)`.
    pub fn conv(g: &super::ConvGeom, x: &[f64], w: &[f64]) -> Vec<f64> {
        let (ho, wo, p) = (g.ho(), g.wo(), g.pad() as isize);
        let mut y = vec![0.0; g.out_len()];
        for b in 0..g.batch {
            for oy in 0..ho {
                for ox in 0..wo {
                    for o in 0..g.co {
                        let mut s = 0.0;
                        for kh in 0..g.k {
                            for kw in 0..g.k {
                                let iy = (oy * g.s + kh) as isize - p;
                                let ix = (ox * g.s + kw) as isize - p;
                                if iy < 0 || ix < 0 || iy >= g.h as isize || ix >= g.w as isize {
                                    continue;
                                }
                                for c in 0..g.ci {
                                    let xi = ((b * g.h + iy as usize) * g.w + ix as usize) * g.ci;
                                    s += x[xi + c] * w[((o * g.k + kh) * g.k + kw) * g.ci + c];
                                }
                            }
                        }
                        y[((b * ho + oy) * wo + ox) * g.co + o] = s;
                    }
                }
            }
        }
        y
    }

    /// BatchNorm (batch statistics or given ones) + LeakyReLU.
    #[allow(clippy::too_many_arguments)]
    pub fn bn_lrelu(
        rows: usize,
        c: usize,
        x: &[f64],
        gamma: &[f64],
        beta: &[f64],
        frozen: Option<(&[f64], &[f64])>,
        eps: f64,
        slope: f64,
    ) -> Vec<f64> {
        let mut y = vec![0.0; rows * c];
        for j in 0..c {
            let (m, var) = match frozen {
                Some((m, v)) => (m[j], v[j]),
                None => {
                    let m = (0..rows).map(|r| x[r * c + j]).sum::<f64>() / rows as f64;
                    let v =
                        (0..rows).map(|r| (x[r * c + j] - m).powi(2)).sum::<f64>() / rows as f64;
                    (m, v)
                }
            };
            for r in 0..rows {
                let z = gamma[j] * (x[r * c + j] - m) / (var + eps).sqrt() + beta[j];
                y[r * c + j] = if z > 0.0 { z } else { z * slope };
            }
        }
        y
    }

    /// Dense layer + optional LeakyReLU.
    pub fn dense(
        b: usize,
        i: usize,
        o: usize,
        x: &[f64],
        w: &[f64],
        bias: &[f64],
        slope: Option<f64>,
    ) -> Vec<f64> {
        let mut y = vec![0.0; b * o];
        for s in 0..b {
            for oo in 0..o {
                let mut z = bias[oo];
                for ii in 0..i {
                    z += w[oo * i + ii] * x[s * i + ii];
                }
                y[s * o + oo] = match slope {
                    Some(a) if z < 0.0 => a * z,
                    _ => z,
                };
            }
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The depth-split `a^T b` (conv weight gradient) against a naive f64 product, writing and
    /// accumulating, with uneven and empty ranges; and the conv_dw dispatch on a split shape.
    #[test]
    fn split_weight_gradient_matches_naive_product() {
        let val = |i: usize, p: usize| ((i * p) % 23) as f32 / 11.0 - 1.0;
        for (m, n, k, parts) in
            [(5usize, 7usize, 300usize, 3usize), (4, 9, 2, 3), (3, 3, 1, 2), (6, 4, 97, 2)]
        {
            let a: Vec<f32> = (0..k * m).map(|i| val(i, 7)).collect();
            let b: Vec<f32> = (0..k * n).map(|i| val(i, 13)).collect();
            let prior: Vec<f32> = (0..m * n).map(|i| val(i, 3)).collect();
            let mut want = vec![0.0f64; m * n];
            for kk in 0..k {
                for i in 0..m {
                    for j in 0..n {
                        want[i * n + j] += a[kk * m + i] as f64 * b[kk * n + j] as f64;
                    }
                }
            }
            for acc in [false, true] {
                let mut d = prior.clone();
                gemm_split_k(m, n, k, (&mut d, acc), &a, (1, m), &b, (n, 1), parts);
                for (i, (got, w)) in d.iter().zip(&want).enumerate() {
                    let w = if acc { w + prior[i] as f64 } else { *w };
                    assert!(
                        (*got as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()),
                        "{m}x{n}x{k}/{parts} acc {acc} [{i}]: {got} vs {w}"
                    );
                }
            }
        }
        // conv_dw on a shape above the split threshold equals one unsplit GEMM call.
        let g = ConvGeom { batch: 1, h: 64, w: 64, ci: 2, co: 3, k: 3, s: 1 };
        assert!(g.out_rows() >= DW_SPLIT_MIN_ROWS);
        let col: Vec<f32> = (0..g.out_rows() * g.kkc()).map(|i| val(i, 5)).collect();
        let dy: Vec<f32> = (0..g.out_len()).map(|i| val(i, 17)).collect();
        let (mut d1, mut d2) = (vec![0.0; g.w_len()], vec![0.0; g.w_len()]);
        conv_dw(&g, &col, &dy, (&mut d1, false));
        let (r, kkc) = (g.out_rows(), g.kkc());
        gemm_f32(g.co, kkc, r, &mut d2, (kkc, 1), false, &dy, (1, g.co), &col, (kkc, 1));
        for (x, y) in d1.iter().zip(&d2) {
            assert!((x - y).abs() <= 1e-3 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }

    /// col2im is the adjoint of im2col: <im2col(x), d> = <x, col2im(d)>, on strided, padded
    /// and narrower-than-kernel shapes.
    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        let val = |i: usize, p: usize| ((i * p) % 29) as f32 / 14.0 - 1.0;
        for g in [
            ConvGeom { batch: 2, h: 7, w: 6, ci: 3, co: 1, k: 3, s: 1 },
            ConvGeom { batch: 1, h: 9, w: 8, ci: 2, co: 1, k: 5, s: 2 },
            ConvGeom { batch: 3, h: 2, w: 3, ci: 4, co: 1, k: 5, s: 2 },
            ConvGeom { batch: 1, h: 1, w: 1, ci: 1, co: 1, k: 3, s: 1 },
        ] {
            let x: Vec<f32> = (0..g.in_len()).map(|i| val(i, 7)).collect();
            let d: Vec<f32> = (0..g.out_rows() * g.kkc()).map(|i| val(i, 11)).collect();
            let mut col = vec![0.0; d.len()];
            im2col(&g, &x, &mut col);
            let prior: Vec<f32> = (0..g.in_len()).map(|i| val(i, 3)).collect();
            let mut dx = prior.clone();
            col2im_add(&g, &d, &mut dx);
            let lhs: f64 = col.iter().zip(&d).map(|(a, b)| *a as f64 * *b as f64).sum();
            let rhs: f64 = x
                .iter()
                .zip(dx.iter().zip(&prior))
                .map(|(a, (b, p))| *a as f64 * (b - p) as f64)
                .sum();
            assert!((lhs - rhs).abs() <= 1e-4 * (1.0 + lhs.abs()), "{g:?}: {lhs} vs {rhs}");
        }
    }

    /// The column-split product (forward of the late convolutions) against a naive f64
    /// product, with uneven, single and more-parts-than-columns splits.
    #[test]
    fn split_columns_product_matches_naive() {
        let val = |i: usize, p: usize| ((i * p) % 19) as f32 / 9.0 - 1.0;
        for (m, n, k, parts) in [(7usize, 10usize, 33usize, 3usize), (5, 4, 8, 1), (3, 2, 5, 4)] {
            // lhs row-major (m x k); rhs given as its transpose (n x k), as the weights are.
            let a: Vec<f32> = (0..m * k).map(|i| val(i, 7)).collect();
            let bt: Vec<f32> = (0..n * k).map(|i| val(i, 11)).collect();
            let mut d = vec![f32::NAN; m * n];
            gemm_split_n(m, n, k, &mut d, &a, (k, 1), &bt, (1, k), parts);
            for i in 0..m {
                for j in 0..n {
                    let want: f64 =
                        (0..k).map(|kk| a[i * k + kk] as f64 * bt[j * k + kk] as f64).sum();
                    let got = d[i * n + j] as f64;
                    assert!((got - want).abs() <= 1e-4 * (1.0 + want.abs()), "{m}x{n}x{k}/{parts}");
                }
            }
        }
    }

    #[test]
    fn bn_lrelu_inplace_matches_out_of_place() {
        let (rows, c) = (37, 70);
        let x: Vec<f32> = (0..rows * c).map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0).collect();
        let stat = |k: usize| -> Vec<f32> { (0..c).map(|j| ((j * k) % 13) as f32 / 7.0).collect() };
        let (mean, gamma, beta) = (stat(3), stat(5), stat(11));
        let inv: Vec<f32> = stat(7).iter().map(|v| 1.0 / (v + 0.5)).collect();
        let mut y = vec![0.0; rows * c];
        bn_lrelu_forward(rows, c, &x, &mean, &inv, &gamma, &beta, 0.05, &mut y);
        let mut z = x.clone();
        bn_lrelu_inplace(rows, c, &mut z, &mean, &inv, &gamma, &beta, 0.05);
        assert_eq!(y, z);
        assert!(y.iter().any(|v| *v < 0.0) && y.iter().any(|v| *v > 0.0));
    }
}

#[cfg(test)]
pub(crate) mod timing {
    use super::*;

    /// `runs` wall-clock times of `f` in ms, sorted, after one warm-up call (for the ignored
    /// timing printouts of this crate).
    pub(crate) fn sorted_ms(runs: usize, f: &mut dyn FnMut()) -> Vec<f64> {
        f();
        let mut t: Vec<f64> = (0..runs)
            .map(|_| {
                let t0 = std::time::Instant::now();
                f();
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        t.sort_by(|a, b| a.total_cmp(b));
        t
    }

    fn min_ms(f: &mut dyn FnMut()) -> f64 {
        sorted_ms(7, f)[0]
    }

    /// Per-layer forward times of the `paper` convolutions:
    /// `cargo test --release -p mocap-net --lib layer_timings -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing printout, not a check"]
    fn layer_timings() {
        let batch: usize = std::env::var("LT_BATCH").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
        let (mut h, mut ci) = (128usize, 3usize);
        let mut total = 0.0;
        for co in [64usize, 128, 256, 512, 1024] {
            for (k, s) in [(5usize, 2usize), (3, 1)] {
                let g = ConvGeom { batch, h, w: h, ci, co, k, s };
                let x: Vec<f32> = (0..g.in_len()).map(|i| (i % 7) as f32 * 0.1).collect();
                let w: Vec<f32> = (0..g.w_len()).map(|i| (i % 5) as f32 * 0.01).collect();
                let mut col = vec![0.0; g.out_rows() * g.kkc()];
                let mut y = vec![0.0; g.out_len()];
                let ms = min_ms(&mut || conv_forward(&g, &x, &w, &mut col, &mut y));
                let im = min_ms(&mut || im2col(&g, &x, &mut col));
                let (r, kkc) = (g.out_rows(), g.kkc());
                let mut y2 = vec![0.0; g.out_len()];
                let nt = min_ms(&mut || {
                    im2col(&g, &x, &mut col);
                    crate::smallm::gemm_nt(r, co, kkc, &col, kkc, &w, kkc, &mut y2, co, false)
                });
                let gemm_only = min_ms(&mut || {
                    gemm_f32(r, co, kkc, &mut y, (co, 1), false, &col, (kkc, 1), &w, (1, kkc))
                });
                println!("   gemm only {gemm_only:.2} ms, im2col + gemm_nt {nt:.2} ms");
                let gf = 2.0 * (g.out_rows() * g.kkc() * co) as f64 / ms / 1e6;
                println!(
                    "conv {h}x{h}x{ci} -> {co} k{k} s{s}: {ms:.2} ms ({gf:.0} GFLOP/s), im2col {im:.2} ms"
                );
                total += ms;
                h = g.ho();
                ci = co;
            }
        }
        let (i, o) = (h * h * ci, 1024);
        let x: Vec<f32> = (0..batch * i).map(|v| (v % 7) as f32 * 0.1).collect();
        let w: Vec<f32> = (0..o * i).map(|v| (v % 5) as f32 * 0.01).collect();
        let bias = vec![0.0; o];
        let mut y = vec![0.0; batch * o];
        let ms = min_ms(&mut || dense_forward(batch, i, o, &x, &w, &bias, Some(0.05), &mut y));
        println!("dense {i} -> {o}: {ms:.2} ms");
        let nt =
            min_ms(&mut || crate::smallm::gemm_nt(batch, o, i, &x, i, &w, i, &mut y, o, false));
        let rd = min_ms(&mut || {
            let s: f32 = w.par_chunks(1 << 16).map(|c| c.iter().sum::<f32>()).sum();
            std::hint::black_box(s);
        });
        println!("   gemm_nt {nt:.2} ms, reading the weights (sum) {rd:.2} ms");
        total += ms;
        println!("total {total:.2} ms");
    }

    /// dW GEMM as one threaded call vs split over the rows (K) into one single-threaded call
    /// per thread plus a sum: `cargo test --release -p mocap-net --lib dw_split_timings --
    /// --ignored --nocapture`.
    #[test]
    #[ignore = "timing printout, not a check"]
    fn dw_split_timings() {
        let batch = 8;
        let (mut h, mut ci) = (128usize, 3usize);
        for co in [64usize, 128, 256, 512, 1024] {
            for (k, s) in [(5usize, 2usize), (3, 1)] {
                let g = ConvGeom { batch, h, w: h, ci, co, k, s };
                let col: Vec<f32> =
                    (0..g.out_rows() * g.kkc()).map(|i| (i % 7) as f32 * 0.1).collect();
                let dy: Vec<f32> = (0..g.out_len()).map(|i| (i % 3) as f32 * 0.1 - 0.1).collect();
                let mut dw = vec![0.0; g.w_len()];
                let (r, kkc) = (g.out_rows(), g.kkc());
                let one = min_ms(&mut || {
                    gemm_f32(co, kkc, r, &mut dw, (kkc, 1), false, &dy, (1, co), &col, (kkc, 1))
                });
                let split = min_ms(&mut || conv_dw(&g, &col, &dy, (&mut dw, false)));
                let w: Vec<f32> = (0..g.w_len()).map(|i| (i % 5) as f32 * 0.01).collect();
                let mut y = vec![0.0; g.out_len()];
                let f1 = min_ms(&mut || {
                    gemm_f32(r, co, kkc, &mut y, (co, 1), false, &col, (kkc, 1), &w, (1, kkc))
                });
                let nt = threads();
                let f2 = min_ms(&mut || {
                    gemm_split_k(r, co, kkc, (&mut y, false), &col, (kkc, 1), &w, (1, kkc), nt)
                });
                let f3 = min_ms(&mut || {
                    gemm_split_n(r, co, kkc, &mut y, &col, (kkc, 1), &w, (1, kkc), nt)
                });
                println!(
                    "{h}x{h}x{ci} -> {co} k{k}: r {r} dW one call {one:.2} ms, split {split:.2} ms; \
                     fwd one call {f1:.2} ms, split k {f2:.2} ms, split n {f3:.2} ms"
                );
                h = g.ho();
                ci = co;
            }
        }
    }

    /// Times of the non-GEMM work of a `paper` training step at batch 8 (im2col, col2im,
    /// BatchNorm forward and backward, Adam over all parameters):
    /// `cargo test --release -p mocap-net --lib train_part_timings -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing printout, not a check"]
    fn train_part_timings() {
        let batch = 8;
        let (mut h, mut ci) = (128usize, 3usize);
        let (mut t_im, mut t_col2im, mut t_bnf, mut t_bnb, mut t_gemm) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for co in [64usize, 128, 256, 512, 1024] {
            for (k, s) in [(5usize, 2usize), (3, 1)] {
                let g = ConvGeom { batch, h, w: h, ci, co, k, s };
                let x: Vec<f32> = (0..g.in_len()).map(|i| (i % 7) as f32 * 0.1).collect();
                let w: Vec<f32> = (0..g.w_len()).map(|i| (i % 5) as f32 * 0.01).collect();
                let dy: Vec<f32> = (0..g.out_len()).map(|i| (i % 3) as f32 * 0.1 - 0.1).collect();
                let mut col = vec![0.0; g.out_rows() * g.kkc()];
                let mut dcol = vec![0.0; g.out_rows() * g.kkc()];
                let mut y = vec![0.0; g.out_len()];
                let mut dx = vec![0.0; g.in_len()];
                let mut dw = vec![0.0; g.w_len()];
                let (r, kkc) = (g.out_rows(), g.kkc());
                t_im += min_ms(&mut || im2col(&g, &x, &mut col));
                t_col2im += min_ms(&mut || col2im_add(&g, &dcol, &mut dx));
                let fw = min_ms(&mut || {
                    gemm_f32(r, co, kkc, &mut y, (co, 1), false, &col, (kkc, 1), &w, (1, kkc))
                });
                let bw = min_ms(&mut || {
                    gemm_f32(co, kkc, r, &mut dw, (kkc, 1), false, &dy, (1, co), &col, (kkc, 1))
                });
                let bx = min_ms(&mut || {
                    gemm_f32(r, kkc, co, &mut dcol, (kkc, 1), false, &dy, (co, 1), &w, (kkc, 1))
                });
                println!("{h}x{h}x{ci} -> {co} k{k}: gemm fwd {fw:.2} dW {bw:.2} dcol {bx:.2} ms");
                t_gemm += fw + bw + bx;
                let (mean, inv) = (vec![0.1; co], vec![1.1; co]);
                let (gam, bet) = (vec![1.0; co], vec![0.0; co]);
                let (mut dg, mut db) = (vec![0.0; co], vec![0.0; co]);
                // Signs as random as a trained layer's (a predictable sign pattern would hide
                // the cost of a branch per value).
                let mut state = 0x9e37_79b9_7f4a_7c15u64;
                for v in y.iter_mut() {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    *v = (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0 + 0.1;
                }
                t_bnf += min_ms(&mut || {
                    std::hint::black_box(batch_stats(r, co, &y, 1e-5));
                });
                let mut yy = vec![0.0; g.out_len()];
                t_bnf += min_ms(&mut || {
                    bn_lrelu_forward(r, co, &y, &mean, &inv, &gam, &bet, 0.05, &mut yy)
                });
                let mut gx = vec![0.0; g.out_len()];
                t_bnb += min_ms(&mut || {
                    bn_lrelu_backward(
                        r,
                        co,
                        &y,
                        (&mean, &inv),
                        (&gam, &bet),
                        0.05,
                        true,
                        &dy,
                        (&mut dg, &mut db),
                        &mut gx,
                    )
                });
                h = g.ho();
                ci = co;
            }
        }
        println!(
            "im2col {t_im:.1} ms, col2im {t_col2im:.1} ms, bn fwd (stats + apply) {t_bnf:.1} ms, \
             bn bwd {t_bnb:.1} ms, conv gemm total {t_gemm:.1} ms"
        );
        let n = 47_906_325;
        let mut p = vec![0.1f32; n];
        let g = vec![0.01f32; n];
        let (mut m, mut v) = (vec![0.0f32; n], vec![0.0f32; n]);
        let adam = min_ms(&mut || {
            adam_update(&mut p, &g, &mut m, &mut v, 1e-4, (0.9, 0.999), 1e-8, 0.0, 3)
        });
        let mut q = vec![0.0f32; n];
        let cp = min_ms(&mut || q.copy_from_slice(&p));
        let zero = min_ms(&mut || q.fill(0.0));
        println!("adam {adam:.1} ms, copy of all parameters {cp:.1} ms, zeroing {zero:.1} ms");
    }
}
