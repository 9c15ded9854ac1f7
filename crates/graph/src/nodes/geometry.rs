//! Geometry node kinds: the SMPL body model, the perspective camera, ray-cast visibility.

use super::{Empty, Node, Step};
use crate::error::GraphError;
use crate::ports::{Grad, Grads, Inputs, Outputs, Port, PortType as T, Value};
use crate::registry::{BuildContext, Built, Facts, NodeDef, Role, SettingsProblem};
use crate::sample::Params;
use mocap_camera::{Camera as CameraModel, CameraParams, Projection as CamProjection};
use mocap_smpl::{ForwardInput, Pose, Workspace};
use mocap_types::Crop;
use serde::Deserialize;
use std::path::PathBuf;

/// Predicted parameters.
pub const PARAMS: Port = Port::required("params", T::Params);
/// Body-frame vertices.
pub const VERTICES: Port = Port::optional("vertices", T::Vertices);
/// Body-frame joints.
pub const JOINTS: Port = Port::optional("joints", T::Joints);

// ---------------------------------------------------------------------------------------------

/// Settings of [`Smpl`].
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmplSettings {
    /// An SMPL `.npz` or `.pkl`; the built-in model when absent.
    #[serde(default)]
    pub model: Option<PathBuf>,
}

/// The SMPL body model: pose and shape to vertices and joints (root at identity; the camera
/// rotation stands in for the global orientation).
pub struct Smpl;

impl NodeDef for Smpl {
    type Settings = SmplSettings;
    const NAME: &'static str = "Smpl";
    const DOC: &'static str = "The SMPL body model: pose and shape to vertices and joints.";
    const SETTINGS: &'static str = "`model` (path; built-in when absent)";
    const ROLE: Role = Role::Transform;
    const INPUTS: &'static [Port] = &[PARAMS];
    const OUTPUTS: &'static [Port] = &[VERTICES, JOINTS];

    fn facts(s: &SmplSettings) -> Facts {
        Facts { body_model: s.model.clone(), ..Facts::default() }
    }

    fn build(_: &SmplSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(SmplNode::new())))
    }
}

/// The running body model (the pipeline's model comes with each step).
pub struct SmplNode {
    ws: Workspace,
    batch: usize,
}

impl SmplNode {
    /// A node with its workspace.
    pub fn new() -> Self {
        Self { ws: Workspace::new(), batch: 0 }
    }
}

impl Default for SmplNode {
    fn default() -> Self {
        Self::new()
    }
}

fn to_arrays3(flat: &[f32]) -> Vec<[f32; 3]> {
    flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

impl Node for SmplNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let params = inputs.params(&PARAMS)?;
        let nb = step.model.num_betas();
        let b = params.len();
        let mut betas = vec![0.0f32; b * nb];
        let mut pose = Vec::with_capacity(b * 69);
        for (i, p) in params.iter().enumerate() {
            for (k, v) in p.betas.iter().take(nb).enumerate() {
                betas[i * nb + k] = *v;
            }
            pose.extend_from_slice(&p.pose);
        }
        let out =
            step.model.forward(&ForwardInput::new(b, &betas, Pose::Body(&pose)), &mut self.ws)?;
        self.batch = b;
        Ok(vec![
            (
                VERTICES.name,
                Value::Points3 { per: out.num_vertices, data: to_arrays3(out.vertices) },
            ),
            (JOINTS.name, Value::Points3 { per: out.num_joints, data: to_arrays3(out.joints) }),
        ])
    }

    fn backward(
        &mut self,
        step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        let flat = |g: Option<&Grad>| -> Option<Vec<f32>> {
            match g {
                Some(Grad::Points3(p)) => Some(p.iter().flatten().copied().collect()),
                _ => None,
            }
        };
        let gv = flat(grads.get(VERTICES.name));
        let gj = flat(grads.get(JOINTS.name));
        if gv.is_none() && gj.is_none() {
            return Ok(Vec::new());
        }
        let nb = step.model.num_betas();
        let g = step.model.vjp(&mut self.ws, gv.as_deref(), gj.as_deref())?;
        let mut out = Vec::with_capacity(self.batch);
        for i in 0..self.batch {
            let mut p = Params::zeros(0.0);
            p.pose.copy_from_slice(&g.pose[i * 72 + 3..(i + 1) * 72]);
            for (k, v) in p.betas.iter_mut().enumerate().take(nb) {
                *v = g.betas[i * nb + k];
            }
            out.push(p);
        }
        Ok(vec![(PARAMS.name, Grad::Params(out))])
    }
}

// ---------------------------------------------------------------------------------------------

/// Which projection the camera uses.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub enum Projection {
    /// Fixed depth, predicted focal length (the paper's choice).
    FixedDepth(f32),
    /// Known focal length, predicted depth.
    KnownFocal(f32),
    /// Weak perspective.
    WeakPerspective,
}

impl Default for Projection {
    fn default() -> Self {
        Self::FixedDepth(5.0)
    }
}

/// Settings of [`Camera`].
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSettings {
    /// The projection.
    #[serde(default)]
    pub projection: Projection,
}

/// The crops: each frame's crop transform maps the crop camera into the full image.
pub const CROP: Port = Port::required("crop", T::Crop);
/// Projected vertices (full-image pixels).
pub const VERTICES2D: Port = Port::optional("vertices2d", T::Points2d);
/// Projected joints (full-image pixels).
pub const JOINTS2D: Port = Port::optional("joints2d", T::Points2d);
/// Vertices in the camera frame.
pub const VERTICES_CAM: Port = Port::optional("vertices_cam", T::Vertices);
/// Joints in the camera frame.
pub const JOINTS_CAM: Port = Port::optional("joints_cam", T::Joints);

/// The perspective camera: crop-frame parameters, full-image pixels out ([`CameraNode`]).
pub struct Camera;

impl NodeDef for Camera {
    type Settings = CameraSettings;
    const NAME: &'static str = "Camera";
    const DOC: &'static str =
        "The perspective camera: body points to full-image pixels and to the camera frame.";
    const SETTINGS: &'static str =
        "`projection` (FixedDepth(D), KnownFocal(F), WeakPerspective; see below)";
    const ROLE: Role = Role::Transform;
    const INPUTS: &'static [Port] = &[PARAMS, CROP, VERTICES, JOINTS];
    const OUTPUTS: &'static [Port] = &[VERTICES2D, JOINTS2D, VERTICES_CAM, JOINTS_CAM];

    fn validate(s: &CameraSettings) -> Result<(), SettingsProblem> {
        match s.projection {
            Projection::FixedDepth(d) if !(d.is_finite() && d > 0.0) => Err(SettingsProblem::new(
                "projection",
                format!("FixedDepth needs a positive depth in metres, got {d}"),
            )),
            Projection::KnownFocal(f) if !(f.is_finite() && f > 0.0) => Err(SettingsProblem::new(
                "projection",
                format!("KnownFocal needs a positive focal length in pixels, got {f}"),
            )),
            _ => Ok(()),
        }
    }

    fn facts(s: &CameraSettings) -> Facts {
        let (camera_depth, known_focal) = match s.projection {
            Projection::FixedDepth(d) => (d, None),
            Projection::KnownFocal(f) => (NOMINAL_DEPTH, Some(f)),
            Projection::WeakPerspective => (NOMINAL_DEPTH, None),
        };
        Facts { camera_depth: Some(camera_depth), known_focal, ..Facts::default() }
    }

    fn build(s: &CameraSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(CameraNode::new(s))))
    }
}

/// The running camera: crop-frame parameters, full-image pixels out.
///
/// - `FixedDepth(D)`: the body origin at depth `D`, the network's focal output `f` is the focal
///   length (crop pixels; the paper's model).
/// - `KnownFocal(F)`: the focal length is `F` (full-image pixels, the camera's own) and the
///   depth is free: the network's focal output `f` is read as a log-depth around the nominal
///   depth [`NOMINAL_DEPTH`], `D = NOMINAL_DEPTH * F_crop / f` (`F_crop` = `F` in crop pixels),
///   i.e. `ln D = ln (NOMINAL_DEPTH F_crop) - ln f`. With this choice the body origin projects
///   where it does under `FixedDepth(NOMINAL_DEPTH)` with focal `f` (only the perspective of the
///   body's own depth changes), so a network pretrained for the fixed depth carries over.
/// - `WeakPerspective`: `u = f X / D + c` at the reference depth 5 m.
pub struct CameraNode {
    projection: CamProjection,
    depth: f32,
    known_focal: Option<f32>,
}

/// The depth the `KnownFocal` camera's log-depth is centred on (metres; the `FixedDepth` default).
pub const NOMINAL_DEPTH: f32 = 5.0;

impl CameraNode {
    /// A camera node from its settings.
    pub fn new(s: &CameraSettings) -> Self {
        let (projection, depth, known_focal) = match s.projection {
            Projection::FixedDepth(d) => (CamProjection::FixedDepth, d, None),
            Projection::WeakPerspective => (CamProjection::WeakPerspective, 5.0, None),
            Projection::KnownFocal(f) => (CamProjection::FreeDepth, NOMINAL_DEPTH, Some(f)),
        };
        Self { projection, depth, known_focal }
    }

    /// The fixed (or, for `KnownFocal`, the nominal) depth.
    pub fn depth(&self) -> f32 {
        self.depth
    }

    /// The crop-pixel focal length and the depth of predicted parameters on a crop.
    pub fn focal_and_depth(&self, p: &Params, crop: &Crop) -> (f32, f32) {
        match self.known_focal {
            None => (p.focal, self.depth),
            Some(f) => {
                let fc = f * crop.scale();
                (fc, self.depth * fc / p.focal)
            }
        }
    }

    /// The full-image camera of predicted parameters on a crop.
    pub fn camera(&self, p: &Params, crop: &Crop) -> CameraModel {
        let c = 0.5 * (crop.size as f32 - 1.0);
        let (focal, depth) = self.focal_and_depth(p, crop);
        CameraModel {
            params: CameraParams { angles: p.angles, tx: p.trans[0], ty: p.trans[1], depth, focal },
            principal_point: [c, c],
            projection: self.projection,
        }
        .in_full_image(crop)
    }

    /// d loss / d (the parameters' focal output) from the camera's gradient.
    pub(crate) fn focal_grad(&self, g: &mocap_camera::CameraGrad, p: &Params, crop: &Crop) -> f32 {
        match self.known_focal {
            // focal_full = focal_crop / scale.
            None => g.focal / crop.scale(),
            // D = D0 F_crop / f: dD / df = -D / f.
            Some(_) => {
                let (_, depth) = self.focal_and_depth(p, crop);
                -g.depth * depth / p.focal
            }
        }
    }
}

const PROJECTED: [(Port, Port, Port); 2] =
    [(VERTICES2D, VERTICES_CAM, VERTICES), (JOINTS2D, JOINTS_CAM, JOINTS)];

impl Node for CameraNode {
    fn forward(
        &mut self,
        _step: &mut Step<'_>,
        inputs: &Inputs<'_>,
    ) -> Result<Outputs, GraphError> {
        let params = inputs.params(&PARAMS)?;
        let crops = inputs.crops(&CROP)?;
        let mut outs = Vec::new();
        for (port2d, port3d, port_in) in PROJECTED {
            let Some((per, pts)) = inputs.points3_opt(&port_in)? else { continue };
            let mut uv = Vec::with_capacity(pts.len());
            let mut cam = Vec::with_capacity(pts.len());
            for (i, (p, c)) in params.iter().zip(crops).enumerate() {
                let c = self.camera(p, &c.crop);
                let x = &pts[i * per..(i + 1) * per];
                uv.extend(c.project(x));
                cam.extend(x.iter().map(|&v| c.to_camera(v)));
            }
            outs.push((port2d.name, Value::Points2 { per, data: uv }));
            outs.push((port3d.name, Value::Points3 { per, data: cam }));
        }
        Ok(outs)
    }

    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        inputs: &Inputs<'_>,
        grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        let params = inputs.params(&PARAMS)?;
        let crops = inputs.crops(&CROP)?;
        let mut gp: Vec<Params> = params.iter().map(|_| Params::zeros(0.0)).collect();
        let mut out = Vec::new();
        let mut any = false;
        for (port2d, port3d, port_in) in PROJECTED {
            // Gradients may arrive on the pixels, on the camera-frame points, or on both.
            let g2 = match grads.get(port2d.name) {
                Some(Grad::Points2(g)) => Some(g),
                _ => None,
            };
            let gc = match grads.get(port3d.name) {
                Some(Grad::Points3(g)) => Some(g),
                _ => None,
            };
            if g2.is_none() && gc.is_none() {
                continue;
            }
            let (per, pts) = inputs.points3(&port_in)?;
            let mut g3 = vec![[0.0f32; 3]; pts.len()];
            let mut scratch = vec![[0.0f32; 3]; per];
            for (i, (p, c)) in params.iter().zip(crops).enumerate() {
                let cam = self.camera(p, &c.crop);
                let r = i * per..(i + 1) * per;
                let mut add = |g: mocap_camera::CameraGrad| {
                    let q = &mut gp[i];
                    // d loss / d R: each predictor chains it through its own rotation form.
                    for (a, b) in
                        q.rotation_grad.iter_mut().flatten().zip(g.rotation.iter().flatten())
                    {
                        *a += b;
                    }
                    q.trans[0] += g.tx;
                    q.trans[1] += g.ty;
                    q.focal += self.focal_grad(&g, p, &c.crop);
                };
                if let Some(g2) = g2 {
                    add(cam.vjp(&pts[r.clone()], &g2[r.clone()], Some(&mut g3[r.clone()]))?);
                }
                if let Some(gc) = gc {
                    add(cam.to_camera_vjp(&pts[r.clone()], &gc[r.clone()], Some(&mut scratch))?);
                    for (o, s) in g3[r].iter_mut().zip(&scratch) {
                        (0..3).for_each(|k| o[k] += s[k]);
                    }
                }
            }
            any = true;
            out.push((port_in.name, Grad::Points3(g3)));
        }
        if any {
            out.push((PARAMS.name, Grad::Params(gp)));
        }
        Ok(out)
    }
}

// ---------------------------------------------------------------------------------------------

/// Camera-frame vertices to test.
pub const VIS_VERTICES_CAM: Port = Port::required("vertices_cam", T::Vertices);
/// Per-vertex visibility.
pub const VISIBLE: Port = Port::optional("visible", T::Visibility);

/// Ray-cast vertex visibility (no gradient: a mask).
pub struct Visibility;

impl NodeDef for Visibility {
    type Settings = Empty;
    const NAME: &'static str = "Visibility";
    const DOC: &'static str = "Ray-cast per-vertex visibility of the camera-frame mesh.";
    const ROLE: Role = Role::Transform;
    const INPUTS: &'static [Port] = &[VIS_VERTICES_CAM];
    const OUTPUTS: &'static [Port] = &[VISIBLE];

    fn build(_: &Empty, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(VisibilityNode::default())))
    }
}

/// The running visibility node. Keeps one BVH per batch slot between steps
/// ([`mocap_visibility::FrameTrees`]): an Optimize or Adapt step moves each frame's mesh a
/// little, so refitting the slot's tree replaces a build per frame.
#[derive(Default)]
pub struct VisibilityNode {
    trees: mocap_visibility::FrameTrees,
}

impl Node for VisibilityNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let (per, pts) = inputs.points3(&VIS_VERTICES_CAM)?;
        let frames: Vec<&[[f32; 3]]> = pts.chunks(per.max(1)).collect();
        let vis = self.trees.visibility(
            &frames,
            step.model.faces(),
            &mocap_visibility::BatchOptions::default(),
        )?;
        let data = vis.into_iter().flat_map(|v| v.vertices).collect();
        Ok(vec![(VISIBLE.name, Value::Visible { per, data })])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points() -> Vec<[f32; 3]> {
        (0..12)
            .map(|i| {
                let t = i as f32;
                [0.3 * (0.7 * t).sin(), 0.8 * (0.3 * t).cos() - 0.2, 0.25 * (1.3 * t).sin()]
            })
            .collect()
    }

    fn params() -> Params {
        Params {
            pose: vec![0.0; 69],
            betas: vec![0.0; 10],
            angles: [3.0, 0.4, -0.1],
            trans: [0.05, -0.1],
            focal: 180.0,
            rotation_grad: [[0.0; 3]; 3],
        }
    }

    /// A linear loss `sum w . uv` of the projected points, in f64.
    fn loss(node: &CameraNode, p: &Params, s: &Crop, x: &[[f32; 3]]) -> f64 {
        node.camera(p, s)
            .project(x)
            .iter()
            .enumerate()
            .map(|(i, uv)| {
                let w = [(0.37 * i as f64).sin(), (0.91 * i as f64).cos()];
                w[0] * f64::from(uv[0]) + w[1] * f64::from(uv[1])
            })
            .sum()
    }

    /// d loss / d focal output through the camera node's vjp, against central differences, for
    /// the fixed-depth camera and the known-focal camera (whose focal output is a log-depth).
    #[test]
    fn focal_output_gradient_matches_finite_differences() {
        let crop = Crop::new([160.0, 120.0], 150.0, 64).unwrap();
        let s = crop;
        let x = points();
        for projection in [Projection::FixedDepth(5.0), Projection::KnownFocal(450.0)] {
            let node = CameraNode::new(&CameraSettings { projection });
            let p = params();
            let g2: Vec<[f32; 2]> =
                (0..x.len()).map(|i| [(0.37 * i as f32).sin(), (0.91 * i as f32).cos()]).collect();
            let cam = node.camera(&p, &s);
            let g = cam.vjp(&x, &g2, None).unwrap();
            let analytic = f64::from(node.focal_grad(&g, &p, &s));
            let h = 0.05;
            let (mut a, mut b) = (p.clone(), p.clone());
            a.focal += h;
            b.focal -= h;
            let fd = (loss(&node, &a, &s, &x) - loss(&node, &b, &s, &x)) / (2.0 * f64::from(h));
            assert!(
                (analytic - fd).abs() < 1e-3 * fd.abs().max(1.0),
                "{projection:?}: analytic {analytic}, finite differences {fd}"
            );
            assert!(analytic.abs() > 1e-3, "{projection:?}: the focal output has no effect");
        }
    }

    /// Under KnownFocal the body origin projects where it does under FixedDepth(nominal depth)
    /// with the predicted focal length, the camera's focal length is the known one, and a
    /// larger focal output means a nearer body.
    #[test]
    fn known_focal_reads_the_focal_output_as_a_depth() {
        let crop = Crop::new([160.0, 120.0], 150.0, 64).unwrap();
        let s = crop;
        let fixed = CameraNode::new(&CameraSettings { projection: Projection::FixedDepth(5.0) });
        let known = CameraNode::new(&CameraSettings { projection: Projection::KnownFocal(450.0) });
        let p = params();
        let (a, b) = (fixed.camera(&p, &s), known.camera(&p, &s));
        assert!((b.params.focal - 450.0).abs() < 1e-3, "{}", b.params.focal);
        let (ua, ub) = (a.project(&[[0.0; 3]])[0], b.project(&[[0.0; 3]])[0]);
        assert!((ua[0] - ub[0]).abs() < 1e-3 && (ua[1] - ub[1]).abs() < 1e-3, "{ua:?} {ub:?}");
        let expected = 5.0 * 450.0 * crop.scale() / p.focal;
        assert!((b.params.depth - expected).abs() < 1e-4 * expected, "{}", b.params.depth);
        let nearer = known.camera(&Params { focal: 2.0 * p.focal, ..p.clone() }, &s);
        assert!((nearer.params.depth - 0.5 * expected).abs() < 1e-4 * expected);
        // The bodies differ only in their own perspective: a point off the origin moves.
        let (va, vb) = (a.project(&[[0.3, 0.5, 0.4]])[0], b.project(&[[0.3, 0.5, 0.4]])[0]);
        assert!((va[0] - vb[0]).abs() + (va[1] - vb[1]).abs() > 1e-2, "{va:?} {vb:?}");
    }
}
