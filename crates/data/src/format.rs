//! The on-disk dataset format (see `FORMAT.md` in this crate): writer and reader.
//!
//! A dataset is a folder with `dataset.json` and one folder per sequence; each sequence folder
//! holds `sequence.json` and `sequence.npz` (ground truth) and per-frame files in sub-folders
//! (`frames/`, `masks/`, `parts/`, `depth/`, `flow/`, `keypoints/`, `crops/`), each named by
//! the zero-padded frame index. Writing then reading gives back exactly what was written.

use crate::error::{DataError, Result};
use crate::keypoints::OpenPoseLayout;
use crate::sampling::CameraPose;
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use mocap_types::{Crop, FlowField, Keypoints2d, Mask};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Format identifier written into every `sequence.json` and `dataset.json`.
pub const FORMAT_VERSION: &str = "mocap-data/1";

/// A crop transform as stored (see [`mocap_types::Crop`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CropRecord {
    /// Centre in full-image pixels.
    pub centre: [f32; 2],
    /// Side in full-image pixels.
    pub side: f32,
    /// Output size in pixels.
    pub size: u32,
}

impl From<Crop> for CropRecord {
    fn from(c: Crop) -> Self {
        Self { centre: c.centre, side: c.side, size: c.size }
    }
}

impl CropRecord {
    /// The validated [`Crop`].
    pub fn to_crop(&self, path: &Path) -> Result<Crop> {
        Crop::new(self.centre, self.side, self.size)
            .map_err(|e| DataError::field(path, "crop", e.to_string()))
    }
}

/// Ground truth of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// SMPL axis-angle pose, 72 values (root = world orientation).
    pub pose: Vec<f32>,
    /// SMPL translation, metres (world frame).
    pub transl: [f32; 3],
    /// The 24 SMPL joints in the world frame, metres.
    pub joints3d: Vec<[f32; 3]>,
    /// The 24 SMPL joints projected into the full image, pixels.
    pub joints2d: Vec<[f32; 2]>,
    /// The person crop of this frame, if one was made.
    pub crop: Option<CropRecord>,
}

/// Description of one sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceMeta {
    /// Format identifier ([`FORMAT_VERSION`]).
    pub format: String,
    /// Sequence name (its folder name).
    pub name: String,
    /// Frames per second.
    pub fps: f32,
    /// Full-frame width and height in pixels.
    pub image_size: [u32; 2],
    /// Number of frames.
    pub num_frames: usize,
    /// Seed the sequence was generated from (0 for loaded data).
    pub seed: u64,
    /// Preset or source name.
    pub source: String,
    /// Layout of the keypoint JSON files.
    pub keypoint_layout: OpenPoseLayout,
    /// Free-form description of the content (motions, background, ...).
    pub notes: Vec<String>,
}

/// Ground truth of a whole sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceTruth {
    /// Description.
    pub meta: SequenceMeta,
    /// SMPL shape coefficients.
    pub betas: Vec<f32>,
    /// The (fixed) camera.
    pub camera: CameraPose,
    /// Per-frame ground truth.
    pub frames: Vec<FrameTruth>,
    /// Per-frame mesh vertices in the world frame (stored in the `.npz` only).
    #[serde(skip)]
    pub vertices: Option<Vec<Vec<[f32; 3]>>>,
}

/// The image-like data of one frame; any part may be absent.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameData {
    /// RGB frame.
    pub rgb: Option<RgbImage>,
    /// Person mask (evidence: possibly noisy).
    pub mask: Option<Mask>,
    /// Part labels: 0 background, `1 + j` for SMPL part `j`.
    pub parts: Option<GrayImage>,
    /// Depth in millimetres, 0 for background (16-bit PNG).
    pub depth: Option<ImageBuffer<Luma<u16>, Vec<u16>>>,
    /// Forward optical flow to the next frame (evidence: possibly noisy).
    pub flow: Option<FlowField>,
    /// Keypoints in the sequence's OpenPose layout (evidence: possibly noisy).
    pub keypoints: Option<Keypoints2d>,
    /// The person crop (RGB).
    pub crop_rgb: Option<RgbImage>,
}

/// File name stem of frame `i`.
pub fn frame_stem(i: usize) -> String {
    format!("{i:06}")
}

/// Per-frame file paths inside a sequence folder.
#[derive(Debug, Clone)]
pub struct FramePaths {
    /// `frames/NNNNNN.png`
    pub rgb: PathBuf,
    /// `masks/NNNNNN.png`
    pub mask: PathBuf,
    /// `parts/NNNNNN.png`
    pub parts: PathBuf,
    /// `depth/NNNNNN.png`
    pub depth: PathBuf,
    /// `flow/NNNNNN.flo`
    pub flow: PathBuf,
    /// `keypoints/NNNNNN_keypoints.json`
    pub keypoints: PathBuf,
    /// `crops/NNNNNN.png`
    pub crop_rgb: PathBuf,
}

impl FramePaths {
    /// Paths of frame `i` in `dir`.
    pub fn new(dir: &Path, i: usize) -> Self {
        let s = frame_stem(i);
        Self {
            rgb: dir.join("frames").join(format!("{s}.png")),
            mask: dir.join("masks").join(format!("{s}.png")),
            parts: dir.join("parts").join(format!("{s}.png")),
            depth: dir.join("depth").join(format!("{s}.png")),
            flow: dir.join("flow").join(format!("{s}.flo")),
            keypoints: dir.join("keypoints").join(format!("{s}_keypoints.json")),
            crop_rgb: dir.join("crops").join(format!("{s}.png")),
        }
    }
}

fn create_parent(path: &Path) -> Result<()> {
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p).map_err(|e| DataError::io(p, "creating folder", e))?;
    }
    Ok(())
}

/// Writes a file atomically (a temporary file renamed into place, [`mocap_smpl::write_atomic`]):
/// an interrupted generator never leaves a half-written file that a later run would read.
fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    create_parent(path)?;
    mocap_smpl::write_atomic(path, bytes).map_err(|e| match e {
        mocap_smpl::SmplError::Io { source, .. } => DataError::io(path, "writing", source),
        other => DataError::field(path, "file", other.to_string()),
    })
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| DataError::io(path, "reading", e))
}

fn encode_png<P: image::PixelWithColorType, C: std::ops::Deref<Target = [P::Subpixel]>>(
    img: &ImageBuffer<P, C>,
    path: &Path,
    what: &'static str,
) -> Result<Vec<u8>>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| DataError::Image { path: path.to_path_buf(), what, message: e.to_string() })?;
    Ok(bytes)
}

/// Writes an image as PNG.
pub fn write_png<P: image::PixelWithColorType, C: std::ops::Deref<Target = [P::Subpixel]>>(
    img: &ImageBuffer<P, C>,
    path: &Path,
    what: &'static str,
) -> Result<()>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let bytes = encode_png(img, path, what)?;
    write_bytes(path, &bytes)
}

fn decode_image(path: &Path, what: &'static str) -> Result<image::DynamicImage> {
    let bytes = read_bytes(path)?;
    image::load_from_memory(&bytes).map_err(|e| DataError::Image {
        path: path.to_path_buf(),
        what,
        message: e.to_string(),
    })
}

/// Reads an RGB image (PNG or JPEG; other colour types are converted).
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    Ok(decode_image(path, "RGB frame")?.to_rgb8())
}

/// Reads a mask PNG (foreground where the grey value is at least 128).
pub fn read_mask(path: &Path) -> Result<Mask> {
    let g = decode_image(path, "mask")?.to_luma8();
    let (w, h) = g.dimensions();
    Mask::from_u8(w as usize, h as usize, g.as_raw(), 128)
        .map_err(|e| DataError::field(path, "mask", e.to_string()))
}

/// Writes a mask as an 8-bit grey PNG (255 foreground, 0 background).
pub fn write_mask(mask: &Mask, path: &Path) -> Result<()> {
    let img = GrayImage::from_raw(mask.width() as u32, mask.height() as u32, mask.to_u8())
        .ok_or_else(|| DataError::field(path, "mask", "size does not match its data"))?;
    write_png(&img, path, "mask")
}

/// Serialises keypoints as an OpenPose JSON document (one person).
pub fn openpose_json(kp: &Keypoints2d) -> serde_json::Value {
    let flat: Vec<f32> =
        kp.points().iter().zip(kp.confidences()).flat_map(|(p, &c)| [p[0], p[1], c]).collect();
    serde_json::json!({
        "version": 1.3,
        "people": [{
            "person_id": [-1],
            "pose_keypoints_2d": flat,
            "face_keypoints_2d": [],
            "hand_left_keypoints_2d": [],
            "hand_right_keypoints_2d": [],
            "pose_keypoints_3d": [],
            "face_keypoints_3d": [],
            "hand_left_keypoints_3d": [],
            "hand_right_keypoints_3d": []
        }]
    })
}

/// Writes keypoints as an OpenPose JSON file.
pub fn write_openpose(kp: &Keypoints2d, path: &Path) -> Result<()> {
    let text = serde_json::to_string(&openpose_json(kp))
        .map_err(|e| DataError::Json { path: path.to_path_buf(), message: e.to_string() })?;
    write_bytes(path, text.as_bytes())
}

/// Parses an OpenPose JSON document: the person with the largest total confidence.
/// Returns `None` when the file lists no people. Positions of keypoints with confidence 0 are
/// kept as written (OpenPose writes 0, 0).
pub fn parse_openpose(text: &str, path: &Path) -> Result<Option<(Keypoints2d, OpenPoseLayout)>> {
    let v: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| DataError::Json { path: path.to_path_buf(), message: e.to_string() })?;
    let people = v
        .get("people")
        .and_then(|p| p.as_array())
        .ok_or_else(|| DataError::field(path, "people", "expected an array of people"))?;
    let mut best: Option<(f32, Keypoints2d, OpenPoseLayout)> = None;
    for (i, person) in people.iter().enumerate() {
        let field = format!("people[{i}].pose_keypoints_2d");
        let arr = person
            .get("pose_keypoints_2d")
            .and_then(|a| a.as_array())
            .ok_or_else(|| DataError::field(path, &field, "expected an array of numbers"))?;
        let nums: Vec<f32> = arr
            .iter()
            .enumerate()
            .map(|(k, x)| {
                x.as_f64().map(|x| x as f32).ok_or_else(|| {
                    DataError::field(path, format!("{field}[{k}]"), "expected a number")
                })
            })
            .collect::<Result<_>>()?;
        if !nums.len().is_multiple_of(3) {
            return Err(DataError::field(
                path,
                &field,
                format!("length {} is not a multiple of 3 (x, y, c)", nums.len()),
            ));
        }
        let n = nums.len() / 3;
        let layout = OpenPoseLayout::with_len(n).ok_or_else(|| {
            DataError::field(
                path,
                &field,
                format!("{n} keypoints: expected 25 (BODY_25) or 18 (COCO)"),
            )
        })?;
        let pts: Vec<[f32; 2]> = nums.chunks(3).map(|c| [c[0], c[1]]).collect();
        let conf: Vec<f32> = nums.chunks(3).map(|c| c[2]).collect();
        let kp = Keypoints2d::new(pts, conf)
            .map_err(|e| DataError::field(path, &field, e.to_string()))?;
        let total: f32 = kp.confidences().iter().sum();
        if best.as_ref().is_none_or(|b| total > b.0) {
            best = Some((total, kp, layout));
        }
    }
    Ok(best.map(|(_, k, l)| (k, l)))
}

/// Reads an OpenPose JSON file (see [`parse_openpose`]).
pub fn read_openpose(path: &Path) -> Result<Option<(Keypoints2d, OpenPoseLayout)>> {
    let bytes = read_bytes(path)?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| DataError::Json { path: path.to_path_buf(), message: e.to_string() })?;
    parse_openpose(text, path)
}

/// Writes one frame's data into sequence folder `dir` (only the parts present).
pub fn write_frame(dir: &Path, i: usize, data: &FrameData) -> Result<()> {
    let p = FramePaths::new(dir, i);
    if let Some(img) = &data.rgb {
        write_png(img, &p.rgb, "RGB frame")?;
    }
    if let Some(m) = &data.mask {
        write_mask(m, &p.mask)?;
    }
    if let Some(img) = &data.parts {
        write_png(img, &p.parts, "part label")?;
    }
    if let Some(img) = &data.depth {
        write_png(img, &p.depth, "depth")?;
    }
    if let Some(f) = &data.flow {
        write_bytes(&p.flow, &f.encode_flo(&p.flow)?)?;
    }
    if let Some(k) = &data.keypoints {
        write_openpose(k, &p.keypoints)?;
    }
    if let Some(img) = &data.crop_rgb {
        write_png(img, &p.crop_rgb, "crop")?;
    }
    Ok(())
}

/// Reads frame `i` of sequence folder `dir`: every part whose file exists.
pub fn read_frame(dir: &Path, i: usize) -> Result<FrameData> {
    let p = FramePaths::new(dir, i);
    let mut d = FrameData::default();
    if p.rgb.exists() {
        d.rgb = Some(read_rgb(&p.rgb)?);
    }
    if p.mask.exists() {
        d.mask = Some(read_mask(&p.mask)?);
    }
    if p.parts.exists() {
        d.parts = Some(decode_image(&p.parts, "part label")?.to_luma8());
    }
    if p.depth.exists() {
        d.depth = Some(decode_image(&p.depth, "depth")?.to_luma16());
    }
    if p.flow.exists() {
        d.flow = Some(FlowField::read_flo(&p.flow)?);
    }
    if p.keypoints.exists() {
        d.keypoints = read_openpose(&p.keypoints)?.map(|(k, _)| k);
    }
    if p.crop_rgb.exists() {
        d.crop_rgb = Some(read_rgb(&p.crop_rgb)?);
    }
    Ok(d)
}

/// Writes `sequence.json` and `sequence.npz` into `dir`.
pub fn write_truth(dir: &Path, truth: &SequenceTruth) -> Result<()> {
    let json_path = dir.join("sequence.json");
    validate_truth(truth, &json_path)?;
    let text = serde_json::to_string_pretty(truth)
        .map_err(|e| DataError::Json { path: json_path.clone(), message: e.to_string() })?;
    write_bytes(&json_path, text.as_bytes())?;
    write_truth_npz(&dir.join("sequence.npz"), truth)
}

/// Reads `sequence.json` (parameters; no vertices).
pub fn read_truth_json(dir: &Path) -> Result<SequenceTruth> {
    let path = dir.join("sequence.json");
    let bytes = read_bytes(&path)?;
    let value: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| DataError::Json { path: path.clone(), message: e.to_string() })?;
    let truth = match serde_json::from_value::<SequenceTruth>(value.clone()) {
        Ok(t) => t,
        Err(e) => return Err(locate_truth_error(&value, &path, e)),
    };
    validate_truth(&truth, &path)?;
    Ok(truth)
}

/// Finds which field of a `sequence.json` document failed to deserialise.
fn locate_truth_error(v: &serde_json::Value, path: &Path, e: serde_json::Error) -> DataError {
    use serde_json::from_value as fv;
    fn try_as<T: serde::de::DeserializeOwned>(v: &serde_json::Value) -> Option<String> {
        serde_json::from_value::<T>(v.clone()).err().map(|e| e.to_string())
    }
    type Check = fn(&serde_json::Value) -> Option<String>;
    let checks: [(&str, Check); 4] = [
        ("meta", try_as::<SequenceMeta>),
        ("betas", try_as::<Vec<f32>>),
        ("camera", try_as::<CameraPose>),
        ("frames", try_as::<Vec<serde_json::Value>>),
    ];
    for (key, check) in checks {
        match v.get(key) {
            None => return DataError::field(path, key, "missing"),
            Some(sub) => {
                if let Some(m) = check(sub) {
                    return DataError::field(path, key, m);
                }
            }
        }
    }
    if let Some(frames) = v.get("frames").and_then(|f| f.as_array()) {
        for (i, f) in frames.iter().enumerate() {
            if let Err(e) = fv::<FrameTruth>(f.clone()) {
                return DataError::field(path, format!("frames[{i}]"), e.to_string());
            }
        }
    }
    DataError::Json { path: path.to_path_buf(), message: e.to_string() }
}

fn validate_truth(t: &SequenceTruth, path: &Path) -> Result<()> {
    if t.meta.format != FORMAT_VERSION {
        return Err(DataError::field(
            path,
            "meta.format",
            format!("expected \"{FORMAT_VERSION}\", got {:?}", t.meta.format),
        ));
    }
    if t.frames.len() != t.meta.num_frames {
        return Err(DataError::field(
            path,
            "frames",
            format!("{} frames but meta.num_frames = {}", t.frames.len(), t.meta.num_frames),
        ));
    }
    for (i, f) in t.frames.iter().enumerate() {
        let check = |field: &str, got: usize, want: usize| {
            if got == want {
                Ok(())
            } else {
                Err(DataError::field(
                    path,
                    format!("frames[{i}].{field}"),
                    format!("expected {want} values, got {got}"),
                ))
            }
        };
        check("pose", f.pose.len(), 72)?;
        check("joints3d", f.joints3d.len(), 24)?;
        check("joints2d", f.joints2d.len(), 24)?;
    }
    Ok(())
}

// --- .npz -----------------------------------------------------------------------------------

fn npy_bytes(shape: &[u64], data: &[f32], path: &Path, key: &str) -> Result<Vec<u8>> {
    use npyz::WriterBuilder;
    let mut bytes = Vec::new();
    let err = |e: std::io::Error| DataError::field(path, key, format!("encoding .npy failed: {e}"));
    {
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut bytes)
            .begin_nd()
            .map_err(err)?;
        w.extend(data.iter().copied()).map_err(err)?;
        w.finish().map_err(err)?;
    }
    Ok(bytes)
}

/// Writes the ground truth arrays as `.npz` (float32 arrays; see FORMAT.md for the keys).
pub fn write_truth_npz(path: &Path, t: &SequenceTruth) -> Result<()> {
    let n = t.frames.len() as u64;
    let mut arrays: Vec<(&str, Vec<u64>, Vec<f32>)> = vec![
        ("betas", vec![t.betas.len() as u64], t.betas.clone()),
        ("poses", vec![n, 72], t.frames.iter().flat_map(|f| f.pose.iter().copied()).collect()),
        ("transl", vec![n, 3], t.frames.iter().flat_map(|f| f.transl).collect()),
        (
            "joints3d",
            vec![n, 24, 3],
            t.frames.iter().flat_map(|f| f.joints3d.iter().flatten().copied()).collect(),
        ),
        (
            "joints2d",
            vec![n, 24, 2],
            t.frames.iter().flat_map(|f| f.joints2d.iter().flatten().copied()).collect(),
        ),
        ("camera_rotation", vec![3, 3], t.camera.rotation.iter().flatten().copied().collect()),
        ("camera_translation", vec![3], t.camera.translation.to_vec()),
        (
            "camera_intrinsics",
            vec![3],
            vec![t.camera.focal, t.camera.principal[0], t.camera.principal[1]],
        ),
    ];
    if t.frames.iter().all(|f| f.crop.is_some()) {
        let c = t
            .frames
            .iter()
            .filter_map(|f| f.crop)
            .flat_map(|c| [c.centre[0], c.centre[1], c.side, c.size as f32])
            .collect();
        arrays.push(("crops", vec![n, 4], c));
    }
    if let Some(v) = &t.vertices {
        let nv = v.first().map_or(0, |f| f.len()) as u64;
        arrays.push((
            "vertices",
            vec![v.len() as u64, nv, 3],
            v.iter().flat_map(|f| f.iter().flatten().copied()).collect(),
        ));
    }
    let mut buf = std::io::Cursor::new(Vec::new());
    let mut zip = zip::ZipWriter::new(&mut buf);
    // Fixed timestamps so that the same data gives the same bytes.
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .last_modified_time(zip::DateTime::default());
    for (key, shape, data) in &arrays {
        let bytes = npy_bytes(shape, data, path, key)?;
        zip.start_file(format!("{key}.npy"), options).map_err(|e| {
            DataError::field(path, *key, format!("writing the archive failed: {e}"))
        })?;
        zip.write_all(&bytes).map_err(|e| DataError::io(path, "writing", e))?;
    }
    zip.finish().map_err(|e| {
        DataError::field(path, "archive", format!("finishing the archive failed: {e}"))
    })?;
    write_bytes(path, &buf.into_inner())
}

/// The float32 arrays of an `.npz` file, by key, with their shapes.
pub struct NpzArrays {
    path: PathBuf,
    arrays: std::collections::HashMap<String, (Vec<u64>, Vec<f32>)>,
}

impl NpzArrays {
    /// Reads every array of `path` (converted to f32; f64 and integer arrays are accepted).
    pub fn read(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| DataError::io(path, "opening", e))?;
        let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| {
            DataError::field(path, "archive", format!("not a valid .npz (zip) file: {e}"))
        })?;
        let mut arrays = std::collections::HashMap::new();
        for i in 0..zip.len() {
            let mut entry = zip.by_index(i).map_err(|e| {
                DataError::field(path, format!("member {i}"), format!("unreadable: {e}"))
            })?;
            let name = entry.name().to_string();
            let Some(key) = name.strip_suffix(".npy").map(str::to_string) else { continue };
            let mut bytes = Vec::new();
            entry
                .read_to_end(&mut bytes)
                .map_err(|e| DataError::field(path, &key, format!("unreadable: {e}")))?;
            let npy = npyz::NpyFile::new(&bytes[..])
                .map_err(|e| DataError::field(path, &key, format!("bad .npy header: {e}")))?;
            let shape = npy.shape().to_vec();
            let bad = |e: std::io::Error| DataError::field(path, &key, format!("bad data: {e}"));
            let data: Vec<f32> = match npy.dtype() {
                npyz::DType::Plain(ts)
                    if ts.type_char() == npyz::TypeChar::Float && ts.size_field() == 8 =>
                {
                    npy.into_vec::<f64>().map_err(bad)?.into_iter().map(|x| x as f32).collect()
                }
                npyz::DType::Plain(ts) if ts.type_char() == npyz::TypeChar::Float => {
                    npy.into_vec::<f32>().map_err(bad)?
                }
                npyz::DType::Plain(ts) if ts.type_char() == npyz::TypeChar::Int => {
                    npy.into_vec::<i64>().map_err(bad)?.into_iter().map(|x| x as f32).collect()
                }
                other => {
                    return Err(DataError::field(
                        path,
                        &key,
                        format!("unsupported dtype {}", other.descr()),
                    ));
                }
            };
            arrays.insert(key, (shape, data));
        }
        Ok(Self { path: path.to_path_buf(), arrays })
    }

    /// Array `key` with its shape checked against `shape` (`None` entries match any size).
    pub fn get(&self, key: &str, shape: &[Option<u64>]) -> Result<(&[u64], &[f32])> {
        let (s, d) = self.arrays.get(key).ok_or_else(|| DataError::Missing {
            path: self.path.clone(),
            what: format!("array `{key}`"),
        })?;
        let ok =
            s.len() == shape.len() && s.iter().zip(shape).all(|(a, b)| b.is_none_or(|b| b == *a));
        if !ok {
            return Err(DataError::field(
                &self.path,
                key,
                format!("expected shape {shape:?}, got {s:?}"),
            ));
        }
        Ok((s, d))
    }

    /// Whether array `key` exists.
    pub fn contains(&self, key: &str) -> bool {
        self.arrays.contains_key(key)
    }
}

/// Reads `sequence.npz` into a truth whose `meta` is taken from `meta` (the `.npz` holds
/// arrays only), with vertices when present.
pub fn read_truth_npz(path: &Path, meta: SequenceMeta) -> Result<SequenceTruth> {
    let a = NpzArrays::read(path)?;
    let (bs, betas) = a.get("betas", &[None])?;
    let _ = bs;
    let (ps, poses) = a.get("poses", &[None, Some(72)])?;
    let n = ps[0] as usize;
    let (_, transl) = a.get("transl", &[Some(n as u64), Some(3)])?;
    let (_, j3) = a.get("joints3d", &[Some(n as u64), Some(24), Some(3)])?;
    let (_, j2) = a.get("joints2d", &[Some(n as u64), Some(24), Some(2)])?;
    let (_, rot) = a.get("camera_rotation", &[Some(3), Some(3)])?;
    let (_, tr) = a.get("camera_translation", &[Some(3)])?;
    let (_, intr) = a.get("camera_intrinsics", &[Some(3)])?;
    let crops = if a.contains("crops") {
        Some(a.get("crops", &[Some(n as u64), Some(4)])?.1)
    } else {
        None
    };
    let frames = (0..n)
        .map(|i| FrameTruth {
            pose: poses[72 * i..72 * i + 72].to_vec(),
            transl: [transl[3 * i], transl[3 * i + 1], transl[3 * i + 2]],
            joints3d: (0..24)
                .map(|j| [j3[72 * i + 3 * j], j3[72 * i + 3 * j + 1], j3[72 * i + 3 * j + 2]])
                .collect(),
            joints2d: (0..24).map(|j| [j2[48 * i + 2 * j], j2[48 * i + 2 * j + 1]]).collect(),
            crop: crops.map(|c| CropRecord {
                centre: [c[4 * i], c[4 * i + 1]],
                side: c[4 * i + 2],
                size: c[4 * i + 3] as u32,
            }),
        })
        .collect();
    let vertices = if a.contains("vertices") {
        let (s, v) = a.get("vertices", &[Some(n as u64), None, Some(3)])?;
        let nv = s[1] as usize;
        Some(
            (0..n)
                .map(|i| {
                    (0..nv)
                        .map(|k| {
                            let o = 3 * (i * nv + k);
                            [v[o], v[o + 1], v[o + 2]]
                        })
                        .collect()
                })
                .collect(),
        )
    } else {
        None
    };
    let camera = CameraPose {
        rotation: [[rot[0], rot[1], rot[2]], [rot[3], rot[4], rot[5]], [rot[6], rot[7], rot[8]]],
        translation: [tr[0], tr[1], tr[2]],
        focal: intr[0],
        principal: [intr[1], intr[2]],
        image_size: meta.image_size,
    };
    Ok(SequenceTruth { meta, betas: betas.to_vec(), camera, frames, vertices })
}

/// Index of a dataset folder (`dataset.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetIndex {
    /// Format identifier ([`FORMAT_VERSION`]).
    pub format: String,
    /// Sequence folder names, in order.
    pub sequences: Vec<String>,
    /// Free-form settings the dataset was made with (e.g. the generator preset), as JSON.
    pub settings: serde_json::Value,
}

/// Writes `dataset.json`.
pub fn write_index(dir: &Path, index: &DatasetIndex) -> Result<()> {
    let path = dir.join("dataset.json");
    let text = serde_json::to_string_pretty(index)
        .map_err(|e| DataError::Json { path: path.clone(), message: e.to_string() })?;
    write_bytes(&path, text.as_bytes())
}

/// Reads `dataset.json`.
pub fn read_index(dir: &Path) -> Result<DatasetIndex> {
    let path = dir.join("dataset.json");
    let bytes = read_bytes(&path)?;
    let index: DatasetIndex = serde_json::from_slice(&bytes)
        .map_err(|e| DataError::Json { path: path.clone(), message: e.to_string() })?;
    if index.format != FORMAT_VERSION {
        return Err(DataError::field(
            &path,
            "format",
            format!("expected \"{FORMAT_VERSION}\", got {:?}", index.format),
        ));
    }
    Ok(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mocap-data-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    pub(crate) fn sample_truth(n: usize) -> SequenceTruth {
        let cam = CameraPose::look_at([0.0, 0.3, 5.0], [0.0, 0.0, 0.0], 0.01, 350.5, [32, 24]);
        SequenceTruth {
            meta: SequenceMeta {
                format: FORMAT_VERSION.into(),
                name: "seq_00000".into(),
                fps: 30.0,
                image_size: [32, 24],
                num_frames: n,
                seed: 9,
                source: "test".into(),
                keypoint_layout: OpenPoseLayout::Body25,
                notes: vec!["walk".into()],
            },
            betas: vec![0.1, -0.333_333_34, 1e-7],
            camera: cam,
            frames: (0..n)
                .map(|i| FrameTruth {
                    pose: (0..72).map(|k| (k as f32 * 0.013 + i as f32).sin() / 3.0).collect(),
                    transl: [i as f32 * 0.1, -0.01, 1.0 / 3.0],
                    joints3d: (0..24).map(|j| [j as f32 / 7.0, i as f32, -0.5]).collect(),
                    joints2d: (0..24).map(|j| [j as f32 * 1.1, 3.7 + i as f32]).collect(),
                    crop: Some(CropRecord { centre: [10.5, 12.25], side: 20.0 / 3.0, size: 128 }),
                })
                .collect(),
            vertices: Some(
                (0..n).map(|i| (0..5).map(|k| [k as f32 / 3.0, i as f32, 0.1]).collect()).collect(),
            ),
        }
    }

    #[test]
    fn truth_round_trips_through_json_and_npz() {
        let dir = tmp("truth");
        let t = sample_truth(3);
        write_truth(&dir, &t).unwrap();
        let mut j = read_truth_json(&dir).unwrap();
        assert_eq!(j.vertices, None);
        j.vertices = t.vertices.clone();
        assert_eq!(j, t);
        let n = read_truth_npz(&dir.join("sequence.npz"), t.meta.clone()).unwrap();
        assert_eq!(n, t);
        // Same data, same bytes.
        let a = std::fs::read(dir.join("sequence.npz")).unwrap();
        write_truth(&dir, &t).unwrap();
        assert_eq!(a, std::fs::read(dir.join("sequence.npz")).unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn frames_round_trip() {
        let dir = tmp("frames");
        let (w, h) = (7u32, 5u32);
        let rgb = RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8 * 30, y as u8 * 40, 7]));
        let mask = Mask::new(7, 5, (0..35).map(|i| i % 3 == 0).collect()).unwrap();
        let parts = GrayImage::from_fn(w, h, |x, _| Luma([x as u8 * 3]));
        let depth = ImageBuffer::from_fn(w, h, |x, y| Luma([1000 + x as u16 * 500 + y as u16]));
        let flow =
            FlowField::new(7, 5, (0..35).map(|i| [i as f32 * 0.1, -1.0 / 3.0]).collect()).unwrap();
        let kp = Keypoints2d::new(
            (0..25).map(|i| [i as f32 * 1.5, 0.25]).collect(),
            (0..25).map(|i| (i % 2) as f32 * 0.7).collect(),
        )
        .unwrap();
        let data = FrameData {
            rgb: Some(rgb.clone()),
            mask: Some(mask),
            parts: Some(parts),
            depth: Some(depth),
            flow: Some(flow),
            keypoints: Some(kp),
            crop_rgb: Some(rgb),
        };
        write_frame(&dir, 4, &data).unwrap();
        assert_eq!(read_frame(&dir, 4).unwrap(), data);
        assert_eq!(read_frame(&dir, 5).unwrap(), FrameData::default());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn malformed_files_name_the_file_and_field() {
        let dir = tmp("bad");
        std::fs::create_dir_all(dir.join("keypoints")).unwrap();
        let p = FramePaths::new(&dir, 0);
        let msg = |r: Result<FrameData>| r.unwrap_err().to_string();
        // Bad JSON.
        std::fs::write(&p.keypoints, "{\"people\": [").unwrap();
        let m = msg(read_frame(&dir, 0));
        assert!(m.contains("000000_keypoints.json") && m.contains("invalid JSON"), "{m}");
        // Wrong field type / length.
        std::fs::write(&p.keypoints, r#"{"people": [{"pose_keypoints_2d": [1, 2]}]}"#).unwrap();
        let m = msg(read_frame(&dir, 0));
        assert!(m.contains("people[0].pose_keypoints_2d") && m.contains("multiple of 3"), "{m}");
        std::fs::write(&p.keypoints, r#"{"people": [{"pose_keypoints_2d": [1, 2, "x"]}]}"#)
            .unwrap();
        let m = msg(read_frame(&dir, 0));
        assert!(m.contains("pose_keypoints_2d[2]"), "{m}");
        std::fs::write(&p.keypoints, r#"{"persons": []}"#).unwrap();
        assert!(msg(read_frame(&dir, 0)).contains("`people`"));
        std::fs::write(&p.keypoints, r#"{"people": []}"#).unwrap();
        assert_eq!(read_frame(&dir, 0).unwrap().keypoints, None);
        std::fs::remove_file(&p.keypoints).unwrap();
        // Truncated PNG.
        let mut bytes = Vec::new();
        RgbImage::new(20, 20)
            .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
            .unwrap();
        std::fs::create_dir_all(dir.join("frames")).unwrap();
        std::fs::write(&p.rgb, &bytes[..bytes.len() / 2]).unwrap();
        let m = msg(read_frame(&dir, 0));
        assert!(m.contains("frames/000000.png") && m.contains("RGB frame"), "{m}");
        std::fs::remove_file(&p.rgb).unwrap();
        // Wrong .flo magic.
        std::fs::create_dir_all(dir.join("flow")).unwrap();
        std::fs::write(&p.flow, [0u8; 16]).unwrap();
        let m = msg(read_frame(&dir, 0));
        assert!(m.contains("000000.flo") && m.to_lowercase().contains("magic"), "{m}");
        std::fs::remove_file(&p.flow).unwrap();
        // Bad sequence.json fields.
        let mut t = sample_truth(2);
        t.frames[1].joints2d.pop();
        let m = write_truth(&dir, &t).unwrap_err().to_string();
        assert!(m.contains("sequence.json") && m.contains("frames[1].joints2d"), "{m}");
        std::fs::write(dir.join("sequence.json"), serde_json::to_string(&t).unwrap()).unwrap();
        let m = read_truth_json(&dir).unwrap_err().to_string();
        assert!(m.contains("sequence.json") && m.contains("frames[1].joints2d"), "{m}");
        std::fs::write(dir.join("sequence.json"), "{\"meta\": 3}").unwrap();
        let m = read_truth_json(&dir).unwrap_err().to_string();
        assert!(m.contains("sequence.json") && m.contains("field `meta`"), "{m}");
        let mut v = serde_json::to_value(sample_truth(2)).unwrap();
        v["frames"][1]["transl"] = serde_json::json!([1, 2]);
        std::fs::write(dir.join("sequence.json"), v.to_string()).unwrap();
        let m = read_truth_json(&dir).unwrap_err().to_string();
        assert!(m.contains("field `frames[1]`") && m.contains("length 2"), "{m}");
        // Missing .npz array.
        let t = sample_truth(2);
        let npz = dir.join("x.npz");
        write_truth_npz(&npz, &t).unwrap();
        let a = NpzArrays::read(&npz).unwrap();
        let m = a.get("nothing", &[None]).unwrap_err().to_string();
        assert!(m.contains("x.npz") && m.contains("`nothing`"), "{m}");
        let m = a.get("poses", &[None, Some(71)]).unwrap_err().to_string();
        assert!(m.contains("poses") && m.contains("71"), "{m}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
