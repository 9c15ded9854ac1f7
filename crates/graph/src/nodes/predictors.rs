//! Predictor node kinds: the CNN regressor, free per-frame parameters, the ground truth. Each
//! produces the per-frame `params` the geometry consumes.

use super::{truth_params, Empty, FrameId, Mode, Node, Step};
use crate::error::{GraphError, ResultExt};
use crate::ports::{Grad, Grads, Inputs, Outputs, Port, PortType as T, Value};
use crate::registry::{BuildContext, Built, NodeDef, Role, Trainable};
use crate::sample::Params;
use mocap_net::{BnMode, NetConfig, TrainForward};
use serde::Deserialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The predicted parameters (every predictor's output).
pub const PARAMS: Port = Port::required("params", T::Params);

/// The file name of the regressor checkpoint a run leaves in `checkpoints/`.
pub const CHECKPOINT: &str = "regressor.safetensors";

/// Resolves a regressor checkpoint setting: `@run` names the checkpoint of the sibling run
/// folder `run` (next to this run's output folder; for a shard `DIR/shard-K-of-N`, next to
/// `DIR`); other paths are used as written.
pub fn resolve_checkpoint(setting: &Path, out: &Path) -> PathBuf {
    let s = setting.to_string_lossy();
    match s.strip_prefix('@') {
        Some(run) => {
            let parent = crate::shard::run_folder(out).parent().unwrap_or_else(|| Path::new("."));
            parent.join(run).join("checkpoints").join(CHECKPOINT)
        }
        None => setting.to_path_buf(),
    }
}

// ---------------------------------------------------------------------------------------------

/// Network size preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum NetPreset {
    /// The paper's network, base width 64.
    Paper,
    /// Base width 16, for quick runs.
    Light,
    /// Base width 2, for tests and smoke runs.
    Tiny,
}

/// The network crate's preset of a pipeline's preset setting.
fn preset_of(p: NetPreset) -> mocap_net::Preset {
    match p {
        NetPreset::Paper => mocap_net::Preset::Paper,
        NetPreset::Light => mocap_net::Preset::Light,
        NetPreset::Tiny => mocap_net::Preset::Tiny,
    }
}

/// The pipeline's preset setting of a network crate preset.
fn preset_setting(p: mocap_net::Preset) -> NetPreset {
    match p {
        mocap_net::Preset::Paper => NetPreset::Paper,
        mocap_net::Preset::Light => NetPreset::Light,
        mocap_net::Preset::Tiny => NetPreset::Tiny,
    }
}

/// Settings of [`Regressor`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegressorSettings {
    /// The compiled network preset.
    pub preset: NetPreset,
    /// Checkpoint to start from (the pretrained network for adaptation); `"@run"` names the
    /// checkpoint of a sibling run folder.
    #[serde(default)]
    pub checkpoint: Option<PathBuf>,
    /// The camera rotation's output form of a new network (`Angles` when unset). A checkpoint
    /// keeps the form it was trained with; naming another one is an error.
    #[serde(default)]
    pub rotation: Option<RotationOutput>,
}

/// How the regressor outputs the camera rotation (the global orientation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum RotationOutput {
    /// The three Euler angles, each as a (sin, cos) pair: the paper's output. Continuous in
    /// each angle, but the angles themselves jump at the gimbal, a body seen side-on.
    Angles,
    /// The rotation's first two columns (the continuous 6D form of Zhou et al. 2019): no
    /// singularity anywhere; losses on the rotation reach it through the matrix.
    SixD,
}

impl RotationOutput {
    fn angle_form(self) -> mocap_net::AngleForm {
        match self {
            RotationOutput::Angles => mocap_net::AngleForm::SinCos,
            RotationOutput::SixD => mocap_net::AngleForm::Rot6d,
        }
    }
}

/// The crops' RGB planes.
pub const IMAGE: Port = Port::required("image", T::Crop);
/// The crops' keypoint heat maps.
pub const HEATMAPS: Port = Port::required("heatmaps", T::Heatmaps);

/// The CNN regressor (Tung et al.'s network): RGB + keypoint heat maps in, parameters out.
pub struct Regressor;

impl NodeDef for Regressor {
    type Settings = RegressorSettings;
    const NAME: &'static str = "Regressor";
    const DOC: &'static str =
        "The CNN: crop RGB and keypoint heat maps in, SMPL and camera parameters out.";
    const SETTINGS: &'static str =
        "`preset` (Paper, Light, Tiny), `checkpoint` (path, or `\"@stage\"` for a sibling run's), `rotation` of a new network (Angles: sin/cos Euler angles, the default; SixD: the continuous 6D form)";
    const ROLE: Role = Role::Predictor(Trainable::Network);
    const INPUTS: &'static [Port] = &[IMAGE, HEATMAPS];
    const OUTPUTS: &'static [Port] = &[PARAMS];

    fn build(s: &RegressorSettings, ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        let ck = s.checkpoint.as_ref().map(|c| resolve_checkpoint(c, ctx.out));
        let node = RegressorNode::new(s, ck, ctx.crop, ctx.seed, &ctx.out.join("checkpoints"))?;
        Ok(Built::Node(Box::new(node)))
    }
}

/// The running regressor.
pub struct RegressorNode {
    net: mocap_net::Regressor,
    /// Weights to return to before each sequence (adaptation restarts from the pretrained net).
    initial: Option<PathBuf>,
    pending: Option<TrainForward>,
}

impl RegressorNode {
    /// Builds or loads the network; saves the initial weights into `scratch`.
    pub fn new(
        s: &RegressorSettings,
        checkpoint: Option<PathBuf>,
        input_size: usize,
        seed: u64,
        scratch: &Path,
    ) -> Result<Self, GraphError> {
        let net = match &checkpoint {
            Some(path) => mocap_net::Regressor::load(path)
                .with_context(|| format!("loading the regressor checkpoint {}", path.display()))?,
            None => {
                let mut cfg = NetConfig::new(preset_of(s.preset));
                cfg.input.size = input_size;
                cfg.input.heatmaps = crate::sample::HEATMAPS;
                cfg.seed = seed;
                // Upright people have a ~ pi: an unbounded angle form avoids tanh's bound there.
                cfg.output.angles = s.rotation.unwrap_or(RotationOutput::Angles).angle_form();
                cfg.output.focal_nominal = 300.0;
                mocap_net::Regressor::new(cfg).context("building the regressor")?
            }
        };
        let wanted = preset_of(s.preset);
        if let Some(path) = &checkpoint {
            if net.config().preset != wanted {
                return Err(GraphError::Invalid(format!(
                    "the regressor is set to preset {:?} but its checkpoint {} holds preset {:?} \
                     (set `preset: {:?}` or name a {:?} checkpoint)",
                    s.preset,
                    path.display(),
                    preset_setting(net.config().preset),
                    preset_setting(net.config().preset),
                    s.preset
                )));
            }
        }
        if let (Some(path), Some(form)) = (&checkpoint, s.rotation) {
            let held = net.config().output.angles;
            if held != form.angle_form() {
                return Err(GraphError::Invalid(format!(
                    "the regressor is set to `rotation: {form:?}` but its checkpoint {} holds \
                     the rotation form {held:?} (leave `rotation` out to use the checkpoint's)",
                    path.display()
                )));
            }
        }
        if net.config().input.size != input_size {
            return Err(GraphError::Invalid(format!(
                "the regressor takes {} px crops but the source makes {} px crops (set the \
                 source's `crop`: `crop: {}` for SyntheticSequences and SurrealClips, \
                 `crop: (size: {})` for VideoFolder)",
                net.config().input.size,
                input_size,
                net.config().input.size,
                net.config().input.size
            )));
        }
        let initial = match checkpoint {
            Some(p) => Some(p),
            None => {
                std::fs::create_dir_all(scratch)
                    .map_err(|e| GraphError::io("creating", scratch, e))?;
                let p = scratch.join("initial.safetensors");
                net.save(&p).context("saving the initial weights")?;
                Some(p)
            }
        };
        Ok(Self { net, initial, pending: None })
    }

    /// The network input of the batch entries `take` selects: per crop its RGB planes, then
    /// its heat maps.
    pub(crate) fn images(
        inputs: &Inputs<'_>,
        take: impl Fn(usize) -> bool,
    ) -> Result<Vec<f32>, GraphError> {
        let crops = inputs.crops(&IMAGE)?;
        let maps = inputs.heatmaps(&HEATMAPS)?;
        let mut v = Vec::new();
        for (i, (c, h)) in crops.iter().zip(maps).enumerate() {
            if take(i) {
                v.extend_from_slice(&c.rgb);
                v.extend_from_slice(h);
            }
        }
        Ok(v)
    }
}

impl Node for RegressorNode {
    fn begin_sequence(&mut self, _seed: u64) -> Result<(), GraphError> {
        if let Some(p) = &self.initial {
            self.net.load_weights(p).context("restoring the regressor's initial weights")?;
        }
        self.net.reset_optimizer();
        Ok(())
    }

    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let images = Self::images(inputs, |_| true)?;
        let preds = match step.mode {
            Mode::Train | Mode::Adapt => {
                let bn = if step.mode == Mode::Train { BnMode::BatchStats } else { step.bn };
                let fwd = self.net.forward_train(&images, bn)?;
                let p = fwd.predictions().to_vec();
                self.pending = Some(fwd);
                p
            }
            Mode::Optimize | Mode::Evaluate => self.net.infer(&images)?,
        };
        Ok(vec![(PARAMS.name, Value::Params(preds))])
    }

    fn backward(
        &mut self,
        step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        let (Some(Grad::Params(g)), Some(fwd)) = (grads.get(PARAMS.name), self.pending.take())
        else {
            return Ok(Vec::new());
        };
        self.net.apply_gradients(fwd, g, step.optimizer)?;
        Ok(Vec::new())
    }

    fn regressor(&mut self) -> Option<&mut mocap_net::Regressor> {
        Some(&mut self.net)
    }
}

// ---------------------------------------------------------------------------------------------

/// How free parameters start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum FreeInit {
    /// Random pose and camera.
    #[default]
    Random,
    /// Ground-truth camera rotation.
    GtRotation,
    /// Ground-truth camera rotation and translation.
    GtRotationTranslation,
    /// Every parameter from the ground truth (to test where a loss's minimum lies: with exact
    /// evidence, optimising from the truth should stay there).
    GroundTruth,
}

/// Settings of [`FreeParameters`].
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FreeParametersSettings {
    /// Initialisation.
    #[serde(default)]
    pub init: FreeInit,
}

/// The crops (their size sets the initial focal length).
pub const CROP: Port = Port::required("crop", T::Crop);
/// The ground truth, for the `Gt*` initialisations.
pub const GT_OPT: Port = Port::optional("gt", T::GroundTruth);

/// Free per-frame parameters, for direct optimisation.
pub struct FreeParameters;

impl NodeDef for FreeParameters {
    type Settings = FreeParametersSettings;
    const NAME: &'static str = "FreeParameters";
    const DOC: &'static str =
        "Free per-frame parameters, optimised directly (the Optimize schedule).";
    const SETTINGS: &'static str = "`init` (Random, GtRotation, GtRotationTranslation, GroundTruth: every parameter, to test where a loss's minimum lies)";
    const ROLE: Role = Role::Predictor(Trainable::Free);
    const INPUTS: &'static [Port] = &[CROP, GT_OPT];
    const OUTPUTS: &'static [Port] = &[PARAMS];

    fn build(s: &FreeParametersSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(FreeParametersNode::new(s))))
    }
}

/// Optimiser state of one flat parameter vector: Adam's moments, or SGD's velocity in `m`.
///
/// Both rules run the network's own update kernels ([`mocap_net::AdamConfig::step`], PyTorch
/// semantics with L2 `weight_decay` added to the gradient; [`mocap_net::SgdConfig::step`]).
#[derive(Debug, Clone)]
struct OptimizerState {
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
}

impl OptimizerState {
    fn new(n: usize) -> Self {
        Self { m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    /// One step of `x` against the gradient `g` with `opt` (the network's update kernels).
    fn step(
        &mut self,
        opt: &mocap_net::Optimizer,
        x: &mut [f32],
        g: &[f32],
    ) -> Result<(), GraphError> {
        match opt {
            mocap_net::Optimizer::Adam(a) => {
                self.t += 1;
                a.step(x, g, &mut self.m, &mut self.v, self.t)?
            }
            mocap_net::Optimizer::Sgd(s) => s.step(x, g, &mut self.m)?,
        }
        Ok(())
    }
}

use crate::layout::{from_flat, to_flat, FLAT, FOCAL, GROUPS};

/// The running free parameters: per frame, the flat parameters and their optimiser state, made
/// on the first step that sees the frame.
pub struct FreeParametersNode {
    init: FreeInit,
    yaw: f32,
    frames: HashMap<usize, (Vec<f32>, OptimizerState)>,
}

impl FreeParametersNode {
    /// A node with its initialisation mode.
    pub fn new(s: &FreeParametersSettings) -> Self {
        Self { init: s.init, yaw: 0.0, frames: HashMap::new() }
    }

    fn initial(&self, size: usize, truth: Option<&Params>) -> Params {
        // A person filling 1 / 1.25 of the crop, 1.7 m tall, at the model depth 5 m.
        let mut p = Params::zeros(5.0 * size as f32 / (1.25 * 1.7));
        p.angles = [std::f32::consts::PI, self.yaw, 0.0];
        if let Some(t) = truth {
            p.angles = t.angles;
            if self.init == FreeInit::GtRotationTranslation {
                p.trans = t.trans;
                p.focal = t.focal;
            }
            if self.init == FreeInit::GroundTruth {
                p = t.clone();
            }
        }
        p
    }
}

impl Node for FreeParametersNode {
    fn begin_sequence(&mut self, seed: u64) -> Result<(), GraphError> {
        self.frames.clear();
        let mut rng = mocap_data::rng::Rng::new(seed ^ 0x4652_4545);
        // One random yaw per sequence, upright (a = pi), as a person standing in view.
        self.yaw = rng.uniform(-std::f32::consts::PI, std::f32::consts::PI);
        Ok(())
    }

    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let crops = inputs.crops(&CROP)?;
        let truth = inputs.truth_opt(&GT_OPT)?;
        let mut out = Vec::with_capacity(step.frames.len());
        for (i, f) in step.frames.iter().enumerate() {
            if !self.frames.contains_key(&f.frame) {
                let t = match (self.init, truth) {
                    (FreeInit::Random, _) => None,
                    (_, Some(truth)) => Some(
                        truth_params(truth, step.frames, i)
                            .context("FreeParameters with a ground-truth initialisation")?,
                    ),
                    (_, None) => {
                        return Err(GraphError::Input {
                            port: GT_OPT.name,
                            problem: "must be connected for a ground-truth initialisation",
                        })
                    }
                };
                let size = crops.get(i).map_or(0, |c| c.crop.size as usize);
                let flat = to_flat(&self.initial(size, t));
                self.frames.insert(f.frame, (flat, OptimizerState::new(FLAT)));
            }
            let (flat, _) = &self.frames[&f.frame];
            out.push(from_flat(flat));
        }
        Ok(vec![(PARAMS.name, Value::Params(out))])
    }

    fn backward(
        &mut self,
        step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        if step.mode != Mode::Optimize {
            return Ok(Vec::new());
        }
        let Some(Grad::Params(g)) = grads.get(PARAMS.name) else { return Ok(Vec::new()) };
        for (f, gp) in step.frames.iter().zip(g) {
            let Some((flat, st)) = self.frames.get_mut(&f.frame) else { continue };
            // The free rotation is the three angles: the matrix gradient goes through R(angles).
            let mut gp = gp.clone();
            let a = &flat[GROUPS.angles.clone()];
            gp.fold_rotation_grad([a[0], a[1], a[2]]);
            let focal = gp.focal;
            let mut gf = to_flat(&Params { focal: 1.0, ..gp });
            // d / d ln f = f d / d f.
            gf[FOCAL] = focal * flat[FOCAL].exp();
            if gf.iter().any(|v| !v.is_finite()) {
                return Err(GraphError::Frame {
                    sequence: f.sequence,
                    frame: f.frame,
                    problem: "non-finite gradient of the free parameters".into(),
                });
            }
            st.step(&step.optimizer, flat, &gf)?;
        }
        Ok(Vec::new())
    }
}

// ---------------------------------------------------------------------------------------------

/// The source's ground truth.
pub const GT: Port = Port::required("gt", T::GroundTruth);

/// The ground-truth parameters of the source, as a predictor (to check the geometry and the
/// losses' minima).
pub struct GroundTruth;

impl NodeDef for GroundTruth {
    type Settings = Empty;
    const NAME: &'static str = "GroundTruth";
    const DOC: &'static str = "The source's ground-truth parameters, as a predictor.";
    const ROLE: Role = Role::Predictor(Trainable::Fixed);
    const INPUTS: &'static [Port] = &[GT];
    const OUTPUTS: &'static [Port] = &[PARAMS];

    fn build(_: &Empty, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(GroundTruthNode)))
    }
}

/// The running ground-truth predictor.
pub struct GroundTruthNode;

impl Node for GroundTruthNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let truth = inputs.truth(&GT)?;
        let p = (0..step.frames.len())
            .map(|i| truth_params(truth, step.frames, i).cloned())
            .collect::<Result<_, _>>()?;
        Ok(vec![(PARAMS.name, Value::Params(p))])
    }
}

/// Frame ids of a batch (for tests and tools that drive nodes directly).
pub fn frame_ids(n: usize) -> Vec<FrameId> {
    (0..n).map(|frame| FrameId { sequence: 0, frame }).collect()
}
