//! Sources: producers that generate or load sequences on their own thread and hand them to the
//! runner over a bounded crossbeam channel, so data preparation runs ahead of the compute.
//!
//! The source node kinds ([`crate::nodes::source`]) build a [`Source`]; the functions here turn
//! generated or loaded frames into [`Sample`]s (crop, network-input halves, evidence, ground
//! truth in the paper's parameters).

use crate::error::{GraphError, ResultExt};
use crate::sample::{crop_input, FrameTruth, Sample, SequenceSamples};
use crossbeam::channel::{bounded, Receiver, Sender};
use mocap_camera::ground_truth::{
    fit_focal_translation, paper_camera, world_to_cam_orientation, WorldTruth,
};
use mocap_camera::rotation::mat_vec;
use mocap_data::generate::{Generator, Sequence};
use mocap_data::keypoints::openpose_to_smpl;
use mocap_smpl::BodyModel;
use mocap_types::{Crop, Keypoints2d};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Sequences delivered by a source thread, in order.
pub type SequenceStream = Receiver<Result<SequenceSamples, GraphError>>;

/// How many prepared sequences may wait in the channel.
const AHEAD: usize = 2;

/// What a source needs to produce its samples.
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
    /// Produce only this shard's sequences ([`crate::shard`]); all when `None`.
    pub shard: Option<crate::shard::Shard>,
}

impl SourceOptions {
    /// Whether the sequence with this index is to be produced (it is in the shard, if any).
    pub fn wants(&self, index: usize) -> bool {
        self.shard.is_none_or(|s| s.contains(index))
    }
}

/// A built source node: starts the thread that produces its sequences.
pub trait Source {
    /// Starts producing; the stream ends after the last sequence.
    fn start(&self, opts: SourceOptions) -> Result<SequenceStream, GraphError>;

    /// Starts producing fresh sequences `first, first + 1, ...` without end, on `workers`
    /// threads, delivered in index order (the streamed Train form). Sources that cannot draw
    /// fresh sequences refuse.
    fn stream(
        &self,
        _opts: SourceOptions,
        _first: usize,
        _workers: usize,
    ) -> Result<SequenceStream, GraphError> {
        Err(GraphError::Invalid(
            "this source cannot stream fresh sequences (only SyntheticSequences can)".into(),
        ))
    }
}

/// Builds the source node `kind` and starts it (for tools that want a source's frames alone).
pub fn start(
    kind: &crate::schema::NodeKind,
    opts: SourceOptions,
) -> Result<SequenceStream, GraphError> {
    let ctx = crate::registry::BuildContext {
        id: "source",
        seed: opts.seed,
        out: Path::new("."),
        crop: opts.crop as usize,
    };
    match kind.build(&ctx)? {
        crate::registry::Built::Source(s) => s.start(opts),
        crate::registry::Built::Node(_) => {
            Err(GraphError::Invalid(format!("`{}` is not a source", kind.name())))
        }
    }
}

/// Builds the source node `kind` and starts its stream of fresh sequences `first, first + 1,
/// ...` on `workers` threads, in index order ([`Source::stream`]; what the streamed Train form
/// reads).
pub fn stream(
    kind: &crate::schema::NodeKind,
    opts: SourceOptions,
    first: usize,
    workers: usize,
) -> Result<SequenceStream, GraphError> {
    let ctx = crate::registry::BuildContext {
        id: "source",
        seed: opts.seed,
        out: Path::new("."),
        crop: opts.crop as usize,
    };
    match kind.build(&ctx)? {
        crate::registry::Built::Source(s) => s.stream(opts, first, workers),
        crate::registry::Built::Node(_) => {
            Err(GraphError::Invalid(format!("`{}` is not a source", kind.name())))
        }
    }
}

/// Runs `produce` on a thread named `source`, sending what it yields into a bounded channel.
pub fn spawn(
    produce: impl FnOnce(Sender<Result<SequenceSamples, GraphError>>) + Send + 'static,
) -> Result<SequenceStream, GraphError> {
    let (tx, rx) = bounded(AHEAD);
    std::thread::Builder::new()
        .name("source".into())
        .spawn(move || produce(tx))
        .map_err(|e| GraphError::io("starting", "the source thread", e))?;
    Ok(rx)
}

/// Produces the sequences `first, first + 1, ...` (`count` of them, or without end when
/// `None`) on `workers` threads and delivers them **in index order** over a bounded channel.
///
/// Worker `w` makes the indices `first + w, first + w + workers, ...` into a channel of its own
/// holding at most `AHEAD` sequences; a merging thread takes from the workers' channels in
/// turn. So the stream's order (and anything computed from it) does not depend on the number
/// of workers or their timing, while every worker runs up to `AHEAD` sequences ahead of the
/// consumer. Each worker runs `make` inside a one-thread rayon pool, so its data-parallel
/// loops do not compete with the consumer's pool. The stream ends after the first error (which
/// it delivers); dropping the receiver stops every thread.
pub fn spawn_ordered(
    first: usize,
    count: Option<usize>,
    workers: usize,
    make: impl Fn(usize) -> Result<SequenceSamples, GraphError> + Send + Sync + 'static,
) -> Result<SequenceStream, GraphError> {
    let workers = workers.max(1);
    let end = count.map_or(usize::MAX, |c| first.saturating_add(c));
    let make = Arc::new(make);
    let mut lanes = Vec::with_capacity(workers);
    for w in 0..workers {
        let (tx, rx) = bounded::<Result<SequenceSamples, GraphError>>(AHEAD);
        let make = make.clone();
        std::thread::Builder::new()
            .name(format!("source-{w}"))
            .spawn(move || {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
                let mut i = first.saturating_add(w);
                while i < end {
                    let r = match &pool {
                        Ok(p) => p.install(|| make(i)),
                        Err(_) => make(i),
                    };
                    let failed = r.is_err();
                    if tx.send(r).is_err() || failed {
                        return;
                    }
                    i = match i.checked_add(workers) {
                        Some(n) => n,
                        None => return,
                    };
                }
            })
            .map_err(|e| GraphError::io("starting", "a source worker thread", e))?;
        lanes.push(rx);
    }
    let (tx, rx) = bounded(AHEAD);
    std::thread::Builder::new()
        .name("source".into())
        .spawn(move || {
            let mut k = 0usize;
            // Index first + k comes from lane k % workers; a closed lane means its worker
            // stopped (the end, or after delivering an error).
            while let Ok(r) = lanes[k % workers].recv() {
                let failed = r.is_err();
                if tx.send(r).is_err() || failed {
                    return;
                }
                k += 1;
            }
        })
        .map_err(|e| GraphError::io("starting", "the source thread", e))?;
    Ok(rx)
}

fn missing(index: usize, t: usize, what: &str) -> GraphError {
    GraphError::Frame { sequence: index, frame: t, problem: format!("no {what}") }
}

/// The samples of a generated sequence, its ground truth expressed at the fixed `depth`.
pub fn from_synthetic(
    generator: &Generator,
    seq: &Sequence,
    index: usize,
    depth: f32,
) -> Result<SequenceSamples, GraphError> {
    let truth = &seq.truth;
    let model = generator.model();
    let rest = model.rest_joints(&truth.betas).context("rest joints of the true shape")?;
    let rest_root = [rest[0], rest[1], rest[2]];
    let layout = truth.meta.keypoint_layout;
    let mut frames = Vec::with_capacity(seq.frames.len());
    for (t, (data, ft)) in seq.frames.iter().zip(&truth.frames).enumerate() {
        let crop_rec = ft.crop.ok_or_else(|| missing(index, t, "crop"))?;
        let crop = Crop::new(crop_rec.centre, crop_rec.side, crop_rec.size)
            .with_context(|| format!("sequence {index} frame {t}: crop"))?;
        let kp_op = data.keypoints.as_ref().ok_or_else(|| missing(index, t, "keypoints"))?;
        let keypoints = openpose_to_smpl(kp_op, layout);
        let crop_rgb = data.crop_rgb.as_ref().ok_or_else(|| missing(index, t, "crop image"))?;
        let (rgb_planes, heatmaps) = crop_input(crop_rgb, &keypoints, &crop);
        let world = WorldTruth {
            pose: &ft.pose,
            joints_world: &ft.joints3d,
            joints2d: &ft.joints2d,
            cam_rotation: truth.camera.rotation,
            rest_root,
        };
        let (cam, joints) = paper_camera(&world, &crop, depth);
        let params = crate::sample::Params {
            pose: ft.pose[3..72].to_vec(),
            betas: truth.betas.to_vec(),
            angles: cam.angles,
            trans: cam.trans,
            focal: cam.focal,
            rotation_grad: [[0.0; 3]; 3],
        };
        let vertices = truth
            .vertices
            .as_ref()
            .and_then(|v| v.get(t))
            .map(|v| world_to_cam_orientation(&world, v));
        frames.push(Sample {
            sequence: index,
            frame: t,
            crop,
            rgb_planes: Arc::new(rgb_planes),
            heatmaps: Arc::new(heatmaps),
            keypoints,
            mask: data.mask.clone().map(Arc::new),
            flow: data.flow.clone().map(Arc::new),
            rgb: data.rgb.clone().map(Arc::new),
            truth: Some(Arc::new(FrameTruth { params, joints, vertices })),
        });
    }
    Ok(SequenceSamples { name: truth.meta.name.clone(), index, frames })
}

/// One frame of evidence from disk: RGB, SMPL-order keypoints, mask, flow to the next frame.
type DiskFrame =
    (image::RgbImage, Keypoints2d, Option<mocap_types::Mask>, Option<mocap_types::FlowField>);

/// A video source's folder: `root` itself, or for a video file its frames decoded into
/// `<root>.frames/` with `ffmpeg` (reused when present).
pub fn video_root(root: &Path) -> Result<PathBuf, GraphError> {
    if !(root.is_file() && mocap_data::video::is_video_file(root)) {
        return Ok(root.to_path_buf());
    }
    let mut dir = root.as_os_str().to_owned();
    dir.push(".frames");
    let dir = PathBuf::from(dir);
    if !dir.join("frames").is_dir() {
        let n = mocap_data::video::decode_video(root, &dir, &Default::default())?;
        tracing::info!("decoded {n} frames of {} into {}", root.display(), dir.display());
    }
    Ok(dir)
}

/// The frames of a video folder (one sequence): one person tracked by box overlap (any
/// supported keypoint JSON, mapped to SMPL order, missing joints at confidence 0), masks from
/// files or background subtraction, flow from files or DIS, square crops around the keypoint
/// (and mask-file) boxes, smoothed over time.
pub fn from_video(
    folder: &mocap_data::video::VideoFolder,
    root: &Path,
    size: u32,
    v: &crate::nodes::source::VideoFolderSettings,
) -> Result<SequenceSamples, GraphError> {
    use crate::nodes::source::FlowPreset;
    use mocap_data::crops::{person_box, smooth_crops, CropSettings};
    let n = v.max_frames.map_or(folder.len(), |m| m.min(folder.len()));
    let mut rgb = folder.all_frames()?;
    rgb.truncate(n);
    let (track, log) = folder
        .track(&mocap_data::detections::TrackSettings { first: v.person, ..Default::default() })?;
    tracing::info!("{log}");
    let keypoints: Vec<Keypoints2d> =
        (0..n).map(|t| track.smpl_keypoints(t)).collect::<Result<_, _>>()?;
    let (mut masks, how) = folder.silhouettes(&Default::default())?;
    masks.truncate(n);
    let from_files = how == "mask files";
    tracing::info!("masks: {how}");
    let flows: Vec<Option<mocap_types::FlowField>> = if folder.flow.is_complete() {
        (0..n)
            .map(|t| if t + 1 < n { folder.flow(t).map(Some) } else { Ok(None) })
            .collect::<Result<_, _>>()?
    } else {
        let preset = match v.flow {
            FlowPreset::Off => None,
            FlowPreset::Fast => Some(mocap_flow::Preset::Fast),
            FlowPreset::Medium => Some(mocap_flow::Preset::Medium),
        };
        match preset {
            None => vec![None; n],
            Some(p) => {
                let dis = mocap_flow::Dis::new(p.params());
                let t0 = std::time::Instant::now();
                let f = (0..n)
                    .map(|t| {
                        if t + 1 < n {
                            dis.flow_rgb(&rgb[t], &rgb[t + 1]).map(Some)
                        } else {
                            Ok(None)
                        }
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                tracing::info!(
                    "flow: DIS {p:?} for {} pairs in {:.1} s",
                    n.saturating_sub(1),
                    t0.elapsed().as_secs_f64()
                );
                f
            }
        }
    };
    // Boxes: the keypoints', joined by the mask files' (background-subtraction masks may hold
    // other movers, so only the keypoints count then).
    let boxes: Vec<Option<[f32; 4]>> = (0..n)
        .map(|t| person_box(Some(&keypoints[t]), if from_files { Some(&masks[t]) } else { None }))
        .collect();
    let crops =
        smooth_crops(&boxes, &CropSettings { size, margin: v.crop.margin, smooth: v.crop.smooth })?;
    let disk: Vec<DiskFrame> = rgb
        .into_iter()
        .zip(keypoints)
        .zip(masks)
        .zip(flows)
        .map(|(((r, k), m), f)| (r, k, Some(m), f))
        .collect();
    let name =
        root.file_name().map_or_else(|| "video".to_string(), |s| s.to_string_lossy().into_owned());
    from_disk(name, 0, disk, size, Some(&crops))
}

/// The `*_info.mat` files of a folder, sorted.
pub fn surreal_clips(root: &Path) -> Result<Vec<PathBuf>, GraphError> {
    let rd = std::fs::read_dir(root).map_err(|e| GraphError::io("listing", root, e))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with("_info.mat"))
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(GraphError::Invalid(format!(
            "{}: no SURREAL clips (*_info.mat)",
            root.display()
        )));
    }
    Ok(v)
}

/// A SURREAL clip's evidence (frames, joints as keypoints, masks from the part labels, flow),
/// all on the left-right flipped frame (see `mocap_data::surreal`), and its ground truth: the
/// clip's pose and shape posed with `model`, in the orientation of the camera
/// `mocap_camera::surreal_ground_truth` gives for the flipped frame, with the paper's focal
/// length and translation at the fixed `depth` fitted to that camera's projection of the joints
/// ([`fit_focal_translation`]).
pub fn from_surreal(
    info: &Path,
    index: usize,
    max: Option<usize>,
    size: u32,
    model: &BodyModel,
    depth: f32,
) -> Result<SequenceSamples, GraphError> {
    let clip = mocap_data::surreal::SurrealClip::open(info)?;
    let n = max.map_or(clip.num_frames(), |m| m.min(clip.num_frames()));
    let mut disk: Vec<DiskFrame> = Vec::with_capacity(n);
    for t in 0..n {
        let f = clip.frame(t)?;
        let rgb = f.rgb.ok_or_else(|| {
            GraphError::Invalid(format!(
                "{}: no frames folder (extract the .mp4 into {}/)",
                info.display(),
                clip.name
            ))
        })?;
        // One size per clip (the frame's own evidence is checked against it by `frame`).
        if let Some((a, ..)) = disk.first() {
            let b = &rgb;
            if a.dimensions() != b.dimensions() {
                return Err(GraphError::Invalid(format!(
                    "{}: frame {t} is {}x{}, but frame 0 is {}x{}; all frames of a clip must have one size",
                    info.display(),
                    b.width(),
                    b.height(),
                    a.width(),
                    a.height()
                )));
            }
        }
        let flow = if t + 1 < n { f.flow } else { None };
        disk.push((rgb, f.keypoints, f.mask, flow));
    }
    let mut seq = from_disk(clip.name.clone(), index, disk, size, None)?;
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
            rotation_grad: [[0.0; 3]; 3],
        };
        sample.truth = Some(Arc::new(FrameTruth { params, joints, vertices: Some(vertices) }));
    }
    Ok(seq)
}

/// Samples from frames of evidence; the crop of each frame is `crops[i]` when given, else the
/// keypoint box with a 1.25 margin (the whole frame without two confident keypoints).
fn from_disk(
    name: String,
    index: usize,
    disk: Vec<DiskFrame>,
    size: u32,
    crops: Option<&[Crop]>,
) -> Result<SequenceSamples, GraphError> {
    let mut frames = Vec::with_capacity(disk.len());
    for (i, (rgb, keypoints, mask, flow)) in disk.into_iter().enumerate() {
        let confident: Vec<[f32; 2]> = keypoints
            .points()
            .iter()
            .zip(keypoints.confidences())
            .filter(|(_, &c)| c > 0.0)
            .map(|(p, _)| *p)
            .collect();
        let crop = if let Some(c) = crops.and_then(|c| c.get(i)) {
            *c
        } else if confident.len() >= 2 {
            let min = confident.iter().fold([f32::MAX; 2], |m, p| [m[0].min(p[0]), m[1].min(p[1])]);
            let max = confident.iter().fold([f32::MIN; 2], |m, p| [m[0].max(p[0]), m[1].max(p[1])]);
            Crop::around_box(min, max, 1.25, size)?
        } else {
            let (w, h) = (rgb.width() as f32, rgb.height() as f32);
            Crop::new([0.5 * (w - 1.0), 0.5 * (h - 1.0)], w.max(h), size)?
        };
        let crop_rgb = mocap_data::generate::resample_crop(&rgb, &crop);
        let (rgb_planes, heatmaps) = crop_input(&crop_rgb, &keypoints, &crop);
        frames.push(Sample {
            sequence: index,
            frame: i,
            crop,
            rgb_planes: Arc::new(rgb_planes),
            heatmaps: Arc::new(heatmaps),
            keypoints,
            mask: mask.map(Arc::new),
            flow: flow.map(Arc::new),
            rgb: Some(Arc::new(rgb)),
            truth: None,
        });
    }
    Ok(SequenceSamples { name, index, frames })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nodes::{CameraNode, CameraSettings, Projection};

    /// An empty sequence named after its index, made after a delay that varies with the index
    /// (so workers finish out of order).
    fn slow(i: usize) -> Result<SequenceSamples, GraphError> {
        let ms = (i.wrapping_mul(2654435761) >> 7) % 7;
        std::thread::sleep(std::time::Duration::from_millis(ms as u64));
        if i == 13 {
            return Err(GraphError::Invalid("sequence 13 failed".into()));
        }
        Ok(SequenceSamples { name: format!("s{i}"), index: i, frames: Vec::new() })
    }

    #[test]
    fn ordered_streams_deliver_by_index_whatever_the_workers() {
        for workers in [1, 2, 3, 5] {
            let got: Vec<usize> = spawn_ordered(2, Some(9), workers, slow)
                .unwrap()
                .iter()
                .map(|r| r.unwrap().index)
                .collect();
            assert_eq!(got, (2..11).collect::<Vec<_>>(), "{workers} workers");
        }
        // Without end: the consumer takes what it wants and drops the stream.
        let rx = spawn_ordered(0, None, 3, slow).unwrap();
        let first: Vec<usize> = rx.iter().take(5).map(|r| r.unwrap().index).collect();
        assert_eq!(first, vec![0, 1, 2, 3, 4]);
        drop(rx);
        // An error is delivered in its place and ends the stream.
        let all: Vec<Result<usize, String>> = spawn_ordered(10, None, 2, slow)
            .unwrap()
            .iter()
            .map(|r| r.map(|s| s.index).map_err(|e| e.to_string()))
            .collect();
        assert_eq!(all.len(), 4, "{all:?}");
        assert_eq!(all[..3], [Ok(10), Ok(11), Ok(12)]);
        assert!(all[3].as_ref().is_err_and(|e| e.contains("13")), "{all:?}");
    }

    /// The committed vtest.avi excerpt (MediaPipe JSON, masks, a distractor in frame 2, no
    /// flow files): the pedestrian is followed, DIS fills in the flow, crops come from the
    /// boxes at the requested size.
    #[test]
    fn a_real_video_folder_becomes_samples() {
        let dir =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/tests/fixtures/vtest_excerpt");
        let folder = mocap_data::video::VideoFolder::open(&dir).unwrap();
        let settings = crate::nodes::source::VideoFolderSettings {
            root: dir.clone(),
            crop: crate::nodes::source::VideoCrop { size: 48, margin: 1.25, smooth: 1 },
            flow: crate::nodes::source::FlowPreset::Fast,
            person: None,
            max_frames: Some(3),
        };
        let seq = from_video(&folder, &dir, 48, &settings).unwrap();
        assert_eq!(seq.frames.len(), 3);
        for (t, s) in seq.frames.iter().enumerate() {
            assert_eq!(s.crop.size, 48);
            assert!(s.keypoints.confidences()[16] > 0.3, "frame {t}: left shoulder");
            let pelvis = s.keypoints.points()[0];
            assert!(
                (s.crop.centre[0] - pelvis[0]).abs() < 8.0,
                "frame {t}: crop {:?} pelvis {pelvis:?}",
                s.crop
            );
            assert!(s.mask.is_some());
            assert_eq!(s.flow.is_some(), t + 1 < 3, "frame {t}");
        }
        let moving = seq.frames[0]
            .flow
            .as_ref()
            .unwrap()
            .as_slice()
            .iter()
            .filter(|f| f[0].abs() > 0.3)
            .count();
        assert!(moving > 20, "the walking pedestrian moves ({moving} pixels)");
        let bad = crate::nodes::source::VideoFolderSettings { person: Some(3), ..settings };
        assert!(from_video(&folder, &dir, 48, &bad).unwrap_err().to_string().contains("person 3"));
    }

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
        let cam = CameraNode::new(&CameraSettings { projection: Projection::FixedDepth(5.0) });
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
            let ours = cam.camera(p, &s.crop).project(&x[..24]);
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
