//! Per-frame person detections from keypoint JSON of several detectors, and the choice of one
//! person track through a clip by box overlap.
//!
//! Accepted JSON (the layout follows from the keypoint count: 25 BODY_25, 18 COCO-18,
//! 33 MediaPipe, 17 COCO-17; see [`crate::keypoints`]):
//!
//! - OpenPose: `{"people": [{"pose_keypoints_2d": [x, y, c, ...]}, ...]}`;
//! - the MediaPipe front-end (`scripts/detect_people.py`) and generic files:
//!   `{"people": [{"keypoints": [x, y, c, ...], "bbox": [x0, y0, x1, y1]}]}` (pixels;
//!   `bbox` optional; a `"format"` string and image size may be present and are not needed);
//! - MMPose-style instances: a top-level array, or `{"instances": [...]}` /
//!   `{"predictions": [[...]]}`, each with `"keypoints": [[x, y], ...]`, optional
//!   `"keypoint_scores": [...]` and `"bbox"` (`[x0, y0, x1, y1]` or `[[x0, y0, x1, y1]]`);
//! - COCO results: a top-level array of `{"keypoints": [x, y, v, ...]}`.
//!
//! ```
//! use mocap_data::detections::{parse_detections, select_track, TrackSettings};
//! use std::path::Path;
//!
//! let person = |x: f32| {
//!     let kps: Vec<String> = (0..17).map(|k| format!("[{}, {}]", x + k as f32, 10.0 + 5.0 * k as f32)).collect();
//!     format!(r#"{{"keypoints": [{}], "keypoint_scores": [{}]}}"#, kps.join(","), vec!["0.9"; 17].join(","))
//! };
//! // Two people; the second frame lists them in the other order.
//! let f0 = parse_detections(&format!("[{}, {}]", person(100.0), person(300.0)), Path::new("0.json")).unwrap();
//! let f1 = parse_detections(&format!("[{}, {}]", person(302.0), person(104.0)), Path::new("1.json")).unwrap();
//! let track = select_track(&[f0, f1], &TrackSettings { first: Some(1), ..Default::default() }).unwrap();
//! assert_eq!(track.chosen, vec![Some(1), Some(0)]);
//! let smpl = track.smpl_keypoints(0).unwrap();
//! assert_eq!(smpl.len(), 24);
//! ```

use crate::error::{DataError, Result};
use crate::keypoints::KeypointLayout;
use mocap_types::Keypoints2d;
use serde_json::Value;
use std::path::Path;

/// One detected person.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Keypoints in the detector's layout (pixels).
    pub keypoints: Keypoints2d,
    /// The layout.
    pub layout: KeypointLayout,
    /// The detector's box `[x0, y0, x1, y1]`, when it wrote one.
    pub bbox: Option<[f32; 4]>,
}

impl Detection {
    /// The detector's box, else the box of the keypoints with confidence above 0 (`None` when
    /// fewer than two are).
    pub fn bounds(&self) -> Option<[f32; 4]> {
        self.bbox.or_else(|| keypoint_box(&self.keypoints))
    }

    /// Sum of the keypoint confidences.
    pub fn score(&self) -> f32 {
        self.keypoints.confidences().iter().sum()
    }

    /// The keypoints in SMPL order (missing joints: confidence 0).
    ///
    /// # Errors
    /// As [`KeypointLayout::to_smpl`].
    pub fn smpl(&self) -> Result<Keypoints2d> {
        self.layout.to_smpl(&self.keypoints)
    }
}

/// Box `[x0, y0, x1, y1]` of the confident, finite keypoints (at least two).
pub fn keypoint_box(kp: &Keypoints2d) -> Option<[f32; 4]> {
    let mut b = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
    let mut n = 0;
    for (p, &c) in kp.points().iter().zip(kp.confidences()) {
        if c > 0.0 && p[0].is_finite() && p[1].is_finite() {
            b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
            n += 1;
        }
    }
    (n >= 2).then_some(b)
}

/// Intersection over union of two boxes `[x0, y0, x1, y1]` (0 when either is empty).
pub fn box_iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &[f32; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

fn num(v: &Value, path: &Path, field: &str) -> Result<f32> {
    v.as_f64().map(|x| x as f32).ok_or_else(|| DataError::field(path, field, "expected a number"))
}

/// A pixel coordinate: a number within [`crate::format::MAX_PIXEL_COORDINATE`].
fn coord(v: &Value, path: &Path, field: &str) -> Result<f32> {
    let x = num(v, path, field)?;
    crate::format::check_coordinate(x, path, field)
}

fn parse_box(v: &Value, path: &Path, field: &str) -> Result<[f32; 4]> {
    let arr = match v.as_array() {
        Some(a) if a.len() == 1 && a[0].is_array() => a[0].as_array(),
        other => other,
    }
    .ok_or_else(|| DataError::field(path, field, "expected [x0, y0, x1, y1]"))?;
    if arr.len() != 4 {
        return Err(DataError::field(
            path,
            field,
            format!("{} numbers, expected 4 (x0, y0, x1, y1)", arr.len()),
        ));
    }
    let mut b = [0.0; 4];
    for (k, x) in arr.iter().enumerate() {
        b[k] = coord(x, path, &format!("{field}[{k}]"))?;
    }
    Ok(b)
}

fn parse_person(p: &Value, path: &Path, field: &str) -> Result<Detection> {
    let (key, kv) = ["pose_keypoints_2d", "keypoints"]
        .iter()
        .find_map(|k| p.get(*k).map(|v| (*k, v)))
        .ok_or_else(|| {
            DataError::field(path, field, "no `pose_keypoints_2d` or `keypoints` array")
        })?;
    let f = format!("{field}.{key}");
    let arr = kv.as_array().ok_or_else(|| DataError::field(path, &f, "expected an array"))?;
    let (mut pts, mut conf) = (Vec::new(), Vec::new());
    if arr.first().is_some_and(Value::is_array) {
        // [[x, y], ...] or [[x, y, c], ...], scores separately.
        for (k, item) in arr.iter().enumerate() {
            let xy = item.as_array().filter(|a| a.len() == 2 || a.len() == 3).ok_or_else(|| {
                DataError::field(path, format!("{f}[{k}]"), "expected [x, y] or [x, y, score]")
            })?;
            pts.push([
                coord(&xy[0], path, &format!("{f}[{k}][0]"))?,
                coord(&xy[1], path, &format!("{f}[{k}][1]"))?,
            ]);
            conf.push(match xy.get(2) {
                Some(c) => num(c, path, &format!("{f}[{k}][2]"))?,
                None => 1.0,
            });
        }
        if let Some(scores) = p.get("keypoint_scores") {
            let sf = format!("{field}.keypoint_scores");
            let s = scores
                .as_array()
                .ok_or_else(|| DataError::field(path, &sf, "expected an array"))?;
            if s.len() != pts.len() {
                return Err(DataError::field(
                    path,
                    &sf,
                    format!("{} scores for {} keypoints", s.len(), pts.len()),
                ));
            }
            for (k, c) in s.iter().enumerate() {
                conf[k] = num(c, path, &format!("{sf}[{k}]"))?;
            }
        }
    } else {
        if !arr.len().is_multiple_of(3) {
            return Err(DataError::field(
                path,
                &f,
                format!("length {} is not a multiple of 3 (x, y, c)", arr.len()),
            ));
        }
        for (k, c) in arr.chunks(3).enumerate() {
            let field = |i: usize| format!("{f}[{}]", 3 * k + i);
            pts.push([coord(&c[0], path, &field(0))?, coord(&c[1], path, &field(1))?]);
            conf.push(num(&c[2], path, &field(2))?);
        }
    }
    let layout = KeypointLayout::with_len(pts.len()).ok_or_else(|| {
        DataError::field(
            path,
            &f,
            format!(
                "{} keypoints: expected 25 (BODY_25), 18 (COCO-18), 33 (MediaPipe) or 17 (COCO-17)",
                pts.len()
            ),
        )
    })?;
    // Confidences outside [0, 1] (COCO visibility flags 0/1/2) are clamped; NaN means absent.
    let conf: Vec<f32> =
        conf.iter().map(|&c| if c.is_finite() { c.clamp(0.0, 1.0) } else { 0.0 }).collect();
    let keypoints =
        Keypoints2d::new(pts, conf).map_err(|e| DataError::field(path, &f, e.to_string()))?;
    let bbox = match p.get("bbox") {
        Some(b) => Some(parse_box(b, path, &format!("{field}.bbox"))?),
        None => None,
    };
    Ok(Detection { keypoints, layout, bbox })
}

/// Parses one frame's keypoint JSON (any accepted shape) into its detections; an empty list
/// when the file names nobody. `path` only names the file in errors.
///
/// # Errors
/// [`DataError::Json`] for invalid JSON, [`DataError::Field`] naming the field for a wrong
/// structure, length or value.
pub fn parse_detections(text: &str, path: &Path) -> Result<Vec<Detection>> {
    let v: Value = serde_json::from_str(text)
        .map_err(|e| DataError::Json { path: path.to_path_buf(), message: e.to_string() })?;
    let (list, name): (&Vec<Value>, &str) = match &v {
        Value::Array(a) => (a, ""),
        Value::Object(o) => {
            let (k, val) = ["people", "instances", "predictions"]
                .iter()
                .find_map(|k| o.get(*k).map(|x| (*k, x)))
                .ok_or_else(|| {
                    DataError::field(
                        path,
                        "people",
                        "no `people`, `instances` or `predictions` array",
                    )
                })?;
            let a = val.as_array().ok_or_else(|| DataError::field(path, k, "expected an array"))?;
            (a, k)
        }
        _ => return Err(DataError::field(path, "(top level)", "expected an object or an array")),
    };
    // MMPose's `predictions` nest one list per image.
    let flat: Vec<&Value> = if list.iter().all(Value::is_array) {
        list.iter().filter_map(Value::as_array).flatten().collect()
    } else {
        list.iter().collect()
    };
    flat.iter()
        .enumerate()
        .map(|(i, p)| {
            parse_person(p, path, &format!("{}[{i}]", if name.is_empty() { "" } else { name }))
        })
        .collect()
}

/// Reads one frame's keypoint JSON (see [`parse_detections`]).
///
/// # Errors
/// [`DataError::Io`] if unreadable, otherwise as [`parse_detections`].
pub fn read_detections(path: &Path) -> Result<Vec<Detection>> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, "reading", e))?;
    parse_detections(&text, path)
}

/// Track-selection settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackSettings {
    /// The person to follow in the first frame that has anyone (index in that frame's list);
    /// `None` takes the largest box times mean confidence.
    pub first: Option<usize>,
    /// Least box IoU with the last tracked box for a detection to continue the track.
    pub min_iou: f32,
}

impl Default for TrackSettings {
    fn default() -> Self {
        Self { first: None, min_iou: 0.2 }
    }
}

/// One person followed through a clip.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Per frame, the index of the chosen detection (`None`: nobody overlapping).
    pub chosen: Vec<Option<usize>>,
    /// The chosen detections.
    pub detections: Vec<Option<Detection>>,
    /// Per frame, the IoU with the previous tracked box (1 for the first pick).
    pub overlap: Vec<Option<f32>>,
}

impl Track {
    /// SMPL-order keypoints of frame `t`; all confidences 0 when the person was not found.
    ///
    /// # Errors
    /// As [`KeypointLayout::to_smpl`].
    pub fn smpl_keypoints(&self, t: usize) -> Result<Keypoints2d> {
        match self.detections.get(t).and_then(Option::as_ref) {
            Some(d) => d.smpl(),
            None => Keypoints2d::new(
                vec![[0.0; 2]; mocap_types::NUM_JOINTS],
                vec![0.0; mocap_types::NUM_JOINTS],
            )
            .map_err(|e| DataError::Setting {
                setting: "keypoints".into(),
                message: e.to_string(),
            }),
        }
    }

    /// A log line: frames found, frames lost, frames with other people ignored.
    pub fn summary(&self, counts: &[usize]) -> String {
        let found = self.chosen.iter().flatten().count();
        let crowded = counts.iter().filter(|&&n| n > 1).count();
        let lost: Vec<String> = self
            .chosen
            .iter()
            .enumerate()
            .filter(|(_, c)| c.is_none())
            .map(|(t, _)| t.to_string())
            .take(8)
            .collect();
        format!(
            "person track: found in {found}/{} frames{}; {crowded} frames had several people (the one overlapping the previous box kept)",
            self.chosen.len(),
            if lost.is_empty() { String::new() } else { format!(" (lost in e.g. {})", lost.join(", ")) }
        )
    }
}

/// Follows one person: the first pick per [`TrackSettings::first`], then in each frame the
/// detection whose box overlaps the last tracked box most (at least `min_iou`). A frame with
/// nobody overlapping gets `None` and the track continues from the last box.
///
/// # Errors
/// [`DataError::Missing`] when no frame has anyone, [`DataError::Setting`] when `first` is out
/// of range.
pub fn select_track(frames: &[Vec<Detection>], s: &TrackSettings) -> Result<Track> {
    let n = frames.len();
    let mut chosen = vec![None; n];
    let mut overlap = vec![None; n];
    let start = frames.iter().position(|f| f.iter().any(|d| d.bounds().is_some())).ok_or_else(|| DataError::Missing {
        path: "keypoints".into(),
        what: format!("a person: none of the {n} frames' keypoint files lists anyone with two or more confident keypoints"),
    })?;
    let first = match s.first {
        Some(i) if i < frames[start].len() => i,
        Some(i) => {
            return Err(DataError::Setting {
                setting: "track.first".into(),
                message: format!(
                    "person {i} asked for, but frame {start} lists {}",
                    frames[start].len()
                ),
            })
        }
        None => {
            let key = |d: &Detection| {
                d.bounds().map_or(0.0, |b| (b[2] - b[0]) * (b[3] - b[1])) * d.score()
                    / d.keypoints.len() as f32
            };
            (0..frames[start].len())
                .max_by(|&a, &b| key(&frames[start][a]).total_cmp(&key(&frames[start][b])))
                .unwrap_or(0)
        }
    };
    chosen[start] = Some(first);
    overlap[start] = Some(1.0);
    let mut last = frames[start][first].bounds();
    for t in start + 1..n {
        let Some(prev) = last else { break };
        let best = frames[t]
            .iter()
            .enumerate()
            .filter_map(|(i, d)| d.bounds().map(|b| (i, box_iou(&prev, &b))))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, iou)) = best.filter(|b| b.1 >= s.min_iou) {
            chosen[t] = Some(i);
            overlap[t] = Some(iou);
            last = frames[t][i].bounds();
        }
    }
    let detections =
        chosen.iter().enumerate().map(|(t, c)| c.map(|i| frames[t][i].clone())).collect();
    Ok(Track { chosen, detections, overlap })
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: &str = "f.json";

    #[test]
    fn openpose_mediapipe_and_coco_files_parse() {
        let op: Vec<String> = (0..25).map(|k| format!("{k}, {k}, 0.5")).collect();
        let d = parse_detections(
            &format!(r#"{{"people": [{{"pose_keypoints_2d": [{}]}}]}}"#, op.join(",")),
            Path::new(P),
        )
        .unwrap();
        assert_eq!(d[0].layout, KeypointLayout::OpenPose(crate::keypoints::OpenPoseLayout::Body25));
        let mp: Vec<String> = (0..33).map(|k| format!("{k}, 2, 0.9")).collect();
        let d = parse_detections(
            &format!(r#"{{"format": "mediapipe_pose_33", "people": [{{"keypoints": [{}], "bbox": [0, 0, 40, 50]}}]}}"#, mp.join(",")),
            Path::new(P),
        )
        .unwrap();
        assert_eq!(
            (d[0].layout, d[0].bounds()),
            (KeypointLayout::MediaPipe33, Some([0.0, 0.0, 40.0, 50.0]))
        );
        // COCO results with visibility flags 2 (clamped to confidence 1).
        let coco: Vec<String> = (0..17).map(|k| format!("{k}, 3, 2")).collect();
        let d = parse_detections(
            &format!(r#"[{{"image_id": 1, "keypoints": [{}], "score": 0.7}}]"#, coco.join(",")),
            Path::new(P),
        )
        .unwrap();
        assert_eq!(d[0].layout, KeypointLayout::Coco17);
        assert!(d[0].keypoints.confidences().iter().all(|&c| c == 1.0));
        let nested: Vec<String> = (0..17).map(|k| format!("[{k}, 3]")).collect();
        let d = parse_detections(
            &format!(
                r#"{{"predictions": [[{{"keypoints": [{}], "bbox": [[1, 2, 3, 4]]}}]]}}"#,
                nested.join(",")
            ),
            Path::new(P),
        )
        .unwrap();
        assert_eq!(d[0].bbox, Some([1.0, 2.0, 3.0, 4.0]));
        assert!(parse_detections(r#"{"people": []}"#, Path::new(P)).unwrap().is_empty());
    }

    #[test]
    fn malformed_files_name_the_field() {
        let err = |t: &str| parse_detections(t, Path::new(P)).unwrap_err().to_string();
        assert!(err("{").contains("invalid JSON"));
        assert!(err(r#"{"frames": []}"#).contains("people"));
        let e = err(r#"{"people": [{"keypoints": [1, 2, 3, 4, 5, 6]}]}"#);
        assert!(e.contains("people[0].keypoints") && e.contains("2 keypoints"), "{e}");
        let e = err(r#"{"people": [{"keypoints": [1, 2]}]}"#);
        assert!(e.contains("multiple of 3"), "{e}");
        let e = err(r#"[{"keypoints": [[1, 2]], "keypoint_scores": [0.1, 0.2]}]"#);
        assert!(e.contains("2 scores for 1 keypoints"), "{e}");
        let e = err(r#"[{"keypoints": [[1, "a"]]}]"#);
        assert!(e.contains("[0].keypoints[0][1]") && e.contains("number"), "{e}");
    }

    fn det(x: f32) -> Detection {
        let kp =
            Keypoints2d::all_confident((0..17).map(|k| [x + k as f32, 5.0 * k as f32]).collect())
                .unwrap();
        Detection { keypoints: kp, layout: KeypointLayout::Coco17, bbox: None }
    }

    #[test]
    fn the_track_follows_overlap_and_survives_a_gap() {
        let frames = vec![
            vec![],
            vec![det(0.0), det(200.0)],
            vec![det(204.0)],
            vec![],
            vec![det(3.0), det(208.0)],
        ];
        let t = select_track(&frames, &TrackSettings { first: Some(1), min_iou: 0.2 }).unwrap();
        assert_eq!(t.chosen, vec![None, Some(1), Some(0), None, Some(1)]);
        let s = t.summary(&frames.iter().map(Vec::len).collect::<Vec<_>>());
        assert!(
            s.contains("found in 3/5")
                && s.contains("lost in e.g. 0, 3")
                && s.contains("2 frames had several"),
            "{s}"
        );
        assert!(t.smpl_keypoints(3).unwrap().confidences().iter().all(|&c| c == 0.0));
        assert!(t.smpl_keypoints(1).unwrap().confidences()[16] > 0.0);
        let e = select_track(&[vec![], vec![]], &TrackSettings::default()).unwrap_err().to_string();
        assert!(e.contains("a person") && e.contains("2 frames"), "{e}");
        assert!(
            select_track(&frames, &TrackSettings { first: Some(5), ..Default::default() }).is_err()
        );
    }
}
