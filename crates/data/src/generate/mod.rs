//! The synthetic sequence generator: SMPL bodies in motion, rendered by ray casting.
//!
//! Per sequence (deterministic from `(seed, index)`): a motion ([`crate::motion`]), a shape, a
//! fixed camera that keeps the person in view ([`crate::sampling`]), clothing (per-vertex
//! colours by body region with stripes, checks or plain cloth), a random directional light and
//! ambient term (Lambertian shading), and a background (procedural texture or an image from a
//! folder). Each frame is ray cast with the visibility crate ([`mocap_visibility::MeshBvh`]):
//! RGB, mask, part labels (SMPL's 24 parts by largest skinning weight), depth, and exact forward
//! optical flow t -> t+1 (the projected motion of each visible surface point, interpolated with
//! the hit's barycentrics), plus 2D/3D joints, vertices and all parameters. A square person
//! crop around the 2D joints (margin and jitter) is resampled to `crop_size`, its transform
//! stored. [`FrameMode::CropOnly`] renders only the crop window (for fast training data).
//! Evidence (keypoints, masks, flow) goes through the noise models of [`crate::noise`].

mod appearance;
mod config;
mod sheet;

pub use appearance::{procedural_background, resample_crop};
pub use config::{Background, FrameMode, GeneratorConfig, MotionSource, Preset};
pub use sheet::contact_sheet;
pub(crate) use sheet::draw_line;

use crate::error::{DataError, Result};
use crate::format::{
    self, CropRecord, DatasetIndex, FrameData, FrameTruth, SequenceMeta, SequenceTruth,
};
use crate::keypoints::{smpl_to_openpose, SMPL_LR_PAIRS};
use crate::mocap::library::{ClipSplit, MocapLibrary};
use crate::motion::sample_motion;
use crate::rng::Rng;
use appearance::{bilinear, Appearance};
use image::{GrayImage, ImageBuffer, Luma, Rgb, RgbImage};
use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};
use mocap_types::{Crop, FlowField, Keypoints2d, Mask, NUM_JOINTS};
use mocap_visibility::{Intrinsics, MeshBvh, Render, NO_FACE};
use std::path::{Path, PathBuf};

/// Per-frame poses, translations and a one-line note on where the motion came from.
type SequenceMotion = (Vec<[f32; 72]>, Vec<[f32; 3]>, String);

/// One generated sequence, in memory.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// Ground truth.
    pub truth: SequenceTruth,
    /// Per-frame images and evidence (the noisy evidence; see `truth_masks` for exact masks).
    pub frames: Vec<FrameData>,
    /// Exact masks (before mask noise), full-frame or crop per the mode.
    pub truth_masks: Vec<Mask>,
    /// Exact forward flow (before flow noise), `T - 1` fields.
    pub truth_flow: Vec<FlowField>,
}

/// SMPL part (largest skinning weight) of every vertex.
fn vertex_parts(model: &BodyModel) -> Vec<u8> {
    let w = &model.data().weights;
    w.chunks(NUM_JOINTS)
        .map(|row| {
            let mut best = 0;
            for (j, &v) in row.iter().enumerate() {
                if v > row[best] {
                    best = j;
                }
            }
            best as u8
        })
        .collect()
}

/// The generator: a body model, settings, and per-model tables.
pub struct Generator {
    model: BodyModel,
    cfg: GeneratorConfig,
    parts: Vec<u8>,
    /// Rest-pose vertex positions (pattern coordinates).
    rest: Vec<[f32; 3]>,
    backgrounds: Vec<PathBuf>,
    mocap: Option<std::sync::Arc<MocapLibrary>>,
}

impl std::fmt::Debug for Generator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Generator").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl Generator {
    /// A generator for `model` with settings `cfg` (validated).
    pub fn new(model: BodyModel, cfg: GeneratorConfig) -> Result<Self> {
        let bad = |setting: &str, message: &str| DataError::Setting {
            setting: setting.into(),
            message: message.into(),
        };
        if cfg.num_frames < 2 {
            return Err(bad("num_frames", "at least 2 frames (flow needs a next frame)"));
        }
        if cfg.crop_size == 0 || cfg.crop_size > 4096 {
            return Err(bad("crop_size", "between 1 and 4096 pixels"));
        }
        let (w, h) = cfg.camera.image_size;
        if w == 0 || h == 0 || w > 8192 || h > 8192 {
            return Err(bad("camera.image_size", "width and height between 1 and 8192"));
        }
        if !(cfg.crop_margin.is_finite() && cfg.crop_margin > 0.5) {
            return Err(bad("crop_margin", "a finite factor above 0.5"));
        }
        let backgrounds = match &cfg.background {
            Background::ImageFolder(dir) => {
                let rd = std::fs::read_dir(dir)
                    .map_err(|e| DataError::io(dir, "listing background folder", e))?;
                let mut v: Vec<PathBuf> = rd
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| {
                        p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                            matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                        })
                    })
                    .collect();
                v.sort();
                if v.is_empty() {
                    return Err(DataError::Missing {
                        path: dir.clone(),
                        what: "background images (*.png, *.jpg)".into(),
                    });
                }
                v
            }
            _ => Vec::new(),
        };
        let mocap = match &cfg.motion_source {
            MotionSource::Procedural => None,
            MotionSource::Mocap(m) => Some(m),
            MotionSource::Mix { mocap, fraction } => {
                if !(0.0..=1.0).contains(fraction) {
                    return Err(bad("motion_source.fraction", "a fraction in [0, 1]"));
                }
                Some(mocap)
            }
        };
        let mocap = mocap.map(MocapLibrary::open).transpose()?.map(std::sync::Arc::new);
        let parts = vertex_parts(&model);
        let rest = model.data().v_template.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        Ok(Self { model, cfg, parts, rest, backgrounds, mocap })
    }

    /// The settings.
    pub fn config(&self) -> &GeneratorConfig {
        &self.cfg
    }

    /// The body model.
    pub fn model(&self) -> &BodyModel {
        &self.model
    }

    /// The clip split of the mocap motion source (`None` for procedural motion).
    pub fn motion_split(&self) -> Option<&ClipSplit> {
        self.mocap.as_deref().map(MocapLibrary::split)
    }

    /// What the run's motion is, for its resolved settings: the source and, for mocap, the
    /// clip split (train, validation, test clip names) and which part this generator draws.
    pub fn motion_record(&self) -> serde_json::Value {
        self.cfg.motion_source.record(self.motion_split())
    }

    /// Poses, translations and a note for one sequence's motion.
    fn sample_sequence_motion(
        &self,
        root: &Rng,
        betas: &[f32],
        t_count: usize,
    ) -> Result<SequenceMotion> {
        let mocap = match (&self.cfg.motion_source, &self.mocap) {
            (MotionSource::Mocap(_), Some(lib)) => Some(lib),
            (MotionSource::Mix { fraction, .. }, Some(lib)) => {
                root.fork(8).chance(*fraction).then_some(lib)
            }
            _ => None,
        };
        let Some(lib) = mocap else {
            let m = sample_motion(&mut root.fork(1), &self.cfg.motion, t_count);
            return Ok((
                m.iter().map(|f| f.pose).collect(),
                m.iter().map(|f| f.transl).collect(),
                "motion: procedural".into(),
            ));
        };
        let rest = crate::mocap::retarget::rest_joints(&self.model, betas)
            .map_err(|e| DataError::Setting { setting: "betas".into(), message: e.to_string() })?;
        let (frames, d) =
            lib.sample(&mut root.fork(1), &rest, f64::from(self.cfg.motion.fps), t_count)?;
        let mut note = format!(
            "motion: mocap clip {} ({:?} split), start {:.3} s, speed {:.3}, {}mirrored, yaw {:.3} rad",
            d.clip,
            lib.settings().split,
            d.start,
            d.speed,
            if d.mirrored { "" } else { "not " },
            d.yaw
        );
        if let Some((clip, start)) = &d.arms_from {
            note += &format!(", arms from {clip} at {start:.3} s");
        }
        Ok((
            frames.iter().map(|f| f.pose).collect(),
            frames.iter().map(|f| f.transl).collect(),
            note,
        ))
    }

    /// Seed of sequence `index` of a dataset made with `seed`.
    pub fn sequence_seed(&self, seed: u64, index: usize) -> u64 {
        let mut r =
            Rng::new(seed ^ Preset::parse(&self.cfg.name).map(|p| p.seed_stream()).unwrap_or(0))
                .fork(index as u64);
        r.next_u64()
    }

    /// Generates sequence `index` (named `seq_NNNNN`) from `seed`.
    pub fn sequence(&self, seed: u64, index: usize) -> Result<Sequence> {
        let mut ws = Workspace::new();
        let mut scratch = Scratch::default();
        self.sequence_with(seed, index, &mut ws, &mut scratch)
    }

    fn sequence_with(
        &self,
        seed: u64,
        index: usize,
        ws: &mut Workspace,
        scratch: &mut Scratch,
    ) -> Result<Sequence> {
        let cfg = &self.cfg;
        let gen_err = |m: String| DataError::Generate { sequence: index, message: m };
        let s = self.sequence_seed(seed, index);
        let root = Rng::new(s);
        let t_count = cfg.num_frames;
        let mut betas = cfg.shape.sample(&mut root.fork(2));
        betas.resize(self.model.num_betas(), 0.0);
        let (motion_poses, motion_transl, motion_note) =
            self.sample_sequence_motion(&root, &betas, t_count)?;
        // Body forward for all frames at once.
        let poses: Vec<f32> = motion_poses.iter().flatten().copied().collect();
        let transl: Vec<f32> = motion_transl.iter().flatten().copied().collect();
        let all_betas: Vec<f32> = (0..t_count).flat_map(|_| betas.iter().copied()).collect();
        let input = ForwardInput::new(t_count, &all_betas, Pose::Full(&poses)).with_transl(&transl);
        let out =
            self.model.forward(&input, ws).map_err(|e| gen_err(format!("body model: {e}")))?;
        let nv = out.num_vertices;
        let nj = out.num_joints;
        let verts: Vec<[f32; 3]> = out.vertices.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        let joints: Vec<[f32; 3]> = out.joints.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        let pelvis: Vec<[f32; 3]> = (0..t_count).map(|t| joints[t * nj]).collect();
        let camera = cfg.camera.sample(&mut root.fork(3), &pelvis);
        let look = Appearance::sample(&mut root.fork(4), &self.parts, &self.rest, cfg.ambient);
        let (w, h) = (camera.image_size[0], camera.image_size[1]);
        let background = self.background(&mut root.fork(7), w, h)?;
        let mut noise_rng = root.fork(5);
        let mut crop_rng = root.fork(6);

        // Per-frame camera-frame vertices and projections.
        let cam_verts: Vec<Vec<[f32; 3]>> = (0..t_count)
            .map(|t| verts[t * nv..(t + 1) * nv].iter().map(|&v| camera.to_camera(v)).collect())
            .collect();
        let proj: Vec<Vec<[f32; 2]>> = cam_verts
            .iter()
            .map(|vs| vs.iter().map(|&c| camera.project_camera(c)).collect())
            .collect();

        let faces = self.model.faces();
        let mut bvh: Option<MeshBvh> = None;
        let mut frames = Vec::with_capacity(t_count);
        let mut truth_frames = Vec::with_capacity(t_count);
        let mut truth_masks = Vec::with_capacity(t_count);
        let mut truth_flow = Vec::with_capacity(t_count);
        for t in 0..t_count {
            let j3: Vec<[f32; 3]> = joints[t * nj..t * nj + NUM_JOINTS].to_vec();
            let j2: Vec<[f32; 2]> = j3.iter().map(|&p| camera.project(p)).collect();
            let crop = self
                .crop_around(&j2, &mut crop_rng)
                .map_err(|e| gen_err(format!("frame {t}: crop: {e}")))?;
            // Render target: full frame or the crop window.
            let intr = match cfg.mode {
                FrameMode::Full => Intrinsics::new(camera.focal, camera.principal, w, h),
                FrameMode::CropOnly => {
                    let s = crop.scale();
                    let c = 0.5 * (crop.size as f32 - 1.0);
                    Intrinsics::new(
                        camera.focal * s,
                        [
                            c + s * (camera.principal[0] - crop.centre[0]),
                            c + s * (camera.principal[1] - crop.centre[1]),
                        ],
                        crop.size,
                        crop.size,
                    )
                }
            };
            let to_target = |p: [f32; 2]| match cfg.mode {
                FrameMode::Full => p,
                FrameMode::CropOnly => crop.full_to_crop(p),
            };
            match &mut bvh {
                None => {
                    bvh = Some(
                        MeshBvh::build(&cam_verts[t], faces)
                            .map_err(|e| gen_err(format!("BVH: {e}")))?,
                    )
                }
                Some(b) => {
                    b.update(
                        &cam_verts[t],
                        mocap_visibility::UpdatePolicy::Auto { max_cost_growth: 1.3 },
                    )
                    .map_err(|e| gen_err(format!("BVH: {e}")))?;
                }
            }
            let b = bvh.as_ref().ok_or_else(|| gen_err("BVH missing".into()))?;
            b.render_into(&intr, &mut scratch.render)
                .map_err(|e| gen_err(format!("render: {e}")))?;
            let r = &scratch.render;
            let (tw, th) = (intr.width, intr.height);
            // Background for the target window.
            let bg = match cfg.mode {
                FrameMode::Full => background.clone(),
                FrameMode::CropOnly => resample_crop(&background, &crop),
            };
            let (rgb, parts, depth) = self.shade(r, faces, &cam_verts[t], &look, &bg, t);
            let mask = Mask::new(tw as usize, th as usize, r.mask())
                .map_err(|e| gen_err(e.to_string()))?;
            // Exact forward flow: next-frame projection minus this frame's, per visible point.
            let flow = if t + 1 < t_count {
                let disp: Vec<[f32; 2]> = proj[t]
                    .iter()
                    .zip(&proj[t + 1])
                    .map(|(a, b)| {
                        let (a, b) = (to_target(*a), to_target(*b));
                        [b[0] - a[0], b[1] - a[1]]
                    })
                    .collect();
                let v = r
                    .interpolate(faces, &disp, [0.0, 0.0])
                    .map_err(|e| gen_err(format!("flow: {e}")))?;
                Some(
                    FlowField::new(tw as usize, th as usize, v)
                        .map_err(|e| gen_err(e.to_string()))?,
                )
            } else {
                None
            };
            // Evidence with noise.
            let kp_truth = Keypoints2d::all_confident(j2.iter().map(|&p| to_target(p)).collect())
                .map_err(|e| gen_err(format!("frame {t}: joints: {e}")))?;
            let kp = cfg.noise.keypoints.apply(&mut noise_rng, &kp_truth, &SMPL_LR_PAIRS);
            let kp = smpl_to_openpose(&kp, cfg.keypoint_layout);
            let noisy_mask = cfg.noise.mask.apply(&mut noise_rng, &mask);
            let noisy_flow = flow.as_ref().map(|f| cfg.noise.flow.apply(&mut noise_rng, f));
            // In crop-only mode the rendered crop is the frame (and the sequence folder is a
            // video folder of crops); full frames also carry the resampled crop.
            let crop_rgb = match cfg.mode {
                FrameMode::Full => Some(resample_crop(&rgb, &crop)),
                FrameMode::CropOnly => None,
            };
            let data = FrameData {
                rgb: Some(rgb),
                mask: Some(noisy_mask),
                parts: Some(parts),
                depth: Some(depth),
                flow: noisy_flow,
                keypoints: Some(kp),
                crop_rgb,
            };
            frames.push(data);
            truth_masks.push(mask);
            if let Some(f) = flow {
                truth_flow.push(f);
            }
            truth_frames.push(FrameTruth {
                pose: motion_poses[t].to_vec(),
                transl: motion_transl[t],
                joints3d: j3,
                joints2d: j2,
                crop: Some(CropRecord::from(crop)),
            });
        }
        let meta = SequenceMeta {
            format: format::FORMAT_VERSION.into(),
            name: format!("seq_{index:05}"),
            fps: cfg.motion.fps,
            image_size: match cfg.mode {
                FrameMode::Full => [w, h],
                FrameMode::CropOnly => [cfg.crop_size, cfg.crop_size],
            },
            num_frames: t_count,
            seed: s,
            source: cfg.name.clone(),
            keypoint_layout: cfg.keypoint_layout,
            notes: vec![
                format!("mode: {:?}", cfg.mode),
                motion_note,
                format!(
                    "evidence noise: keypoints {}, masks {}, flow {}",
                    on_off(!cfg.noise.keypoints.is_off()),
                    on_off(!cfg.noise.mask.is_off()),
                    on_off(!cfg.noise.flow.is_off())
                ),
                "keypoints, masks, flow and depth are in the rendered window (full frame or crop)"
                    .into(),
            ],
        };
        let vertices = cfg
            .store_vertices
            .then(|| (0..t_count).map(|t| verts[t * nv..(t + 1) * nv].to_vec()).collect());
        let truth = SequenceTruth { meta, betas, camera, frames: truth_frames, vertices };
        Ok(Sequence { truth, frames, truth_masks, truth_flow })
    }

    /// The square crop around the 2D joints with margin and jitter.
    fn crop_around(
        &self,
        j2: &[[f32; 2]],
        rng: &mut Rng,
    ) -> std::result::Result<Crop, mocap_types::CropError> {
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in j2 {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let j = self.cfg.crop_jitter;
        // Joints sit inside the silhouette: pad the extent for the head top, feet and hands.
        let ext = (hi[0] - lo[0]).max(hi[1] - lo[1]) * 1.15 + 4.0;
        let side = ext * self.cfg.crop_margin * (1.0 + rng.uniform(-j, j));
        let centre = [
            0.5 * (lo[0] + hi[0]) + rng.uniform(-j, j) * side,
            0.5 * (lo[1] + hi[1]) + rng.uniform(-j, j) * side,
        ];
        Crop::new(centre, side, self.cfg.crop_size)
    }

    fn background(&self, rng: &mut Rng, w: u32, h: u32) -> Result<RgbImage> {
        match &self.cfg.background {
            Background::Procedural => Ok(procedural_background(rng, w, h, false)),
            Background::Studio => Ok(procedural_background(rng, w, h, true)),
            Background::ImageFolder(_) => {
                let p = &self.backgrounds[rng.below(self.backgrounds.len())];
                let img = format::read_rgb(p)?;
                // A random window of the image (at least half of it), resized to the frame.
                let (iw, ih) = img.dimensions();
                let s = rng.uniform(0.5, 1.0);
                let aspect = w as f32 / h as f32;
                let (mut cw, mut ch) = (iw as f32 * s, iw as f32 * s / aspect);
                if ch > ih as f32 {
                    ch = ih as f32 * s;
                    cw = ch * aspect;
                }
                let x0 = rng.uniform(0.0, (iw as f32 - cw).max(0.0));
                let y0 = rng.uniform(0.0, (ih as f32 - ch).max(0.0));
                Ok(RgbImage::from_fn(w, h, |x, y| {
                    let u = x0 + (x as f32 + 0.5) * cw / w as f32 - 0.5;
                    let v = y0 + (y as f32 + 0.5) * ch / h as f32 - 0.5;
                    Rgb(bilinear(&img, u, v))
                }))
            }
        }
    }

    /// Shades the rendered surface over the background: RGB, part labels, depth (mm).
    fn shade(
        &self,
        r: &Render,
        faces: &[[u32; 3]],
        verts: &[[f32; 3]],
        look: &Appearance,
        bg: &RgbImage,
        _t: usize,
    ) -> (RgbImage, GrayImage, ImageBuffer<Luma<u16>, Vec<u16>>) {
        let (w, h) = (r.width, r.height);
        let mut rgb = bg.clone();
        let mut parts = GrayImage::new(w, h);
        let mut depth = ImageBuffer::<Luma<u16>, Vec<u16>>::new(w, h);
        for (i, &f) in r.face.iter().enumerate() {
            if f == NO_FACE {
                continue;
            }
            let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
            let tri = faces[f as usize];
            let bw = r.bary[i];
            let (a, b, c) =
                (verts[tri[0] as usize], verts[tri[1] as usize], verts[tri[2] as usize]);
            let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let mut n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
            n = [n[0] / len, n[1] / len, n[2] / len];
            // Two-sided: face the camera (the view ray points along +z towards the surface).
            let p = [
                bw[0] * a[0] + bw[1] * b[0] + bw[2] * c[0],
                bw[0] * a[1] + bw[1] * b[1] + bw[2] * c[1],
                bw[0] * a[2] + bw[1] * b[2] + bw[2] * c[2],
            ];
            if n[0] * p[0] + n[1] * p[1] + n[2] * p[2] > 0.0 {
                n = [-n[0], -n[1], -n[2]];
            }
            let diffuse = -(n[0] * look.light[0] + n[1] * look.light[1] + n[2] * look.light[2]);
            let shade = look.ambient + (1.0 - look.ambient) * diffuse.max(0.0);
            let mut col = [0.0f32; 3];
            for (k, &vi) in tri.iter().enumerate() {
                let vc = look.colours[vi as usize];
                for ch in 0..3 {
                    col[ch] += bw[k] * vc[ch];
                }
            }
            rgb.put_pixel(
                x,
                y,
                Rgb([
                    (col[0] * shade * look.tint[0] * 255.0).clamp(0.0, 255.0) as u8,
                    (col[1] * shade * look.tint[1] * 255.0).clamp(0.0, 255.0) as u8,
                    (col[2] * shade * look.tint[2] * 255.0).clamp(0.0, 255.0) as u8,
                ]),
            );
            let k = if bw[0] >= bw[1] && bw[0] >= bw[2] {
                0
            } else if bw[1] >= bw[2] {
                1
            } else {
                2
            };
            parts.put_pixel(x, y, Luma([1 + self.parts[tri[k] as usize]]));
            depth.put_pixel(x, y, Luma([(r.depth[i] * 1000.0).round().clamp(1.0, 65535.0) as u16]));
        }
        (rgb, parts, depth)
    }

    /// Generates `count` sequences with `threads` workers (a crossbeam pool; each worker
    /// renders single-threaded) and writes them under `out` with `dataset.json` and a contact
    /// sheet. Returns the index.
    pub fn write_dataset(
        &self,
        out: &Path,
        seed: u64,
        count: usize,
        threads: usize,
    ) -> Result<DatasetIndex> {
        std::fs::create_dir_all(out).map_err(|e| DataError::io(out, "creating folder", e))?;
        // The first sequences are kept for the contact sheet as they pass by.
        let keep = std::sync::Mutex::new(Vec::<(usize, Sequence)>::new());
        self.generate_parallel(seed, count, threads, |i, seq| {
            let dir = out.join(&seq.truth.meta.name);
            write_sequence(&dir, seq)?;
            if i < SHEET_ROWS {
                if let Ok(mut k) = keep.lock() {
                    k.push((i, seq.clone()));
                }
            }
            Ok(i)
        })?;
        let mut kept = keep.into_inner().unwrap_or_default();
        kept.sort_by_key(|(i, _)| *i);
        let seqs: Vec<&Sequence> = kept.iter().map(|(_, s)| s).collect();
        let sheet = contact_sheet(&seqs, 6);
        format::write_png(&sheet, &out.join("contact_sheet.png"), "contact sheet")?;
        let index = DatasetIndex {
            format: format::FORMAT_VERSION.into(),
            sequences: (0..count).map(|i| format!("seq_{i:05}")).collect(),
            settings: serde_json::json!({
                "seed": seed,
                "generator": self.cfg,
                "motion": self.motion_record(),
            }),
        };
        format::write_index(out, &index)?;
        Ok(index)
    }

    /// Generates sequences `0..count` on `threads` background workers and sends them, in
    /// completion order, over a bounded channel of `capacity` (so generation runs ahead of the
    /// consumer by at most that many sequences). The channel closes after the last sequence or
    /// the first error; dropping the receiver stops the workers.
    pub fn stream(
        self: std::sync::Arc<Self>,
        seed: u64,
        count: usize,
        threads: usize,
        capacity: usize,
    ) -> crossbeam::channel::Receiver<Result<(usize, Sequence)>> {
        let (tx, rx) = crossbeam::channel::bounded(capacity.max(1));
        let next = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        for _ in 0..threads.max(1) {
            let (tx, next, gen) = (tx.clone(), next.clone(), self.clone());
            std::thread::spawn(move || {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
                let mut ws = Workspace::new();
                let mut scratch = Scratch::default();
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= count {
                        break;
                    }
                    let mut run = || gen.sequence_with(seed, i, &mut ws, &mut scratch);
                    let r = match &pool {
                        Ok(p) => p.install(&mut run),
                        Err(_) => run(),
                    };
                    let failed = r.is_err();
                    if tx.send(r.map(|s| (i, s))).is_err() || failed {
                        next.store(count, std::sync::atomic::Ordering::Relaxed);
                        break;
                    }
                }
            });
        }
        rx
    }

    /// Runs `sink` on every generated sequence `0..count`, generating on `threads` crossbeam
    /// workers (each single-threaded inside); sequences reach `sink` in completion order.
    pub fn generate_parallel<F>(
        &self,
        seed: u64,
        count: usize,
        threads: usize,
        sink: F,
    ) -> Result<Vec<usize>>
    where
        F: Fn(usize, &Sequence) -> Result<usize> + Sync,
    {
        let threads = threads.max(1);
        let next = std::sync::atomic::AtomicUsize::new(0);
        let (tx, rx) = crossbeam::channel::bounded::<Result<usize>>(threads * 2);
        let mut done = Vec::with_capacity(count);
        let mut first_err: Option<DataError> = None;
        crossbeam::scope(|scope| {
            for _ in 0..threads {
                let tx = tx.clone();
                let next = &next;
                let sink = &sink;
                scope.spawn(move |_| {
                    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
                    let mut ws = Workspace::new();
                    let mut scratch = Scratch::default();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= count {
                            break;
                        }
                        let mut run = || -> Result<usize> {
                            let seq = self.sequence_with(seed, i, &mut ws, &mut scratch)?;
                            sink(i, &seq)
                        };
                        let r = match &pool {
                            Ok(p) => p.install(&mut run),
                            Err(_) => run(),
                        };
                        if tx.send(r).is_err() {
                            break;
                        }
                    }
                });
            }
            drop(tx);
            for r in rx.iter() {
                match r {
                    Ok(i) => done.push(i),
                    Err(e) => {
                        if first_err.is_none() {
                            first_err = Some(e);
                        }
                        next.store(count, std::sync::atomic::Ordering::Relaxed);
                    }
                }
            }
        })
        .map_err(|_| DataError::Generate {
            sequence: 0,
            message: "a worker thread panicked".into(),
        })?;
        match first_err {
            Some(e) => Err(e),
            None => Ok(done),
        }
    }
}

fn on_off(b: bool) -> &'static str {
    if b {
        "on"
    } else {
        "off"
    }
}

/// Sequences (rows) shown on a dataset's contact sheet.
const SHEET_ROWS: usize = 4;

/// Reusable per-worker buffers.
#[derive(Default)]
struct Scratch {
    render: Render,
}

/// Writes one sequence (frames and ground truth) into `dir`.
pub fn write_sequence(dir: &Path, seq: &Sequence) -> Result<()> {
    for (t, f) in seq.frames.iter().enumerate() {
        format::write_frame(dir, t, f)?;
    }
    format::write_truth(dir, &seq.truth)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keypoints::OpenPoseLayout;
    use crate::sampling::CameraRanges;

    fn small_cfg() -> GeneratorConfig {
        GeneratorConfig {
            num_frames: 4,
            camera: CameraRanges {
                image_size: (160, 120),
                focal: (160.0, 200.0),
                ..CameraRanges::default()
            },
            store_vertices: false,
            ..GeneratorConfig::preset(Preset::SurrealTrain)
        }
    }

    fn generator(cfg: GeneratorConfig) -> Generator {
        Generator::new(BodyModel::builtin(), cfg).unwrap()
    }

    #[test]
    fn same_seed_gives_the_same_bytes_and_other_seeds_differ() {
        let g = generator(small_cfg());
        let dir = std::env::temp_dir().join(format!("mocap-gen-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let a = g.sequence(5, 0).unwrap();
        write_sequence(&dir.join("a"), &a).unwrap();
        let b = g.sequence(5, 0).unwrap();
        write_sequence(&dir.join("b"), &b).unwrap();
        let c = g.sequence(6, 0).unwrap();
        for rel in [
            "frames/000002.png",
            "masks/000001.png",
            "flow/000000.flo",
            "keypoints/000003_keypoints.json",
            "sequence.npz",
            "sequence.json",
            "crops/000000.png",
        ] {
            let x = std::fs::read(dir.join("a").join(rel)).unwrap();
            let y = std::fs::read(dir.join("b").join(rel)).unwrap();
            assert!(x == y, "{rel} differs between two runs with the same seed");
        }
        assert_ne!(a.truth.frames[0].pose, c.truth.frames[0].pose);
        // Read back what was written.
        let t = format::read_truth_json(&dir.join("a")).unwrap();
        assert_eq!(t.frames, a.truth.frames);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stored_joints_project_and_flow_carries_the_mask() {
        let g = generator(small_cfg().without_noise());
        let s = g.sequence(11, 1).unwrap();
        let cam = &s.truth.camera;
        for f in &s.truth.frames {
            for (j3, j2) in f.joints3d.iter().zip(&f.joints2d) {
                // f64 reference projection.
                let r = cam.rotation.map(|row| row.map(|v| v as f64));
                let t = cam.translation.map(|v| v as f64);
                let x = j3.map(|v| v as f64);
                let p: [f64; 3] = std::array::from_fn(|k| {
                    r[k][0] * x[0] + r[k][1] * x[1] + r[k][2] * x[2] + t[k]
                });
                let u = cam.focal as f64 * p[0] / p[2] + cam.principal[0] as f64;
                let v = cam.focal as f64 * p[1] / p[2] + cam.principal[1] as f64;
                assert!((u - j2[0] as f64).abs() < 1e-3 && (v - j2[1] as f64).abs() < 1e-3);
            }
        }
        // The person is in view and the mask is a plausible size.
        for m in &s.truth_masks {
            let n = m.count_foreground();
            assert!(n > 200 && n < 160 * 120 / 2, "mask pixels {n}");
        }
        // Forward-warp mask t by its flow: it lands on mask t+1 (up to disocclusions).
        for t in 0..s.truth_flow.len() {
            let (m0, m1, f) = (&s.truth_masks[t], &s.truth_masks[t + 1], &s.truth_flow[t]);
            let (mut hit, mut total) = (0, 0);
            for (x, y) in m0.foreground_pixels() {
                let d = f.get(x, y).unwrap();
                let (u, v) = ((x as f32 + d[0]).round(), (y as f32 + d[1]).round());
                total += 1;
                if u >= 0.0 && v >= 0.0 && m1.is_foreground(u as usize, v as usize) {
                    hit += 1;
                }
            }
            let frac = hit as f32 / total as f32;
            assert!(
                frac > 0.97,
                "frame {t}: only {frac} of the warped mask lands on the next mask"
            );
            // Zero flow would do worse when the person moves.
            let still = m0.foreground_pixels().filter(|&(x, y)| m1.is_foreground(x, y)).count()
                as f32
                / total as f32;
            assert!(frac >= still, "flow warp {frac} worse than no motion {still}");
        }
        // Evidence equals the truth with noise off.
        assert_eq!(s.frames[0].mask.as_ref().unwrap(), &s.truth_masks[0]);
        let kp = s.frames[0].keypoints.as_ref().unwrap();
        assert_eq!(kp.points()[2], s.truth.frames[0].joints2d[17]);
    }

    #[test]
    fn crop_only_mode_renders_the_crop_window() {
        let cfg = GeneratorConfig {
            mode: FrameMode::CropOnly,
            crop_size: 64,
            ..small_cfg().without_noise()
        };
        let g = generator(cfg);
        let s = g.sequence(3, 0).unwrap();
        let f = &s.frames[0];
        assert!(f.crop_rgb.is_none());
        assert_eq!(f.rgb.as_ref().unwrap().dimensions(), (64, 64));
        let crop = s.truth.frames[0].crop.unwrap().to_crop(Path::new("x")).unwrap();
        // Joints in crop space are inside the crop, and the person fills a good part of it.
        for j in &s.truth.frames[0].joints2d {
            let c = crop.full_to_crop(*j);
            assert!(c[0] > 0.0 && c[0] < 64.0 && c[1] > 0.0 && c[1] < 64.0);
        }
        // The person spans most of the crop's height.
        let rows: Vec<usize> = s.truth_masks[0].foreground_pixels().map(|(_, y)| y).collect();
        let span = rows.iter().max().unwrap() - rows.iter().min().unwrap();
        assert!(span > 32 && span < 64, "person spans {span} of 64 rows");
    }

    #[test]
    fn written_datasets_read_back_as_video_folders() {
        let cfg = GeneratorConfig {
            mode: FrameMode::CropOnly,
            crop_size: 48,
            num_frames: 3,
            ..small_cfg()
        };
        let g = generator(cfg);
        let dir = std::env::temp_dir().join(format!("mocap-ds-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let index = g.write_dataset(&dir, 2, 2, 2).unwrap();
        assert_eq!(format::read_index(&dir).unwrap().sequences, index.sequences);
        assert!(dir.join("contact_sheet.png").exists());
        let v = crate::video::VideoFolder::open(&dir.join("seq_00001")).unwrap();
        assert_eq!(v.len(), 3);
        assert!(
            v.keypoints.is_complete() && v.masks.is_complete() && v.flow.is_complete(),
            "{}",
            v.summary()
        );
        let (kp, layout) = v.keypoints(2).unwrap().unwrap();
        assert_eq!((kp.len(), layout), (25, OpenPoseLayout::Body25));
        assert_eq!(v.frame(0).unwrap().dimensions(), (48, 48));
        let t = format::read_truth_json(&dir.join("seq_00001")).unwrap();
        assert_eq!(t.frames, g.sequence(2, 1).unwrap().truth.frames);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn image_folder_backgrounds_are_used_and_missing_folders_reported() {
        let dir = std::env::temp_dir().join(format!("mocap-bg-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let missing = GeneratorConfig {
            background: Background::ImageFolder(dir.join("none")),
            ..small_cfg()
        };
        let m = Generator::new(BodyModel::builtin(), missing).unwrap_err().to_string();
        assert!(m.contains("none") && m.contains("background"), "{m}");
        let empty =
            GeneratorConfig { background: Background::ImageFolder(dir.clone()), ..small_cfg() };
        assert!(Generator::new(BodyModel::builtin(), empty)
            .unwrap_err()
            .to_string()
            .contains("background images"));
        RgbImage::from_pixel(64, 48, Rgb([10, 200, 30])).save(dir.join("green.png")).unwrap();
        let cfg = GeneratorConfig {
            background: Background::ImageFolder(dir.clone()),
            num_frames: 2,
            ..small_cfg()
        };
        let s = generator(cfg).sequence(1, 0).unwrap();
        let rgb = s.frames[0].rgb.as_ref().unwrap();
        let mask = &s.truth_masks[0];
        let (x, y) = (0..160 * 120)
            .map(|i| (i % 160, i / 160))
            .find(|&(x, y)| !mask.is_foreground(x, y))
            .unwrap();
        assert_eq!(rgb.get_pixel(x as u32, y as u32).0, [10, 200, 30]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn streamed_sequences_match_serial_ones() {
        let cfg = GeneratorConfig {
            mode: FrameMode::CropOnly,
            crop_size: 32,
            num_frames: 2,
            ..small_cfg()
        };
        let g = std::sync::Arc::new(generator(cfg));
        let rx = g.clone().stream(4, 3, 2, 1);
        let mut got: Vec<(usize, Sequence)> = rx.iter().map(|r| r.unwrap()).collect();
        got.sort_by_key(|(i, _)| *i);
        assert_eq!(got.iter().map(|(i, _)| *i).collect::<Vec<_>>(), vec![0, 1, 2]);
        for (i, s) in &got {
            assert_eq!(s.truth.frames, g.sequence(4, *i).unwrap().truth.frames);
        }
    }

    #[test]
    fn parallel_generation_matches_serial() {
        let g = generator(GeneratorConfig {
            mode: FrameMode::CropOnly,
            crop_size: 32,
            num_frames: 2,
            ..small_cfg()
        });
        let got = std::sync::Mutex::new(Vec::new());
        g.generate_parallel(9, 3, 2, |i, s| {
            got.lock().unwrap().push((
                i,
                s.truth.frames[1].joints2d.clone(),
                s.frames[1].rgb.clone(),
            ));
            Ok(i)
        })
        .unwrap();
        let mut got = got.into_inner().unwrap();
        got.sort_by_key(|x| x.0);
        for (i, j2, crop) in got {
            let s = g.sequence(9, i).unwrap();
            assert_eq!(s.truth.frames[1].joints2d, j2);
            assert_eq!(s.frames[1].rgb, crop);
        }
        assert!(Generator::new(
            BodyModel::builtin(),
            GeneratorConfig { num_frames: 1, ..small_cfg() }
        )
        .is_err());
    }
}
