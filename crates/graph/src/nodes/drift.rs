//! Regularisers against drift during test-time adaptation, beyond the paper's three losses:
//!
//! - [`Teacher`]: a frozen copy of the pretrained network (as in BOA's teacher), predicting
//!   once per frame (cached) and never updated;
//! - [`ParameterAnchor`]: a weighted squared error of the adapted predictions to a target
//!   (the teacher's predictions), per parameter group as the pretraining's supervision;
//! - [`TemporalSmoothness`]: a weighted squared difference of the predictions of the two
//!   frames of every consecutive pair of the step.
//!
//! ```ron
//! "teacher": (kind: Teacher(preset: Light, checkpoint: "@pretrain"), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),
//! "anchor": (kind: ParameterAnchor(weight: 0.1), inputs: { "params": "net.params", "target": "teacher.params" }),
//! "smooth": (kind: TemporalSmoothness(weight: 1.0), inputs: { "params": "net.params" }),
//! ```

use super::losses::{RotationLoss, SupervisionNode, SupervisionSettings, LOSS};
use super::predictors::{resolve_checkpoint, NetPreset, RegressorNode, HEATMAPS, IMAGE, PARAMS};
use super::{check_weight, FrameId, Node, Step};
use crate::error::{GraphError, ResultExt};
use crate::layout::{from_flat, to_flat, FLAT, FOCAL, GROUPS};
use crate::ports::{Grad, Grads, Inputs, Outputs, Port, PortType as T, Value};
use crate::registry::{BuildContext, Built, NodeDef, Role, SettingsProblem, Trainable};
use crate::sample::Params;
use mocap_camera::{chordal, euler_to_matrix};
use serde::Deserialize;
use std::collections::HashMap;
use std::path::PathBuf;

fn one() -> f32 {
    1.0
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`Teacher`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeacherSettings {
    /// The network preset (as the checkpoint's).
    pub preset: NetPreset,
    /// The checkpoint (`"@stage"` for a sibling run's).
    pub checkpoint: PathBuf,
}

/// A frozen network: the pretrained predictions, as a fixed predictor.
pub struct Teacher;

impl NodeDef for Teacher {
    type Settings = TeacherSettings;
    const NAME: &'static str = "Teacher";
    const DOC: &'static str = "A frozen network (the pretrained one): its predictions per frame, computed once and never updated.";
    const SETTINGS: &'static str =
        "`preset` (Paper, Light, Tiny), `checkpoint` (path, or `\"@stage\"` for a sibling run's)";
    const ROLE: Role = Role::Predictor(Trainable::Fixed);
    const INPUTS: &'static [Port] = &[IMAGE, HEATMAPS];
    const OUTPUTS: &'static [Port] = &[PARAMS];

    fn build(s: &TeacherSettings, ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        let path = resolve_checkpoint(&s.checkpoint, ctx.out);
        let net = mocap_net::Regressor::load(&path)
            .with_context(|| format!("loading the teacher checkpoint {}", path.display()))?;
        if net.config().input.size != ctx.crop {
            return Err(GraphError::Invalid(format!(
                "the teacher takes {} px crops but the source makes {} px crops",
                net.config().input.size,
                ctx.crop
            )));
        }
        Ok(Built::Node(Box::new(TeacherNode { net, cache: HashMap::new() })))
    }
}

/// The running teacher.
pub struct TeacherNode {
    net: mocap_net::Regressor,
    cache: HashMap<FrameId, Params>,
}

impl Node for TeacherNode {
    fn begin_sequence(&mut self, _seed: u64) -> Result<(), GraphError> {
        self.cache.clear();
        Ok(())
    }

    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        // Frozen BatchNorm: each frame's prediction is independent of the batch, so only the
        // frames not seen yet are run.
        let missing: Vec<usize> =
            (0..step.frames.len()).filter(|&i| !self.cache.contains_key(&step.frames[i])).collect();
        if !missing.is_empty() {
            let images = RegressorNode::images(inputs, |i| missing.contains(&i))?;
            let preds = self.net.infer(&images)?;
            for (&i, p) in missing.iter().zip(preds) {
                self.cache.insert(step.frames[i], p);
            }
        }
        let out = step.frames.iter().map(|f| self.cache[f].clone()).collect();
        Ok(vec![(PARAMS.name, Value::Params(out))])
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`ParameterAnchor`]: a weight, then a weight per parameter group (the
/// pretraining's defaults).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorSettings {
    /// Weight of the loss in the total.
    #[serde(default = "one")]
    pub weight: f32,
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
    #[serde(default = "small")]
    pub translation: f32,
    /// Focal length (as its logarithm).
    #[serde(default = "small")]
    pub focal: f32,
    /// How the rotations are compared (`Angles` by default; `Matrix`: the squared chordal
    /// distance, as [`ParameterSupervision`](super::losses::ParameterSupervision)'s).
    #[serde(default)]
    pub rotation: RotationLoss,
}

fn shape_weight() -> f32 {
    0.05
}
fn small() -> f32 {
    0.1
}

/// The target parameters (e.g. the teacher's), not differentiated.
pub const TARGET: Port = Port::required("target", T::Params);

/// An anchor of the adapted predictions to a target's.
pub struct ParameterAnchor;

impl NodeDef for ParameterAnchor {
    type Settings = AnchorSettings;
    const NAME: &'static str = "ParameterAnchor";
    const DOC: &'static str = "Weighted squared error of the parameters to a target's (e.g. a Teacher's predictions): an anchor against drift.";
    const SETTINGS: &'static str =
        "`weight`, group weights `pose`, `shape`, `angles`, `translation`, `focal`, `rotation` (Angles, Matrix; as ParameterSupervision)";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[PARAMS, TARGET];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &AnchorSettings) -> Result<(), SettingsProblem> {
        check_weight("weight", s.weight)?;
        let g = s;
        check_weight("pose", g.pose)?;
        check_weight("shape", g.shape)?;
        check_weight("angles", g.angles)?;
        check_weight("translation", g.translation)?;
        check_weight("focal", g.focal)
    }

    fn build(s: &AnchorSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        let g = s;
        let sup = SupervisionNode::new(&SupervisionSettings {
            pose: g.pose,
            shape: g.shape,
            angles: g.angles,
            translation: g.translation,
            focal: g.focal,
            rotation: g.rotation,
        });
        Ok(Built::Node(Box::new(AnchorNode { weight: s.weight, sup })))
    }
}

/// The running anchor.
pub struct AnchorNode {
    weight: f32,
    sup: SupervisionNode,
}

impl Node for AnchorNode {
    fn forward(
        &mut self,
        _step: &mut Step<'_>,
        inputs: &Inputs<'_>,
    ) -> Result<Outputs, GraphError> {
        let params = inputs.params(&PARAMS)?;
        let target = inputs.params(&TARGET)?;
        if target.len() != params.len() {
            return Err(GraphError::Input {
                port: TARGET.name,
                problem: "must hold one set of parameters per frame",
            });
        }
        let v = self.sup.eval(params, f64::from(self.weight), |i| Ok(&target[i]))?;
        Ok(vec![(LOSS.name, Value::Loss(v))])
    }

    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        Ok(vec![(PARAMS.name, Grad::Params(self.sup.gradient()))])
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`TemporalSmoothness`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmoothnessSettings {
    /// Weight of the loss in the total.
    #[serde(default = "one")]
    pub weight: f32,
    /// Weight of the body pose's squared change.
    #[serde(default = "one")]
    pub pose: f32,
    /// Weight of the camera angles' squared change (wrapped into (-pi, pi]).
    #[serde(default = "one")]
    pub angles: f32,
    /// Weight of the translation's squared change.
    #[serde(default)]
    pub translation: f32,
    /// How the rotation's change is measured: `Angles` (the default, the angles' wrapped
    /// differences) or `Matrix` (`|R_a - R_b|^2`, which does not jump where the Euler angles
    /// do), weighted by `angles`.
    #[serde(default)]
    pub rotation: RotationLoss,
}

/// Squared change of the predictions between consecutive frames.
pub struct TemporalSmoothness;

impl NodeDef for TemporalSmoothness {
    type Settings = SmoothnessSettings;
    const NAME: &'static str = "TemporalSmoothness";
    const DOC: &'static str =
        "Weighted squared change of pose, angles and translation between consecutive frames.";
    const SETTINGS: &'static str =
        "`weight`, `pose` (1), `angles` (1), `translation` (0), `rotation` (Angles, Matrix)";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[PARAMS];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &SmoothnessSettings) -> Result<(), SettingsProblem> {
        check_weight("weight", s.weight)?;
        check_weight("pose", s.pose)?;
        check_weight("angles", s.angles)?;
        check_weight("translation", s.translation)
    }

    fn build(s: &SmoothnessSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(SmoothnessNode { s: s.clone(), grad: Vec::new() })))
    }
}

/// The running smoothness term.
pub struct SmoothnessNode {
    s: SmoothnessSettings,
    grad: Vec<Params>,
}

/// `a - b` wrapped into (-pi, pi].
fn angle_diff(a: f32, b: f32) -> f32 {
    let two_pi = 2.0 * std::f32::consts::PI;
    let d = (a - b + std::f32::consts::PI).rem_euclid(two_pi) - std::f32::consts::PI;
    if d <= -std::f32::consts::PI {
        d + two_pi
    } else {
        d
    }
}

impl Node for SmoothnessNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let params = inputs.params(&PARAMS)?;
        let mut w = vec![0.0f32; FLAT];
        let matrix = self.s.rotation == RotationLoss::Matrix;
        w[GROUPS.pose.clone()].fill(self.s.pose);
        w[GROUPS.angles.clone()].fill(if matrix { 0.0 } else { self.s.angles });
        w[GROUPS.trans.clone()].fill(self.s.translation);
        let flat: Vec<Vec<f32>> = params.iter().map(to_flat).collect();
        let mut grad = vec![vec![0.0f32; FLAT]; params.len()];
        let n = step.pairs.len();
        let scale = if n == 0 { 0.0 } else { f64::from(self.s.weight) / n as f64 };
        let mut total = 0.0f64;
        // The matrices only when the rotation's change is measured on them.
        let rotations: Vec<_> = if matrix {
            params.iter().map(|p| euler_to_matrix(p.angles)).collect()
        } else {
            Vec::new()
        };
        let mut rotation_grad = vec![[[0.0f32; 3]; 3]; params.len()];
        for &(a, b) in step.pairs {
            if a >= flat.len() || b >= flat.len() {
                return Err(GraphError::Input {
                    port: PARAMS.name,
                    problem: "has fewer entries than the step's frame pairs index",
                });
            }
            if matrix && self.s.angles != 0.0 {
                let wr = self.s.angles;
                let (d, gr) = chordal(&rotations[a], &rotations[b]);
                total += f64::from(wr) * f64::from(d);
                let s = scale as f32 * wr;
                for (i, row) in gr.iter().enumerate() {
                    for (j, g) in row.iter().enumerate() {
                        rotation_grad[a][i][j] += s * g;
                        rotation_grad[b][i][j] -= s * g;
                    }
                }
            }
            for k in 0..FLAT {
                if w[k] == 0.0 {
                    continue;
                }
                let d = if GROUPS.angles.contains(&k) {
                    angle_diff(flat[a][k], flat[b][k])
                } else {
                    flat[a][k] - flat[b][k]
                };
                total += f64::from(w[k]) * f64::from(d) * f64::from(d);
                let g = (2.0 * scale) as f32 * w[k] * d;
                grad[a][k] += g;
                grad[b][k] -= g;
            }
        }
        self.grad = grad
            .iter()
            .zip(params)
            .zip(rotation_grad)
            .map(|((g, p), rg)| {
                let mut gp = from_flat(g);
                // No focal term; from_flat exponentiates the (zero) log-focal entry.
                gp.focal = g[FOCAL] / p.focal.max(1e-3);
                gp.rotation_grad = rg;
                gp
            })
            .collect();
        Ok(vec![(LOSS.name, Value::Loss(total * scale))])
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
