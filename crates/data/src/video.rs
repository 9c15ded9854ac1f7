//! A video folder: frames plus any subset of OpenPose keypoint JSON, masks and `.flo` flow.
//!
//! Layout (FORMAT.md): frames `*.png` / `*.jpg` / `*.jpeg` either directly in the folder or in
//! its `frames/` sub-folder, sorted by file name; optional sibling folders `keypoints/`
//! (`<stem>_keypoints.json` as OpenPose writes, or `<stem>.json`), `masks/` (`<stem>.png`) and
//! `flow/` (`<stem>.flo`, flow from that frame to the next). A dataset sequence folder written
//! by [`crate::format`] is a valid video folder.

use crate::error::{DataError, Result};
use crate::format::{read_mask, read_openpose, read_rgb};
use crate::keypoints::OpenPoseLayout;
use image::RgbImage;
use mocap_types::{FlowField, Keypoints2d, Mask};
use std::path::{Path, PathBuf};

/// Which frames have a given kind of evidence.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Coverage {
    /// The folder looked in.
    pub dir: PathBuf,
    /// Indices of the frames that have it.
    pub present: Vec<usize>,
    /// Number of frames that could have it (flow: all but the last).
    pub expected: usize,
}

impl Coverage {
    /// True when no frame has it.
    pub fn is_absent(&self) -> bool {
        self.present.is_empty()
    }

    /// True when every frame that could have it has it.
    pub fn is_complete(&self) -> bool {
        self.present.len() >= self.expected
    }
}

/// An opened video folder.
#[derive(Debug, Clone)]
pub struct VideoFolder {
    /// The folder.
    pub dir: PathBuf,
    /// Frame files, sorted by name.
    pub frames: Vec<PathBuf>,
    /// Frame file stems (names without extension), in order.
    pub stems: Vec<String>,
    /// Keypoint JSON coverage.
    pub keypoints: Coverage,
    /// Mask coverage.
    pub masks: Coverage,
    /// Flow coverage.
    pub flow: Coverage,
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .map(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        .unwrap_or(false)
}

impl VideoFolder {
    /// Opens `dir` and scans which evidence exists for which frame.
    pub fn open(dir: &Path) -> Result<Self> {
        let frames_dir =
            if dir.join("frames").is_dir() { dir.join("frames") } else { dir.to_path_buf() };
        let rd =
            std::fs::read_dir(&frames_dir).map_err(|e| DataError::io(&frames_dir, "listing", e))?;
        let mut frames: Vec<PathBuf> = Vec::new();
        for entry in rd {
            let entry = entry.map_err(|e| DataError::io(&frames_dir, "listing", e))?;
            let p = entry.path();
            if p.is_file() && is_image(&p) {
                frames.push(p);
            }
        }
        frames.sort();
        if frames.is_empty() {
            return Err(DataError::Missing {
                path: frames_dir,
                what: "frames (*.png, *.jpg, *.jpeg) in this folder or its frames/ sub-folder"
                    .into(),
            });
        }
        let stems: Vec<String> = frames
            .iter()
            .map(|p| p.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string())
            .collect();
        let n = stems.len();
        let scan = |sub: &str, expected: usize, path: &dyn Fn(&Path, &str) -> Option<PathBuf>| {
            let d = dir.join(sub);
            let present = if d.is_dir() {
                stems
                    .iter()
                    .enumerate()
                    .take(expected)
                    .filter(|(_, s)| path(&d, s).is_some())
                    .map(|(i, _)| i)
                    .collect()
            } else {
                Vec::new()
            };
            Coverage { dir: d, present, expected }
        };
        let keypoints = scan("keypoints", n, &|d, s| find_keypoint_file(d, s));
        let masks =
            scan("masks", n, &|d, s| Some(d.join(format!("{s}.png"))).filter(|p| p.exists()));
        let flow = scan("flow", n.saturating_sub(1), &|d, s| {
            Some(d.join(format!("{s}.flo"))).filter(|p| p.exists())
        });
        Ok(Self { dir: dir.to_path_buf(), frames, stems, keypoints, masks, flow })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when there are no frames (never, for an opened folder).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// A one-line report of what exists, e.g. for logs.
    pub fn summary(&self) -> String {
        let part = |name: &str, c: &Coverage| {
            if c.is_absent() {
                format!("{name}: none ({} not found)", c.dir.display())
            } else if c.is_complete() {
                format!("{name}: all {}", c.expected)
            } else {
                let missing: Vec<&str> = (0..c.expected)
                    .filter(|i| !c.present.contains(i))
                    .take(5)
                    .map(|i| self.stems[i].as_str())
                    .collect();
                format!(
                    "{name}: {}/{} (missing e.g. {})",
                    c.present.len(),
                    c.expected,
                    missing.join(", ")
                )
            }
        };
        format!(
            "{}: {} frames; {}; {}; {}",
            self.dir.display(),
            self.len(),
            part("keypoints", &self.keypoints),
            part("masks", &self.masks),
            part("flow", &self.flow)
        )
    }

    fn stem(&self, i: usize) -> Result<&str> {
        self.stems.get(i).map(String::as_str).ok_or_else(|| DataError::Missing {
            path: self.dir.clone(),
            what: format!("frame {i} (the folder has {} frames)", self.len()),
        })
    }

    /// RGB frame `i`.
    pub fn frame(&self, i: usize) -> Result<RgbImage> {
        self.stem(i)?;
        read_rgb(&self.frames[i])
    }

    /// Keypoints of frame `i` and their layout; `Ok(None)` when the file lists no person.
    pub fn keypoints(&self, i: usize) -> Result<Option<(Keypoints2d, OpenPoseLayout)>> {
        let s = self.stem(i)?;
        let d = &self.keypoints.dir;
        match find_keypoint_file(d, s) {
            Some(p) => read_openpose(&p),
            None => Err(DataError::Missing {
                path: d.join(format!("{s}_keypoints.json")),
                what: format!("OpenPose keypoints of frame {i}"),
            }),
        }
    }

    /// Mask of frame `i`.
    pub fn mask(&self, i: usize) -> Result<Mask> {
        let s = self.stem(i)?;
        let p = self.masks.dir.join(format!("{s}.png"));
        if !p.exists() {
            return Err(DataError::Missing { path: p, what: format!("mask of frame {i}") });
        }
        read_mask(&p)
    }

    /// Flow from frame `i` to `i + 1`.
    pub fn flow(&self, i: usize) -> Result<FlowField> {
        let s = self.stem(i)?;
        let p = self.flow.dir.join(format!("{s}.flo"));
        if !p.exists() {
            return Err(DataError::Missing {
                path: p,
                what: format!("flow from frame {i} to {}", i + 1),
            });
        }
        Ok(FlowField::read_flo(&p)?)
    }
}

fn find_keypoint_file(d: &Path, stem: &str) -> Option<PathBuf> {
    [format!("{stem}_keypoints.json"), format!("{stem}.json")]
        .into_iter()
        .map(|n| d.join(n))
        .find(|p| p.exists())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::format::{write_frame, FrameData};

    #[test]
    fn partial_folders_are_reported_and_read() {
        let dir = std::env::temp_dir().join(format!("mocap-video-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for i in 0..4 {
            let mut d = FrameData { rgb: Some(RgbImage::new(6, 4)), ..Default::default() };
            if i != 2 {
                d.keypoints = Some(Keypoints2d::all_confident(vec![[1.0, 2.0]; 18]).unwrap());
            }
            if i < 3 {
                d.flow = Some(FlowField::zeros(6, 4).unwrap());
            }
            write_frame(&dir, i, &d).unwrap();
        }
        let v = VideoFolder::open(&dir).unwrap();
        assert_eq!(v.len(), 4);
        assert_eq!(v.keypoints.present, vec![0, 1, 3]);
        assert!(v.masks.is_absent());
        assert!(v.flow.is_complete());
        let s = v.summary();
        assert!(
            s.contains("keypoints: 3/4 (missing e.g. 000002)")
                && s.contains("masks: none")
                && s.contains("flow: all 3"),
            "{s}"
        );
        let (k, layout) = v.keypoints(0).unwrap().unwrap();
        assert_eq!((k.len(), layout), (18, OpenPoseLayout::Coco18));
        let m = v.keypoints(2).unwrap_err().to_string();
        assert!(m.contains("000002_keypoints.json") && m.contains("frame 2"), "{m}");
        let m = v.mask(1).unwrap_err().to_string();
        assert!(m.contains("masks/000001.png"), "{m}");
        assert!(v.flow(2).is_ok());
        assert!(v.frame(9).unwrap_err().to_string().contains("frame 9"));
        let empty = dir.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        assert!(VideoFolder::open(&empty).unwrap_err().to_string().contains("frames"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
