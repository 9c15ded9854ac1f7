//! Ops on dfdx's gradient tape: conv2d (im2col + GEMM) with an optional fused BatchNorm +
//! LeakyReLU, dense (+ LeakyReLU). Each op computes its forward with the kernels in
//! `kernels.rs`, moves the input tape to the output (`split_tape` / `put_tape`) and registers a
//! backward closure with `Tape::add_backward_op` that reads the output gradient and accumulates
//! the input gradient through `Gradients::get_or_alloc_mut` on `ghost()`s, and the parameter
//! gradients into the parameters' own persistent buffers ([`GradBuf`]).
//!
//! dfdx 0.13 has no public borrow of a tensor's data, so parameters are not dfdx tensors: each
//! keeps its values in a shared snapshot (`Param::value`, read by the kernels and the backward
//! closures, so the 190 MB of `paper` weights are never copied per step) and its gradient in a
//! persistent buffer that the optimiser consumes (no per-step allocation and zeroing of 190 MB
//! of gradients). The ops' outputs and their gradients live on dfdx's tape; what an op keeps
//! for its backward (patches, the raw convolution output) lives in pooled buffers ([`Buf`]).

use std::sync::{Arc, Mutex};

use dfdx::shapes::{HasShape, Shape};
use dfdx::tensor::{Cpu, CpuError, PutTape, SplitTape, Tape, Tensor, TensorFromVec};

use crate::kernels::{self, BnStats, ConvGeom};
use crate::simd::SimdLevel;

/// Activation tensor in NHWC layout: (batch, height, width, channels).
pub(crate) type Act4<T> = Tensor<(usize, usize, usize, usize), f32, Cpu, T>;
/// Activation tensor of features: (batch, features).
pub(crate) type Act2<T> = Tensor<(usize, usize), f32, Cpu, T>;

/// Reusable f32 buffers (im2col patches, copies of activations), so hot loops neither
/// page-fault on fresh allocations nor re-zero memory they are about to overwrite.
#[derive(Debug, Default)]
pub(crate) struct Pool {
    free: Mutex<Vec<Vec<f32>>>,
}

/// A buffer from a [`Pool`]: the first `len` values of an allocation that may be longer. The
/// whole allocation stays initialised between uses, so taking it again costs no fill; its
/// contents on taking are unspecified (whatever its last user left).
#[derive(Debug)]
pub(crate) struct Buf {
    data: Vec<f32>,
    len: usize,
}

impl std::ops::Deref for Buf {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.data[..self.len]
    }
}

impl std::ops::DerefMut for Buf {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.data[..self.len]
    }
}

impl Pool {
    /// A buffer of length `n` with unspecified contents.
    pub fn take(&self, n: usize) -> Buf {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        // Best fit: the smallest buffer that is long enough.
        let pick = free
            .iter()
            .enumerate()
            .filter(|(_, v)| v.len() >= n)
            .min_by_key(|(_, v)| v.len())
            .map(|(i, _)| i);
        let data = match pick {
            Some(i) => free.swap_remove(i),
            // Nothing long enough: a fresh buffer (growing a short one would copy it).
            None => {
                drop(free);
                vec![0.0; n]
            }
        };
        Buf { data, len: n }
    }
    /// Returns a buffer for reuse.
    pub fn give(&self, buf: Buf) {
        let v = buf.data;
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        // Enough for every buffer a training step holds at once (patches and conv outputs of
        // ten layers, copies of inputs), so steady-state steps allocate nothing.
        if free.len() < 64 {
            free.push(v);
        } else if let Some((i, _)) = free.iter().enumerate().min_by_key(|(_, b)| b.len()) {
            // Keep the longer buffers.
            if free[i].len() < v.len() {
                free[i] = v;
            }
        }
    }
}

/// The gradient of one parameter, kept across steps (no allocation or zeroing per step).
/// `valid == false` means "no gradient since the last reset": the first backward writer
/// overwrites the buffer instead of accumulating into it.
#[derive(Debug)]
pub(crate) struct GradBuf {
    /// Values (the parameter's length).
    pub data: Vec<f32>,
    /// Whether `data` holds a gradient of the current backward pass.
    pub valid: bool,
}

impl GradBuf {
    /// The buffer ready to accumulate into: zeroed first when it holds no current gradient.
    /// For small parameters; large ones pass `valid` to their GEMM as the accumulate flag.
    pub fn zeroed_if_stale(&mut self) -> &mut [f32] {
        if !self.valid {
            self.data.fill(0.0);
            self.valid = true;
        }
        &mut self.data
    }
}

/// One trainable parameter: its shape (compile-time where the preset fixes it), a shared
/// snapshot of its values that the kernels and backward closures read, its gradient buffer and
/// optimiser state (Adam's two moments, or SGD's velocity in the first-moment buffer). Parameter gradients bypass dfdx's `Gradients` (which would allocate and zero
/// 190 MB per `paper` step); activations' gradients go through the tape as usual.
#[derive(Debug)]
pub(crate) struct Param<S: Shape> {
    /// Shape.
    pub shape: S,
    /// Values, shared with backward closures.
    pub value: Arc<Vec<f32>>,
    /// Gradient, written by backward closures.
    pub grad: Arc<Mutex<GradBuf>>,
    /// Adam first moment, or SGD's velocity (one optimiser per run of steps: see
    /// `Regressor::state`).
    pub m: Vec<f32>,
    /// Adam second moment.
    pub v: Vec<f32>,
}

impl<S: Shape> Param<S> {
    /// A parameter of shape `shape` with values `data`.
    pub fn new(shape: S, data: Vec<f32>) -> Result<Self, CpuError> {
        let n = data.len();
        if shape.num_elements() != n {
            return Err(CpuError::WrongNumElements);
        }
        Ok(Self {
            shape,
            value: Arc::new(data),
            grad: Arc::new(Mutex::new(GradBuf { data: vec![0.0; n], valid: false })),
            m: vec![0.0; n],
            v: vec![0.0; n],
        })
    }
}

/// Locks a gradient buffer (a poisoned lock only means a panicking writer; the data is plain).
pub(crate) fn lock(g: &Mutex<GradBuf>) -> std::sync::MutexGuard<'_, GradBuf> {
    g.lock().unwrap_or_else(|e| e.into_inner())
}

/// Object-safe access to a parameter, for the optimiser and checkpoints.
pub(crate) trait ParamDyn: Send + Sync {
    /// Dimensions.
    fn dims(&self) -> Vec<usize>;
    /// Current values.
    fn values(&self) -> &[f32];
    /// Overwrites the values; `src` has the parameter's length.
    fn set(&mut self, src: &[f32]);
    /// Resets the Adam moments.
    fn reset_moments(&mut self);
    /// The Adam moments (first, second).
    fn moments(&self) -> (&[f32], &[f32]);
    /// Overwrites the Adam moments; both have the parameter's length.
    fn set_moments(&mut self, m: &[f32], v: &[f32]);
    /// Marks the gradient as stale (before a backward pass).
    fn clear_grad(&self);
    /// A copy of the current gradient (zeros when none was recorded); used by the gradient
    /// checks.
    #[cfg_attr(not(test), allow(dead_code))]
    fn grad(&self) -> Vec<f32>;
    /// One Adam step with the current gradient (zeros when none was recorded), which it
    /// consumes (marks stale).
    fn adam(&mut self, cfg: &crate::AdamConfig, t: u64);
    /// One SGD step with the current gradient (zeros when none was recorded), the velocity in
    /// the first-moment buffer; consumes the gradient like [`ParamDyn::adam`].
    fn sgd(&mut self, cfg: &crate::SgdConfig);
}

impl<S: Shape> ParamDyn for Param<S> {
    fn dims(&self) -> Vec<usize> {
        self.shape.concrete().into_iter().collect()
    }
    fn values(&self) -> &[f32] {
        &self.value
    }
    fn set(&mut self, src: &[f32]) {
        Arc::make_mut(&mut self.value).copy_from_slice(src);
    }
    fn reset_moments(&mut self) {
        self.m.fill(0.0);
        self.v.fill(0.0);
    }
    fn moments(&self) -> (&[f32], &[f32]) {
        (&self.m, &self.v)
    }
    fn set_moments(&mut self, m: &[f32], v: &[f32]) {
        self.m.copy_from_slice(m);
        self.v.copy_from_slice(v);
    }
    fn clear_grad(&self) {
        lock(&self.grad).valid = false;
    }
    fn grad(&self) -> Vec<f32> {
        let g = lock(&self.grad);
        if g.valid {
            g.data.clone()
        } else {
            vec![0.0; g.data.len()]
        }
    }
    fn adam(&mut self, cfg: &crate::AdamConfig, t: u64) {
        let mut g = lock(&self.grad);
        let g = &mut *g;
        let value = Arc::make_mut(&mut self.value);
        kernels::adam_update(
            SimdLevel::active(),
            value,
            g.zeroed_if_stale(),
            &mut self.m,
            &mut self.v,
            cfg.lr,
            (cfg.beta1, cfg.beta2),
            cfg.eps,
            cfg.weight_decay,
            t,
        );
        g.valid = false;
    }
    fn sgd(&mut self, cfg: &crate::SgdConfig) {
        let mut g = lock(&self.grad);
        let g = &mut *g;
        let value = Arc::make_mut(&mut self.value);
        kernels::sgd_update(SimdLevel::active(), value, g.zeroed_if_stale(), &mut self.m, cfg);
        g.valid = false;
    }
}

/// Copies a (contiguous) tensor's values into a pooled buffer.
fn read<S: Shape, T>(t: &Tensor<S, f32, Cpu, T>, pool: &Pool) -> Buf {
    let mut v = pool.take(t.shape().num_elements());
    t.copy_into(&mut v);
    v
}

/// Takes the gradient of `$out` out of `$grads` (leaving an empty vector), for reading while
/// other gradients are borrowed mutably; `restore!` puts it back.
macro_rules! take_grad {
    ($grads:expr, $out:expr) => {
        std::mem::take(&mut **$grads.get_or_alloc_mut(&$out)?)
    };
}
macro_rules! restore_grad {
    ($grads:expr, $out:expr, $v:expr) => {
        **$grads.get_or_alloc_mut(&$out)? = $v
    };
}

/// How a BatchNorm layer normalises.
#[derive(Clone, Copy, Debug)]
pub(crate) enum BnUse<'a> {
    /// Batch statistics (gradient flows through them); `eps`.
    Batch(f32),
    /// Given statistics (mean, 1/std), treated as constants.
    Fixed(&'a [f32], &'a [f32]),
}

/// The BatchNorm + LeakyReLU that follows a convolution in [`conv2d`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct BnLrelu<'a, S: Shape> {
    /// Per-channel scale.
    pub gamma: &'a Param<S>,
    /// Per-channel shift.
    pub beta: &'a Param<S>,
    /// Which statistics normalise.
    pub mode: BnUse<'a>,
    /// LeakyReLU slope.
    pub slope: f32,
}

/// conv2d on the tape: NHWC input `(b, h, w, ci)`, weight `(co, k, k, ci)`, stride `s`, zero
/// padding `k / 2`, no bias; with `bn`, followed by a fused BatchNorm + LeakyReLU inside the same
/// op, so the convolution's output never becomes a dfdx tensor (no copy of it, no zeroed gradient
/// buffer for it). Returns the output and, with `bn`, the statistics used (batch statistics in
/// `Batch` mode, for the running averages). With `input_grad == false` the backward skips the
/// input gradient (first layer).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d<T: Tape<f32, Cpu>, SW: Shape, SB: Shape>(
    x: Act4<T>,
    w: &Param<SW>,
    (co, k, s): (usize, usize, usize),
    bn: Option<BnLrelu<'_, SB>>,
    pool: &Arc<Pool>,
    input_grad: bool,
) -> Result<(Act4<T>, Option<BnStats>), CpuError> {
    let (b, h, wd, ci) = *x.shape();
    let g = ConvGeom { batch: b, h, w: wd, ci, co, k, s };
    let lvl = SimdLevel::active();
    if w.value.len() != g.w_len() {
        return Err(CpuError::WrongNumElements);
    }
    if let Some(n) = &bn {
        if n.gamma.value.len() != co || n.beta.value.len() != co {
            return Err(CpuError::WrongNumElements);
        }
    }
    let (rows, len) = (g.out_rows(), g.out_len());
    let (x, mut tape) = x.split_tape();
    let xv = read(&x, pool);
    let mut col = pool.take(rows * g.kkc());
    // The op's output; with `bn`, the convolution writes `z`, which the backward keeps.
    let mut y = vec![0.0f32; len];
    let mut z = pool.take(if bn.is_some() { len } else { 0 });
    let stats = kernels::on_pool(|| match &bn {
        None => {
            kernels::conv_forward(lvl, &g, &xv, &w.value, &mut col, &mut y);
            None
        }
        Some(n) => {
            kernels::conv_forward(lvl, &g, &xv, &w.value, &mut col, &mut z);
            let st = match n.mode {
                BnUse::Batch(eps) => kernels::batch_stats(lvl, rows, co, &z, eps),
                BnUse::Fixed(mean, inv_std) => BnStats {
                    mean: mean.to_vec(),
                    inv_std: inv_std.to_vec(),
                    batch_var: Vec::new(),
                },
            };
            let (gv, bv) = (&n.gamma.value, &n.beta.value);
            let (m, is) = (&st.mean, &st.inv_std);
            kernels::bn_lrelu_forward(lvl, rows, co, &z, m, is, gv, bv, n.slope, &mut y);
            Some(st)
        }
    });
    pool.give(xv);
    let out = x.device().try_tensor_from_vec(y, (b, g.ho(), g.wo(), co))?;
    if !T::OWNS_TAPE {
        pool.give(col);
        pool.give(z);
        return Ok((out.put_tape(tape), stats));
    }
    // What the backward of the BatchNorm needs: its parameters' values and gradients, the
    // statistics, the slope and whether the statistics depend on the input.
    let bn_back = bn.zip(stats.clone()).map(|(n, st)| {
        let batch = matches!(n.mode, BnUse::Batch(_));
        let params = (n.gamma.value.clone(), n.beta.value.clone());
        (params, (n.gamma.grad.clone(), n.beta.grad.clone()), st, n.slope, batch)
    });
    // The backward reuses the forward's patches (`col`) instead of recomputing them.
    let (x_g, out_g) = (x.ghost(), out.ghost());
    let (wv, w_grad) = (w.value.clone(), w.grad.clone());
    let pool = pool.clone();
    tape.add_backward_op(move |grads| {
        let gy = take_grad!(grads, out_g);
        let mut dz = pool.take(if bn_back.is_some() { len } else { 0 });
        let mut dcol = pool.take(if input_grad { rows * g.kkc() } else { 0 });
        let gx = if input_grad { Some(grads.get_or_alloc_mut(&x_g)?) } else { None };
        let mut gw = lock(&w_grad);
        let gw = &mut *gw;
        // The BatchNorm parameters' gradient buffers (locked here: guards stay on this thread).
        let mut bn_grads = bn_back.as_ref().map(|(_, (g, b), ..)| (lock(g), lock(b)));
        let dbn = bn_grads.as_mut().map(|(g, b)| (g.zeroed_if_stale(), b.zeroed_if_stale()));
        kernels::on_pool(|| {
            // d loss / d z: through the BatchNorm + LeakyReLU when there is one.
            let dzv: &[f32] = match (&bn_back, dbn) {
                (Some(((gv, bv), _, st, slope, batch)), Some(dparams)) => {
                    kernels::bn_lrelu_backward(
                        lvl,
                        rows,
                        co,
                        &z,
                        (&st.mean, &st.inv_std),
                        (gv, bv),
                        *slope,
                        *batch,
                        &gy,
                        dparams,
                        &mut dz,
                    );
                    &dz
                }
                _ => &gy,
            };
            let dw = (&mut gw.data[..], gw.valid);
            kernels::conv_backward(lvl, &g, &col, &wv, dzv, dw, gx.map(|v| &mut v[..]), &mut dcol);
        });
        drop(bn_grads);
        gw.valid = true;
        restore_grad!(grads, out_g, gy);
        for buf in [dz, dcol, col, z] {
            pool.give(buf);
        }
        Ok(())
    });
    Ok((out.put_tape(tape), stats))
}

/// Dense layer on the tape: `(b, i) -> (b, o)`, weight `(o, i)`, bias `(o)`, LeakyReLU when
/// `slope` is given. The input gradient is skipped when `input_grad == false`.
pub(crate) fn dense<T: Tape<f32, Cpu>, SW: Shape, SB: Shape>(
    x: Act2<T>,
    w: &Param<SW>,
    bias: &Param<SB>,
    slope: Option<f32>,
    pool: &Arc<Pool>,
    input_grad: bool,
) -> Result<Act2<T>, CpuError> {
    let (b, i) = *x.shape();
    let o = bias.value.len();
    let lvl = SimdLevel::active();
    if w.value.len() != o * i {
        return Err(CpuError::WrongNumElements);
    }
    let (x, mut tape) = x.split_tape();
    let xv = read(&x, pool);
    let mut y = vec![0.0f32; b * o];
    let (wv, bv) = (&w.value, &bias.value);
    kernels::on_pool(|| kernels::dense_forward(lvl, b, i, o, &xv, wv, bv, slope, &mut y));
    let keep_y = if T::OWNS_TAPE && slope.is_some() { y.clone() } else { Vec::new() };
    let out = x.device().try_tensor_from_vec(y, (b, o))?;
    if T::OWNS_TAPE {
        let (x_g, out_g) = (x.ghost(), out.ghost());
        let wv = w.value.clone();
        let (w_grad, b_grad) = (w.grad.clone(), bias.grad.clone());
        let pool = pool.clone();
        tape.add_backward_op(move |grads| {
            let gy = take_grad!(grads, out_g);
            let (mut gw, mut gb) = (lock(&w_grad), lock(&b_grad));
            let gw = &mut *gw;
            let gx = if input_grad { Some(grads.get_or_alloc_mut(&x_g)?) } else { None };
            let (dw, db) = ((&mut gw.data[..], gw.valid), gb.zeroed_if_stale());
            let gx = gx.map(|v| &mut v[..]);
            kernels::on_pool(|| {
                kernels::dense_backward(lvl, b, i, o, &xv, &wv, &keep_y, slope, &gy, dw, db, gx)
            });
            gw.valid = true;
            restore_grad!(grads, out_g, gy);
            pool.give(xv);
            Ok(())
        });
    } else {
        pool.give(xv);
    }
    Ok(out.put_tape(tape))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::reference;
    use dfdx::tensor::OwnedTape;
    use dfdx::tensor_ops::{Backward, SumTo};
    use rand::{Rng, SeedableRng};

    fn rand_vec(rng: &mut rand::rngs::StdRng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
    }
    fn f64v(v: &[f32]) -> Vec<f64> {
        v.iter().map(|x| *x as f64).collect()
    }
    fn dotf(a: &[f64], b: &[f32]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * *y as f64).sum()
    }

    /// Central differences of `f` at `x` for the listed indices.
    fn fd(f: &dyn Fn(&[f64]) -> f64, x: &[f64], idx: &[usize], h: f64) -> Vec<f64> {
        idx.iter()
            .map(|&i| {
                let mut a = x.to_vec();
                let mut b = x.to_vec();
                a[i] += h;
                b[i] -= h;
                (f(&a) - f(&b)) / (2.0 * h)
            })
            .collect()
    }

    fn assert_close(what: &str, analytic: &[f32], numeric: &[f64], rel: f64) {
        let scale = numeric.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (a, n)) in analytic.iter().zip(numeric).enumerate() {
            let err = (*a as f64 - n).abs();
            assert!(err <= rel * scale, "{what}[{i}]: analytic {a} numeric {n} (scale {scale})");
        }
    }

    fn sample_idx(rng: &mut rand::rngs::StdRng, n: usize, k: usize) -> Vec<usize> {
        (0..k).map(|_| rng.gen_range(0..n)).collect()
    }

    /// No BatchNorm after the convolution.
    const PLAIN: Option<BnLrelu<'static, (usize,)>> = None;

    fn conv_case(g: ConvGeom, seed: u64) {
        let dev = Cpu::default();
        let pool = Arc::new(Pool::default());
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let xv = rand_vec(&mut rng, g.in_len());
        let wv = rand_vec(&mut rng, g.w_len());
        let gy = rand_vec(&mut rng, g.out_len());
        let w = Param::new((g.co, g.k, g.k, g.ci), wv.clone()).unwrap();
        let x_id = dev.tensor_from_vec(xv.clone(), (g.batch, g.h, g.w, g.ci));
        let x: Act4<OwnedTape<f32, Cpu>> = x_id.clone().put_tape(OwnedTape::default());
        let (y, stats) = conv2d(x, &w, (g.co, g.k, g.s), PLAIN, &pool, true).unwrap();
        assert!(stats.is_none());
        assert_eq!(*y.shape(), (g.batch, g.ho(), g.wo(), g.co));
        // Values against the naive f64 reference.
        let yref = reference::conv(&g, &f64v(&xv), &f64v(&wv));
        let yv = y.as_vec();
        assert_close("conv value", &yv, &yref, 1e-5);
        // Gradients of sum(y * gy) against central differences of the f64 reference.
        let gyt = dev.tensor_from_vec(gy.clone(), *y.shape());
        let mut grads = (y * gyt).sum::<dfdx::shapes::Rank0, _>().backward();
        let gx = grads.get_or_alloc_mut(&x_id).unwrap().to_vec();
        let gw = w.grad();
        let (x64, w64) = (f64v(&xv), f64v(&wv));
        let lx = |xp: &[f64]| dotf(&reference::conv(&g, xp, &w64), &gy);
        let lw = |wp: &[f64]| dotf(&reference::conv(&g, &x64, wp), &gy);
        let ix = sample_idx(&mut rng, g.in_len(), 60);
        let iw = sample_idx(&mut rng, g.w_len(), 60);
        let nx = fd(&lx, &x64, &ix, 1e-3);
        let nw = fd(&lw, &w64, &iw, 1e-3);
        let ax: Vec<f32> = ix.iter().map(|&i| gx[i]).collect();
        let aw: Vec<f32> = iw.iter().map(|&i| gw[i]).collect();
        assert_close("conv dx", &ax, &nx, 1e-4);
        assert_close("conv dw", &aw, &nw, 1e-4);
        // A no-tape forward gives the same values.
        let xn = dev.tensor_from_vec(xv, (g.batch, g.h, g.w, g.ci));
        let (yn, _) = conv2d(xn, &w, (g.co, g.k, g.s), PLAIN, &pool, true).unwrap();
        assert_eq!(yn.as_vec(), yv);
    }

    #[test]
    fn conv2d_matches_reference_and_finite_differences() {
        let base = ConvGeom { batch: 2, h: 9, w: 7, ci: 3, co: 4, k: 5, s: 2 };
        conv_case(base, 1);
        conv_case(ConvGeom { k: 3, s: 1, ci: 5, co: 6, ..base }, 2);
        conv_case(ConvGeom { batch: 1, h: 8, w: 8, k: 5, s: 2, ci: 1, co: 3 }, 3);
        conv_case(ConvGeom { batch: 3, h: 2, w: 2, k: 3, s: 1, ci: 4, co: 2 }, 4);
        // Large enough that GEMM runs threaded.
        conv_case(ConvGeom { batch: 2, h: 16, w: 16, ci: 16, co: 32, k: 3, s: 1 }, 5);
        // Enough output pixels that the weight gradient is split over the threads.
        conv_case(ConvGeom { batch: 2, h: 64, w: 64, ci: 2, co: 3, k: 3, s: 1 }, 6);
        // Few output pixels per channel: the forward splits the channels over the threads.
        conv_case(ConvGeom { batch: 1, h: 10, w: 10, ci: 3, co: 64, k: 3, s: 1 }, 7);
    }

    /// conv2d with the fused BatchNorm + LeakyReLU (batch or frozen statistics) against the
    /// f64 reference composition and its central differences, for every input, weight and
    /// BatchNorm parameter.
    fn conv_bn_case(g: ConvGeom, batch: bool, seed: u64) {
        let dev = Cpu::default();
        let pool = Arc::new(Pool::default());
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (rows, c) = (g.out_rows(), g.co);
        let xv: Vec<f32> = rand_vec(&mut rng, g.in_len()).iter().map(|v| 2.0 * v + 0.3).collect();
        let wv = rand_vec(&mut rng, g.w_len());
        let gv: Vec<f32> = rand_vec(&mut rng, c).iter().map(|v| 1.0 + 0.5 * v).collect();
        let bv = rand_vec(&mut rng, c);
        let rm = rand_vec(&mut rng, c);
        let rv: Vec<f32> = rand_vec(&mut rng, c).iter().map(|v| 1.0 + 0.5 * v).collect();
        let gy = rand_vec(&mut rng, rows * c);
        let eps = 1e-5f32;
        let slope = 0.05f32;
        let w = Param::new((g.co, g.k, g.k, g.ci), wv.clone()).unwrap();
        let gamma = Param::new((c,), gv.clone()).unwrap();
        let beta = Param::new((c,), bv.clone()).unwrap();
        let inv: Vec<f32> = rv.iter().map(|v| 1.0 / (v + eps).sqrt()).collect();
        let mode = if batch { BnUse::Batch(eps) } else { BnUse::Fixed(&rm, &inv) };
        let bn = BnLrelu { gamma: &gamma, beta: &beta, mode, slope };
        let x_id = dev.tensor_from_vec(xv.clone(), (g.batch, g.h, g.w, g.ci));
        let x: Act4<OwnedTape<f32, Cpu>> = x_id.clone().put_tape(OwnedTape::default());
        let (y, stats) = conv2d(x, &w, (g.co, g.k, g.s), Some(bn), &pool, true).unwrap();
        assert_eq!(stats.unwrap().batch_var.is_empty(), !batch);
        let (rm64, rv64) = (f64v(&rm), f64v(&rv));
        let frozen = if batch { None } else { Some((&rm64[..], &rv64[..])) };
        let reff = |x: &[f64], w: &[f64], ga: &[f64], be: &[f64]| {
            let z = reference::conv(&g, x, w);
            reference::bn_lrelu(rows, c, &z, ga, be, frozen, eps as f64, slope as f64)
        };
        let (x64, w64, g64, b64) = (f64v(&xv), f64v(&wv), f64v(&gv), f64v(&bv));
        let yv = y.as_vec();
        assert_close("conv+bn value", &yv, &reff(&x64, &w64, &g64, &b64), 1e-5);
        let gyt = dev.tensor_from_vec(gy.clone(), *y.shape());
        let mut grads = (y * gyt).sum::<dfdx::shapes::Rank0, _>().backward();
        let gx = grads.get_or_alloc_mut(&x_id).unwrap().to_vec();
        let (gw, gg, gb) = (w.grad(), gamma.grad(), beta.grad());
        let all = |n: usize| (0..n).collect::<Vec<usize>>();
        let h = 1e-6;
        let nx = fd(&|p| dotf(&reff(p, &w64, &g64, &b64), &gy), &x64, &all(g.in_len()), h);
        let nw = fd(&|p| dotf(&reff(&x64, p, &g64, &b64), &gy), &w64, &all(g.w_len()), h);
        let ng = fd(&|p| dotf(&reff(&x64, &w64, p, &b64), &gy), &g64, &all(c), h);
        let nb = fd(&|p| dotf(&reff(&x64, &w64, &g64, p), &gy), &b64, &all(c), h);
        assert_close("conv+bn dx", &gx, &nx, 1e-4);
        assert_close("conv+bn dw", &gw, &nw, 1e-4);
        assert_close("conv+bn dgamma", &gg, &ng, 1e-4);
        assert_close("conv+bn dbeta", &gb, &nb, 1e-4);
    }

    #[test]
    fn conv_bn_lrelu_matches_reference_and_finite_differences() {
        let g = ConvGeom { batch: 2, h: 3, w: 2, ci: 2, co: 5, k: 3, s: 1 };
        conv_bn_case(g, true, 11);
        conv_bn_case(ConvGeom { co: 3, ..g }, false, 12);
        conv_bn_case(ConvGeom { batch: 1, h: 5, w: 4, co: 40, k: 5, s: 2, ..g }, true, 13);
        // More rows than reduction chunks (several rows per chunk).
        conv_bn_case(ConvGeom { batch: 30, co: 3, ..g }, true, 14);
        conv_bn_case(ConvGeom { batch: 30, co: 2, ..g }, false, 15);
    }

    #[test]
    fn dense_matches_reference_and_finite_differences() {
        for (b, i, o, slope, seed) in [
            (1usize, 37usize, 20usize, Some(0.05f32), 21u64),
            (5, 70, 90, None, 22),
            (8, 40, 33, Some(0.1), 23),
            // Above the streaming kernel's row limit: the packing GEMM path.
            (crate::kernels::STREAMING_MAX_ROWS + 6, 20, 9, Some(0.05), 24),
        ] {
            let dev = Cpu::default();
            let pool = Arc::new(Pool::default());
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let xv = rand_vec(&mut rng, b * i);
            let wv = rand_vec(&mut rng, o * i);
            let bv = rand_vec(&mut rng, o);
            let gy = rand_vec(&mut rng, b * o);
            let w = Param::new((o, i), wv.clone()).unwrap();
            let bias = Param::new((o,), bv.clone()).unwrap();
            let x_id = dev.tensor_from_vec(xv.clone(), (b, i));
            let x: Act2<OwnedTape<f32, Cpu>> = x_id.clone().put_tape(OwnedTape::default());
            let y = dense(x, &w, &bias, slope, &pool, true).unwrap();
            let s64 = slope.map(|s| s as f64);
            let (x64, w64, b64) = (f64v(&xv), f64v(&wv), f64v(&bv));
            let yv = y.as_vec();
            assert_close(
                "dense value",
                &yv,
                &reference::dense(b, i, o, &x64, &w64, &b64, s64),
                1e-5,
            );
            let gyt = dev.tensor_from_vec(gy.clone(), (b, o));
            let mut grads = (y * gyt).sum::<dfdx::shapes::Rank0, _>().backward();
            let gx = grads.get_or_alloc_mut(&x_id).unwrap().to_vec();
            let gw = w.grad();
            let gb = bias.grad();
            let ix: Vec<usize> = (0..b * i).collect();
            let iw = sample_idx(&mut rng, o * i, 80);
            let ib: Vec<usize> = (0..o).collect();
            let nx =
                fd(&|p| dotf(&reference::dense(b, i, o, p, &w64, &b64, s64), &gy), &x64, &ix, 1e-6);
            let nw =
                fd(&|p| dotf(&reference::dense(b, i, o, &x64, p, &b64, s64), &gy), &w64, &iw, 1e-6);
            let nb =
                fd(&|p| dotf(&reference::dense(b, i, o, &x64, &w64, p, s64), &gy), &b64, &ib, 1e-6);
            assert_close("dense dx", &gx, &nx, 1e-4);
            let aw: Vec<f32> = iw.iter().map(|&k| gw[k]).collect();
            assert_close("dense dw", &aw, &nw, 1e-4);
            assert_close("dense db", &gb, &nb, 1e-4);
        }
    }

    #[test]
    fn param_set_updates_the_snapshot_only_for_new_readers() {
        let mut p = Param::new((3,), vec![1.0, 2.0, 3.0]).unwrap();
        let shared = p.value.clone(); // a backward closure still holding the old snapshot
        p.set(&[4.0, 5.0, 6.0]);
        assert_eq!(p.values(), &[4.0, 5.0, 6.0]);
        assert_eq!(*shared, vec![1.0, 2.0, 3.0]);
        assert!(Param::new((4,), vec![1.0; 3]).is_err(), "length must match the shape");
    }
}
