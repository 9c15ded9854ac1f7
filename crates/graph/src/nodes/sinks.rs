//! Sink node kinds: metrics against the ground truth, and the writers (meshes, parameters,
//! overlays). Sinks act in evaluation passes and have no outputs.

use super::{Empty, Mode, Node, SinkState, Step};
use crate::error::GraphError;
use crate::ports::{Inputs, Outputs, Port, PortType as T};
use crate::registry::{BuildContext, Built, NodeDef, Role, SettingsProblem};
use mocap_smpl::BodyModel;
use serde::Deserialize;

fn one_usize() -> usize {
    1
}

/// Settings of the writers.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WriterSettings {
    /// Write every n-th frame.
    #[serde(default = "one_usize")]
    pub every: usize,
}

fn check_every(s: &WriterSettings) -> Result<(), SettingsProblem> {
    if s.every == 0 {
        return Err(SettingsProblem::new("every", "must be at least 1"));
    }
    Ok(())
}

fn create_dir(dir: &std::path::Path) -> Result<(), GraphError> {
    std::fs::create_dir_all(dir).map_err(|e| GraphError::io("creating", dir, e))
}

// ---------------------------------------------------------------------------------------------

/// Camera-frame vertices.
pub const VERTICES: Port = Port::required("vertices", T::Vertices);
/// Camera-frame joints.
pub const JOINTS: Port = Port::required("joints", T::Joints);
/// Ground truth.
pub const GT: Port = Port::required("gt", T::GroundTruth);

/// Error metrics in millimetres against the ground truth, per frame ([`crate::metrics`]).
pub struct Metrics;

impl NodeDef for Metrics {
    type Settings = Empty;
    const NAME: &'static str = "Metrics";
    const DOC: &'static str = "Surface, per-joint, reconstruction and PA-MPJPE errors in mm.";
    const ROLE: Role = Role::Sink;
    const INPUTS: &'static [Port] = &[VERTICES, JOINTS, GT];
    const OUTPUTS: &'static [Port] = &[];

    fn build(_: &Empty, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(MetricsNode)))
    }
}

/// The running metrics node: records each frame's errors.
pub struct MetricsNode;

impl Node for MetricsNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let (pv, verts) = inputs.points3(&VERTICES)?;
        let (pj, joints) = inputs.points3(&JOINTS)?;
        let truth = inputs.truth(&GT)?;
        for (i, (f, t)) in step.frames.iter().zip(truth).enumerate() {
            let Some(t) = t else { continue };
            let j = &joints[i * pj..(i + 1) * pj];
            let n = j.len().min(t.joints.len()).min(24);
            let e = crate::metrics::frame_errors(
                &j[..n],
                &t.joints[..n],
                Some(&verts[i * pv..(i + 1) * pv]),
                t.vertices.as_deref(),
            );
            step.sinks.frame_errors.push((f.sequence, f.frame, e));
        }
        Ok(Vec::new())
    }
}

// ---------------------------------------------------------------------------------------------

/// Vertices to write.
pub const MESH_VERTICES: Port = Port::required("vertices", T::Vertices);

/// OBJ meshes of evaluated frames (`meshes/<sequence>_<frame>.obj`).
pub struct MeshWriter;

impl NodeDef for MeshWriter {
    type Settings = WriterSettings;
    const NAME: &'static str = "MeshWriter";
    const DOC: &'static str = "OBJ meshes of the evaluated frames.";
    const SETTINGS: &'static str = "`every`";
    const ROLE: Role = Role::Sink;
    const INPUTS: &'static [Port] = &[MESH_VERTICES];
    const OUTPUTS: &'static [Port] = &[];

    fn validate(s: &WriterSettings) -> Result<(), SettingsProblem> {
        check_every(s)
    }

    fn build(s: &WriterSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(MeshWriterNode::new(s.every))))
    }
}

/// The running mesh writer.
pub struct MeshWriterNode {
    every: usize,
}

impl MeshWriterNode {
    /// Writes every `every`-th frame.
    pub fn new(every: usize) -> Self {
        Self { every: every.max(1) }
    }
}

impl Node for MeshWriterNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        if step.mode != Mode::Evaluate {
            return Ok(Vec::new());
        }
        let (per, verts) = inputs.points3(&MESH_VERTICES)?;
        let dir = step.sinks.out.join("meshes");
        create_dir(&dir)?;
        for (i, f) in step.frames.iter().enumerate() {
            if f.frame % self.every != 0 {
                continue;
            }
            let path = dir.join(format!("{}_{:06}.obj", step.sinks.seq_name(f.sequence), f.frame));
            crate::writers::write_obj(&path, &verts[i * per..(i + 1) * per], step.model.faces())?;
            step.sinks.written.push(path);
        }
        Ok(Vec::new())
    }
}

// ---------------------------------------------------------------------------------------------

/// Parameters to write.
pub const PARAMS: Port = Port::required("params", T::Params);
/// The crops (the written focal length and crop are in full-image pixels).
pub const CROP: Port = Port::required("crop", T::Crop);

/// Per-frame parameters as JSON and an smplx-compatible `.npz` per sequence
/// ([`crate::writers::write_params`]).
pub struct ParamWriter;

impl NodeDef for ParamWriter {
    type Settings = Empty;
    const NAME: &'static str = "ParamWriter";
    const DOC: &'static str = "Per-frame parameters as JSON and smplx-compatible `.npz`.";
    const ROLE: Role = Role::Sink;
    const INPUTS: &'static [Port] = &[PARAMS, CROP];
    const OUTPUTS: &'static [Port] = &[];

    fn build(_: &Empty, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(ParamWriterNode)))
    }
}

/// The running parameter writer: collects, then writes at the end.
pub struct ParamWriterNode;

impl Node for ParamWriterNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        if step.mode != Mode::Evaluate {
            return Ok(Vec::new());
        }
        let params = inputs.params(&PARAMS)?;
        let crops = inputs.crops(&CROP)?;
        for ((p, f), c) in params.iter().zip(step.frames).zip(crops) {
            step.sinks.params.push((f.sequence, f.frame, p.clone(), c.crop));
        }
        Ok(Vec::new())
    }

    fn finish(
        &mut self,
        sinks: &mut SinkState,
        model: &BodyModel,
        depth: f32,
    ) -> Result<(), GraphError> {
        let files = crate::writers::write_params(sinks, model, depth)?;
        sinks.written.extend(files);
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------

/// Projected vertices.
pub const VERTICES2D: Port = Port::required("vertices2d", T::Points2d);
/// The crops (their full frames are drawn on).
pub const OVERLAY_CROP: Port = Port::required("crop", T::Crop);
/// Keypoints, drawn as green crosses.
pub const KEYPOINTS_OPT: Port = Port::optional("keypoints", T::Keypoints);
/// Camera-frame vertices: the mesh is shaded and z-buffered.
pub const VERTICES_CAM_OPT: Port = Port::optional("vertices_cam", T::Vertices);
/// Projected joints, drawn as red crosses.
pub const JOINTS2D_OPT: Port = Port::optional("joints2d", T::Points2d);

/// Meshes and keypoints drawn over the frames (`overlays/<sequence>_<frame>.png`).
pub struct OverlayWriter;

impl NodeDef for OverlayWriter {
    type Settings = WriterSettings;
    const NAME: &'static str = "OverlayWriter";
    const DOC: &'static str = "The predicted mesh, keypoints and joints drawn over the frames.";
    const SETTINGS: &'static str = "`every`";
    const ROLE: Role = Role::Sink;
    const INPUTS: &'static [Port] =
        &[VERTICES2D, OVERLAY_CROP, KEYPOINTS_OPT, VERTICES_CAM_OPT, JOINTS2D_OPT];
    const OUTPUTS: &'static [Port] = &[];

    fn validate(s: &WriterSettings) -> Result<(), SettingsProblem> {
        check_every(s)
    }

    fn build(s: &WriterSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Node(Box::new(OverlayWriterNode::new(s.every))))
    }
}

/// The running overlay writer.
pub struct OverlayWriterNode {
    every: usize,
}

impl OverlayWriterNode {
    /// Writes every `every`-th frame.
    pub fn new(every: usize) -> Self {
        Self { every: every.max(1) }
    }
}

impl Node for OverlayWriterNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        if step.mode != Mode::Evaluate {
            return Ok(Vec::new());
        }
        let (per, uv) = inputs.points2(&VERTICES2D)?;
        let crops = inputs.crops(&OVERLAY_CROP)?;
        let cam = inputs.points3_opt(&VERTICES_CAM_OPT)?.map(|(_, d)| d);
        let joints = inputs.points2_opt(&JOINTS2D_OPT)?;
        let keypoints = inputs.keypoints_opt(&KEYPOINTS_OPT)?;
        let dir = step.sinks.out.join("overlays");
        create_dir(&dir)?;
        for (i, (f, c)) in step.frames.iter().zip(crops).enumerate() {
            if f.frame % self.every != 0 {
                continue;
            }
            let Some(rgb) = &c.frame else { continue };
            let r = i * per..(i + 1) * per;
            let img = crate::writers::overlay(
                rgb,
                &uv[r.clone()],
                cam.map(|c| &c[r]),
                step.model.faces(),
                keypoints.map(|k| &k[i]),
                joints.map(|(pj, j)| &j[i * pj..(i + 1) * pj]),
            );
            let path = dir.join(format!("{}_{:06}.png", step.sinks.seq_name(f.sequence), f.frame));
            let mut png = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                .map_err(|source| GraphError::Image { path: path.clone(), source })?;
            crate::writers::write_atomic(&path, &png)?;
            step.sinks.written.push(path);
        }
        Ok(Vec::new())
    }
}
