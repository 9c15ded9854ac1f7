//! The pipeline file format: what a RON pipeline contains, as Rust types.
//!
//! A pipeline names its nodes (a map from node id to kind, settings and inputs) and a schedule.
//! Each node lists its inputs as `port: "node.port"`, so the edges of the graph live with the
//! node that consumes them and an ablation swaps loss nodes without touching anything else.
//! The node kinds and their settings are defined one per type in [`crate::nodes`] and
//! registered in [`crate::registry`], which generates [`NodeKind`].

pub use crate::nodes::{
    CameraSettings, Empty, Evidence, FreeInit, FreeParametersSettings, KeypointLossSettings,
    MotionLossSettings, NetPreset, Projection, RegressorSettings, SegmentationLossSettings,
    SmplSettings, SupervisionSettings, SurrealSettings, SyntheticPreset, SyntheticSettings,
    VideoFolderSettings, WriterSettings,
};
pub use crate::registry::NodeKind;
use serde::Deserialize;
use std::collections::BTreeMap;

/// A whole pipeline file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename = "Pipeline")]
pub struct PipelineSpec {
    /// A name for reports; defaults to the file stem.
    #[serde(default)]
    pub name: Option<String>,
    /// Master seed: every source of randomness in the run derives from it.
    #[serde(default)]
    pub seed: u64,
    /// Draw the loss and error curves of the run (`plots/loss.png`, `plots/error.png`).
    #[serde(default)]
    pub plots: bool,
    /// The nodes, by id (an id written twice is an error, not "the last one wins").
    #[serde(deserialize_with = "distinct_keys")]
    pub nodes: BTreeMap<String, NodeSpec>,
    /// What to do with the graph.
    pub schedule: Schedule,
}

/// One node: its kind with settings, and where each input comes from.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    /// The node kind and its settings.
    pub kind: NodeKind,
    /// Input port name -> `"node.port"` of the output that feeds it (each port once).
    #[serde(default, deserialize_with = "distinct_keys")]
    pub inputs: BTreeMap<String, String>,
}

/// A map whose keys must be distinct: RON (like serde's own map impls) would silently keep the
/// last of two entries with one key, so a node id or input port written twice is refused here,
/// at the second occurrence (the parser's error carries its position).
fn distinct_keys<'de, D, V>(d: D) -> Result<BTreeMap<String, V>, D::Error>
where
    D: serde::Deserializer<'de>,
    V: Deserialize<'de>,
{
    struct Distinct<V>(std::marker::PhantomData<V>);
    impl<'de, V: Deserialize<'de>> serde::de::Visitor<'de> for Distinct<V> {
        type Value = BTreeMap<String, V>;
        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a map of distinct string keys")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            mut a: A,
        ) -> Result<Self::Value, A::Error> {
            let mut map = BTreeMap::new();
            while let Some(key) = a.next_key::<String>()? {
                if map.contains_key(&key) {
                    return Err(serde::de::Error::custom(format!(
                        "`{key}` is written twice in one map (node ids and input ports must be \
                         distinct; the second would silently replace the first)"
                    )));
                }
                let value = a.next_value()?;
                map.insert(key, value);
            }
            Ok(map)
        }
    }
    d.deserialize_map(Distinct(std::marker::PhantomData))
}

/// BatchNorm statistics during test-time adaptation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum BatchNormMode {
    /// Use the frozen running statistics of pretraining.
    #[default]
    Frozen,
    /// Use the statistics of each batch.
    Batch,
}

/// What to do with the graph.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub enum Schedule {
    /// Supervised pretraining of the regressor, in one of two forms.
    ///
    /// - **In memory** (`epochs`): the source's sequences are loaded once and the run makes
    ///   `epochs` passes over them, a shuffled batch per step; a checkpoint after every epoch.
    /// - **Streamed** (`steps`): sequences are drawn fresh from the generator while the network
    ///   trains (`SyntheticSequences` only; its `sequences` setting is not used): `workers`
    ///   background threads generate sequence 0, 1, 2, ... (each from the pipeline seed and its
    ///   index) and deliver them in index order over a bounded channel, so generation overlaps
    ///   the steps and the run does not depend on thread timing. Frames are mixed within windows
    ///   of `shuffle` consecutive sequences: each window is shuffled (seeded by its index) and
    ///   consumed `repeat` times in batches of `batch`, so each generated frame is seen `repeat`
    ///   times and step `s` is a pure function of the seed and `s`. A checkpoint every
    ///   `checkpoint_every` steps records the weights, Adam's state and the step (hence the
    ///   generator position); a rerun resumes exactly, regenerating the current window.
    Train {
        /// In-memory form: passes over the source. Exactly one of `epochs` and `steps`.
        #[serde(default)]
        epochs: Option<usize>,
        /// Streamed form: optimiser steps (frames seen = `steps x batch`).
        #[serde(default)]
        steps: Option<usize>,
        /// Samples per step.
        batch: usize,
        /// Adam learning rate (of the first step when `final_learning_rate` is set).
        learning_rate: f32,
        /// Learning rate of the last step: when set, the rate follows a half cosine from
        /// `learning_rate` down to this value over all the steps of the run (see
        /// [`cosine_learning_rate`]); when absent, the rate stays constant.
        #[serde(default)]
        final_learning_rate: Option<f32>,
        /// Streamed form: sequences per shuffle window (default 32).
        #[serde(default)]
        shuffle: Option<usize>,
        /// Streamed form: passes over each window (default 1: every frame is seen once).
        #[serde(default)]
        repeat: Option<usize>,
        /// Streamed form: steps between checkpoints (default 500; one at the end too).
        #[serde(default)]
        checkpoint_every: Option<usize>,
        /// Streamed form: generation threads (default 2; the results do not depend on it).
        #[serde(default)]
        workers: Option<usize>,
        /// Streamed form: also keep each checkpoint's weights as
        /// `checkpoints/step_NNNNNNN.safetensors` (for error-against-frames curves).
        #[serde(default)]
        keep_checkpoints: bool,
    },
    /// Test-time self-supervised adaptation of the regressor, per sequence: the network
    /// restarts from its initial weights and a fresh optimiser state on every sequence.
    Adapt {
        /// Steps per sequence.
        iterations: usize,
        /// Learning rate of the `optimizer`.
        learning_rate: f32,
        /// Consecutive frame pairs per step.
        pairs_per_batch: usize,
        /// BatchNorm behaviour.
        #[serde(default)]
        batchnorm: BatchNormMode,
        /// Update rule: `Adam` (default) or `Sgd(momentum: 0.0)`, the paper's plain gradient
        /// descent (see [`OptimizerSetting`]).
        #[serde(default)]
        optimizer: OptimizerSetting,
        /// Steps over which the rate rises linearly to `learning_rate` ([`warmup_rate`]);
        /// 0 (the default) starts at the full rate.
        #[serde(default)]
        warmup: usize,
    },
    /// Direct optimisation of free parameters with the same losses.
    Optimize {
        /// Steps per sequence.
        iterations: usize,
        /// Learning rate of the `optimizer`.
        learning_rate: f32,
        /// Update rule: `Adam` (default) or `Sgd(momentum: ..)` (see [`OptimizerSetting`]).
        #[serde(default)]
        optimizer: OptimizerSetting,
        /// Steps over which the rate rises linearly to `learning_rate` ([`warmup_rate`]);
        /// 0 (the default) starts at the full rate.
        #[serde(default)]
        warmup: usize,
    },
    /// Forward only: metrics and writers.
    Evaluate,
}

/// The update rule of an Adapt or Optimize schedule (its rate is the schedule's
/// `learning_rate`). Pretraining (Train) always uses Adam.
///
/// - `Adam`: PyTorch's Adam with its default betas (0.9, 0.999) and eps 1e-8
///   ([`mocap_net::AdamConfig`]); each weight moves by about `learning_rate` per step whatever
///   the gradient's size.
/// - `Sgd(momentum: m)`: gradient descent ([`mocap_net::SgdConfig`]): with `m = 0`, the paper's
///   plain `p <- p - learning_rate * g`; with `0 < m < 1`, heavy-ball momentum
///   `u <- m u + g; p <- p - learning_rate * u` (velocity zero at the start of each sequence).
///   A weight moves by `learning_rate * |g|`, so the rate that works is far larger than Adam's.
///
/// ```
/// use mocap_graph::schema::OptimizerSetting;
/// let sgd: OptimizerSetting = ron::from_str("Sgd(momentum: 0.9)").unwrap();
/// assert_eq!(sgd.with_rate(0.5).lr(), 0.5);
/// assert_eq!(OptimizerSetting::default(), OptimizerSetting::Adam);
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum OptimizerSetting {
    /// Adam (the default).
    #[default]
    Adam,
    /// Plain (`momentum: 0.0`) or heavy-ball gradient descent.
    Sgd {
        /// Weight of the previous velocity, in `[0, 1)`.
        momentum: f32,
    },
}

impl OptimizerSetting {
    /// The network crate's optimiser with learning rate `lr` (Adam's other settings at their
    /// defaults).
    pub fn with_rate(self, lr: f32) -> mocap_net::Optimizer {
        match self {
            OptimizerSetting::Adam => {
                mocap_net::Optimizer::Adam(mocap_net::AdamConfig { lr, ..Default::default() })
            }
            OptimizerSetting::Sgd { momentum } => {
                mocap_net::Optimizer::Sgd(mocap_net::SgdConfig { lr, momentum })
            }
        }
    }
}

/// The learning rate of step `step` (0-based) of `total` under a half-cosine decay from `start`
/// to `end`: `start` at the first step, `end` at the last, smooth in between.
///
/// ```
/// use mocap_graph::schema::cosine_learning_rate;
/// assert_eq!(cosine_learning_rate(1e-3, 1e-5, 0, 100), 1e-3);
/// assert!((cosine_learning_rate(1e-3, 1e-5, 99, 100) - 1e-5).abs() < 1e-9);
/// ```
pub fn cosine_learning_rate(start: f32, end: f32, step: usize, total: usize) -> f32 {
    if total <= 1 {
        return start;
    }
    let x = (step.min(total - 1) as f64) / ((total - 1) as f64);
    let w = 0.5 * (1.0 + (std::f64::consts::PI * x).cos());
    (end as f64 + (start as f64 - end as f64) * w) as f32
}

/// The learning rate of step `step` (0-based) under a linear warm-up over `warmup` steps:
/// `rate (step + 1) / warmup` for the first `warmup` steps, `rate` after (and always when
/// `warmup` is 0). Adam moves each weight by about its rate from the first step on, before its
/// moment estimates mean much; a warm-up keeps those first steps short.
///
/// ```
/// use mocap_graph::schema::warmup_rate;
/// assert_eq!(warmup_rate(1e-4, 0, 0), 1e-4);
/// assert_eq!(warmup_rate(1e-4, 4, 0), 2.5e-5);
/// assert_eq!(warmup_rate(1e-4, 4, 3), 1e-4);
/// assert_eq!(warmup_rate(1e-4, 4, 10), 1e-4);
/// ```
pub fn warmup_rate(rate: f32, warmup: usize, step: usize) -> f32 {
    if step >= warmup {
        rate
    } else {
        (f64::from(rate) * (step + 1) as f64 / warmup as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::cosine_learning_rate;

    #[test]
    fn cosine_decay_runs_from_start_to_end_monotonically() {
        let (a, b, n) = (1e-3f32, 1e-5f32, 101);
        let r: Vec<f32> = (0..n).map(|k| cosine_learning_rate(a, b, k, n)).collect();
        assert_eq!(r[0], a);
        assert!((r[n - 1] - b).abs() < 1e-9, "{}", r[n - 1]);
        assert!((r[50] - 0.5 * (a + b)).abs() < 1e-8, "{}", r[50]);
        assert!(r.windows(2).all(|w| w[1] < w[0]), "not decreasing");
        // Past the end it stays at the final rate; one step is the start rate.
        assert_eq!(cosine_learning_rate(a, b, 500, n), r[n - 1]);
        assert_eq!(cosine_learning_rate(a, b, 0, 1), a);
        // Equal ends give the constant rate exactly.
        assert!((0..n).all(|k| cosine_learning_rate(a, a, k, n) == a));
    }
}
