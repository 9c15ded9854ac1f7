//! Raw-slice compute kernels (f32, NHWC activations), threaded with rayon, at the SIMD level of
//! [`SimdLevel::active`](crate::SimdLevel::active).
//!
//! Layouts: an activation of `rows = batch * height * width` pixels and `c` channels is stored
//! row-major as `rows x c` (NHWC). A convolution weight is `co x (k * k * ci)` with the column
//! index `(kh * k + kw) * ci + c` (shape `(co, kh, kw, ci)`). A dense weight is `out x in`.
//! The dfdx tape ops in `ops.rs` and the inference path both call these functions.
//!
//! - `gemm`: the packing GEMM (`gemm-f32`'s kernels, per level) and its split variants;
//! - `conv`: convolution geometry, im2col / col2im, forward and backward products;
//! - `bn`: batch statistics and the fused BatchNorm + LeakyReLU passes;
//! - `dense`: the fully connected layer; `adam` and `sgd`: the optimiser updates.

mod adam;
pub(crate) mod bn;
pub(crate) mod conv;
pub(crate) mod dense;
pub(crate) mod gemm;
#[cfg(test)]
pub(crate) mod reference;
mod sgd;
#[cfg(test)]
mod tests;

pub(crate) use adam::adam_update;
pub(crate) use bn::{batch_stats, bn_lrelu_backward, bn_lrelu_forward, bn_lrelu_inplace, BnStats};
#[cfg(test)]
pub(crate) use conv::STREAMING_MAX_ROWS;
pub(crate) use conv::{conv_backward, conv_forward, ConvGeom};
#[cfg(test)]
pub(crate) use dense::DENSE_STREAMING_MAX_BATCH;
pub(crate) use dense::{dense_backward, dense_forward};
pub(crate) use sgd::sgd_update;

/// Number of threads GEMM and the chunked loops use.
pub(crate) fn threads() -> usize {
    rayon::current_num_threads().max(1)
}

/// The level the kernels run at.
#[cfg(test)]
pub(crate) fn level() -> crate::simd::SimdLevel {
    crate::simd::SimdLevel::active()
}

crate::simd::multiversion! {
    /// `dst[i] += src[i]` over the common length.
    fn add_assign(dst: &mut [f32], src: &[f32]) {
        for (d, v) in dst.iter_mut().zip(src) {
            *d += *v;
        }
    }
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
