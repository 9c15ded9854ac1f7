//! Sources: producers that generate or load sequences on their own thread and hand them to the
//! runner over a bounded crossbeam channel, so data preparation runs ahead of the compute.

use crate::sample::{
    fit_focal_translation, mat_vec, network_input, paper_params, world_to_cam_orientation,
    FrameTruth, Sample, SequenceSamples, WorldTruth,
};
use crate::schema::{Evidence, NodeKind, SyntheticPreset};
use anyhow::{anyhow, Context, Result};
use crossbeam::channel::{bounded, Receiver};
use mocap_data::generate::{Generator, GeneratorConfig, Preset, Sequence};
use mocap_data::keypoints::openpose_to_smpl;
use mocap_smpl::BodyModel;
use mocap_types::{Crop, Keypoints2d};
use std::path::PathBuf;
use std::sync::Arc;

/// Sequences delivered by a source thread, in order.
pub type SequenceStream = Receiver<Result<SequenceSamples>>;

/// How many prepared sequences may wait in the channel.
const AHEAD: usize = 2;

/// What a source node needs to produce its samples.
#[derive(Debug, Clone)]
pub struct SourceOptions {
    /// Master seed of the run.
    pub seed: u64,
    /// The fixed depth `D` of the camera model (for the ground-truth parameters).
    pub depth: f32,
    /// Side of the network input (the crop size).
    pub crop: u32,
    /// The body model of the pipeline (the ground truth of loaded clips is posed with it);
    /// the built-in model when `None`.
    pub model: Option<BodyModel>,
}

/// Starts the producer thread of a source node.
pub fn start(kind: &NodeKind, opts: SourceOptions) -> Result<SequenceStream> {
    let (tx, rx) = bounded(AHEAD);
    match kind {
        NodeKind::SyntheticSequences(s) => {
            let preset = match s.preset {
                SyntheticPreset::SurrealTrain => Preset::SurrealTrain,
                SyntheticPreset::SurrealTest => Preset::SurrealTest,
                SyntheticPreset::Studio => Preset::Studio,
            };
            let mut cfg = GeneratorConfig::preset(preset);
            if s.evidence == Evidence::GroundTruth {
                cfg = cfg.without_noise();
            }
            cfg.num_frames = s.frames;
            cfg.crop_size = s.crop as u32;
            let model = BodyModel::builtin();
            let generator = Generator::new(model, cfg).context("synthetic sequence generator")?;
            let count = s.sequences;
            std::thread::Builder::new()
                .name("source".into())
                .spawn(move || {
                    for i in 0..count {
                        let _span = tracing::info_span!("source", sequence = i).entered();
                        let r = generator
                            .sequence(opts.seed, i)
                            .map_err(|e| anyhow!("generating sequence {i}: {e}"))
                            .and_then(|seq| from_synthetic(&generator, &seq, i, opts.depth));
                        if tx.send(r).is_err() {
                            return;
                        }
                    }
                })
                .context("starting the source thread")?;
        }
        NodeKind::VideoFolder(v) => {
            let root = v.root.clone();
            let folder = mocap_data::video::VideoFolder::open(&root)
                .with_context(|| format!("opening video folder {}", root.display()))?;
            tracing::info!("video folder: {}", folder.summary());
            std::thread::Builder::new()
                .name("source".into())
                .spawn(move || {
                    let r = from_video(&folder, &root, opts.crop);
                    let _ = tx.send(r);
                })
                .context("starting the source thread")?;
        }
        NodeKind::SurrealClips(s) => {
            let clips = surreal_clips(&s.root)?;
            let max = s.max_frames;
            let size = opts.crop;
            let depth = opts.depth;
            let model = opts.model.clone().unwrap_or_else(BodyModel::builtin);
            std::thread::Builder::new()
                .name("source".into())
                .spawn(move || {
                    for (i, info) in clips.iter().enumerate() {
                        let _span = tracing::info_span!("source", clip = i).entered();
                        let r = from_surreal(info, i, max, size, &model, depth);
                        if tx.send(r).is_err() {
                            return;
                        }
                    }
                })
                .context("starting the source thread")?;
        }
        other => return Err(anyhow!("`{}` is not a source", other.name())),
    }
    Ok(rx)
}

fn from_synthetic(
    generator: &Generator,
    seq: &Sequence,
    index: usize,
    depth: f32,
) -> Result<SequenceSamples> {
    let truth = &seq.truth;
    let model = generator.model();
    let rest = model.rest_joints(&truth.betas).context("rest joints of the true shape")?;
    let rest_root = [rest[0], rest[1], rest[2]];
    let layout = truth.meta.keypoint_layout;
    let mut frames = Vec::with_capacity(seq.frames.len());
    for (t, (data, ft)) in seq.frames.iter().zip(&truth.frames).enumerate() {
        let what = |f: &str| anyhow!("sequence {index} frame {t}: no {f}");
        let crop_rec = ft.crop.ok_or_else(|| what("crop"))?;
        let crop = Crop::new(crop_rec.centre, crop_rec.side, crop_rec.size)
            .map_err(|e| anyhow!("sequence {index} frame {t}: crop: {e}"))?;
        let kp_op = data.keypoints.as_ref().ok_or_else(|| what("keypoints"))?;
        let keypoints = openpose_to_smpl(kp_op, layout);
        let crop_rgb = data.crop_rgb.as_ref().ok_or_else(|| what("crop image"))?;
        let input = network_input(crop_rgb, &keypoints_in_crop(&keypoints, &crop));
        let world = WorldTruth {
            pose: &ft.pose,
            betas: &truth.betas,
            joints_world: &ft.joints3d,
            joints2d: &ft.joints2d,
            cam_rotation: truth.camera.rotation,
            rest_root,
        };
        let (params, joints) = paper_params(&world, &crop, depth);
        let vertices = truth
            .vertices
            .as_ref()
            .and_then(|v| v.get(t))
            .map(|v| world_to_cam_orientation(&world, v));
        frames.push(Sample {
            sequence: index,
            frame: t,
            crop,
            input: Arc::new(input),
            keypoints,
            mask: data.mask.clone().map(Arc::new),
            flow: data.flow.clone().map(Arc::new),
            rgb: data.rgb.clone().map(Arc::new),
            truth: Some(FrameTruth { params, joints, vertices }),
        });
    }
    Ok(SequenceSamples { name: truth.meta.name.clone(), index, frames })
}

/// Keypoints mapped from full-image into crop pixels.
pub fn keypoints_in_crop(kp: &Keypoints2d, crop: &Crop) -> Keypoints2d {
    let pts = kp.points().iter().map(|&p| crop.full_to_crop(p)).collect();
    Keypoints2d::new(pts, kp.confidences().to_vec()).unwrap_or_else(|_| kp.clone())
}

/// One frame of evidence from disk: RGB, SMPL-order keypoints, mask, flow to the next frame.
type DiskFrame =
    (image::RgbImage, Keypoints2d, Option<mocap_types::Mask>, Option<mocap_types::FlowField>);

fn from_video(
    folder: &mocap_data::video::VideoFolder,
    root: &std::path::Path,
    size: u32,
) -> Result<SequenceSamples> {
    let mut disk = Vec::with_capacity(folder.len());
    for i in 0..folder.len() {
        let rgb = folder.frame(i)?;
        let keypoints = match folder.keypoints(i)? {
            Some((kp, layout)) => openpose_to_smpl(&kp, layout),
            None => Keypoints2d::new(vec![[0.0; 2]; 24], vec![0.0; 24])?,
        };
        let mask = folder.mask(i).ok();
        let flow = if i + 1 < folder.len() { folder.flow(i).ok() } else { None };
        disk.push((rgb, keypoints, mask, flow));
    }
    let name =
        root.file_name().map_or_else(|| "video".to_string(), |s| s.to_string_lossy().into_owned());
    from_disk(name, 0, disk, size)
}

/// The `*_info.mat` files of a folder, sorted.
fn surreal_clips(root: &std::path::Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(root).with_context(|| format!("listing {}", root.display()))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with("_info.mat"))
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(anyhow!("{}: no SURREAL clips (*_info.mat)", root.display()));
    }
    Ok(v)
}

/// A SURREAL clip's evidence (frames, joints as keypoints, masks from the part labels, flow),
/// all on the left-right flipped frame (see `mocap_data::surreal`), and its ground truth: the
/// clip's pose and shape posed with `model`, in the orientation of the camera
/// `mocap_camera::surreal_ground_truth` gives for the flipped frame, with the paper's focal
/// length and translation at the fixed `depth` fitted to that camera's projection of the joints
/// ([`crate::sample::fit_focal_translation`]).
fn from_surreal(
    info: &std::path::Path,
    index: usize,
    max: Option<usize>,
    size: u32,
    model: &BodyModel,
    depth: f32,
) -> Result<SequenceSamples> {
    let clip = mocap_data::surreal::SurrealClip::open(info)?;
    let n = max.map_or(clip.num_frames(), |m| m.min(clip.num_frames()));
    let mut disk = Vec::with_capacity(n);
    for t in 0..n {
        let f = clip.frame(t)?;
        let rgb = f.rgb.ok_or_else(|| {
            anyhow!("{}: no frames folder (extract the .mp4 into {}/)", info.display(), clip.name)
        })?;
        let flow = if t + 1 < n { f.flow } else { None };
        disk.push((rgb, f.keypoints, f.mask, flow));
    }
    let mut seq = from_disk(clip.name.clone(), index, disk, size)?;
    let mut ws = mocap_smpl::Workspace::new();
    for (t, sample) in seq.frames.iter_mut().enumerate() {
        let gt = clip.info.ground_truth(t, model)?;
        let mut betas = clip.info.shape[t].clone();
        betas.resize(model.num_betas(), 0.0);
        let out = model
            .forward(
                &mocap_smpl::ForwardInput::new(1, &betas, mocap_smpl::Pose::Body(&gt.body_pose)),
                &mut ws,
            )
            .with_context(|| format!("{}: frame {t}: posing the ground truth", info.display()))?;
        let to3 = |v: &[f32]| -> Vec<[f32; 3]> {
            v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        };
        let (x_v, x_j) = (to3(out.vertices), to3(out.joints));
        let x_j = &x_j[..x_j.len().min(mocap_types::NUM_JOINTS)];
        let joints2d = gt.camera.project(x_j);
        let r = mocap_camera::euler_to_matrix(gt.camera.params.angles);
        let joints: Vec<[f32; 3]> = x_j.iter().map(|&x| mat_vec(&r, x)).collect();
        let vertices: Vec<[f32; 3]> = x_v.iter().map(|&x| mat_vec(&r, x)).collect();
        let (focal, trans) = fit_focal_translation(&joints, &joints2d, &sample.crop, depth);
        let params = crate::sample::Params {
            pose: gt.body_pose.to_vec(),
            betas: betas.iter().copied().chain(std::iter::repeat(0.0)).take(10).collect(),
            angles: gt.camera.params.angles,
            trans,
            focal,
        };
        sample.truth = Some(FrameTruth { params, joints, vertices: Some(vertices) });
    }
    Ok(seq)
}

fn from_disk(
    name: String,
    index: usize,
    disk: Vec<DiskFrame>,
    size: u32,
) -> Result<SequenceSamples> {
    let mut frames = Vec::with_capacity(disk.len());
    for (i, (rgb, keypoints, mask, flow)) in disk.into_iter().enumerate() {
        let confident: Vec<[f32; 2]> = keypoints
            .points()
            .iter()
            .zip(keypoints.confidences())
            .filter(|(_, &c)| c > 0.0)
            .map(|(p, _)| *p)
            .collect();
        let crop = if confident.len() >= 2 {
            let min = confident.iter().fold([f32::MAX; 2], |m, p| [m[0].min(p[0]), m[1].min(p[1])]);
            let max = confident.iter().fold([f32::MIN; 2], |m, p| [m[0].max(p[0]), m[1].max(p[1])]);
            Crop::around_box(min, max, 1.25, size)?
        } else {
            let (w, h) = (rgb.width() as f32, rgb.height() as f32);
            Crop::new([0.5 * (w - 1.0), 0.5 * (h - 1.0)], w.max(h), size)?
        };
        let crop_rgb = mocap_data::generate::resample_crop(&rgb, &crop);
        let input = network_input(&crop_rgb, &keypoints_in_crop(&keypoints, &crop));
        frames.push(Sample {
            sequence: index,
            frame: i,
            crop,
            input: Arc::new(input),
            keypoints,
            mask: mask.map(Arc::new),
            flow: flow.map(Arc::new),
            rgb: Some(Arc::new(rgb)),
            truth: None,
        });
    }
    Ok(SequenceSamples { name, index, frames })
}

/// Where a source reads from, for logs.
pub fn describe(kind: &NodeKind) -> String {
    match kind {
        NodeKind::SyntheticSequences(s) => {
            format!("{:?} x{} sequences of {} frames", s.preset, s.sequences, s.frames)
        }
        NodeKind::VideoFolder(v) => PathBuf::from(&v.root).display().to_string(),
        NodeKind::SurrealClips(s) => s.root.display().to_string(),
        _ => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nodes::CameraNode;
    use crate::schema::{CameraSettings, Projection};

    /// The SURREAL fixture's ground truth, converted to the paper's parameters at the fixed
    /// depth, projects like SURREAL's own camera: the root onto the clip's root keypoint, every
    /// joint onto the exact camera's projection (to the fixed depth's approximation).
    #[test]
    fn surreal_ground_truth_projects_like_the_clip_camera() {
        let info = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../data/tests/data/surreal/run0_c0001_info.mat");
        let model = BodyModel::builtin();
        let seq = from_surreal(&info, 0, None, 64, &model, 5.0).unwrap();
        let clip = mocap_data::surreal::SurrealClip::open(&info).unwrap();
        let cam =
            CameraNode::new(&CameraSettings { projection: Projection::FixedDepth(5.0) }).unwrap();
        let mut ws = mocap_smpl::Workspace::new();
        assert_eq!(seq.frames.len(), 3);
        for (t, s) in seq.frames.iter().enumerate() {
            let truth = s.truth.as_ref().unwrap();
            assert_eq!(truth.joints.len(), 24);
            let p = &truth.params;
            let out = model
                .forward(
                    &mocap_smpl::ForwardInput::new(1, &p.betas, mocap_smpl::Pose::Body(&p.pose)),
                    &mut ws,
                )
                .unwrap();
            let x: Vec<[f32; 3]> = out.joints.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
            let ours = cam.camera(p, s).project(&x[..24]);
            let exact = clip.info.ground_truth(t, &model).unwrap().camera.project(&x[..24]);
            let d: Vec<f32> =
                ours.iter().zip(&exact).map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1])).collect();
            let (mean, worst) =
                (d.iter().sum::<f32>() / 24.0, d.iter().fold(0.0f32, |m, &v| m.max(v)));
            // The paper's crop camera (principal point at the crop centre, fixed depth) is exact
            // only for a flat body at depth D; the fixture's pose is strongly foreshortened and
            // its crop (around the hand-made joints2D skeleton, not the posed body) is far from
            // the image centre, so a few pixels remain. A wrong rotation, flip or scale would be
            // tens of pixels off.
            assert!(
                mean < 4.0 && worst < 10.0,
                "frame {t}: {mean} / {worst} px from the SURREAL camera"
            );
            // The root sits on the clip's root keypoint (joints2D, flipped frame), up to the
            // shaped and template root joints' difference (millimetres: a fraction of a pixel).
            let k = s.keypoints.points()[0];
            assert!((exact[0][0] - k[0]).hypot(exact[0][1] - k[1]) < 0.5, "{:?} {k:?}", exact[0]);
            // The camera's orientation: the metrics' joints are R X.
            let r = mocap_camera::euler_to_matrix(p.angles);
            let j = mat_vec(&r, x[7]);
            assert!((0..3).all(|k| (j[k] - truth.joints[7][k]).abs() < 1e-5));
        }
    }
}
