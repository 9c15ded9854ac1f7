//! Animation writers: the evaluated parameters of each sequence as BVH, glTF binary or
//! AMASS-style `.npz` ([`mocap_export`]), optionally smoothed over time.
//!
//! Each writer collects the parameters of the evaluated frames and, at the end of the run,
//! writes one file per sequence into `OUT/animation/`: `<sequence>.bvh`, `<sequence>.glb`,
//! `<sequence>.npz`. The body is placed as the camera sees it (`R X + (tx, ty, depth)`, the
//! same placement as `ParamWriter`'s smplx parameters), turned upright into SMPL's axes (`y`
//! up: the camera's `y` and `z` negated), so the files open the right way up in Blender and
//! three.js. The shape is the mean of the frames' predicted betas; frames are written in index
//! order at `frame_rate`.

use super::{Mode, Node, SinkState, Step};
use crate::error::GraphError;
use crate::ports::{Inputs, Outputs, Port, PortType as T};
use crate::registry::{BuildContext, Built, NodeDef, Role, SettingsProblem};
use crate::sample::Params;
use mocap_camera::rotation::mat_vec;
use mocap_export::{Motion, OneEuro, Smoothing};
use mocap_smpl::BodyModel;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Temporal smoothing of the written motion.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub enum SmoothingSetting {
    /// As estimated.
    #[default]
    Off,
    /// Savitzky-Golay over `window` frames (odd) with a polynomial of degree `order`
    /// (offline, no lag). `SavitzkyGolay(window: 9, order: 1)` was chosen on synthetic
    /// validation data with detector-like noise.
    SavitzkyGolay {
        /// Window length in frames (odd, at least 3).
        window: usize,
        /// Polynomial degree (below `window`).
        order: usize,
    },
    /// The One Euro filter (causal). `OneEuro(min_cutoff: 0.05, beta: 3.0, d_cutoff: 1.0)`
    /// was chosen on the same validation data.
    OneEuro {
        /// Cutoff at rest, Hz.
        min_cutoff: f64,
        /// Cutoff increase per unit of speed.
        beta: f64,
        /// Cutoff of the speed estimate, Hz.
        #[serde(default = "one_f64")]
        d_cutoff: f64,
    },
}

fn one_f64() -> f64 {
    1.0
}

fn default_frame_rate() -> f32 {
    30.0
}

impl SmoothingSetting {
    /// The export crate's setting.
    pub fn to_export(self) -> Smoothing {
        match self {
            SmoothingSetting::Off => Smoothing::None,
            SmoothingSetting::SavitzkyGolay { window, order } => {
                Smoothing::SavitzkyGolay { window, order }
            }
            SmoothingSetting::OneEuro { min_cutoff, beta, d_cutoff } => {
                Smoothing::OneEuro(OneEuro { min_cutoff, beta, d_cutoff })
            }
        }
    }
}

/// Settings of the animation writers.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnimationSettings {
    /// Smoothing over time (default `Off`).
    #[serde(default)]
    pub smoothing: SmoothingSetting,
    /// Frames per second of the written motion (default 30, the synthetic sources' rate).
    #[serde(default = "default_frame_rate")]
    pub frame_rate: f32,
}

fn check(s: &AnimationSettings) -> Result<(), SettingsProblem> {
    if !(s.frame_rate.is_finite() && s.frame_rate > 0.0) {
        return Err(SettingsProblem::new("frame_rate", "must be positive"));
    }
    s.smoothing.to_export().validate().map_err(|e| SettingsProblem::new("smoothing", e.to_string()))
}

/// Which file a writer makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `.bvh`.
    Bvh,
    /// `.glb`.
    Gltf,
    /// AMASS-style `.npz`.
    Amass,
}

/// The parameters.
pub const PARAMS: Port = Port::required("params", T::Params);
/// The crops (for the depth under `KnownFocal`).
pub const CROP: Port = Port::required("crop", T::Crop);

macro_rules! animation_writer {
    ($ty:ident, $name:literal, $format:expr, $doc:literal) => {
        #[doc = $doc]
        pub struct $ty;

        impl NodeDef for $ty {
            type Settings = AnimationSettings;
            const NAME: &'static str = $name;
            const DOC: &'static str = $doc;
            const SETTINGS: &'static str = "`smoothing`, `frame_rate`";
            const ROLE: Role = Role::Sink;
            const INPUTS: &'static [Port] = &[PARAMS, CROP];
            const OUTPUTS: &'static [Port] = &[];

            fn validate(s: &AnimationSettings) -> Result<(), SettingsProblem> {
                check(s)
            }

            fn build(s: &AnimationSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
                Ok(Built::Node(Box::new(AnimationWriterNode::new($format, s.clone()))))
            }
        }
    };
}

animation_writer!(
    BvhWriter,
    "BvhWriter",
    Format::Bvh,
    "Each sequence as a BVH of SMPL's 24-joint skeleton (`animation/<sequence>.bvh`)."
);
animation_writer!(
    GltfWriter,
    "GltfWriter",
    Format::Gltf,
    "Each sequence as a skinned, animated glTF binary (`animation/<sequence>.glb`)."
);
animation_writer!(
    AmassWriter,
    "AmassWriter",
    Format::Amass,
    "Each sequence as an AMASS-style `.npz` (`animation/<sequence>.npz`)."
);

/// The running animation writer: collects the evaluated frames, writes at the end.
pub struct AnimationWriterNode {
    format: Format,
    settings: AnimationSettings,
    frames: BTreeMap<(usize, usize), (Params, mocap_types::Crop)>,
}

impl AnimationWriterNode {
    /// A writer of `format`.
    pub fn new(format: Format, settings: AnimationSettings) -> Self {
        Self { format, settings, frames: BTreeMap::new() }
    }
}

/// The motion of one sequence's frames `(params, crop)` in index order, upright (see the
/// module docs).
pub fn sequence_motion(
    frames: &[(&Params, &mocap_types::Crop)],
    model: &BodyModel,
    depth: f32,
    known_focal: Option<f32>,
    fps: f32,
) -> Result<Motion, GraphError> {
    let nb = model.num_betas();
    let mut betas = vec![0.0f32; nb];
    for (p, _) in frames {
        for (b, v) in betas.iter_mut().zip(p.betas.iter().chain(std::iter::repeat(&0.0))) {
            *b += v / frames.len().max(1) as f32;
        }
    }
    let rest = model
        .rest_joints(&betas)
        .map_err(|e| GraphError::from(e).context("rest joints of the mean predicted betas"))?;
    let j0 = [rest[0], rest[1], rest[2]];
    let upright = |v: [f32; 3]| [v[0], -v[1], -v[2]];
    let mut poses = Vec::with_capacity(frames.len());
    let mut trans = Vec::with_capacity(frames.len());
    for (p, c) in frames {
        let r = mocap_camera::euler_to_matrix(p.angles);
        // M R with M = diag(1, -1, -1): rows 1 and 2 negated.
        let mr = [r[0], r[1].map(|x| -x), r[2].map(|x| -x)];
        let d = match known_focal {
            None => depth,
            Some(f) => depth * f * c.scale() / p.focal,
        };
        let t = upright([p.trans[0], p.trans[1], d]);
        let mrj0 = mat_vec(&mr, j0);
        trans.push([t[0] + mrj0[0] - j0[0], t[1] + mrj0[1] - j0[1], t[2] + mrj0[2] - j0[2]]);
        let mut pose = [0.0f32; 72];
        pose[..3].copy_from_slice(&mocap_camera::matrix_to_axis_angle(&mr));
        for (d, s) in pose[3..].iter_mut().zip(&p.pose) {
            *d = *s;
        }
        poses.push(pose);
    }
    Ok(Motion::new(betas, poses, trans, fps)?)
}

impl Node for AnimationWriterNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        if step.mode != Mode::Evaluate {
            return Ok(Vec::new());
        }
        let params = inputs.params(&PARAMS)?;
        let crops = inputs.crops(&CROP)?;
        for ((p, f), c) in params.iter().zip(step.frames).zip(crops) {
            // A frame evaluated twice keeps its last parameters.
            self.frames.insert((f.sequence, f.frame), (p.clone(), c.crop));
        }
        Ok(Vec::new())
    }

    fn finish(
        &mut self,
        sinks: &mut SinkState,
        model: &BodyModel,
        depth: f32,
    ) -> Result<(), GraphError> {
        let dir = sinks.out.join("animation");
        std::fs::create_dir_all(&dir).map_err(|e| GraphError::io("creating", &dir, e))?;
        let mut by_seq: BTreeMap<usize, Vec<(&Params, &mocap_types::Crop)>> = BTreeMap::new();
        for ((s, _), (p, c)) in &self.frames {
            by_seq.entry(*s).or_default().push((p, c));
        }
        let smoothing = self.settings.smoothing.to_export();
        for (seq, frames) in by_seq {
            let name =
                sinks.sequence_names.get(&seq).cloned().unwrap_or_else(|| format!("seq_{seq:05}"));
            let motion = sequence_motion(
                &frames,
                model,
                depth,
                sinks.known_focal,
                self.settings.frame_rate,
            )?;
            let motion = mocap_export::smooth(&motion, &smoothing)?;
            let path: PathBuf = match self.format {
                Format::Bvh => {
                    let path = dir.join(format!("{name}.bvh"));
                    mocap_export::write_bvh(
                        &path,
                        model,
                        &motion,
                        &mocap_export::BvhOptions::default(),
                    )?;
                    path
                }
                Format::Gltf => {
                    let path = dir.join(format!("{name}.glb"));
                    let opts =
                        mocap_export::GltfOptions { name: name.clone(), ..Default::default() };
                    mocap_export::write_glb(&path, model, &motion, &opts)?;
                    path
                }
                Format::Amass => {
                    let path = dir.join(format!("{name}.npz"));
                    mocap_export::write_amass(&path, model, &motion)?;
                    path
                }
            };
            sinks.written.push(path);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mocap_smpl::{ForwardInput, Pose, Workspace};

    fn forward(model: &BodyModel, betas: &[f32], pose: Pose<'_>, transl: &[f32]) -> Vec<f32> {
        let mut ws = Workspace::new();
        let input = ForwardInput::new(1, betas, pose).with_transl(transl);
        model.forward(&input, &mut ws).unwrap().vertices.to_vec()
    }

    #[test]
    fn the_written_motion_places_the_body_as_the_camera_sees_it_turned_upright() {
        let model = BodyModel::builtin();
        let crop = mocap_types::Crop::new([60.0, 50.0], 80.0, 64).unwrap();
        let mut pose = vec![0.0f32; 69];
        pose[3 * 17 + 2] = -0.8; // left elbow
        pose[3 * 3] = 0.5; // left knee
        let p = Params {
            pose,
            betas: vec![0.7, -0.4, 0.2],
            angles: [0.3, -1.1, 0.2],
            trans: [0.15, -0.05],
            focal: 500.0,
            rotation_grad: [[0.0; 3]; 3],
        };
        for known_focal in [None, Some(600.0)] {
            let m = sequence_motion(&[(&p, &crop)], &model, 5.0, known_focal, 30.0).unwrap();
            // The camera-frame body: R X + (tx, ty, d), then upright: y and z negated.
            let d = known_focal.map_or(5.0, |f| 5.0 * f * crop.scale() / p.focal);
            let mut betas = p.betas.clone();
            betas.resize(model.num_betas(), 0.0);
            assert_eq!(m.betas, betas);
            let x = forward(&model, &betas, Pose::Body(&p.pose), &[0.0; 3]);
            let r = mocap_camera::euler_to_matrix(p.angles);
            let t = [p.trans[0], p.trans[1], d];
            let written = forward(&model, &m.betas, Pose::Full(&m.poses[0]), &m.trans[0]);
            let mut worst = 0.0f32;
            for (v, w) in x.chunks_exact(3).zip(written.chunks_exact(3)) {
                let c = mat_vec(&r, [v[0], v[1], v[2]]);
                let want = [c[0] + t[0], -(c[1] + t[1]), -(c[2] + t[2])];
                for i in 0..3 {
                    worst = worst.max((want[i] - w[i]).abs());
                }
            }
            assert!(worst < 1e-4, "{known_focal:?}: worst vertex difference {worst} m");
        }
    }
}
