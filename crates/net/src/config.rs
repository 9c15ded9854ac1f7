//! Plain configuration types of the regressor (no dfdx types): preset, input channels, output
//! form and scaling, BatchNorm mode, Adam settings.

use serde::{Deserialize, Serialize};

use crate::NetError;

/// A compiled network size. dfdx parameter shapes are compile-time, so each preset is one
/// const-generic instantiation of the same architecture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The paper's size: base width 64 (64, 128, 256, 512, 1024 channels), 1024-wide FC layers.
    Paper,
    /// Base width 16 (16 .. 256 channels), 1024-wide FC layers.
    Light,
    /// Base width 2, 16-wide FC layers: for tests and smoke runs.
    Tiny,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Paper, Preset::Light, Preset::Tiny];

    /// The name used in pipeline files and checkpoints.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Light => "light",
            Preset::Tiny => "tiny",
        }
    }
    /// Channels of the first block (doubled by each following block).
    pub fn base_width(self) -> usize {
        match self {
            Preset::Paper => 64,
            Preset::Light => 16,
            Preset::Tiny => 2,
        }
    }
    /// Width of the two hidden fully connected layers.
    pub fn hidden(self) -> usize {
        match self {
            Preset::Paper | Preset::Light => 1024,
            Preset::Tiny => 16,
        }
    }
}

/// Largest crop side a network accepts, pixels.
pub const MAX_INPUT_SIZE: usize = 1024;
/// Most keypoint heat maps a network accepts as input planes.
pub const MAX_HEATMAPS: usize = 256;

impl std::str::FromStr for Preset {
    type Err = NetError;
    fn from_str(s: &str) -> Result<Self, NetError> {
        Preset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| NetError::Config {
            field: "preset",
            message: format!("unknown preset `{s}`, expected one of paper, light, tiny"),
        })
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The network input: a square crop with RGB and/or one Gaussian heat map per 2D keypoint,
/// stacked as channels (RGB first).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputSpec {
    /// Three RGB channels first.
    pub rgb: bool,
    /// Number of keypoint heat-map channels after the RGB ones.
    pub heatmaps: usize,
    /// Side of the square crop in pixels (128 in the paper; a multiple of 32).
    pub size: usize,
}

impl InputSpec {
    /// Total input channels.
    pub fn channels(&self) -> usize {
        3 * usize::from(self.rgb) + self.heatmaps
    }
    /// Values per sample (`channels * size * size`).
    pub fn sample_len(&self) -> usize {
        self.channels() * self.size * self.size
    }
}

impl Default for InputSpec {
    /// RGB plus 24 heat maps (one per SMPL joint) at 128 x 128.
    fn default() -> Self {
        Self { rgb: true, heatmaps: 24, size: 128 }
    }
}

/// How the three camera angles are produced from the raw outputs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleForm {
    /// `angle_i = max_i * tanh(z_i)` (one output per angle), radians.
    Bounded {
        /// Bound per angle (a, b, c of `R = Rx(a) Ry(b) Rz(c)`), radians.
        max: [f32; 3],
    },
    /// `angle_i = atan2(z_sin_i, z_cos_i)` (two outputs per angle): unbounded, no wrap-around.
    SinCos,
    /// The rotation itself in the continuous 6D form (Zhou et al. 2019): 6 outputs give two
    /// vectors `a1 = (1, 0, 0) + z[0..3]`, `a2 = (0, -1, 0) + z[3..6]`, Gram-Schmidt makes the
    /// rotation's first two columns (so `z = 0` is an upright body facing the camera), and the
    /// angles are read off it. Unlike any three-angle form it has no singularity: the Euler
    /// gimbal (`b = +-pi/2`, a body seen side-on) is an ordinary rotation here, and a gradient
    /// with respect to the matrix ([`crate::Prediction::rotation_grad`]) reaches the outputs
    /// without passing through the angles.
    Rot6d,
}

/// How the body pose (23 joints) is produced from the raw outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseForm {
    /// Axis-angle, 3 raw outputs per joint scaled by `OutputScaling::pose`.
    AxisAngle,
    /// The continuous 6D form (Zhou et al. 2019): 6 raw outputs per joint give two vectors
    /// `a1 = e_x + pose * z[0..3]`, `a2 = e_y + pose * z[3..6]` (so `z = 0` is the identity),
    /// Gram-Schmidt makes a rotation matrix, converted to axis-angle. Rotations near pi lose
    /// precision (the axis-angle map is singular there).
    Rot6d,
}

/// The mapping from raw network outputs `z` to parameters (stored in checkpoints).
///
/// - pose: axis-angle `theta = pose * z` (radians), or the 6D form of [`PoseForm::Rot6d`];
/// - betas: `beta = betas * z`;
/// - camera angles: see [`AngleForm`];
/// - translation: `(tx, ty) = trans * z` (metres);
/// - focal length: `f = focal_nominal * exp(focal_log_scale * z)` (pixels).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutputScaling {
    /// Body pose form.
    pub pose_form: PoseForm,
    /// Scale of the axis-angle outputs.
    pub pose: f32,
    /// Scale of the shape outputs.
    pub betas: f32,
    /// Camera angle form.
    pub angles: AngleForm,
    /// Scale of the 2D translation outputs.
    pub trans: f32,
    /// Nominal focal length in pixels (the value at `z = 0`).
    pub focal_nominal: f32,
    /// Scale of the log focal output.
    pub focal_log_scale: f32,
}

impl Default for OutputScaling {
    fn default() -> Self {
        Self {
            pose_form: PoseForm::AxisAngle,
            pose: 1.0,
            betas: 1.0,
            angles: AngleForm::Bounded { max: [std::f32::consts::PI; 3] },
            trans: 1.0,
            focal_nominal: 500.0,
            focal_log_scale: 0.5,
        }
    }
}

/// Full network configuration (stored in checkpoints). In a pipeline file every field may be
/// left out (defaults: [`NetConfig::new`] of [`Preset::Paper`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Compiled size.
    pub preset: Preset,
    /// Input channels and crop size.
    pub input: InputSpec,
    /// Output form and scaling.
    pub output: OutputScaling,
    /// LeakyReLU negative slope (dfdx's default 0.05; PyTorch's is 0.01).
    pub leaky_slope: f32,
    /// BatchNorm epsilon.
    pub bn_eps: f32,
    /// Weight of the new batch statistics in the running averages (PyTorch's 0.1).
    pub bn_momentum: f32,
    /// Seed of the weight initialisation.
    pub seed: u64,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self::new(Preset::Paper)
    }
}

impl NetConfig {
    /// Default settings for a preset.
    pub fn new(preset: Preset) -> Self {
        Self {
            preset,
            input: InputSpec::default(),
            output: OutputScaling::default(),
            leaky_slope: 0.05,
            bn_eps: 1e-5,
            bn_momentum: 0.1,
            seed: 0,
        }
    }

    /// Checks the settings; names the field that is wrong.
    pub fn validate(&self) -> Result<(), NetError> {
        let bad = |field: &'static str, message: String| Err(NetError::Config { field, message });
        if self.input.channels() == 0 {
            return bad("input", "no input channels (rgb = false, heatmaps = 0)".into());
        }
        // Bounds before anything is allocated: a checkpoint's metadata (or a pipeline) claiming
        // a huge input would otherwise allocate layers of that size.
        if self.input.heatmaps > MAX_HEATMAPS {
            return bad(
                "input.heatmaps",
                format!("{} is more than {MAX_HEATMAPS} heat maps", self.input.heatmaps),
            );
        }
        if self.input.size > MAX_INPUT_SIZE {
            return bad(
                "input.size",
                format!("{} px is more than {MAX_INPUT_SIZE} px", self.input.size),
            );
        }
        if self.input.size == 0 || !self.input.size.is_multiple_of(32) {
            return bad(
                "input.size",
                format!(
                    "{} is not a positive multiple of 32 (5 stride-2 convolutions)",
                    self.input.size
                ),
            );
        }
        let o = &self.output;
        let finite_pos = |v: f32| v.is_finite() && v > 0.0;
        if !(finite_pos(o.pose) && finite_pos(o.betas) && finite_pos(o.trans)) {
            return bad("output", "pose, betas and trans scales must be finite and > 0".into());
        }
        if !(finite_pos(o.focal_nominal) && finite_pos(o.focal_log_scale)) {
            return bad(
                "output.focal_nominal",
                "focal_nominal and focal_log_scale must be finite and > 0".into(),
            );
        }
        if let AngleForm::Bounded { max } = o.angles {
            if !max.iter().all(|m| finite_pos(*m)) {
                return bad("output.angles.max", format!("{max:?}: bounds must be finite and > 0"));
            }
        }
        if !(self.leaky_slope.is_finite() && self.leaky_slope > 0.0 && self.leaky_slope < 1.0) {
            return bad("leaky_slope", format!("{} is not in (0, 1)", self.leaky_slope));
        }
        if !(finite_pos(self.bn_eps)) {
            return bad("bn_eps", format!("{} is not > 0", self.bn_eps));
        }
        if !(self.bn_momentum.is_finite() && (0.0..=1.0).contains(&self.bn_momentum)) {
            return bad("bn_momentum", format!("{} is not in [0, 1]", self.bn_momentum));
        }
        Ok(())
    }
}

/// BatchNorm behaviour in a training or adaptation step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BnMode {
    /// Normalise with the batch's statistics (gradient flows through them) and update the
    /// running averages, as PyTorch's `train()` mode. Needs more than one value per channel.
    #[default]
    BatchStats,
    /// Normalise with the frozen running statistics (as at inference); they are not updated.
    Frozen,
}

/// Adam settings (PyTorch semantics; `weight_decay` is L2 added to the gradient).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator epsilon.
    pub eps: f32,
    /// L2 weight decay.
    pub weight_decay: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 1e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

impl AdamConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), NetError> {
        let ok = self.lr.is_finite()
            && self.lr >= 0.0
            && (0.0..1.0).contains(&self.beta1)
            && (0.0..1.0).contains(&self.beta2)
            && self.eps.is_finite()
            && self.eps > 0.0
            && self.weight_decay.is_finite()
            && self.weight_decay >= 0.0;
        if ok {
            Ok(())
        } else {
            Err(NetError::Config {
                field: "adam",
                message: format!(
                    "{self:?}: need lr >= 0, betas in [0, 1), eps > 0, weight_decay >= 0"
                ),
            })
        }
    }

    /// Step `t` (1 for the first) of the flat parameters `p` against the gradient `g`, with
    /// the moments `m` and `v` (same length; zeros before the first step): the network's own
    /// update kernel, for parameters that live outside a network (direct optimisation).
    ///
    /// ```
    /// let adam = mocap_net::AdamConfig { lr: 0.1, ..Default::default() };
    /// let (mut p, mut m, mut v) = (vec![1.0f32], vec![0.0], vec![0.0]);
    /// adam.step(&mut p, &[2.0], &mut m, &mut v, 1).unwrap();
    /// // The first bias-corrected step moves by lr in the gradient's sign.
    /// assert!((p[0] - 0.9).abs() < 1e-6);
    /// ```
    pub fn step(
        &self,
        p: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        t: u64,
    ) -> Result<(), NetError> {
        self.validate()?;
        if let Some(got) = [g.len(), m.len(), v.len()].into_iter().find(|&n| n != p.len()) {
            return Err(NetError::GradientLength { got, expected: p.len() });
        }
        let betas = (self.beta1, self.beta2);
        let lvl = crate::SimdLevel::active();
        crate::kernels::adam_update(
            lvl,
            p,
            g,
            m,
            v,
            self.lr,
            betas,
            self.eps,
            self.weight_decay,
            t,
        );
        Ok(())
    }
}

/// Plain or heavy-ball (momentum) gradient descent, as the paper adapts its network.
///
/// With velocity `u` (zero after [`crate::Regressor::reset_optimizer`]) each step is
/// `u <- momentum * u + g; p <- p - lr * u`, PyTorch's `SGD(momentum, dampening = 0)`; with
/// `momentum = 0` it is exactly `p <- p - lr * g` and the velocity is not touched. There is no
/// bias correction or per-weight scaling, so the rate that works is much larger than Adam's
/// (Adam's step is about `lr` whatever the gradient's size; SGD's is `lr * |g|`).
///
/// ```
/// use mocap_net::SgdConfig;
///
/// let sgd = SgdConfig { lr: 0.5, momentum: 0.5 };
/// let (mut p, mut u) = (vec![1.0f32, 2.0], vec![0.0f32; 2]);
/// sgd.step(&mut p, &[1.0, -2.0], &mut u)?;
/// assert_eq!((p.clone(), u.clone()), (vec![0.5, 3.0], vec![1.0, -2.0]));
/// sgd.step(&mut p, &[1.0, -2.0], &mut u)?; // u = 0.5 u + g, p -= 0.5 u
/// assert_eq!((p, u), (vec![-0.25, 4.5], vec![1.5, -3.0]));
/// # Ok::<(), mocap_net::NetError>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SgdConfig {
    /// Learning rate.
    pub lr: f32,
    /// Weight of the previous velocity, in `[0, 1)`; 0 is plain gradient descent.
    pub momentum: f32,
}

impl Default for SgdConfig {
    /// Plain gradient descent at rate 0.01.
    fn default() -> Self {
        Self { lr: 1e-2, momentum: 0.0 }
    }
}

impl SgdConfig {
    /// Checks the settings; names the field that is wrong.
    pub fn validate(&self) -> Result<(), NetError> {
        if !(self.lr.is_finite() && self.lr >= 0.0) {
            return Err(NetError::Config {
                field: "sgd.lr",
                message: format!("{} is not a finite rate >= 0", self.lr),
            });
        }
        if !(self.momentum.is_finite() && (0.0..1.0).contains(&self.momentum)) {
            return Err(NetError::Config {
                field: "sgd.momentum",
                message: format!(
                    "{} is not in [0, 1) (0: plain gradient descent; 0.9 is usual)",
                    self.momentum
                ),
            });
        }
        Ok(())
    }

    /// One step of the flat parameters `p` against the gradient `g`, with the velocity
    /// `velocity` (same length; zeros before the first step): the network's own update kernel,
    /// for parameters that live outside a network (direct optimisation).
    pub fn step(&self, p: &mut [f32], g: &[f32], velocity: &mut [f32]) -> Result<(), NetError> {
        self.validate()?;
        if g.len() != p.len() || velocity.len() != p.len() {
            return Err(NetError::GradientLength {
                got: if g.len() != p.len() { g.len() } else { velocity.len() },
                expected: p.len(),
            });
        }
        crate::kernels::sgd_update(crate::SimdLevel::active(), p, g, velocity, self);
        Ok(())
    }
}

/// The update rule of a step: [`AdamConfig`] or [`SgdConfig`]. The `apply_*` steps of
/// [`crate::Regressor`] take anything that converts into it, so `&AdamConfig` works as before.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Optimizer {
    /// Adam (PyTorch semantics).
    Adam(AdamConfig),
    /// Plain or heavy-ball gradient descent.
    Sgd(SgdConfig),
}

impl Default for Optimizer {
    fn default() -> Self {
        Optimizer::Adam(AdamConfig::default())
    }
}

impl Optimizer {
    /// The learning rate.
    pub fn lr(&self) -> f32 {
        match self {
            Optimizer::Adam(a) => a.lr,
            Optimizer::Sgd(s) => s.lr,
        }
    }
    /// The rule's name (`adam`, `sgd`).
    pub fn name(&self) -> &'static str {
        match self {
            Optimizer::Adam(_) => "adam",
            Optimizer::Sgd(_) => "sgd",
        }
    }
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), NetError> {
        match self {
            Optimizer::Adam(a) => a.validate(),
            Optimizer::Sgd(s) => s.validate(),
        }
    }
}

impl From<AdamConfig> for Optimizer {
    fn from(a: AdamConfig) -> Self {
        Optimizer::Adam(a)
    }
}
impl From<&AdamConfig> for Optimizer {
    fn from(a: &AdamConfig) -> Self {
        Optimizer::Adam(*a)
    }
}
impl From<SgdConfig> for Optimizer {
    fn from(s: SgdConfig) -> Self {
        Optimizer::Sgd(s)
    }
}
impl From<&SgdConfig> for Optimizer {
    fn from(s: &SgdConfig) -> Self {
        Optimizer::Sgd(*s)
    }
}
impl From<&Optimizer> for Optimizer {
    fn from(o: &Optimizer) -> Self {
        *o
    }
}
