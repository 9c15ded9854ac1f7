//! The public [`Regressor`]: construction, inference, training-mode forward, gradients from
//! outside, the supervised step.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use dfdx::shapes::{HasShape, Rank0};
use dfdx::tensor::{Cpu, OwnedTape, PutTape, TensorFromVec};
use dfdx::tensor_ops::{Backward, ReshapeTo, SumTo};
use rayon::prelude::*;

use crate::config::{AdamConfig, BnMode, NetConfig, Optimizer};
use crate::head::{self, Prediction, PredictionGrad, SupervisionWeights};
use crate::kernels::on_pool;
use crate::layers::{build_backbone, dfdx_err, Backbone, Ctx, Norm};
use crate::ops::{Act2, Act4, Buf, ParamDyn, Pool};
use crate::NetError;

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
    /// The rule whose state the moments and step count hold (`None`: no step since the last
    /// reset).
    pub(crate) state: Option<StateOf>,
    id: u64,
}

/// The update rule an optimiser state belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StateOf {
    /// Adam's moments and step count (what resumable checkpoints record).
    Adam,
    /// SGD's velocity (in the first-moment buffers) and step count.
    Sgd,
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
            state: None,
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

    /// Optimiser steps taken since the last [`Regressor::reset_optimizer`] (Adam's `t`; SGD
    /// steps count too).
    pub fn adam_step(&self) -> u64 {
        self.adam_step
    }

    /// The update rule of the steps taken since the last reset (`"adam"`, `"sgd"`), `None`
    /// before the first.
    pub fn optimizer_state(&self) -> Option<&'static str> {
        self.state.map(|s| match s {
            StateOf::Adam => "adam",
            StateOf::Sgd => "sgd",
        })
    }

    /// Clears the optimiser state (Adam moments or SGD velocity) and step count (e.g. before
    /// adapting to a new sequence). Needed before switching between Adam and SGD.
    pub fn reset_optimizer(&mut self) {
        for (_, p) in self.params_mut() {
            p.reset_moments();
        }
        self.adam_step = 0;
        self.state = None;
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

    /// Updates the weights from `d loss / d prediction` per sample (the external gradient from
    /// the geometry chain) with `optimizer`: an [`AdamConfig`], an [`crate::SgdConfig`] or an
    /// [`Optimizer`]. Non-finite gradients, bad settings and a switch of update rule without
    /// [`Regressor::reset_optimizer`] are refused before any change.
    pub fn apply_gradients(
        &mut self,
        fwd: TrainForward,
        grads: &[PredictionGrad],
        optimizer: impl Into<Optimizer>,
    ) -> Result<(), NetError> {
        let optimizer = optimizer.into();
        optimizer.validate()?;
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
        self.apply_raw_gradients(fwd, d_raw, optimizer)
    }

    /// Like [`Regressor::apply_gradients`] with `d loss / d raw outputs` given directly
    /// (`batch x num_raw_outputs`, row-major).
    pub fn apply_raw_gradients(
        &mut self,
        fwd: TrainForward,
        d_raw: Vec<f32>,
        optimizer: impl Into<Optimizer>,
    ) -> Result<(), NetError> {
        let optimizer = optimizer.into();
        optimizer.validate()?;
        if let Some(i) = d_raw.iter().position(|v| !v.is_finite()) {
            return Err(NetError::NonFinite { what: format!("upstream gradient {i}") });
        }
        let kind = match optimizer {
            Optimizer::Adam(_) => StateOf::Adam,
            Optimizer::Sgd(_) => StateOf::Sgd,
        };
        if let Some(held) = self.state.filter(|s| *s != kind) {
            return Err(NetError::Config {
                field: "optimizer",
                message: format!(
                    "the optimiser state holds {} {held:?} steps; call reset_optimizer before \
                     stepping with {}",
                    self.adam_step,
                    optimizer.name()
                ),
            });
        }
        self.raw_gradients(fwd, d_raw)?;
        self.adam_step += 1;
        self.state = Some(kind);
        let t = self.adam_step;
        let mut params = self.params_mut();
        on_pool(|| {
            params.iter_mut().for_each(|(_, p)| match &optimizer {
                Optimizer::Adam(a) => p.adam(a, t),
                Optimizer::Sgd(s) => p.sgd(s),
            })
        });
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
mod tests;
