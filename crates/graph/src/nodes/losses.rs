//! Loss node kinds: keypoint re-projection, segmentation (Chamfer), motion (optical flow) and
//! supervised parameter regression. Each outputs one weighted scalar `loss` and, backwards,
//! its gradient with respect to its differentiable input.

use super::{check_weight, truth_frame, truth_params, Node, Step};
use crate::error::{GraphError, ResultExt};
use crate::layout::{from_flat, to_flat, FLAT, FOCAL, GROUPS};
use crate::ports::{Grad, Grads, Inputs, Outputs, Port, PortType as T, Value};
use crate::registry::{BuildContext, Built, NodeDef, Role, SettingsProblem};
use crate::sample::{add_params, Params};
use mocap_camera::{chordal, euler_to_matrix};
use mocap_losses::{
    GroupWeights, KeypointLoss as KeypointObjective, MotionLoss as MotionObjective,
    ParameterSupervision as SupervisionObjective, PointSupervision as PointObjective, Reduction,
    SegmentationLoss as SegmentationObjective, SegmentationTarget, SegmentationWorkspace,
};
use mocap_types::{FlowField, Mask};
use serde::Deserialize;
use std::collections::HashMap;
use std::sync::Arc;

/// The weighted loss (every loss kind's output).
pub const LOSS: Port = Port::required("loss", T::Loss);

fn one() -> f32 {
    1.0
}
fn half() -> f32 {
    0.5
}
fn yes() -> bool {
    true
}
fn shape_weight() -> f32 {
    0.05
}
fn translation_weight() -> f32 {
    0.1
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`KeypointLoss`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointLossSettings {
    /// Weight of the loss in the total.
    #[serde(default = "one")]
    pub weight: f32,
}

/// Projected joints.
pub const JOINTS2D: Port = Port::required("joints2d", T::Points2d);
/// 2D keypoints with confidences.
pub const KEYPOINTS: Port = Port::required("keypoints", T::Keypoints);

/// Confidence-weighted keypoint re-projection loss (the paper's keypoint term).
pub struct KeypointLoss;

impl NodeDef for KeypointLoss {
    type Settings = KeypointLossSettings;
    const NAME: &'static str = "KeypointLoss";
    const DOC: &'static str =
        "Confidence-weighted squared distance of projected joints to keypoints.";
    const SETTINGS: &'static str = "`weight`";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[JOINTS2D, KEYPOINTS];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &KeypointLossSettings) -> Result<(), SettingsProblem> {
        check_weight("weight", s.weight)
    }

    fn build(s: &KeypointLossSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(KeypointLossNode { weight: s.weight })))
    }
}

/// The running keypoint loss.
pub struct KeypointLossNode {
    weight: f32,
}

impl KeypointLossNode {
    fn eval(&self, inputs: &Inputs<'_>) -> Result<(f64, Vec<[f32; 2]>), GraphError> {
        let (per, pts) = inputs.points2(&JOINTS2D)?;
        let keypoints = inputs.keypoints(&KEYPOINTS)?;
        let loss = KeypointObjective { reduction: Reduction::Mean };
        let b = keypoints.len().max(1) as f64;
        let mut grad = vec![[0.0f32; 2]; pts.len()];
        let mut total = 0.0;
        for (i, kp) in keypoints.iter().enumerate() {
            let r = i * per..(i + 1) * per;
            let n = per.min(kp.len());
            let kp = if kp.len() == n {
                kp.clone()
            } else {
                mocap_types::Keypoints2d::new(
                    kp.points()[..n].to_vec(),
                    kp.confidences()[..n].to_vec(),
                )?
            };
            let g = &mut grad[r.clone()][..n];
            let v = loss.value_and_grad(&pts[r.clone()][..n], &kp, g)?;
            total += v;
        }
        let w = f64::from(self.weight) / b;
        let gs = w as f32;
        grad.iter_mut().for_each(|g| (0..2).for_each(|k| g[k] *= gs));
        Ok((total * w, grad))
    }
}

impl Node for KeypointLossNode {
    fn forward(
        &mut self,
        _step: &mut Step<'_>,
        inputs: &Inputs<'_>,
    ) -> Result<Outputs, GraphError> {
        let (v, _) = self.eval(inputs)?;
        Ok(vec![(LOSS.name, Value::Loss(v))])
    }
    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        let (_, g) = self.eval(inputs)?;
        Ok(vec![(JOINTS2D.name, Grad::Points2(g))])
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`SegmentationLoss`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentationLossSettings {
    /// Weight of the loss in the total.
    #[serde(default = "one")]
    pub weight: f32,
    /// Blend of the two Chamfer terms: `alpha * over + (1 - alpha) * under`.
    #[serde(default = "half")]
    pub alpha: f32,
    /// Resolution scale of the mask (the paper uses 0.5).
    #[serde(default = "half")]
    pub scale: f32,
    /// Use only visible vertices for the over-coverage term.
    #[serde(default)]
    pub visible_only: bool,
    /// Truncated (robust) Chamfer: cap every squared distance at `truncate^2` (pixels of the
    /// full image), so that parts of a noisy mask far from the body, and vertices far from
    /// it, stop pulling (`mocap_losses::SegmentationLoss::value_and_grad_truncated`).
    #[serde(default)]
    pub truncate: Option<f32>,
}

/// Projected vertices.
pub const VERTICES2D: Port = Port::required("vertices2d", T::Points2d);
/// Foreground masks.
pub const MASK: Port = Port::required("mask", T::Mask);
/// Per-vertex visibility (used with `visible_only`).
pub const VISIBLE_OPT: Port = Port::optional("visible", T::Visibility);

/// Two-way Chamfer distance between projected vertices and the foreground mask (the paper's
/// segmentation term).
pub struct SegmentationLoss;

impl NodeDef for SegmentationLoss {
    type Settings = SegmentationLossSettings;
    const NAME: &'static str = "SegmentationLoss";
    const DOC: &'static str = "Two-way Chamfer distance of projected vertices and the mask.";
    const SETTINGS: &'static str = "`weight`, `alpha` (over vs under coverage), `scale` (0.5 = half resolution), `visible_only` (both Chamfer terms over the visible vertices only), `truncate: Some(px)` (robust Chamfer: squared distances capped at px^2)";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[VERTICES2D, MASK, VISIBLE_OPT];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &SegmentationLossSettings) -> Result<(), SettingsProblem> {
        check_weight("weight", s.weight)?;
        if !(0.0..=1.0).contains(&s.alpha) {
            return Err(SettingsProblem::new(
                "alpha",
                format!("must be in [0, 1], got {}", s.alpha),
            ));
        }
        if !(s.scale >= MIN_MASK_SCALE && s.scale <= 1.0) {
            return Err(SettingsProblem::new(
                "scale",
                format!(
                    "must be in [{MIN_MASK_SCALE}, 1], got {} (below 1/32 a 320 x 240 mask \
                     shrinks to a few pixels and the loss stays 0)",
                    s.scale
                ),
            ));
        }
        if let Some(t) = s.truncate {
            if !(t.is_finite() && t > 0.0) {
                return Err(SettingsProblem::new(
                    "truncate",
                    format!("must be a finite distance > 0 in pixels, got {t}"),
                ));
            }
        }
        Ok(())
    }

    fn build(s: &SegmentationLossSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(SegmentationLossNode::new(s))))
    }
}

/// The smallest mask scale of a [`SegmentationLoss`]: 1/32.
pub const MIN_MASK_SCALE: f32 = 1.0 / 32.0;

/// The running segmentation loss (caches each frame's distance transforms).
pub struct SegmentationLossNode {
    s: SegmentationLossSettings,
    targets: HashMap<(usize, usize), SegmentationTarget>,
    ws: SegmentationWorkspace,
    grad: Vec<[f32; 2]>,
}

impl SegmentationLossNode {
    /// From settings.
    pub fn new(s: &SegmentationLossSettings) -> Self {
        Self {
            s: s.clone(),
            targets: HashMap::new(),
            ws: SegmentationWorkspace::new(),
            grad: Vec::new(),
        }
    }
}

impl Node for SegmentationLossNode {
    fn begin_sequence(&mut self, _seed: u64) -> Result<(), GraphError> {
        self.targets.clear();
        Ok(())
    }

    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let (per, pts) = inputs.points2(&VERTICES2D)?;
        let masks = inputs.masks(&MASK)?;
        let vis = if self.s.visible_only { inputs.visible_opt(&VISIBLE_OPT)? } else { None };
        let factor = (1.0 / self.s.scale).round().max(1.0) as u32;
        let loss = SegmentationObjective {
            over_weight: self.s.alpha,
            under_weight: 1.0 - self.s.alpha,
            reduction: Reduction::Mean,
        };
        let b = step.frames.len().max(1) as f64;
        self.grad.clear();
        self.grad.resize(pts.len(), [0.0; 2]);
        let mut total = 0.0;
        for (i, (f, mask)) in step.frames.iter().zip(masks).enumerate() {
            let Some(mask) = mask else { continue };
            let key = (f.sequence, f.frame);
            let target = match self.targets.entry(key) {
                std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::hash_map::Entry::Vacant(e) => {
                    e.insert(SegmentationTarget::new(mask, factor)?)
                }
            };
            let r = i * per..(i + 1) * per;
            let sel = vis.map(|(pv, v)| &v[i * pv..(i + 1) * pv]);
            let v = match self.s.truncate {
                Some(t) => loss.value_and_grad_truncated(
                    target,
                    &pts[r.clone()],
                    sel,
                    t,
                    &mut self.grad[r],
                    &mut self.ws,
                )?,
                None => loss.value_and_grad(
                    target,
                    &pts[r.clone()],
                    sel,
                    &mut self.grad[r],
                    &mut self.ws,
                )?,
            };
            total += v.total;
        }
        if self.targets.len() > 4096 {
            self.targets.clear();
        }
        let w = f64::from(self.s.weight) / b;
        let gs = w as f32;
        self.grad.iter_mut().for_each(|g| (0..2).for_each(|k| g[k] *= gs));
        Ok(vec![(LOSS.name, Value::Loss(total * w))])
    }

    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        Ok(vec![(VERTICES2D.name, Grad::Points2(self.grad.clone()))])
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`MotionLoss`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionLossSettings {
    /// Weight of the loss in the total.
    #[serde(default = "one")]
    pub weight: f32,
    /// Back-propagate through the flow sample's position (the exact gradient of the loss,
    /// `-(s + J^T s) / N` at frame t). `false` treats the sampled flow as a constant target
    /// (`-s / N`): the flow image's spatial derivative `J` is large and meaningless at the
    /// silhouette, where the person's flow meets the background's.
    #[serde(default = "yes")]
    pub flow_gradient: bool,
    /// The penalty of each residual component: `L1` (the paper's) or `Huber(delta)`, whose
    /// gradient shrinks below `delta` pixels instead of keeping its size.
    #[serde(default)]
    pub penalty: MotionPenalty,
}

/// The penalty of [`MotionLoss`]'s residuals (`mocap_losses::Penalty`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub enum MotionPenalty {
    /// `|r|`, the paper's L1.
    #[default]
    L1,
    /// Huber with this threshold in pixels.
    Huber(f32),
}

impl MotionPenalty {
    fn objective(self) -> mocap_losses::Penalty {
        match self {
            MotionPenalty::L1 => mocap_losses::Penalty::L1,
            MotionPenalty::Huber(d) => mocap_losses::Penalty::Huber(d),
        }
    }
}

/// Optical flow from each frame to the next.
pub const FLOW: Port = Port::required("flow", T::Flow);
/// Per-vertex visibility (only visible vertices count).
pub const VISIBLE: Port = Port::required("visible", T::Visibility);
/// Foreground masks: restrict the flow to the person.
pub const MASK_OPT: Port = Port::optional("mask", T::Mask);

/// L1 distance between the projected motion of visible vertices and the optical flow (the
/// paper's motion term).
///
/// With a `mask` input, the flow of frame t is restricted to its mask's foreground (background
/// pixels count as unknown flow), so a vertex whose bilinear flow sample touches the background
/// is left out: at the silhouette the sample mixes the person's motion with the background's.
pub struct MotionLoss;

impl NodeDef for MotionLoss {
    type Settings = MotionLossSettings;
    const NAME: &'static str = "MotionLoss";
    const DOC: &'static str = "L1 distance of visible vertices' projected motion to the flow.";
    const SETTINGS: &'static str = "`weight`, `flow_gradient` (default true: back-propagate through the flow sample's position; false: the sampled flow is a constant target), `penalty` (L1, Huber(px)); with `mask`, the flow is restricted to the mask's foreground";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[VERTICES2D, FLOW, VISIBLE, MASK_OPT];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &MotionLossSettings) -> Result<(), SettingsProblem> {
        check_weight("weight", s.weight)?;
        if let MotionPenalty::Huber(d) = s.penalty {
            if !(d.is_finite() && d > 0.0) {
                return Err(SettingsProblem::new(
                    "penalty",
                    format!("the Huber threshold must be finite and > 0 pixels, got {d}"),
                ));
            }
        }
        Ok(())
    }

    fn build(s: &MotionLossSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(MotionLossNode::new(s))))
    }
}

/// The running motion loss (caches masked flow fields).
pub struct MotionLossNode {
    weight: f32,
    flow_gradient: bool,
    penalty: MotionPenalty,
    grad: Vec<[f32; 2]>,
    masked: HashMap<(usize, usize), Arc<FlowField>>,
}

impl MotionLossNode {
    /// From settings.
    pub fn new(s: &MotionLossSettings) -> Self {
        Self {
            weight: s.weight,
            flow_gradient: s.flow_gradient,
            penalty: s.penalty,
            grad: Vec::new(),
            masked: HashMap::new(),
        }
    }

    /// The flow of a frame, restricted to its mask's foreground when there is one.
    fn flow_of(
        &mut self,
        key: (usize, usize),
        flow: Option<&Arc<FlowField>>,
        mask: Option<&Arc<Mask>>,
    ) -> Result<Option<Arc<FlowField>>, GraphError> {
        let Some(flow) = flow else { return Ok(None) };
        let Some(mask) = mask else { return Ok(Some(flow.clone())) };
        if let Some(f) = self.masked.get(&key) {
            return Ok(Some(f.clone()));
        }
        let f =
            Arc::new(mask_flow(flow, mask).with_context(|| {
                format!("frame {} of sequence {}: masking the flow", key.1, key.0)
            })?);
        if self.masked.len() > 4096 {
            self.masked.clear();
        }
        self.masked.insert(key, f.clone());
        Ok(Some(f))
    }
}

/// `flow` with every background pixel of `mask` marked unknown.
pub fn mask_flow(flow: &FlowField, mask: &Mask) -> Result<FlowField, GraphError> {
    let (w, h) = (flow.width(), flow.height());
    if (mask.width(), mask.height()) != (w, h) {
        return Err(GraphError::Invalid(format!(
            "the mask is {}x{} but the flow {w}x{h}",
            mask.width(),
            mask.height()
        )));
    }
    let unknown = [2.0 * mocap_losses::UNKNOWN_FLOW; 2];
    let data = flow
        .as_slice()
        .iter()
        .enumerate()
        .map(|(k, &v)| if mask.is_foreground(k % w, k / w) { v } else { unknown })
        .collect();
    Ok(FlowField::new(w, h, data)?)
}

impl Node for MotionLossNode {
    fn begin_sequence(&mut self, _seed: u64) -> Result<(), GraphError> {
        self.masked.clear();
        Ok(())
    }

    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let (per, pts) = inputs.points2(&VERTICES2D)?;
        let flows = inputs.flows(&FLOW)?;
        let vis = inputs.visible_opt(&VISIBLE)?;
        let masks = inputs.masks_opt(&MASK_OPT)?;
        self.grad.clear();
        self.grad.resize(pts.len(), [0.0; 2]);
        let mut total = 0.0;
        let mut used = 0usize;
        let mut ga = vec![[0.0f32; 2]; per];
        let mut gb = vec![[0.0f32; 2]; per];
        for &(a, b) in step.pairs {
            let f = step.frames[a];
            let mask = masks.and_then(|m| m[a].as_ref());
            let Some(flow) = self.flow_of((f.sequence, f.frame), flows[a].as_ref(), mask)? else {
                continue;
            };
            let ra = a * per..(a + 1) * per;
            let rb = b * per..(b + 1) * per;
            let sel = vis.map(|(pv, v)| &v[a * pv..(a + 1) * pv]);
            let v = MotionObjective.value_and_grad_with(
                self.penalty.objective(),
                &pts[ra.clone()],
                &pts[rb.clone()],
                sel,
                &flow,
                &mut ga,
                &mut gb,
            )?;
            if !self.flow_gradient {
                // The flow sample as a constant target: d / d x(t) = -d / d x(t + 1).
                ga.iter_mut().zip(&gb).for_each(|(a, b)| *a = [-b[0], -b[1]]);
            }
            total += v.value;
            used += 1;
            for (d, g) in self.grad[ra].iter_mut().zip(&ga) {
                d[0] += g[0];
                d[1] += g[1];
            }
            for (d, g) in self.grad[rb].iter_mut().zip(&gb) {
                d[0] += g[0];
                d[1] += g[1];
            }
        }
        let w = if used == 0 { 0.0 } else { f64::from(self.weight) / used as f64 };
        let gs = w as f32;
        self.grad.iter_mut().for_each(|g| (0..2).for_each(|k| g[k] *= gs));
        Ok(vec![(LOSS.name, Value::Loss(total * w))])
    }

    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        Ok(vec![(VERTICES2D.name, Grad::Points2(self.grad.clone()))])
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`ParameterSupervision`]: a weight per parameter group.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisionSettings {
    /// Body pose.
    #[serde(default = "one")]
    pub pose: f32,
    /// Shape.
    #[serde(default = "shape_weight")]
    pub shape: f32,
    /// Camera angles.
    #[serde(default = "one")]
    pub angles: f32,
    /// Translation.
    #[serde(default = "translation_weight")]
    pub translation: f32,
    /// Focal length.
    #[serde(default = "translation_weight")]
    pub focal: f32,
    /// How the camera rotation (the global orientation) is compared; `Angles` by default.
    #[serde(default)]
    pub rotation: RotationLoss,
}

/// How [`ParameterSupervision`] compares the predicted camera rotation with the truth.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum RotationLoss {
    /// The squared differences of the three Euler angles (each difference wrapped into
    /// `(-pi, pi]`): the paper's regression. Its target jumps where the Euler decomposition
    /// does (a body turning past side-on), so a network regressing it averages across the jump.
    #[default]
    Angles,
    /// The squared chordal distance `|R_pred - R_true|^2` of the rotation matrices
    /// (`4 (1 - cos theta)` for the angle `theta` between them; about `2 theta^2` when small),
    /// times the `angles` weight: a function of the rotation alone, smooth everywhere.
    Matrix,
}

/// Predicted parameters.
pub const PARAMS: Port = Port::required("params", T::Params);
/// Ground truth.
pub const GT: Port = Port::required("gt", T::GroundTruth);

/// Supervised regression of the parameters (pretraining on synthetic data).
pub struct ParameterSupervision;

impl NodeDef for ParameterSupervision {
    type Settings = SupervisionSettings;
    const NAME: &'static str = "ParameterSupervision";
    const DOC: &'static str =
        "Weighted squared error of the parameters to the ground truth (pretraining).";
    const SETTINGS: &'static str = "`pose`, `shape`, `angles`, `translation`, `focal` weights; `rotation` (Angles: the Euler angles' squared differences, the default; Matrix: the squared chordal distance of the rotations)";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[PARAMS, GT];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &SupervisionSettings) -> Result<(), SettingsProblem> {
        check_weight("pose", s.pose)?;
        check_weight("shape", s.shape)?;
        check_weight("angles", s.angles)?;
        check_weight("translation", s.translation)?;
        check_weight("focal", s.focal)
    }

    fn build(s: &SupervisionSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(SupervisionNode::new(s))))
    }
}

/// Wraps an angle difference into (-pi, pi].
fn wrap(a: f32) -> f32 {
    let two_pi = 2.0 * std::f32::consts::PI;
    let mut x = (a + std::f32::consts::PI).rem_euclid(two_pi) - std::f32::consts::PI;
    if x <= -std::f32::consts::PI {
        x += two_pi;
    }
    x
}

/// The running supervision loss.
pub struct SupervisionNode {
    loss: SupervisionObjective,
    /// The `angles` weight of the chordal rotation term (`RotationLoss::Matrix`; the
    /// objective's own angle weight is then 0).
    chordal: Option<f32>,
    grad: Vec<Params>,
}

impl SupervisionNode {
    /// From settings: the paper's weights by default; sums within groups.
    pub fn new(s: &SupervisionSettings) -> Self {
        let chordal = (s.rotation == RotationLoss::Matrix).then_some(s.angles);
        let loss = SupervisionObjective {
            layout: crate::layout::LAYOUT,
            weights: GroupWeights {
                pose: s.pose,
                shape: s.shape,
                angles: if chordal.is_some() { 0.0 } else { s.angles },
                translation: s.translation,
                focal: s.focal,
            },
            reduction: Reduction::Sum,
        };
        Self { loss, chordal, grad: Vec::new() }
    }
}

impl SupervisionNode {
    /// The batch mean of the loss of `params` against `target(i)` per frame, times `scale`;
    /// its gradient (also times `scale`) is kept for [`Node::backward`].
    pub(crate) fn eval<'t>(
        &mut self,
        params: &[Params],
        scale: f64,
        target: impl Fn(usize) -> Result<&'t Params, GraphError>,
    ) -> Result<f64, GraphError> {
        let b = params.len().max(1) as f64;
        let mut total = 0.0;
        self.grad.clear();
        let mut g = vec![0.0f32; FLAT];
        for (i, p) in params.iter().enumerate() {
            let t = target(i)?;
            let pf = to_flat(p);
            let mut tf = to_flat(t);
            // Angles compared modulo 2 pi: the target nearest the prediction.
            for k in GROUPS.angles.clone() {
                tf[k] = pf[k] - wrap(pf[k] - tf[k]);
            }
            let v = self.loss.value_and_grad(&pf, &tf, &mut g)?;
            total += v.total;
            let mut gp = from_flat(&g);
            gp.focal = g[FOCAL] / p.focal.max(1e-3);
            if let Some(w) = self.chordal {
                // |R - T|^2 and its gradient with respect to the matrix, which the predictor
                // chains through its own rotation form.
                let (d, gr) = chordal(&euler_to_matrix(p.angles), &euler_to_matrix(t.angles));
                gp.rotation_grad = gr.map(|row| row.map(|v| w * v));
                total += f64::from(w * d);
            }
            let s = (scale / b) as f32;
            let mut scaled = Params::zeros(0.0);
            add_params(&mut scaled, &gp, s);
            self.grad.push(scaled);
        }
        Ok(scale * total / b)
    }

    /// The gradient of the last [`SupervisionNode::eval`].
    pub(crate) fn gradient(&self) -> Vec<Params> {
        self.grad.clone()
    }
}

impl Node for SupervisionNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let params = inputs.params(&PARAMS)?;
        let truth = inputs.truth(&GT)?;
        let v = self.eval(params, 1.0, |i| truth_params(truth, step.frames, i))?;
        Ok(vec![(LOSS.name, Value::Loss(v))])
    }

    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        Ok(vec![(PARAMS.name, Grad::Params(self.grad.clone()))])
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`JointSupervision`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSupervisionSettings {
    /// Weight of the loss in the total.
    #[serde(default = "one")]
    pub weight: f32,
}

/// Camera-frame joints (the camera's `joints_cam`).
pub const JOINTS_CAM: Port = Port::required("joints", T::Joints);

/// Supervised regression of the 3D joints, pelvis aligned, in the camera's orientation.
pub struct JointSupervision;

impl NodeDef for JointSupervision {
    type Settings = JointSupervisionSettings;
    const NAME: &'static str = "JointSupervision";
    const DOC: &'static str = "Squared 3D joint error to the ground truth after aligning the pelvis, in the camera's orientation (pretraining; what per-joint error measures).";
    const SETTINGS: &'static str = "`weight`";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[JOINTS_CAM, GT];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &JointSupervisionSettings) -> Result<(), SettingsProblem> {
        check_weight("weight", s.weight)
    }

    fn build(s: &JointSupervisionSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(JointSupervisionNode { weight: s.weight, grad: Vec::new() })))
    }
}

/// The running joint supervision: `weight * mean over frames of mean over joints of
/// |(p_j - p_0) - (t_j - t_0)|^2` (metres squared; joint 0 is the pelvis).
pub struct JointSupervisionNode {
    weight: f32,
    grad: Vec<[f32; 3]>,
}

impl Node for JointSupervisionNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let (per, joints) = inputs.points3(&JOINTS_CAM)?;
        let truth = inputs.truth(&GT)?;
        let frames = step.frames.len();
        let scale = f64::from(self.weight) / frames.max(1) as f64;
        self.grad = vec![[0.0; 3]; joints.len()];
        let mut total = 0.0;
        for i in 0..frames {
            let t = &truth_frame(truth, step.frames, i)?.joints;
            let n = per.min(t.len());
            if n == 0 {
                continue;
            }
            let p = &joints[i * per..i * per + n];
            let rel = |x: &[[f32; 3]]| -> Vec<[f32; 3]> {
                x.iter().map(|q| [q[0] - x[0][0], q[1] - x[0][1], q[2] - x[0][2]]).collect()
            };
            let mut g = vec![[0.0f32; 3]; n];
            let v = PointObjective { reduction: Reduction::Mean }.value_and_grad(
                &rel(p),
                &rel(&t[..n]),
                &mut g,
            )?;
            total += scale * v;
            // p_0 enters every relative point with a minus sign.
            let root: [f32; 3] =
                g.iter().fold([0.0; 3], |a, x| [a[0] + x[0], a[1] + x[1], a[2] + x[2]]);
            let out = &mut self.grad[i * per..i * per + n];
            for (o, x) in out.iter_mut().zip(&g) {
                *o = x.map(|c| (scale * f64::from(c)) as f32);
            }
            (0..3).for_each(|k| out[0][k] -= (scale * f64::from(root[k])) as f32);
        }
        Ok(vec![(LOSS.name, Value::Loss(total))])
    }

    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        Ok(vec![(JOINTS_CAM.name, Grad::Points3(self.grad.clone()))])
    }
}
