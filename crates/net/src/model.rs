//! The paper's CNN as const-generic layers over dfdx tensors, and the public [`Regressor`].

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use dfdx::shapes::{Const, HasShape, Rank0, Rank1, Shape};
use dfdx::tensor::{Cpu, OwnedTape, PutTape, Tape, TensorFromVec};
use dfdx::tensor_ops::{Backward, ReshapeTo, SumTo};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::config::{AdamConfig, BnMode, NetConfig, Preset};
use crate::head::{self, Prediction, PredictionGrad, SupervisionWeights};
use crate::kernels::{self, on_pool, BnStats, ConvGeom};
use crate::ops::{self, Act2, Act4, BnLrelu, BnUse, Buf, Param, ParamDyn, Pool};
use crate::NetError;

/// Shared settings the layers need during a forward.
pub(crate) struct Ctx {
    pub pool: Arc<Pool>,
    pub slope: f32,
    pub eps: f32,
}

/// How a forward normalises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Norm {
    /// Batch statistics.
    Batch,
    /// Running statistics.
    Running,
}

fn uniform(rng: &mut StdRng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-bound..bound)).collect()
}

fn dfdx_err(what: &str, e: dfdx::tensor::CpuError) -> NetError {
    NetError::Tensor { what: what.to_string(), message: e.to_string() }
}

/// conv (no bias) + BatchNorm + LeakyReLU, `CO` output channels, `K x K` kernel, stride `S`.
pub(crate) struct ConvBn<const CO: usize, const K: usize, const S: usize> {
    w: Param<(Const<CO>, Const<K>, Const<K>, usize)>,
    gamma: Param<Rank1<CO>>,
    beta: Param<Rank1<CO>>,
    running_mean: Vec<f32>,
    running_var: Vec<f32>,
}

impl<const CO: usize, const K: usize, const S: usize> ConvBn<CO, K, S> {
    fn new(ci: usize, rng: &mut StdRng) -> Result<Self, dfdx::tensor::CpuError> {
        let fan_in = ci * K * K;
        let w = uniform(rng, CO * fan_in, 1.0 / (fan_in as f32).sqrt());
        Ok(Self {
            w: Param::new((Const, Const, Const, ci), w)?,
            gamma: Param::new((Const,), vec![1.0; CO])?,
            beta: Param::new((Const,), vec![0.0; CO])?,
            running_mean: vec![0.0; CO],
            running_var: vec![1.0; CO],
        })
    }

    /// 1 / sqrt(running_var + eps) per channel.
    fn running_inv_std(&self, eps: f32) -> Vec<f32> {
        self.running_var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect()
    }

    fn fwd<T: Tape<f32, Cpu>>(
        &self,
        name: &str,
        x: Act4<T>,
        norm: Norm,
        first: bool,
        ctx: &Ctx,
    ) -> Result<(Act4<T>, Option<BnStats>), NetError> {
        let (b, h, w, ci) = *x.shape();
        let g = ConvGeom { batch: b, h, w, ci, co: CO, k: K, s: S };
        let (ho, wo) = (g.ho(), g.wo());
        let inv;
        let mode = match norm {
            Norm::Batch => {
                if b * ho * wo < 2 {
                    return Err(NetError::BatchNormSingleValue {
                        layer: name.to_string(),
                        batch: b,
                        height: ho,
                        width: wo,
                    });
                }
                BnUse::Batch(ctx.eps)
            }
            Norm::Running => {
                inv = self.running_inv_std(ctx.eps);
                BnUse::Fixed(&self.running_mean, &inv)
            }
        };
        let bn = BnLrelu { gamma: &self.gamma, beta: &self.beta, mode, slope: ctx.slope };
        let (out, stats) = ops::conv2d(x, &self.w, (CO, K, S), Some(bn), &ctx.pool, !first)
            .map_err(|e| dfdx_err(name, e))?;
        Ok((out, stats.filter(|_| norm == Norm::Batch)))
    }
}

/// NHWC dimensions (batch, height, width, channels).
type Dims4 = (usize, usize, usize, usize);

/// A taped activation and the batch statistics its BatchNorm used (if any).
type TapedOut = (Act4<OwnedTape<f32, Cpu>>, Option<BnStats>);

/// Object-safe view of a [`ConvBn`] (the ten layers have ten different types).
pub(crate) trait ConvLayer: Send + Sync {
    fn fwd_tape(
        &self,
        name: &str,
        x: Act4<OwnedTape<f32, Cpu>>,
        norm: Norm,
        first: bool,
        ctx: &Ctx,
    ) -> Result<TapedOut, NetError>;
    /// Inference on plain NHWC buffers (running statistics, no tape, no dfdx tensors): the same
    /// kernels and values as a frozen-statistics taped forward. Returns the output and its
    /// dimensions.
    fn fwd_plain(
        &self,
        name: &str,
        x: &[f32],
        dims: Dims4,
        ctx: &Ctx,
    ) -> Result<(Buf, Dims4), NetError>;
    fn update_running(&mut self, stats: &BnStats, rows: usize, momentum: f32);
    fn visit<'a>(&'a self, prefix: &str, out: &mut Vec<(String, &'a dyn ParamDyn)>);
    fn visit_mut<'a>(&'a mut self, prefix: &str, out: &mut Vec<(String, &'a mut dyn ParamDyn)>);
    fn buffers_mut<'a>(&'a mut self, prefix: &str, out: &mut Vec<(String, &'a mut Vec<f32>)>);
    fn buffers<'a>(&'a self, prefix: &str, out: &mut Vec<(String, &'a [f32])>);
}

impl<const CO: usize, const K: usize, const S: usize> ConvLayer for ConvBn<CO, K, S> {
    fn fwd_tape(
        &self,
        name: &str,
        x: Act4<OwnedTape<f32, Cpu>>,
        norm: Norm,
        first: bool,
        ctx: &Ctx,
    ) -> Result<TapedOut, NetError> {
        self.fwd(name, x, norm, first, ctx)
    }
    fn fwd_plain(
        &self,
        name: &str,
        x: &[f32],
        (b, h, w, ci): Dims4,
        ctx: &Ctx,
    ) -> Result<(Buf, Dims4), NetError> {
        let g = ConvGeom { batch: b, h, w, ci, co: CO, k: K, s: S };
        if self.w.value.len() != g.w_len() || x.len() != g.in_len() {
            return Err(dfdx_err(name, dfdx::tensor::CpuError::WrongNumElements));
        }
        let mut col = ctx.pool.take(g.out_rows() * g.kkc());
        let mut y = ctx.pool.take(g.out_len());
        kernels::conv_forward(&g, x, &self.w.value, &mut col, &mut y);
        ctx.pool.give(col);
        let inv = self.running_inv_std(ctx.eps);
        kernels::bn_lrelu_inplace(
            g.out_rows(),
            CO,
            &mut y,
            &self.running_mean,
            &inv,
            &self.gamma.value,
            &self.beta.value,
            ctx.slope,
        );
        Ok((y, (b, g.ho(), g.wo(), CO)))
    }
    fn update_running(&mut self, stats: &BnStats, rows: usize, momentum: f32) {
        let unbias = rows as f32 / (rows as f32 - 1.0);
        for j in 0..CO {
            self.running_mean[j] =
                (1.0 - momentum) * self.running_mean[j] + momentum * stats.mean[j];
            self.running_var[j] =
                (1.0 - momentum) * self.running_var[j] + momentum * stats.batch_var[j] * unbias;
        }
    }
    fn visit<'a>(&'a self, prefix: &str, out: &mut Vec<(String, &'a dyn ParamDyn)>) {
        out.push((format!("{prefix}.weight"), &self.w));
        out.push((format!("{prefix}.bn.gamma"), &self.gamma));
        out.push((format!("{prefix}.bn.beta"), &self.beta));
    }
    fn visit_mut<'a>(&'a mut self, prefix: &str, out: &mut Vec<(String, &'a mut dyn ParamDyn)>) {
        out.push((format!("{prefix}.weight"), &mut self.w));
        out.push((format!("{prefix}.bn.gamma"), &mut self.gamma));
        out.push((format!("{prefix}.bn.beta"), &mut self.beta));
    }
    fn buffers_mut<'a>(&'a mut self, prefix: &str, out: &mut Vec<(String, &'a mut Vec<f32>)>) {
        out.push((format!("{prefix}.bn.running_mean"), &mut self.running_mean));
        out.push((format!("{prefix}.bn.running_var"), &mut self.running_var));
    }
    fn buffers<'a>(&'a self, prefix: &str, out: &mut Vec<(String, &'a [f32])>) {
        out.push((format!("{prefix}.bn.running_mean"), &self.running_mean));
        out.push((format!("{prefix}.bn.running_var"), &self.running_var));
    }
}

/// A fully connected layer: weight of shape `SW` (`(out, in)`), bias of shape `SB`; the hidden
/// layers fix `out` at compile time ([`Hidden`]), the output layer at run time ([`OutDense`]).
pub(crate) struct Dense<SW: Shape, SB: Shape> {
    w: Param<SW>,
    b: Param<SB>,
}

impl<SW: Shape, SB: Shape> Dense<SW, SB> {
    fn new(
        sw: SW,
        sb: SB,
        i: usize,
        o: usize,
        rng: &mut StdRng,
    ) -> Result<Self, dfdx::tensor::CpuError> {
        let bound = 1.0 / (i as f32).sqrt();
        Ok(Self {
            w: Param::new(sw, uniform(rng, o * i, bound))?,
            b: Param::new(sb, uniform(rng, o, bound))?,
        })
    }
    fn fwd<T: Tape<f32, Cpu>>(
        &self,
        name: &str,
        x: Act2<T>,
        slope: Option<f32>,
        ctx: &Ctx,
    ) -> Result<Act2<T>, NetError> {
        ops::dense(x, &self.w, &self.b, slope, &ctx.pool, true).map_err(|e| dfdx_err(name, e))
    }
    /// Inference on a plain `b x in` buffer (the same kernel as the taped forward).
    fn fwd_plain(
        &self,
        name: &str,
        x: &[f32],
        b: usize,
        slope: Option<f32>,
        ctx: &Ctx,
    ) -> Result<Buf, NetError> {
        let o = self.b.value.len();
        let i = x.len() / b.max(1);
        if b == 0 || x.len() != b * i || self.w.value.len() != o * i {
            return Err(dfdx_err(name, dfdx::tensor::CpuError::WrongNumElements));
        }
        let mut y = ctx.pool.take(b * o);
        kernels::dense_forward(b, i, o, x, &self.w.value, &self.b.value, slope, &mut y);
        Ok(y)
    }
    fn visit<'a>(&'a self, prefix: &str, out: &mut Vec<(String, &'a dyn ParamDyn)>) {
        out.push((format!("{prefix}.weight"), &self.w));
        out.push((format!("{prefix}.bias"), &self.b));
    }
    fn visit_mut<'a>(&'a mut self, prefix: &str, out: &mut Vec<(String, &'a mut dyn ParamDyn)>) {
        out.push((format!("{prefix}.weight"), &mut self.w));
        out.push((format!("{prefix}.bias"), &mut self.b));
    }
}

/// Hidden layer: compile-time width `F`.
type Hidden<const F: usize> = Dense<(Const<F>, usize), Rank1<F>>;
/// Output layer: as many outputs as the head's raw layout needs (runtime).
type OutDense = Dense<(usize, usize), (usize,)>;

/// The network: five blocks (conv 5x5 s2 + BN + LReLU, conv 3x3 s1 + BN + LReLU) of widths
/// `C1..C5`, then FC `F` + LReLU, FC `F` + LReLU, FC (raw outputs).
#[allow(clippy::type_complexity)]
pub(crate) struct Cnn<
    const C1: usize,
    const C2: usize,
    const C3: usize,
    const C4: usize,
    const C5: usize,
    const F: usize,
> {
    blocks: (
        (ConvBn<C1, 5, 2>, ConvBn<C1, 3, 1>),
        (ConvBn<C2, 5, 2>, ConvBn<C2, 3, 1>),
        (ConvBn<C3, 5, 2>, ConvBn<C3, 3, 1>),
        (ConvBn<C4, 5, 2>, ConvBn<C4, 3, 1>),
        (ConvBn<C5, 5, 2>, ConvBn<C5, 3, 1>),
    ),
    fc1: Hidden<F>,
    fc2: Hidden<F>,
    out: OutDense,
}

/// Object-safe network interface, one implementation per preset.
pub(crate) trait Backbone: Send + Sync {
    fn convs(&self) -> Vec<(String, &dyn ConvLayer)>;
    fn convs_mut(&mut self) -> Vec<(String, &mut dyn ConvLayer)>;
    fn fc_tape(
        &self,
        x: Act2<OwnedTape<f32, Cpu>>,
        ctx: &Ctx,
    ) -> Result<Act2<OwnedTape<f32, Cpu>>, NetError>;
    /// The fully connected layers on a plain `b x features` buffer.
    fn fc_plain(&self, x: &[f32], b: usize, ctx: &Ctx) -> Result<Buf, NetError>;
    fn visit_fc<'a>(&'a self, out: &mut Vec<(String, &'a dyn ParamDyn)>);
    fn visit_all_mut<'a>(&'a mut self, out: &mut Vec<(String, &'a mut dyn ParamDyn)>);
}

macro_rules! conv_list {
    ($s:expr, $($b:tt),*) => {
        vec![$(
            (format!("block{}.down", $b + 1), &$s.blocks.$b.0 as _),
            (format!("block{}.same", $b + 1), &$s.blocks.$b.1 as _),
        )*]
    };
}
macro_rules! conv_list_mut {
    ($s:expr, $($b:tt),*) => {
        vec![$(
            (format!("block{}.down", $b + 1), &mut $s.$b.0 as _),
            (format!("block{}.same", $b + 1), &mut $s.$b.1 as _),
        )*]
    };
}

impl<
        const C1: usize,
        const C2: usize,
        const C3: usize,
        const C4: usize,
        const C5: usize,
        const F: usize,
    > Cnn<C1, C2, C3, C4, C5, F>
{
    fn new(cfg: &NetConfig) -> Result<Self, dfdx::tensor::CpuError> {
        let mut rng = StdRng::seed_from_u64(cfg.seed);
        let r = &mut rng;
        let cin = cfg.input.channels();
        let side = cfg.input.size / 32;
        let flat = C5 * side * side;
        let nout = head::raw_len(&cfg.output);
        Ok(Self {
            blocks: (
                (ConvBn::new(cin, r)?, ConvBn::new(C1, r)?),
                (ConvBn::new(C1, r)?, ConvBn::new(C2, r)?),
                (ConvBn::new(C2, r)?, ConvBn::new(C3, r)?),
                (ConvBn::new(C3, r)?, ConvBn::new(C4, r)?),
                (ConvBn::new(C4, r)?, ConvBn::new(C5, r)?),
            ),
            fc1: Dense::new((Const, flat), (Const,), flat, F, r)?,
            fc2: Dense::new((Const, F), (Const,), F, F, r)?,
            out: Dense::new((nout, F), (nout,), F, nout, r)?,
        })
    }

    fn fc<T: Tape<f32, Cpu>>(&self, x: Act2<T>, ctx: &Ctx) -> Result<Act2<T>, NetError> {
        let x = self.fc1.fwd("fc1", x, Some(ctx.slope), ctx)?;
        let x = self.fc2.fwd("fc2", x, Some(ctx.slope), ctx)?;
        self.out.fwd("out", x, None, ctx)
    }
}

impl<
        const C1: usize,
        const C2: usize,
        const C3: usize,
        const C4: usize,
        const C5: usize,
        const F: usize,
    > Backbone for Cnn<C1, C2, C3, C4, C5, F>
{
    fn convs(&self) -> Vec<(String, &dyn ConvLayer)> {
        conv_list!(self, 0, 1, 2, 3, 4)
    }
    fn convs_mut(&mut self) -> Vec<(String, &mut dyn ConvLayer)> {
        conv_list_mut!(self.blocks, 0, 1, 2, 3, 4)
    }
    fn fc_tape(
        &self,
        x: Act2<OwnedTape<f32, Cpu>>,
        ctx: &Ctx,
    ) -> Result<Act2<OwnedTape<f32, Cpu>>, NetError> {
        self.fc(x, ctx)
    }
    fn fc_plain(&self, x: &[f32], b: usize, ctx: &Ctx) -> Result<Buf, NetError> {
        let h1 = self.fc1.fwd_plain("fc1", x, b, Some(ctx.slope), ctx)?;
        let h2 = self.fc2.fwd_plain("fc2", &h1, b, Some(ctx.slope), ctx)?;
        ctx.pool.give(h1);
        let out = self.out.fwd_plain("out", &h2, b, None, ctx)?;
        ctx.pool.give(h2);
        Ok(out)
    }
    fn visit_fc<'a>(&'a self, out: &mut Vec<(String, &'a dyn ParamDyn)>) {
        self.fc1.visit("fc1", out);
        self.fc2.visit("fc2", out);
        self.out.visit("out", out);
    }
    fn visit_all_mut<'a>(&'a mut self, out: &mut Vec<(String, &'a mut dyn ParamDyn)>) {
        let Self { blocks, fc1, fc2, out: last } = self;
        let convs: Vec<(String, &'a mut dyn ConvLayer)> = conv_list_mut!(blocks, 0, 1, 2, 3, 4);
        for (name, c) in convs {
            c.visit_mut(&name, out);
        }
        fc1.visit_mut("fc1", out);
        fc2.visit_mut("fc2", out);
        last.visit_mut("out", out);
    }
}

fn build_backbone(cfg: &NetConfig) -> Result<Box<dyn Backbone>, dfdx::tensor::CpuError> {
    Ok(match cfg.preset {
        Preset::Paper => Box::new(Cnn::<64, 128, 256, 512, 1024, 1024>::new(cfg)?),
        Preset::Light => Box::new(Cnn::<16, 32, 64, 128, 256, 1024>::new(cfg)?),
        Preset::Tiny => Box::new(Cnn::<2, 4, 8, 16, 32, 16>::new(cfg)?),
    })
}

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// The regression network: a compiled preset behind a runtime choice, with its optimiser state.
///
/// Images are given as a flat slice of `batch` samples, each planar `channels x size x size`
/// (RGB first, then heat maps), row-major.
pub struct Regressor {
    cfg: NetConfig,
    net: Box<dyn Backbone>,
    dev: Cpu,
    pool: Arc<Pool>,
    pub(crate) adam_step: u64,
    id: u64,
}

impl std::fmt::Debug for Regressor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Regressor")
            .field("config", &self.cfg)
            .field("num_params", &self.num_params())
            .field("adam_step", &self.adam_step)
            .finish()
    }
}

/// The result of a training-mode forward: the predictions and the recorded tape, to be
/// consumed by [`Regressor::apply_gradients`].
pub struct TrainForward {
    out: Act2<OwnedTape<f32, Cpu>>,
    raw: Vec<f32>,
    predictions: Vec<Prediction>,
    owner: u64,
}

impl std::fmt::Debug for TrainForward {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainForward").field("batch", &self.predictions.len()).finish()
    }
}

impl TrainForward {
    /// Decoded predictions, one per sample.
    pub fn predictions(&self) -> &[Prediction] {
        &self.predictions
    }
    /// Raw network outputs, `batch x num_raw_outputs`, row-major.
    pub fn raw(&self) -> &[f32] {
        &self.raw
    }
}

impl Regressor {
    /// Builds a freshly initialised network (PyTorch-style uniform fan-in initialisation,
    /// seeded by `config.seed`).
    pub fn new(config: NetConfig) -> Result<Self, NetError> {
        config.validate()?;
        let dev = Cpu::default();
        let net = build_backbone(&config).map_err(|e| dfdx_err("build", e))?;
        Ok(Self {
            cfg: config,
            net,
            dev,
            pool: Arc::new(Pool::default()),
            adam_step: 0,
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &NetConfig {
        &self.cfg
    }

    /// Raw outputs per sample (depends on the angle form).
    pub fn num_raw_outputs(&self) -> usize {
        head::raw_len(&self.cfg.output)
    }

    /// Number of trainable values.
    pub fn num_params(&self) -> usize {
        self.params().iter().map(|(_, p)| p.values().len()).sum()
    }

    /// Adam steps taken so far.
    pub fn adam_step(&self) -> u64 {
        self.adam_step
    }

    /// Clears the Adam moments and step count (e.g. before adapting to a new sequence).
    pub fn reset_optimizer(&mut self) {
        for (_, p) in self.params_mut() {
            p.reset_moments();
        }
        self.adam_step = 0;
    }

    pub(crate) fn params(&self) -> Vec<(String, &dyn ParamDyn)> {
        let mut out = Vec::new();
        for (name, c) in self.net.convs() {
            c.visit(&name, &mut out);
        }
        self.net.visit_fc(&mut out);
        out
    }

    pub(crate) fn params_mut(&mut self) -> Vec<(String, &mut dyn ParamDyn)> {
        let mut out = Vec::new();
        self.net.visit_all_mut(&mut out);
        out
    }

    pub(crate) fn buffers(&self) -> Vec<(String, &[f32])> {
        let mut out = Vec::new();
        for (name, c) in self.net.convs() {
            c.buffers(&name, &mut out);
        }
        out
    }

    pub(crate) fn buffers_mut(&mut self) -> Vec<(String, &mut Vec<f32>)> {
        let mut out = Vec::new();
        for (name, c) in self.net.convs_mut() {
            c.buffers_mut(&name, &mut out);
        }
        out
    }

    /// Checks the image slice and converts it to an NHWC tensor.
    fn input(&self, images: &[f32]) -> Result<(usize, Vec<f32>), NetError> {
        let n = self.cfg.input.sample_len();
        if images.is_empty() || !images.len().is_multiple_of(n) {
            return Err(NetError::InputLength { got: images.len(), sample_len: n });
        }
        if let Some(i) = images.iter().position(|v| !v.is_finite()) {
            return Err(NetError::NonFinite { what: format!("input value {i}") });
        }
        let b = images.len() / n;
        let c = self.cfg.input.channels();
        let hw = self.cfg.input.size * self.cfg.input.size;
        let s = self.cfg.input.size;
        let mut nhwc = vec![0.0f32; images.len()];
        // One task per (sample, image row), so batch 1 uses every thread too.
        nhwc.par_chunks_mut(s * c).enumerate().for_each(|(row, dst)| {
            let (b, y) = (row / s, row % s);
            let src = &images[b * n..(b + 1) * n];
            for (x, px) in dst.chunks_exact_mut(c).enumerate() {
                for (ch, v) in px.iter_mut().enumerate() {
                    *v = src[ch * hw + y * s + x];
                }
            }
        });
        Ok((b, nhwc))
    }

    fn ctx(&self) -> Ctx {
        Ctx { pool: self.pool.clone(), slope: self.cfg.leaky_slope, eps: self.cfg.bn_eps }
    }

    /// Decodes every sample; a non-finite parameter (e.g. an overflowing focal length) is an
    /// error rather than a silent NaN downstream.
    fn decode_all(&self, raw: &[f32]) -> Result<Vec<Prediction>, NetError> {
        raw.chunks(self.num_raw_outputs())
            .enumerate()
            .map(|(i, z)| {
                let p = head::decode(&self.cfg.output, z);
                let finite = p
                    .pose
                    .iter()
                    .chain(&p.betas)
                    .chain(&p.angles)
                    .chain(&p.trans)
                    .all(|v| v.is_finite())
                    && p.focal.is_finite();
                if finite {
                    Ok(p)
                } else {
                    Err(NetError::NonFinite { what: format!("decoded prediction of sample {i}") })
                }
            })
            .collect()
    }

    /// Raw outputs with frozen weights and running BatchNorm statistics (no tape).
    pub fn infer_raw(&self, images: &[f32]) -> Result<Vec<f32>, NetError> {
        on_pool(|| self.infer_raw_here(images))
    }

    /// [`Regressor::infer_raw`] on the calling thread.
    fn infer_raw_here(&self, images: &[f32]) -> Result<Vec<f32>, NetError> {
        let (b, input) = self.input(images)?;
        let s = self.cfg.input.size;
        let c = self.cfg.input.channels();
        let ctx = self.ctx();
        let mut dims = (b, s, s, c);
        let mut x: Option<Buf> = None;
        for (name, layer) in self.net.convs() {
            let (y, d) = layer.fwd_plain(&name, x.as_deref().unwrap_or(&input), dims, &ctx)?;
            if let Some(used) = x.replace(y) {
                ctx.pool.give(used);
            }
            dims = d;
        }
        // NHWC flattens to (b, h * w * c) as it is.
        let out = self.net.fc_plain(x.as_deref().unwrap_or(&input), b, &ctx)?;
        let raw = out.to_vec();
        ctx.pool.give(out);
        if let Some(used) = x {
            ctx.pool.give(used);
        }
        Ok(raw)
    }

    /// Inference: decoded predictions with frozen weights and running BatchNorm statistics.
    pub fn infer(&self, images: &[f32]) -> Result<Vec<Prediction>, NetError> {
        let raw = self.infer_raw(images)?;
        self.decode_all(&raw)
    }

    /// Training-mode forward that records the tape. With [`BnMode::BatchStats`] the running
    /// statistics are updated here (as PyTorch's `train()` forward does).
    pub fn forward_train(&mut self, images: &[f32], bn: BnMode) -> Result<TrainForward, NetError> {
        let (b, x) = self.input(images)?;
        let s = self.cfg.input.size;
        let c = self.cfg.input.channels();
        let ctx = self.ctx();
        let norm = match bn {
            BnMode::BatchStats => Norm::Batch,
            BnMode::Frozen => Norm::Running,
        };
        let x = self.dev.try_tensor_from_vec(x, (b, s, s, c)).map_err(|e| dfdx_err("input", e))?;
        let mut x: Act4<OwnedTape<f32, Cpu>> = x.put_tape(OwnedTape::default());
        let mut stats = Vec::new();
        for (i, (name, layer)) in self.net.convs().into_iter().enumerate() {
            let (y, st) = layer.fwd_tape(&name, x, norm, i == 0, &ctx)?;
            let (bb, h, w, _) = *y.shape();
            if let Some(st) = st {
                stats.push((st, bb * h * w));
            }
            x = y;
        }
        let (b, h, w, c) = *x.shape();
        let flat = x.try_reshape_like(&(b, h * w * c)).map_err(|e| dfdx_err("flatten", e))?;
        let out = self.net.fc_tape(flat, &ctx)?;
        let raw = out.as_vec();
        if let Some(i) = raw.iter().position(|v| !v.is_finite()) {
            return Err(NetError::NonFinite { what: format!("network output {i}") });
        }
        if !stats.is_empty() {
            let m = self.cfg.bn_momentum;
            for ((_, layer), (st, rows)) in self.net.convs_mut().into_iter().zip(&stats) {
                layer.update_running(st, *rows, m);
            }
        }
        let predictions = self.decode_all(&raw)?;
        Ok(TrainForward { out, raw, predictions, owner: self.id })
    }

    /// Back-propagates `d loss / d raw outputs` (`batch x num_raw_outputs`) through the tape of
    /// `fwd` into the parameters' gradient buffers (replacing earlier gradients; no update).
    pub(crate) fn raw_gradients(&self, fwd: TrainForward, d_raw: Vec<f32>) -> Result<(), NetError> {
        if fwd.owner != self.id {
            return Err(NetError::ForeignForward);
        }
        for (_, p) in self.params() {
            p.clear_grad();
        }
        let shape = *fwd.out.shape();
        if d_raw.len() != shape.0 * shape.1 {
            return Err(NetError::GradientLength { got: d_raw.len(), expected: shape.0 * shape.1 });
        }
        let g = self
            .dev
            .try_tensor_from_vec(d_raw, shape)
            .map_err(|e| dfdx_err("upstream gradient", e))?;
        // Upstream gradient injection: d/d(out) of sum(out * g) with g constant is g.
        let loss = (fwd.out * g).try_sum::<Rank0, _>().map_err(|e| dfdx_err("inject", e))?;
        loss.try_backward().map_err(|e| dfdx_err("backward", e))?;
        Ok(())
    }

    /// Updates the weights with Adam from `d loss / d prediction` per sample (the external
    /// gradient from the geometry chain). Non-finite gradients are refused before any change.
    pub fn apply_gradients(
        &mut self,
        fwd: TrainForward,
        grads: &[PredictionGrad],
        adam: &AdamConfig,
    ) -> Result<(), NetError> {
        adam.validate()?;
        let n = self.num_raw_outputs();
        if grads.len() != fwd.predictions.len() {
            return Err(NetError::GradientLength {
                got: grads.len(),
                expected: fwd.predictions.len(),
            });
        }
        let mut d_raw = vec![0.0f32; grads.len() * n];
        for (i, g) in grads.iter().enumerate() {
            if g.pose.len() != head::BODY_POSE_DIM || g.betas.len() != head::NUM_BETAS {
                return Err(NetError::GradientLength {
                    got: g.pose.len() + g.betas.len(),
                    expected: head::BODY_POSE_DIM + head::NUM_BETAS,
                });
            }
            head::decode_vjp(
                &self.cfg.output,
                &fwd.raw[i * n..(i + 1) * n],
                g,
                &mut d_raw[i * n..(i + 1) * n],
            );
        }
        self.apply_raw_gradients(fwd, d_raw, adam)
    }

    /// Like [`Regressor::apply_gradients`] with `d loss / d raw outputs` given directly
    /// (`batch x num_raw_outputs`, row-major).
    pub fn apply_raw_gradients(
        &mut self,
        fwd: TrainForward,
        d_raw: Vec<f32>,
        adam: &AdamConfig,
    ) -> Result<(), NetError> {
        adam.validate()?;
        if let Some(i) = d_raw.iter().position(|v| !v.is_finite()) {
            return Err(NetError::NonFinite { what: format!("upstream gradient {i}") });
        }
        self.raw_gradients(fwd, d_raw)?;
        self.adam_step += 1;
        let t = self.adam_step;
        let mut params = self.params_mut();
        on_pool(|| params.iter_mut().for_each(|(_, p)| p.adam(adam, t)));
        Ok(())
    }

    /// One supervised step: forward with batch statistics, the weighted squared-error loss
    /// against `targets` (one per sample), backward, Adam. Returns the mean loss over the batch
    /// (before the update).
    pub fn supervised_step(
        &mut self,
        images: &[f32],
        targets: &[Prediction],
        weights: &SupervisionWeights,
        adam: &AdamConfig,
    ) -> Result<f64, NetError> {
        on_pool(|| self.supervised_step_here(images, targets, weights, adam))
    }

    /// [`Regressor::supervised_step`] on the calling thread.
    fn supervised_step_here(
        &mut self,
        images: &[f32],
        targets: &[Prediction],
        weights: &SupervisionWeights,
        adam: &AdamConfig,
    ) -> Result<f64, NetError> {
        adam.validate()?;
        let fwd = self.forward_train(images, BnMode::BatchStats)?;
        if targets.len() != fwd.predictions.len() {
            return Err(NetError::TargetCount {
                got: targets.len(),
                expected: fwd.predictions.len(),
            });
        }
        let b = targets.len() as f32;
        let mut total = 0.0f64;
        let mut grads = Vec::with_capacity(targets.len());
        for (p, t) in fwd.predictions.iter().zip(targets) {
            if t.pose.len() != head::BODY_POSE_DIM || t.betas.len() != head::NUM_BETAS {
                return Err(NetError::TargetCount {
                    got: t.pose.len() + t.betas.len(),
                    expected: head::BODY_POSE_DIM + head::NUM_BETAS,
                });
            }
            let (l, mut g) = head::supervised_loss(weights, p, t);
            total += l;
            // Mean over the batch.
            for v in g.pose.iter_mut().chain(g.betas.iter_mut()) {
                *v /= b;
            }
            for v in g.angles.iter_mut().chain(g.trans.iter_mut()) {
                *v /= b;
            }
            g.focal /= b;
            grads.push(g);
        }
        let loss = total / targets.len() as f64;
        if !loss.is_finite() {
            return Err(NetError::NonFinite { what: "supervised loss".into() });
        }
        self.apply_gradients(fwd, &grads, adam)?;
        Ok(loss)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;
    use crate::kernels::{reference, ConvGeom};
    use crate::{AngleForm, InputSpec, NetError};

    fn tiny(seed: u64) -> Regressor {
        let mut cfg = NetConfig::new(Preset::Tiny);
        cfg.input = InputSpec { rgb: true, heatmaps: 2, size: 32 };
        cfg.output.angles = AngleForm::SinCos;
        cfg.seed = seed;
        Regressor::new(cfg).unwrap()
    }

    fn images(net: &Regressor, b: usize, seed: u64) -> Vec<f32> {
        let mut rng = StdRng::seed_from_u64(seed);
        (0..b * net.config().input.sample_len()).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
    }

    /// The whole network in f64 from named parameter values (batch statistics).
    fn reference_forward(
        net: &Regressor,
        p: &HashMap<String, Vec<f64>>,
        x: &[f64],
        b: usize,
    ) -> Vec<f64> {
        let cfg = net.config();
        let (mut h, mut c) = (cfg.input.size, cfg.input.channels());
        let mut x = x.to_vec();
        let mut width = cfg.preset.base_width();
        for blk in 1..=5 {
            for (kind, k, s) in [("down", 5, 2), ("same", 3, 1)] {
                let name = format!("block{blk}.{kind}");
                let g = ConvGeom { batch: b, h, w: h, ci: c, co: width, k, s };
                let y = reference::conv(&g, &x, &p[&format!("{name}.weight")]);
                x = reference::bn_lrelu(
                    g.out_rows(),
                    width,
                    &y,
                    &p[&format!("{name}.bn.gamma")],
                    &p[&format!("{name}.bn.beta")],
                    None,
                    cfg.bn_eps as f64,
                    cfg.leaky_slope as f64,
                );
                h = g.ho();
                c = width;
            }
            width *= 2;
        }
        let f = cfg.preset.hidden();
        let i = h * h * c;
        let slope = Some(cfg.leaky_slope as f64);
        let x = reference::dense(b, i, f, &x, &p["fc1.weight"], &p["fc1.bias"], slope);
        let x = reference::dense(b, f, f, &x, &p["fc2.weight"], &p["fc2.bias"], slope);
        let o = net.num_raw_outputs();
        reference::dense(b, f, o, &x, &p["out.weight"], &p["out.bias"], None)
    }

    #[test]
    fn whole_network_gradients_match_finite_differences() {
        let mut net = tiny(7);
        let b = 3;
        let imgs = images(&net, b, 8);
        let (_, x) = net.input(&imgs).unwrap();
        let x64: Vec<f64> = x.iter().map(|v| *v as f64).collect();
        let params: HashMap<String, Vec<f64>> = net
            .params()
            .into_iter()
            .map(|(n, p)| (n, p.values().iter().map(|v| *v as f64).collect()))
            .collect();
        let mut rng = StdRng::seed_from_u64(9);
        let n_out = net.num_raw_outputs();
        let g: Vec<f32> = (0..b * n_out).map(|_| rng.gen_range(-1.0f32..1.0)).collect();
        let fwd = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
        // The f32 tape forward agrees with the f64 reference.
        let raw_ref = reference_forward(&net, &params, &x64, b);
        for (a, r) in fwd.raw().iter().zip(&raw_ref) {
            assert!((*a as f64 - r).abs() < 1e-4 * (1.0 + r.abs()), "{a} vs {r}");
        }
        net.raw_gradients(fwd, g.clone()).unwrap();
        let loss = |p: &HashMap<String, Vec<f64>>| -> f64 {
            reference_forward(&net, p, &x64, b).iter().zip(&g).map(|(o, gg)| o * *gg as f64).sum()
        };
        let mut checked = 0;
        for (name, p) in net.params() {
            let analytic = p.grad();
            let len = analytic.len();
            let scale = analytic.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
            for _ in 0..6 {
                let i = rng.gen_range(0..len);
                let h = 1e-5;
                let mut a = params.clone();
                a.get_mut(&name).unwrap()[i] += h;
                let mut m = params.clone();
                m.get_mut(&name).unwrap()[i] -= h;
                let fd = (loss(&a) - loss(&m)) / (2.0 * h);
                let err = (fd - analytic[i] as f64).abs();
                assert!(
                    err <= 2e-3 * scale.max(1e-3) + 1e-4 * fd.abs(),
                    "{name}[{i}]: analytic {} fd {fd} (tensor max {scale})",
                    analytic[i]
                );
                checked += 1;
            }
        }
        assert!(checked >= 6 * 33, "checked {checked}");
    }

    #[test]
    fn supervised_training_loss_falls() {
        let mut net = tiny(1);
        let b = 8;
        let imgs = images(&net, b, 2);
        let mut rng = StdRng::seed_from_u64(3);
        let targets: Vec<Prediction> = (0..b)
            .map(|_| {
                let mut t = Prediction::zeros(rng.gen_range(400.0..600.0));
                t.pose.iter_mut().for_each(|v| *v = rng.gen_range(-0.5..0.5));
                t.betas.iter_mut().for_each(|v| *v = rng.gen_range(-1.0..1.0));
                t.angles = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.1];
                t.trans = [rng.gen_range(-0.2..0.2), rng.gen_range(-0.2..0.2)];
                t
            })
            .collect();
        let adam = AdamConfig { lr: 3e-3, ..AdamConfig::default() };
        let w = SupervisionWeights::default();
        let first = net.supervised_step(&imgs, &targets, &w, &adam).unwrap();
        let mut last = first;
        for _ in 0..60 {
            last = net.supervised_step(&imgs, &targets, &w, &adam).unwrap();
        }
        assert!(last < 0.3 * first, "loss {first} -> {last}");
        assert_eq!(net.adam_step(), 61);
    }

    #[test]
    fn frozen_bn_uses_running_statistics_and_matches_inference() {
        let mut net = tiny(4);
        let imgs = images(&net, 2, 5);
        // Move the running statistics away from their initial values.
        for _ in 0..3 {
            net.forward_train(&imgs, BnMode::BatchStats).unwrap();
        }
        let buffers: Vec<Vec<f32>> = net.buffers().into_iter().map(|(_, b)| b.to_vec()).collect();
        let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
        let after: Vec<Vec<f32>> = net.buffers().into_iter().map(|(_, b)| b.to_vec()).collect();
        assert_eq!(buffers, after, "frozen mode must not update running statistics");
        assert_eq!(fwd.raw(), &net.infer_raw(&imgs).unwrap()[..]);
        // A batch-1 frozen adaptation step works where batch statistics are undefined.
        let one = &imgs[..net.config().input.sample_len()];
        let fwd = net.forward_train(one, BnMode::Frozen).unwrap();
        let g = vec![0.1f32; net.num_raw_outputs()];
        net.apply_raw_gradients(fwd, g, &AdamConfig::default()).unwrap();
        match net.forward_train(one, BnMode::BatchStats) {
            Err(NetError::BatchNormSingleValue { layer, batch, .. }) => {
                assert_eq!(batch, 1);
                assert!(layer.starts_with("block5"), "{layer}");
            }
            other => panic!("expected BatchNormSingleValue, got {other:?}"),
        }
    }

    #[test]
    fn external_gradient_step_moves_outputs_downhill() {
        let mut net = tiny(11);
        let imgs = images(&net, 4, 12);
        // Loss = sum of focal lengths: its gradient is 1 on every focal, 0 elsewhere.
        let before: f32 = net.infer(&imgs).unwrap().iter().map(|p| p.focal).sum();
        for _ in 0..5 {
            let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
            let grads: Vec<PredictionGrad> =
                fwd.predictions().iter().map(|_| Prediction::zeros(1.0)).collect();
            net.apply_gradients(fwd, &grads, &AdamConfig { lr: 1e-3, ..Default::default() })
                .unwrap();
        }
        let after: f32 = net.infer(&imgs).unwrap().iter().map(|p| p.focal).sum();
        assert!(after < before, "{before} -> {after}");
    }

    #[test]
    fn regressor_is_send_and_sync_and_config_parses_from_json_with_defaults() {
        fn check<T: Send + Sync>() {}
        check::<Regressor>();
        let cfg: NetConfig =
            serde_json::from_str(r#"{"preset": "light", "input": {"heatmaps": 0}}"#).unwrap();
        assert_eq!(cfg.preset, Preset::Light);
        assert_eq!(cfg.input, InputSpec { rgb: true, heatmaps: 0, size: 128 });
        assert_eq!(cfg.leaky_slope, 0.05);
        assert!(serde_json::from_str::<NetConfig>(r#"{"presett": "light"}"#).is_err());
    }

    #[test]
    fn planar_input_is_transposed_to_nhwc() {
        let net = tiny(0);
        let (c, s) = (net.config().input.channels(), net.config().input.size);
        let mut img = vec![0.0f32; c * s * s];
        // Channel 2, row 5, column 7.
        img[(2 * s + 5) * s + 7] = 1.0;
        let (b, x) = net.input(&img).unwrap();
        assert_eq!(b, 1);
        let hot: Vec<usize> = (0..x.len()).filter(|&i| x[i] != 0.0).collect();
        assert_eq!(hot, vec![(5 * s + 7) * c + 2]);
    }

    #[test]
    fn errors_are_reported() {
        let mut net = tiny(0);
        let other = tiny(0);
        assert!(matches!(net.infer(&[0.0; 5]), Err(NetError::InputLength { got: 5, .. })));
        let mut bad = images(&net, 2, 1);
        bad[3] = f32::NAN;
        assert!(matches!(net.infer(&bad), Err(NetError::NonFinite { .. })));
        let imgs = images(&net, 2, 1);
        let fwd = other.infer_raw(&imgs).map(|_| ()).and(Ok(()));
        assert!(fwd.is_ok());
        let mut other = other;
        let f = other.forward_train(&imgs, BnMode::BatchStats).unwrap();
        let g = vec![0.0; 2 * net.num_raw_outputs()];
        assert!(matches!(
            net.apply_raw_gradients(f, g.clone(), &AdamConfig::default()),
            Err(NetError::ForeignForward)
        ));
        let f = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
        assert!(matches!(
            net.apply_raw_gradients(f, vec![0.0; 3], &AdamConfig::default()),
            Err(NetError::GradientLength { got: 3, .. })
        ));
        let f = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
        let mut gn = g.clone();
        gn[1] = f32::INFINITY;
        assert!(matches!(
            net.apply_raw_gradients(f, gn, &AdamConfig::default()),
            Err(NetError::NonFinite { .. })
        ));
        let f = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
        let bad_adam = AdamConfig { lr: f32::NAN, ..Default::default() };
        assert!(matches!(net.apply_raw_gradients(f, g, &bad_adam), Err(NetError::Config { .. })));
        let mut cfg = *net.config();
        cfg.input.size = 100;
        assert!(matches!(Regressor::new(cfg), Err(NetError::Config { field: "input.size", .. })));
        assert!("huge".parse::<Preset>().is_err());
        assert_eq!("light".parse::<Preset>().unwrap(), Preset::Light);
    }
}
