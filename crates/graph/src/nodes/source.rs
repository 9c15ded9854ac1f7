//! Source node kinds: synthetic sequences, SURREAL clips, a video folder. A source has no
//! inputs; the runner emits the frames of each step on its ports ([`emit`]).

use crate::error::{GraphError, ResultExt};
use crate::ports::{CropImage, Outputs, Port, PortType as T, Value};
use crate::registry::{BuildContext, Built, Facts, NodeDef, Role, SettingsProblem};
use crate::sample::Sample;
use crate::sources::{self, SequenceStream, Source, SourceOptions};
use mocap_data::generate::{Generator, GeneratorConfig, MotionSource, Preset};
use mocap_smpl::BodyModel;
use serde::Deserialize;
use std::path::PathBuf;

/// The person crops (transform, RGB planes, full frame).
pub const CROP: Port = Port::optional("crop", T::Crop);
/// One heat map per keypoint, of each crop (the network's second input).
pub const HEATMAPS: Port = Port::optional("heatmaps", T::Heatmaps);
/// Keypoints in full-image pixels.
pub const KEYPOINTS: Port = Port::optional("keypoints", T::Keypoints);
/// Foreground masks.
pub const MASK: Port = Port::optional("mask", T::Mask);
/// Optical flow to the next frame.
pub const FLOW: Port = Port::optional("flow", T::Flow);
/// Ground truth.
pub const GT: Port = Port::optional("gt", T::GroundTruth);

const WITH_GT: &[Port] = &[CROP, HEATMAPS, KEYPOINTS, MASK, FLOW, GT];
const WITHOUT_GT: &[Port] = &[CROP, HEATMAPS, KEYPOINTS, MASK, FLOW];

/// The values of a batch of samples on a source's ports (`gt` only when `with_gt`).
pub fn emit(batch: &[Sample], with_gt: bool) -> Outputs {
    let mut out = vec![
        (
            CROP.name,
            Value::Crops(
                batch
                    .iter()
                    .map(|s| CropImage {
                        crop: s.crop,
                        rgb: s.rgb_planes.clone(),
                        frame: s.rgb.clone(),
                    })
                    .collect(),
            ),
        ),
        (HEATMAPS.name, Value::Heatmaps(batch.iter().map(|s| s.heatmaps.clone()).collect())),
        (KEYPOINTS.name, Value::Keypoints(batch.iter().map(|s| s.keypoints.clone()).collect())),
        (MASK.name, Value::Masks(batch.iter().map(|s| s.mask.clone()).collect())),
        (FLOW.name, Value::Flows(batch.iter().map(|s| s.flow.clone()).collect())),
    ];
    if with_gt {
        out.push((GT.name, Value::Truth(batch.iter().map(|s| s.truth.clone()).collect())));
    }
    out
}

/// The crop size sources cut by default.
pub const DEFAULT_CROP: usize = 128;

/// A source's crop side: 32..=1024 pixels (the network's input size).
fn check_crop(crop: usize) -> Result<(), SettingsProblem> {
    if (32..=1024).contains(&crop) {
        Ok(())
    } else {
        Err(SettingsProblem::new("crop", format!("must be 32..=1024 pixels, got {crop}")))
    }
}

fn default_crop() -> usize {
    DEFAULT_CROP
}

// ---------------------------------------------------------------------------------------------

/// Which synthetic preset to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum SyntheticPreset {
    /// SURREAL-like training split.
    SurrealTrain,
    /// SURREAL-like held-out split.
    SurrealTest,
    /// Other motions, cameras, backgrounds and noisier masks (domain shift).
    Studio,
}

/// How the 2D evidence is derived from ground truth.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum Evidence {
    /// Exact keypoints, masks and flow.
    #[default]
    GroundTruth,
    /// Detector-like noise on keypoints, masks and flow.
    Detector,
}

/// Settings of [`SyntheticSequences`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SyntheticSettings {
    /// The preset.
    pub preset: SyntheticPreset,
    /// Number of sequences.
    pub sequences: usize,
    /// Frames per sequence.
    pub frames: usize,
    /// Side of the square person crop in pixels.
    #[serde(default = "default_crop")]
    pub crop: usize,
    /// Exact or detector-like evidence.
    #[serde(default)]
    pub evidence: Evidence,
    /// Procedural motion (the default), motion capture (`Mocap(dir: "data/motion", split:
    /// Train)`, see `mocap_data::mocap::library::MocapSettings`) or a mix
    /// (`Mix(mocap: (dir: ..., split: ...), fraction: 0.5)`).
    #[serde(default)]
    pub motion: MotionSource,
}

/// Procedurally generated SURREAL-like sequences (ground truth known).
pub struct SyntheticSequences;

impl NodeDef for SyntheticSequences {
    type Settings = SyntheticSettings;
    const NAME: &'static str = "SyntheticSequences";
    const DOC: &'static str = "Synthetic SURREAL-like sequences with ground truth, moved by procedural motion or retargeted motion capture.";
    const SETTINGS: &'static str = "`preset` (SurrealTrain, SurrealTest, Studio), `sequences`, `frames`, `crop` (px, 128), `evidence` (GroundTruth, Detector), `motion` (Procedural, Mocap(dir, split: Train/Validation/Test, ...), Mix(mocap, fraction))";
    const ROLE: Role = Role::Source;
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = WITH_GT;

    fn validate(s: &SyntheticSettings) -> Result<(), SettingsProblem> {
        if s.sequences == 0 {
            return Err(SettingsProblem::new("sequences", "must be at least 1"));
        }
        if s.frames < 2 {
            return Err(SettingsProblem::new(
                "frames",
                format!("must be at least 2 (frame pairs), got {}", s.frames),
            ));
        }
        check_crop(s.crop)?;
        if let MotionSource::Mix { fraction, .. } = &s.motion {
            if !(0.0..=1.0).contains(fraction) {
                return Err(SettingsProblem::new(
                    "motion",
                    format!("Mix fraction must be in [0, 1], got {fraction}"),
                ));
            }
        }
        // Settings that need no file; the clip folder is read when the run starts.
        if let Some(m) = s.motion.mocap() {
            m.check().map_err(|e| SettingsProblem::new("motion", e.to_string()))?;
        }
        Ok(())
    }

    fn facts(s: &SyntheticSettings) -> Facts {
        Facts {
            crop_size: Some(s.crop),
            sequences: Some(s.sequences),
            frames: Some(s.frames),
            describe: Some(format!(
                "{:?} x{} sequences of {} frames, {} motion",
                s.preset,
                s.sequences,
                s.frames,
                match &s.motion {
                    MotionSource::Procedural => "procedural".to_string(),
                    MotionSource::Mocap(m) => format!("mocap ({:?} clips)", m.split),
                    MotionSource::Mix { mocap, fraction } => {
                        format!("{:.0} % mocap ({:?} clips)", fraction * 100.0, mocap.split)
                    }
                }
            )),
            // The clip split (disjoint by clip), recorded in the run's resolved.json.
            resolved: Some(serde_json::json!({ "motion": s.motion.record(None) })),
            ..Facts::default()
        }
    }

    fn build(s: &SyntheticSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Source(Box::new(SyntheticSource(s.clone()))))
    }
}

struct SyntheticSource(SyntheticSettings);

impl SyntheticSource {
    /// The generator of these settings.
    fn generator(&self) -> Result<Generator, GraphError> {
        let s = &self.0;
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
        cfg.motion_source = s.motion.clone();
        Generator::new(BodyModel::builtin(), cfg)
            .context("building the synthetic sequence generator")
    }
}

/// Sequence `i` of `generator` as samples.
fn synthetic_samples(
    generator: &Generator,
    seed: u64,
    i: usize,
    depth: f32,
) -> Result<crate::sample::SequenceSamples, GraphError> {
    let _span = tracing::info_span!("source", sequence = i).entered();
    generator
        .sequence(seed, i)
        .with_context(|| format!("generating sequence {i}"))
        .and_then(|seq| sources::from_synthetic(generator, &seq, i, depth))
}

impl Source for SyntheticSource {
    fn start(&self, opts: SourceOptions) -> Result<SequenceStream, GraphError> {
        let generator = self.generator()?;
        let count = self.0.sequences;
        sources::spawn(move |tx| {
            for i in (0..count).filter(|&i| opts.wants(i)) {
                let r = synthetic_samples(&generator, opts.seed, i, opts.depth);
                if tx.send(r).is_err() {
                    return;
                }
            }
        })
    }

    fn stream(
        &self,
        opts: SourceOptions,
        first: usize,
        workers: usize,
    ) -> Result<SequenceStream, GraphError> {
        let generator = self.generator()?;
        sources::spawn_ordered(first, None, workers, move |i| {
            synthetic_samples(&generator, opts.seed, i, opts.depth)
        })
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`SurrealClips`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurrealSettings {
    /// Folder holding the clips.
    pub root: PathBuf,
    /// At most this many frames per clip.
    #[serde(default)]
    pub max_frames: Option<usize>,
    /// Side of the square person crop in pixels (the regressor's input size).
    #[serde(default = "default_crop")]
    pub crop: usize,
}

/// SURREAL clips from disk (`*_info.mat` with their frames, segmentation and flow).
pub struct SurrealClips;

impl NodeDef for SurrealClips {
    type Settings = SurrealSettings;
    const NAME: &'static str = "SurrealClips";
    const DOC: &'static str = "SURREAL clips from a folder, with their ground truth.";
    const SETTINGS: &'static str = "`root` (folder of `*_info.mat` clips with `_segm.mat`, `_gtflow.mat`, frames extracted to `<clip>/`), `max_frames`, `crop` (px, 128); every frame left-right flipped (`mocap_data::surreal`), the truth posed with the pipeline's body model";
    const ROLE: Role = Role::Source;
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = WITH_GT;

    fn validate(s: &SurrealSettings) -> Result<(), SettingsProblem> {
        if s.max_frames == Some(0) {
            return Err(SettingsProblem::new("max_frames", "must be at least 1"));
        }
        check_crop(s.crop)
    }

    fn facts(s: &SurrealSettings) -> Facts {
        Facts {
            crop_size: Some(s.crop),
            frames: s.max_frames,
            describe: Some(s.root.display().to_string()),
            ..Facts::default()
        }
    }

    fn build(s: &SurrealSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Source(Box::new(SurrealSource(s.clone()))))
    }
}

struct SurrealSource(SurrealSettings);

impl Source for SurrealSource {
    fn start(&self, opts: SourceOptions) -> Result<SequenceStream, GraphError> {
        let clips = sources::surreal_clips(&self.0.root)?;
        let max = self.0.max_frames;
        let model = opts.model.clone().unwrap_or_else(BodyModel::builtin);
        sources::spawn(move |tx| {
            for (i, info) in clips.iter().enumerate().filter(|(i, _)| opts.wants(*i)) {
                let _span = tracing::info_span!("source", clip = i).entered();
                let r = sources::from_surreal(info, i, max, opts.crop, &model, opts.depth);
                if tx.send(r).is_err() {
                    return;
                }
            }
        })
    }
}

// ---------------------------------------------------------------------------------------------

/// Settings of [`VideoFolder`].
///
/// The folder holds frames and any detector outputs (`mocap_data::video`); keypoint JSON may
/// come from OpenPose, MediaPipe (`scripts/detect_people.py`) or COCO-17 tools. Missing masks
/// are made by background subtraction, missing flow by DIS (`mocap-flow`). `root` may also be a
/// video file: it is decoded with the `ffmpeg` command-line tool into `<root>.frames/`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoFolderSettings {
    /// Folder holding the frames and detector outputs (or a video file).
    pub root: PathBuf,
    /// The person crop: output size, margin and temporal smoothing.
    #[serde(default)]
    pub crop: VideoCrop,
    /// Flow computed when the folder has none (`Off`: no flow evidence).
    #[serde(default)]
    pub flow: FlowPreset,
    /// The person to follow: index in the first frame's detections (default: the largest).
    #[serde(default)]
    pub person: Option<usize>,
    /// At most this many frames (from the first).
    #[serde(default)]
    pub max_frames: Option<usize>,
}

/// Crop settings of a video folder.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VideoCrop {
    /// Side of the network input in pixels (the regressor's crop size).
    pub size: u32,
    /// Square side = the person box's longer side x this.
    pub margin: f32,
    /// Moving-average half-window over frames for the crop centre and side.
    pub smooth: usize,
}

impl Default for VideoCrop {
    fn default() -> Self {
        Self { size: DEFAULT_CROP as u32, margin: 1.25, smooth: 2 }
    }
}

/// DIS flow preset for video folders without flow files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
pub enum FlowPreset {
    /// No flow (the motion loss has nothing to compare with).
    Off,
    /// DIS fast.
    Fast,
    /// DIS medium.
    #[default]
    Medium,
}

/// A folder of video frames with detector outputs (keypoints, masks, flow); no ground truth.
pub struct VideoFolder;

impl NodeDef for VideoFolder {
    type Settings = VideoFolderSettings;
    const NAME: &'static str = "VideoFolder";
    const DOC: &'static str = "A folder of frames (or a video file) with detector keypoints; masks and flow from files or computed.";
    const SETTINGS: &'static str = "`root` (frames/, keypoints/ OpenPose, MediaPipe or COCO-17 JSON, optional masks/, flow/ .flo, background.png; or a video file), `crop: (size, margin, smooth)`, `flow` (Medium, Fast or Off), `person: Some(i)`, `max_frames`";
    const ROLE: Role = Role::Source;
    const INPUTS: &'static [Port] = &[];
    const OUTPUTS: &'static [Port] = WITHOUT_GT;

    fn validate(s: &VideoFolderSettings) -> Result<(), SettingsProblem> {
        check_crop(s.crop.size as usize)?;
        if !(s.crop.margin.is_finite() && s.crop.margin > 0.0 && s.crop.margin <= 100.0) {
            return Err(SettingsProblem::new(
                "crop",
                format!("`margin` must be in (0, 100], got {}", s.crop.margin),
            ));
        }
        if s.max_frames == Some(0) {
            return Err(SettingsProblem::new("max_frames", "must be at least 1"));
        }
        Ok(())
    }

    fn facts(s: &VideoFolderSettings) -> Facts {
        Facts {
            crop_size: Some(s.crop.size as usize),
            sequences: Some(1),
            frames: s.max_frames,
            describe: Some(s.root.display().to_string()),
            ..Facts::default()
        }
    }

    fn build(s: &VideoFolderSettings, _ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        Ok(Built::Source(Box::new(VideoSource(s.clone()))))
    }
}

struct VideoSource(VideoFolderSettings);

impl Source for VideoSource {
    fn start(&self, opts: SourceOptions) -> Result<SequenceStream, GraphError> {
        let root = sources::video_root(&self.0.root)?;
        let folder = mocap_data::video::VideoFolder::open(&root)
            .with_context(|| format!("opening the video folder {}", root.display()))?;
        tracing::info!("video folder: {}", folder.summary());
        let settings = self.0.clone();
        sources::spawn(move |tx| {
            // One sequence, index 0.
            if opts.wants(0) {
                let _ = tx.send(sources::from_video(&folder, &root, opts.crop, &settings));
            }
        })
    }
}
