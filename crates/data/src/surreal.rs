//! SURREAL clips: `_info.mat`, `_segm.mat`, `_gtflow.mat` and the extracted frames.
//!
//! SURREAL (Varol et al., CVPR 2017) stores one clip as `<name>.mp4` plus MATLAB v5 files:
//! `<name>_info.mat` (per-frame `pose` 72 x T, `shape` 10 x T, `joints2D` 2 x 24 x T, `joints3D`
//! 3 x 24 x T, `zrot`, `gender`, `light`; per-clip `camLoc` 3 x 1, `camDist`, ...),
//! `<name>_segm.mat` (`segm_1` .. `segm_T`, 240 x 320 part labels, 0 background) and
//! `<name>_gtflow.mat` (`gtflow_1` .. `gtflow_T`, 240 x 320 x 2 flow). The frames are read
//! from a folder `<name>/` next to the `.mat` files, extracted with
//! `ffmpeg -i <name>.mp4 -start_number 0 <name>/%06d.png` (see FORMAT.md).
//!
//! SURREAL's conventions, applied here through the camera crate (`mocap_camera::surreal`):
//! its camera has focal length 600 px and principal point (160, 120) in its own pixel
//! convention, and a world-to-camera matrix with determinant -1, so the released frames are a
//! mirror image of the 3D scene (the cause of the "left and right joints are swapped" reports).
//! [`SurrealClip::frame`] therefore returns every image **flipped left-right** (flow u negated)
//! and the joints in this project's pixel convention on the flipped frame; in that frame the
//! SMPL-order joints, the body's own left/right and a proper-rotation camera agree, and
//! [`mocap_camera::surreal_ground_truth`] gives the network-style camera (it applies `zrot`).
//! Code that keeps the raw frames must relabel the joints with
//! [`crate::keypoints::swap_smpl_left_right`] to match what a detector sees.

use crate::error::{DataError, Result};
use image::{GrayImage, RgbImage};
use matfile::{MatFile, NumericData};
use mocap_camera::surreal::{
    surreal_extrinsic, surreal_pixel_to_flipped, SURREAL_FOCAL, SURREAL_PRINCIPAL_POINT,
};
use mocap_camera::SurrealFrame;
use mocap_types::{FlowField, Keypoints2d, Mask, NUM_JOINTS};
use std::path::{Path, PathBuf};

/// Reads and parses a `.mat` file.
pub fn read_mat(path: &Path) -> Result<MatFile> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, "reading", e))?;
    parse_mat(&bytes, path)
}

/// Most bytes one compressed array of a `.mat` file may inflate to (SURREAL's largest, one
/// frame of `gtflow`, is 1.2 MB).
pub const MAX_MAT_ARRAY_BYTES: u64 = 1 << 28;

/// Parses the bytes of a `.mat` file; `path` only names it in errors. Compressed arrays are
/// first inflated against [`MAX_MAT_ARRAY_BYTES`] (a small file must not expand to gigabytes:
/// the parser itself inflates without a limit).
pub fn parse_mat(bytes: &[u8], path: &Path) -> Result<MatFile> {
    check_compressed_sizes(bytes, path)?;
    MatFile::parse(bytes).map_err(|e| {
        DataError::field(path, "file", format!("not a readable MATLAB v5 .mat file: {e}"))
    })
}

/// Walks the top-level elements of a MATLAB v5 file and inflates each compressed one into a
/// counting sink, refusing one that expands beyond [`MAX_MAT_ARRAY_BYTES`]. Anything it cannot
/// walk is left to the parser's own errors.
fn check_compressed_sizes(bytes: &[u8], path: &Path) -> Result<()> {
    use std::io::Read;
    let little = match bytes.get(126..128) {
        Some(b"IM") => true,
        Some(b"MI") => false,
        _ => return Ok(()),
    };
    let word = |at: usize| -> Option<u32> {
        let b: [u8; 4] = bytes.get(at..at + 4)?.try_into().ok()?;
        Some(if little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    };
    let mut at = 128usize;
    while let (Some(ty), Some(len)) = (word(at), word(at + 4)) {
        let start = at + 8;
        let Some(end) = start.checked_add(len as usize).filter(|&e| e <= bytes.len()) else {
            return Ok(());
        };
        if ty == 15 {
            let mut z =
                flate2::read::ZlibDecoder::new(&bytes[start..end]).take(MAX_MAT_ARRAY_BYTES + 1);
            let n = std::io::copy(&mut z, &mut std::io::sink()).unwrap_or(0);
            if n > MAX_MAT_ARRAY_BYTES {
                return Err(DataError::field(
                    path,
                    "file",
                    format!(
                        "a compressed array at byte {at} expands beyond {MAX_MAT_ARRAY_BYTES} bytes"
                    ),
                ));
            }
            at = end;
        } else {
            at = end.next_multiple_of(8);
        }
    }
    Ok(())
}

/// Largest magnitude accepted per `_info.mat` field: axis-angle radians for `pose` and
/// `zrot`, shape coefficients, pixels for `joints2D`, metres for `joints3D` and `camLoc`.
/// SURREAL's own values stay far inside; anything beyond is a corrupt or foreign file (a pose
/// of 1e30 would otherwise pose a body kilometres wide without an error).
const RANGES: [(&str, f64); 6] = [
    ("pose", 100.0),
    ("zrot", 100.0),
    ("shape", 100.0),
    ("joints2D", 1e6),
    ("joints3D", 1e4),
    ("camLoc", 1e4),
];

fn check_range(path: &Path, name: &str, data: &[f64]) -> Result<()> {
    let limit = RANGES.iter().find(|(n, _)| *n == name).map_or(f64::INFINITY, |r| r.1);
    match data.iter().position(|v| !v.is_finite() || v.abs() > limit) {
        None => Ok(()),
        Some(bad) => Err(DataError::field(
            path,
            name,
            format!("value {bad} is {}, outside the accepted range ±{limit}", data[bad]),
        )),
    }
}

/// Array `name` of a parsed `.mat` file as f64 (column-major) with its dimensions.
pub fn mat_f64(mat: &MatFile, path: &Path, name: &str) -> Result<(Vec<usize>, Vec<f64>)> {
    let a = mat.find_by_name(name).ok_or_else(|| DataError::Missing {
        path: path.to_path_buf(),
        what: format!("field `{name}` (numeric array)"),
    })?;
    let data: Vec<f64> = match a.data() {
        NumericData::Double { real, .. } => real.clone(),
        NumericData::Single { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::UInt8 { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::Int8 { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::UInt16 { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::Int16 { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::UInt32 { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::Int32 { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::UInt64 { real, .. } => real.iter().map(|&x| x as f64).collect(),
        NumericData::Int64 { real, .. } => real.iter().map(|&x| x as f64).collect(),
    };
    Ok((a.size().clone(), data))
}

/// Array `name` whose leading dimensions must be `lead` (trailing dimension = frames; MATLAB
/// drops a trailing singleton, so a single frame may come without it). Returns the frame count.
fn per_frame(mat: &MatFile, path: &Path, name: &str, lead: usize) -> Result<(usize, Vec<f64>)> {
    let (dims, data) = mat_f64(mat, path, name)?;
    if lead == 0 || data.len() % lead != 0 {
        return Err(DataError::field(
            path,
            name,
            format!(
                "expected {lead} values per frame, got dimensions {dims:?} ({} values)",
                data.len()
            ),
        ));
    }
    check_range(path, name, &data)?;
    Ok((data.len() / lead, data))
}

/// The ground truth of a SURREAL clip (`_info.mat`), per frame, in SURREAL's own conventions.
#[derive(Debug, Clone, PartialEq)]
pub struct SurrealInfo {
    /// The file it came from.
    pub path: PathBuf,
    /// Number of frames `T`.
    pub num_frames: usize,
    /// `pose[:, t]`: 72 axis-angle values (before `zrot`).
    pub pose: Vec<[f32; 72]>,
    /// `shape[:, t]`: 10 betas.
    pub shape: Vec<Vec<f32>>,
    /// `joints2D[:, :, t]`: SMPL joints in SURREAL's pixel convention on the raw frame.
    pub joints2d: Vec<[[f32; 2]; NUM_JOINTS]>,
    /// `joints3D[:, :, t]`: SMPL joints in SURREAL's world frame, metres.
    pub joints3d: Vec<[[f32; 3]; NUM_JOINTS]>,
    /// `camLoc`: camera location, metres.
    pub cam_loc: [f32; 3],
    /// `camDist` (0 when absent).
    pub cam_dist: f32,
    /// `zrot` per frame (a single value is repeated).
    pub zrot: Vec<f32>,
    /// `gender` per frame (0 female, 1 male; empty when absent).
    pub gender: Vec<f32>,
}

impl SurrealInfo {
    /// Reads `<name>_info.mat`.
    pub fn read(path: &Path) -> Result<Self> {
        Self::from_mat(&read_mat(path)?, path)
    }

    /// The ground truth in a parsed `_info.mat`; `path` names it in errors.
    ///
    /// # Errors
    /// [`DataError::Missing`] for a missing field, [`DataError::Field`] naming the field for a
    /// wrong shape, frame count or a value out of range.
    pub fn from_mat(mat: &MatFile, path: &Path) -> Result<Self> {
        let (t, pose) = per_frame(mat, path, "pose", 72)?;
        let check_t = |name: &str, got: usize| {
            if got == t {
                Ok(())
            } else {
                Err(DataError::field(path, name, format!("{got} frames, but `pose` has {t}")))
            }
        };
        let (ts, shape) = per_frame(mat, path, "shape", 10)?;
        check_t("shape", ts)?;
        let (t2, j2) = per_frame(mat, path, "joints2D", 2 * NUM_JOINTS)?;
        check_t("joints2D", t2)?;
        let (t3, j3) = per_frame(mat, path, "joints3D", 3 * NUM_JOINTS)?;
        check_t("joints3D", t3)?;
        let (_, cam) = mat_f64(mat, path, "camLoc")?;
        check_range(path, "camLoc", &cam)?;
        if cam.len() != 3 {
            return Err(DataError::field(
                path,
                "camLoc",
                format!("expected 3 values, got {}", cam.len()),
            ));
        }
        let (_, zrot) = mat_f64(mat, path, "zrot")?;
        check_range(path, "zrot", &zrot)?;
        let zrot: Vec<f32> = match zrot.len() {
            1 => vec![zrot[0] as f32; t],
            n if n == t => zrot.iter().map(|&z| z as f32).collect(),
            n => {
                return Err(DataError::field(
                    path,
                    "zrot",
                    format!("expected 1 or {t} values, got {n}"),
                ))
            }
        };
        let cam_dist =
            mat_f64(mat, path, "camDist").ok().and_then(|(_, d)| d.first().copied()).unwrap_or(0.0)
                as f32;
        let gender = mat_f64(mat, path, "gender")
            .map(|(_, g)| g.iter().map(|&x| x as f32).collect())
            .unwrap_or_default();
        let f = |x: f64| x as f32;
        Ok(Self {
            path: path.to_path_buf(),
            num_frames: t,
            pose: (0..t)
                .map(|i| {
                    let mut p = [0.0f32; 72];
                    for (k, v) in p.iter_mut().enumerate() {
                        *v = f(pose[72 * i + k]);
                    }
                    p
                })
                .collect(),
            shape: (0..t)
                .map(|i| shape[10 * i..10 * i + 10].iter().map(|&x| f(x)).collect())
                .collect(),
            joints2d: (0..t)
                .map(|i| {
                    std::array::from_fn(|j| [f(j2[48 * i + 2 * j]), f(j2[48 * i + 2 * j + 1])])
                })
                .collect(),
            joints3d: (0..t)
                .map(|i| {
                    std::array::from_fn(|j| std::array::from_fn(|c| f(j3[72 * i + 3 * j + c])))
                })
                .collect(),
            cam_loc: [f(cam[0]), f(cam[1]), f(cam[2])],
            cam_dist,
            zrot,
            gender,
        })
    }

    /// Projects `joints3D[:, :, t]` with SURREAL's camera (SURREAL's pixel convention, raw
    /// frame); equals `joints2D[:, :, t]` for consistent data.
    pub fn project_joints(&self, t: usize) -> Option<[[f32; 2]; NUM_JOINTS]> {
        let joints = self.joints3d.get(t)?;
        let c = self.cam_loc.map(|x| x as f64);
        let (r, tr) = surreal_extrinsic(c);
        Some(std::array::from_fn(|j| {
            let x = joints[j].map(|v| v as f64);
            let p: [f64; 3] =
                std::array::from_fn(|k| r[k][0] * x[0] + r[k][1] * x[1] + r[k][2] * x[2] + tr[k]);
            [
                (SURREAL_FOCAL as f64 * p[0] / p[2] + SURREAL_PRINCIPAL_POINT[0] as f64) as f32,
                (SURREAL_FOCAL as f64 * p[1] / p[2] + SURREAL_PRINCIPAL_POINT[1] as f64) as f32,
            ]
        }))
    }

    /// `joints2D` of frame `t` in this project's convention on the flipped frame, SMPL order.
    pub fn keypoints_flipped(&self, t: usize) -> Option<Keypoints2d> {
        let pts = self.joints2d.get(t)?.iter().map(|&p| surreal_pixel_to_flipped(p)).collect();
        Keypoints2d::all_confident(pts).ok()
    }

    /// Frame `t`'s ground truth in this project's camera model (flipped frame; see the module
    /// docs), with the root joints from `model` at the clip's shape (`shape[:, t]`, padded or
    /// cut to the model's number of betas).
    pub fn ground_truth(
        &self,
        t: usize,
        model: &mocap_smpl::BodyModel,
    ) -> Result<mocap_camera::SurrealGroundTruth> {
        let frame = self.camera_frame(t).ok_or_else(|| {
            DataError::field(
                &self.path,
                "pose",
                format!("frame {t} out of range (T = {})", self.num_frames),
            )
        })?;
        let mut betas = self.shape[t].clone();
        betas.resize(model.num_betas(), 0.0);
        let model_err =
            |e: mocap_smpl::SmplError| DataError::field(&self.path, "shape", e.to_string());
        let j = model.rest_joints(&betas).map_err(model_err)?;
        let j0 = model.rest_joints(&vec![0.0; model.num_betas()]).map_err(model_err)?;
        mocap_camera::surreal_ground_truth(&frame, [j[0], j[1], j[2]], [j0[0], j0[1], j0[2]])
            .map_err(|e| {
                // The camera crate names its argument; report the clip's field it came from.
                let field = match &e {
                    mocap_camera::CameraError::BadParameter { parameter, .. } => match *parameter {
                        "zrot" => "zrot",
                        "cam_loc" => "camLoc",
                        "joints3d_root" => "joints3D",
                        "root_joint" | "template_root_joint" => "shape",
                        _ => "pose",
                    },
                    _ => "pose",
                };
                DataError::field(&self.path, field, format!("frame {t}: {e}"))
            })
    }

    /// Frame `t` as the camera crate's [`SurrealFrame`] (for `surreal_ground_truth`).
    pub fn camera_frame(&self, t: usize) -> Option<SurrealFrame> {
        Some(SurrealFrame {
            pose: *self.pose.get(t)?,
            zrot: *self.zrot.get(t)?,
            joints3d_root: self.joints3d.get(t)?[0],
            cam_loc: self.cam_loc,
        })
    }
}

/// Reads `segm_{t+1}` (part labels, raw orientation) from a `_segm.mat` file.
pub fn read_segm(path: &Path, t: usize) -> Result<GrayImage> {
    let mat = read_mat(path)?;
    segm_from(&mat, path, t)
}

/// `segm_{t+1}` of a parsed `_segm.mat` (see [`read_segm`]); `path` names it in errors.
pub fn segm_from(mat: &MatFile, path: &Path, t: usize) -> Result<GrayImage> {
    let name = format!("segm_{}", t + 1);
    let (dims, data) = mat_f64(mat, path, &name)?;
    if dims.len() != 2 || dims[0] * dims[1] != data.len() {
        return Err(DataError::field(
            path,
            &name,
            format!("expected an H x W array, got dimensions {dims:?}"),
        ));
    }
    let (h, w) = (dims[0], dims[1]);
    // Column-major: element (r, c) at r + h * c.
    Ok(GrayImage::from_fn(w as u32, h as u32, |x, y| {
        image::Luma([data[y as usize + h * x as usize].clamp(0.0, 255.0) as u8])
    }))
}

/// Reads `gtflow_{t+1}` (raw orientation) from a `_gtflow.mat` file.
pub fn read_gtflow(path: &Path, t: usize) -> Result<FlowField> {
    let mat = read_mat(path)?;
    gtflow_from(&mat, path, t)
}

/// `gtflow_{t+1}` of a parsed `_gtflow.mat` (see [`read_gtflow`]); `path` names it in errors.
pub fn gtflow_from(mat: &MatFile, path: &Path, t: usize) -> Result<FlowField> {
    let name = format!("gtflow_{}", t + 1);
    let (dims, data) = mat_f64(mat, path, &name)?;
    if dims.len() != 3 || dims[2] != 2 || dims.iter().product::<usize>() != data.len() {
        return Err(DataError::field(
            path,
            &name,
            format!("expected an H x W x 2 array, got dimensions {dims:?}"),
        ));
    }
    let (h, w) = (dims[0], dims[1]);
    let v = (0..h * w)
        .map(|i| {
            let (y, x) = (i / w, i % w);
            let o = y + h * x;
            [data[o] as f32, data[o + h * w] as f32]
        })
        .collect();
    FlowField::new(w, h, v).map_err(|e| DataError::field(path, &name, e.to_string()))
}

/// Mirrors an image left-right.
pub fn flip_image<P: image::Pixel + 'static>(
    img: &image::ImageBuffer<P, Vec<P::Subpixel>>,
) -> image::ImageBuffer<P, Vec<P::Subpixel>> {
    image::imageops::flip_horizontal(img)
}

/// Mirrors a flow field left-right (u is negated).
pub fn flip_flow(f: &FlowField) -> FlowField {
    let (w, h) = (f.width(), f.height());
    let src = f.as_slice();
    let v = (0..w * h)
        .map(|i| {
            let (y, x) = (i / w, i % w);
            let s = src[y * w + (w - 1 - x)];
            [-s[0], s[1]]
        })
        .collect();
    FlowField::new(w, h, v).unwrap_or_else(|_| f.clone())
}

/// One frame of a SURREAL clip in the flipped (proper-camera) frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SurrealFrameData {
    /// RGB frame (when the frames folder exists).
    pub rgb: Option<RgbImage>,
    /// Part labels (0 background, 1..24 SURREAL's parts).
    pub parts: Option<GrayImage>,
    /// Person mask (part label > 0).
    pub mask: Option<Mask>,
    /// Ground-truth flow as stored by SURREAL.
    pub flow: Option<FlowField>,
    /// The 24 joints (SMPL order) in this project's pixel convention.
    pub keypoints: Keypoints2d,
}

/// A SURREAL clip: its `_info.mat` and whichever of `_segm.mat`, `_gtflow.mat` and the frames
/// folder exist.
#[derive(Debug)]
pub struct SurrealClip {
    /// Clip name (`<name>_info.mat`).
    pub name: String,
    /// Ground truth.
    pub info: SurrealInfo,
    /// `<name>_segm.mat`, if present.
    pub segm: Option<(PathBuf, MatFile)>,
    /// `<name>_gtflow.mat`, if present.
    pub gtflow: Option<(PathBuf, MatFile)>,
    /// `<name>/` frames folder, if present.
    pub frames_dir: Option<PathBuf>,
}

impl SurrealClip {
    /// Opens a clip from its `_info.mat` path.
    pub fn open(info_path: &Path) -> Result<Self> {
        let file = info_path.file_name().and_then(|f| f.to_str()).unwrap_or_default();
        let name = file.strip_suffix("_info.mat").ok_or_else(|| DataError::Missing {
            path: info_path.to_path_buf(),
            what: "a SURREAL `<name>_info.mat` file name".into(),
        })?;
        let dir = info_path.parent().unwrap_or(Path::new("."));
        let info = SurrealInfo::read(info_path)?;
        let open = |suffix: &str| -> Result<Option<(PathBuf, MatFile)>> {
            let p = dir.join(format!("{name}{suffix}"));
            if p.exists() {
                let m = read_mat(&p)?;
                Ok(Some((p, m)))
            } else {
                Ok(None)
            }
        };
        let frames = dir.join(name);
        Ok(Self {
            name: name.to_string(),
            info,
            segm: open("_segm.mat")?,
            gtflow: open("_gtflow.mat")?,
            frames_dir: frames.is_dir().then_some(frames),
        })
    }

    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.info.num_frames
    }

    /// Frame `t`, flipped left-right (see the module docs).
    pub fn frame(&self, t: usize) -> Result<SurrealFrameData> {
        let keypoints = self.info.keypoints_flipped(t).ok_or_else(|| {
            DataError::field(
                &self.info.path,
                "joints2D",
                format!("frame {t} out of range (T = {})", self.info.num_frames),
            )
        })?;
        let rgb = match &self.frames_dir {
            Some(d) => {
                let p = d.join(format!("{t:06}.png"));
                if !p.exists() {
                    return Err(DataError::Missing {
                        path: p,
                        what: format!("frame {t} (extract the .mp4 with ffmpeg)"),
                    });
                }
                Some((flip_image(&crate::format::read_rgb(&p)?), p))
            }
            None => None,
        };
        let parts = match &self.segm {
            Some((p, m)) => Some(flip_image(&segm_from(m, p, t)?)),
            None => None,
        };
        // Evidence and frame must agree in size (a half-size segmentation would otherwise be
        // compared with the frame's projections without an error).
        let sizes = [
            rgb.as_ref().map(|(im, p)| (p.clone(), "frame".to_string(), im.dimensions())),
            parts
                .as_ref()
                .zip(self.segm.as_ref())
                .map(|(g, (p, _))| (p.clone(), format!("segm_{}", t + 1), g.dimensions())),
        ];
        let flow = match &self.gtflow {
            Some((p, m)) => Some(flip_flow(&gtflow_from(m, p, t)?)),
            None => None,
        };
        let flow_size = flow.as_ref().zip(self.gtflow.as_ref()).map(|(f, (p, _))| {
            (p.clone(), format!("gtflow_{}", t + 1), (f.width() as u32, f.height() as u32))
        });
        let known: Vec<&(PathBuf, String, (u32, u32))> =
            sizes.iter().chain(std::iter::once(&flow_size)).flatten().collect();
        if let Some(first) = known.first() {
            if let Some(other) = known.iter().find(|o| o.2 != first.2) {
                return Err(DataError::field(
                    &other.0,
                    &other.1,
                    format!(
                        "{}x{}, but {} of {} is {}x{}; a clip's frames, segmentation and flow \
                         must have one size",
                        other.2 .0,
                        other.2 .1,
                        first.1,
                        first.0.display(),
                        first.2 .0,
                        first.2 .1
                    ),
                ));
            }
        }
        let rgb = rgb.map(|(im, _)| im);
        let mask = parts.as_ref().and_then(|g| {
            Mask::new(
                g.width() as usize,
                g.height() as usize,
                g.as_raw().iter().map(|&v| v > 0).collect(),
            )
            .ok()
        });
        Ok(SurrealFrameData { rgb, parts, mask, flow, keypoints })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/surreal/run0_c0001_info.mat")
    }

    #[test]
    fn projecting_joints3d_gives_joints2d_on_the_fixture() {
        let info = SurrealInfo::read(&fixture()).unwrap();
        assert_eq!(info.num_frames, 3);
        assert_eq!(info.zrot, vec![0.7; 3]);
        for t in 0..3 {
            let p = info.project_joints(t).unwrap();
            for (a, b) in p.iter().zip(info.joints2d[t].iter()) {
                assert!((a[0] - b[0]).abs() < 1e-3 && (a[1] - b[1]).abs() < 1e-3, "{a:?} vs {b:?}");
            }
        }
        // Upright person: the head (15) above the pelvis (0) and the ankles (7, 8) below.
        let j = &info.joints2d[0];
        assert!(j[15][1] < j[0][1] && j[7][1] > j[0][1]);
    }

    #[test]
    fn clip_frames_are_flipped_consistently() {
        let clip = SurrealClip::open(&fixture()).unwrap();
        assert_eq!(clip.num_frames(), 3);
        let f = clip.frame(1).unwrap();
        let rgb = f.rgb.unwrap();
        // The white band at the raw frame's left edge is at the right after the flip.
        assert_eq!(rgb.get_pixel(319, 100).0, [255, 255, 255]);
        assert_ne!(rgb.get_pixel(0, 100).0, [255, 255, 255]);
        // The person box (raw columns 110..170) lands on flipped columns 150..210; the mask,
        // the parts and the flow agree with the image.
        let mask = f.mask.unwrap();
        assert!(mask.is_foreground(155, 100) && mask.is_foreground(209, 100));
        assert!(!mask.is_foreground(149, 100) && !mask.is_foreground(210, 100));
        assert_eq!(rgb.get_pixel(155, 100).0, [220, 60, 30]);
        let flow = f.flow.unwrap();
        assert_eq!(flow.get(155, 100).unwrap(), [-10.0, -0.5]);
        assert_eq!(flow.get(10, 10).unwrap(), [0.0, 0.0]);
        // Joints: pixel (x, y) in SURREAL's convention is (319.5 - x, y - 0.5) here.
        let raw = clip.info.joints2d[1][0];
        assert_eq!(f.keypoints.points()[0], [319.5 - raw[0], raw[1] - 0.5]);
        assert!(clip.frame(3).is_err());
        let gt = clip.info.ground_truth(0, &mocap_smpl::BodyModel::builtin()).unwrap();
        assert_eq!(&gt.body_pose[..], &clip.info.pose[0][3..]);
        assert!(clip.info.ground_truth(5, &mocap_smpl::BodyModel::builtin()).is_err());
    }

    #[test]
    fn missing_fields_and_bad_files_are_named() {
        let dir = std::env::temp_dir().join(format!("mocap-surreal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A .mat with `pose` but no `shape`: take the fixture's segm file (valid .mat, other fields).
        let bad = dir.join("x_info.mat");
        std::fs::copy(fixture().with_file_name("run0_c0001_segm.mat"), &bad).unwrap();
        let m = SurrealInfo::read(&bad).unwrap_err().to_string();
        assert!(m.contains("x_info.mat") && m.contains("`pose`"), "{m}");
        std::fs::write(&bad, b"MATLAB 5.0 MAT-file, garbage").unwrap();
        let m = SurrealInfo::read(&bad).unwrap_err().to_string();
        assert!(m.contains("x_info.mat") && m.contains(".mat"), "{m}");
        let segm = fixture().with_file_name("run0_c0001_segm.mat");
        let m = read_segm(&segm, 7).unwrap_err().to_string();
        assert!(m.contains("segm_8"), "{m}");
        let m = read_gtflow(&segm, 0).unwrap_err().to_string();
        assert!(m.contains("gtflow_1"), "{m}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
