//! The paper's regression network (Tung et al., NIPS 2017) in dfdx, behind an API that names no
//! dfdx type.
//!
//! A 128 x 128 crop (RGB and/or one Gaussian heat map per 2D keypoint, stacked as channels) goes
//! through five blocks of (conv 5x5 stride 2, BatchNorm, LeakyReLU, conv 3x3 stride 1,
//! BatchNorm, LeakyReLU) with channels doubling from the preset's base width, then three fully
//! connected layers, to 69 body-pose values (23 joints, axis-angle), 10 betas, three camera
//! angles, (tx, ty) and the focal length ([`OutputScaling`] documents the mapping).
//!
//! dfdx 0.13 has no convolution on stable Rust; this crate adds conv2d (im2col + packing GEMM)
//! with its BatchNorm + LeakyReLU fused into the same op, and a dense layer, as ops on dfdx's
//! gradient tape (`Tape::add_backward_op`, `split_tape` / `put_tape`, `ghost()`,
//! `Gradients::get_or_alloc_mut`). The raw convolution output stays in the op's own buffer:
//! only the normalised, activated output of each layer becomes a dfdx tensor. Products with
//! few rows (the late layers at batch 1, the dense layers at small batch) use a
//! weight-streaming kernel that does not pack the weights; where the weights outweigh the
//! patches, each thread packs only its own output channels. Inference runs the same kernels on
//! plain buffers, without the tape. Activations are NHWC internally; images are given planar
//! (channels x height x width per sample).
//!
//! Every kernel runs at a SIMD level chosen at run time ([`SimdLevel`]: AVX-512F, AVX2 + FMA or
//! the portable baseline); the environment variable `MOCAP_NET_SIMD=portable|avx2|avx512` forces
//! a lower level than the CPU's best (for tests, benchmarks and reproducibility).
//!
//! Steps: [`Regressor::supervised_step`] (targets, weighted squared error, Adam);
//! [`Regressor::forward_train`] + [`Regressor::apply_gradients`] for gradients that arrive from
//! outside (d loss / d prediction per sample, injected as the upstream gradient of the output),
//! updated with Adam ([`AdamConfig`]) or plain / heavy-ball gradient descent ([`SgdConfig`]),
//! as an [`Optimizer`];
//! [`Regressor::infer`] with frozen weights. [`BnMode`] chooses batch or frozen running
//! statistics. Checkpoints are safetensors ([`Regressor::save`], [`Regressor::load`]);
//! [`Regressor::save_resumable`] adds Adam's state, which [`Regressor::resume`] restores so
//! that an interrupted training run continues exactly.
//!
//! ```
//! use mocap_net::{AdamConfig, BnMode, InputSpec, NetConfig, Preset, Regressor};
//!
//! let mut cfg = NetConfig::new(Preset::Tiny);
//! cfg.input = InputSpec { rgb: true, heatmaps: 2, size: 32 };
//! let mut net = Regressor::new(cfg)?;
//! let images = vec![0.1f32; 4 * cfg.input.sample_len()]; // a batch of 4
//!
//! // Adaptation step: forward, gradients from the geometry chain, update.
//! let fwd = net.forward_train(&images, BnMode::BatchStats)?;
//! let mut grads = fwd.predictions().to_vec();
//! for g in &mut grads {
//!     g.pose.iter_mut().for_each(|v| *v = 0.01);
//!     g.betas.iter_mut().for_each(|v| *v = 0.0);
//!     (g.angles, g.trans, g.focal) = ([0.0; 3], [0.0; 2], 0.0);
//! }
//! net.apply_gradients(fwd, &grads, &AdamConfig::default())?;
//!
//! let preds = net.infer(&images[..cfg.input.sample_len()])?;
//! assert_eq!(preds[0].pose.len(), 69);
//! # Ok::<(), mocap_net::NetError>(())
//! ```

mod checkpoint;
mod config;
mod error;
mod head;
pub mod input;
mod kernels;
mod layers;
mod model;
mod ops;
mod simd;
mod smallm;
#[cfg(test)]
mod timing;

pub use checkpoint::{read_config, read_metadata};
pub use config::{
    AdamConfig, AngleForm, BnMode, InputSpec, NetConfig, Optimizer, OutputScaling, PoseForm,
    Preset, SgdConfig,
};
pub use error::NetError;
pub use head::{Prediction, PredictionGrad, SupervisionWeights, BODY_POSE_DIM, NUM_BETAS};
pub use model::{Regressor, TrainForward};
pub use simd::SimdLevel;
