//! A video folder: frames plus any subset of keypoint JSON (OpenPose, MediaPipe, COCO-17; see
//! [`crate::detections`]), masks and `.flo` flow; and video files decoded into such a folder
//! with the `ffmpeg` command-line tool ([`decode_video`]).
//!
//! Layout (FORMAT.md): frames `*.png` / `*.jpg` / `*.jpeg` either directly in the folder or in
//! its `frames/` sub-folder, sorted by file name; optional sibling folders `keypoints/`
//! (`<stem>_keypoints.json` as OpenPose writes, or `<stem>.json`), `masks/` (`<stem>.png`) and
//! `flow/` (`<stem>.flo`, flow from that frame to the next), and `background.png` (the empty
//! scene, for background subtraction). A dataset sequence folder written
//! by [`crate::format`] is a valid video folder.

use crate::detections::{read_detections, select_track, Detection, Track, TrackSettings};
use crate::error::{DataError, Result};
use crate::format::{read_mask, read_openpose, read_rgb};
use crate::keypoints::OpenPoseLayout;
use crate::silhouette::BackgroundSubtraction;
use image::RgbImage;
use mocap_types::{FlowField, Keypoints2d, Mask};
use std::path::{Path, PathBuf};
use std::process::Command;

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
    ///
    /// # Errors
    /// [`DataError::Missing`] without a mask file, [`DataError::Image`] for an unreadable one,
    /// [`DataError::Field`] (field `size`) when its size differs from the frame's.
    pub fn mask(&self, i: usize) -> Result<Mask> {
        let s = self.stem(i)?;
        let p = self.masks.dir.join(format!("{s}.png"));
        if !p.exists() {
            return Err(DataError::Missing { path: p, what: format!("mask of frame {i}") });
        }
        let m = read_mask(&p)?;
        self.same_size(i, &p, (m.width(), m.height()))?;
        Ok(m)
    }

    /// Flow from frame `i` to `i + 1`.
    ///
    /// # Errors
    /// [`DataError::Missing`] without a flow file, [`DataError::Flo`] for a malformed one,
    /// [`DataError::Field`] (field `size`) when its size differs from the frame's.
    pub fn flow(&self, i: usize) -> Result<FlowField> {
        let s = self.stem(i)?;
        let p = self.flow.dir.join(format!("{s}.flo"));
        if !p.exists() {
            return Err(DataError::Missing {
                path: p,
                what: format!("flow from frame {i} to {}", i + 1),
            });
        }
        let f = FlowField::read_flo(&p)?;
        self.same_size(i, &p, (f.width(), f.height()))?;
        Ok(f)
    }

    /// Evidence `file` of frame `i` must have the frame's size (read from its header only).
    fn same_size(&self, i: usize, file: &Path, size: (usize, usize)) -> Result<()> {
        let frame = &self.frames[i];
        let (w, h) = image::image_dimensions(frame).map_err(|e| DataError::Image {
            path: frame.clone(),
            what: "RGB frame",
            message: e.to_string(),
        })?;
        if (w as usize, h as usize) == size {
            Ok(())
        } else {
            Err(DataError::field(
                file,
                "size",
                format!(
                    "{}x{}, but its frame {} is {w}x{h}; evidence must have the frame's size",
                    size.0,
                    size.1,
                    frame.display()
                ),
            ))
        }
    }
}

impl VideoFolder {
    /// Every frame, checked to share one size.
    ///
    /// # Errors
    /// [`DataError::Image`] for an unreadable frame (naming the file), [`DataError::Field`] for
    /// a frame whose size differs from the first.
    pub fn all_frames(&self) -> Result<Vec<RgbImage>> {
        let frames: Vec<RgbImage> =
            (0..self.len()).map(|i| self.frame(i)).collect::<Result<_>>()?;
        if let Some(first) = frames.first() {
            let d = first.dimensions();
            if let Some((i, f)) = frames.iter().enumerate().find(|(_, f)| f.dimensions() != d) {
                return Err(DataError::field(
                    &self.frames[i],
                    "size",
                    format!(
                        "{}x{}, but the first frame {} is {}x{}; all frames must have one size",
                        f.width(),
                        f.height(),
                        self.frames[0].display(),
                        d.0,
                        d.1
                    ),
                ));
            }
        }
        Ok(frames)
    }

    /// All detections of frame `i` (any supported keypoint JSON); empty when nobody is listed.
    ///
    /// # Errors
    /// [`DataError::Missing`] without a keypoint file, else as [`read_detections`].
    pub fn detections(&self, i: usize) -> Result<Vec<Detection>> {
        let s = self.stem(i)?;
        let d = &self.keypoints.dir;
        match find_keypoint_file(d, s) {
            Some(p) => read_detections(&p),
            None => Err(DataError::Missing {
                path: d.join(format!("{s}.json")),
                what: format!("keypoints of frame {i}"),
            }),
        }
    }

    /// One person followed through the clip (frames without a keypoint file count as empty).
    ///
    /// # Errors
    /// As [`select_track`] and [`read_detections`].
    pub fn track(&self, settings: &TrackSettings) -> Result<(Track, String)> {
        let mut all = Vec::with_capacity(self.len());
        for i in 0..self.len() {
            all.push(if self.keypoints.present.contains(&i) {
                self.detections(i)?
            } else {
                Vec::new()
            });
        }
        let track = select_track(&all, settings)?;
        let counts: Vec<usize> = all.iter().map(Vec::len).collect();
        let log = track.summary(&counts);
        Ok((track, log))
    }

    /// Silhouettes: the folder's masks when every frame has one, otherwise background
    /// subtraction (static camera) against `background.png` in the folder when present (a shot
    /// of the empty scene), else against the clip's per-pixel median. The string says which.
    ///
    /// # Errors
    /// As [`VideoFolder::mask`], [`VideoFolder::all_frames`] and
    /// [`BackgroundSubtraction::masks`].
    pub fn silhouettes(
        &self,
        fallback: &BackgroundSubtraction,
    ) -> Result<(Vec<Mask>, &'static str)> {
        if self.masks.is_complete() {
            Ok(((0..self.len()).map(|i| self.mask(i)).collect::<Result<_>>()?, "mask files"))
        } else {
            let frames = self.all_frames()?;
            let plate = self.dir.join("background.png");
            if plate.is_file() {
                let bg = read_rgb(&plate)?;
                let masks = frames.iter().map(|f| fallback.mask(f, &bg)).collect::<Result<_>>()?;
                Ok((masks, "background subtraction against background.png"))
            } else {
                Ok((fallback.masks(&frames)?, "background subtraction against the clip median"))
            }
        }
    }
}

/// File extensions treated as video files (decoded with `ffmpeg`).
pub const VIDEO_EXTENSIONS: [&str; 6] = ["mp4", "avi", "mov", "mkv", "webm", "m4v"];

/// True when `path` names a video file by its extension.
pub fn is_video_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// Which frames of a video to decode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecodeSettings {
    /// First frame (0-based).
    pub start: usize,
    /// Number of frames (`None`: to the end).
    pub count: Option<usize>,
    /// Keep every `step`-th frame (0 or 1: all).
    pub step: usize,
    /// Scale to this width, keeping the aspect ratio (`None`: native size).
    pub width: Option<u32>,
}

/// Decodes a video file into `out/frames/000000.png, ...` with the `ffmpeg` command-line tool
/// and returns the number of frames written. The project links no video library; `ffmpeg`
/// must be on the `PATH`.
///
/// # Errors
/// [`DataError::Tool`] when `ffmpeg` is missing (saying how to install it or extract frames by
/// hand) or fails (with its message), [`DataError::Missing`] when the video does not exist or
/// no frame came out, [`DataError::Io`] for the output folder.
pub fn decode_video(video: &Path, out: &Path, s: &DecodeSettings) -> Result<usize> {
    decode_video_with(Path::new("ffmpeg"), video, out, s)
}

/// [`decode_video`] with an explicit `ffmpeg` executable.
///
/// # Errors
/// As [`decode_video`].
pub fn decode_video_with(
    ffmpeg: &Path,
    video: &Path,
    out: &Path,
    s: &DecodeSettings,
) -> Result<usize> {
    if !video.is_file() {
        return Err(DataError::Missing {
            path: video.to_path_buf(),
            what: "the video file".into(),
        });
    }
    let frames = out.join("frames");
    std::fs::create_dir_all(&frames).map_err(|e| DataError::io(&frames, "creating folder", e))?;
    let step = s.step.max(1);
    let mut filter = format!("select=gte(n\\,{})*not(mod(n-{}\\,{step}))", s.start, s.start);
    if let Some(w) = s.width {
        filter.push_str(&format!(",scale={w}:-2"));
    }
    let mut cmd = Command::new(ffmpeg);
    cmd.args(["-v", "error", "-nostdin", "-y", "-i"]).arg(video).args([
        "-vf",
        &filter,
        "-fps_mode",
        "passthrough",
        "-start_number",
        "0",
    ]);
    if let Some(c) = s.count {
        cmd.args(["-frames:v", &c.to_string()]);
    }
    cmd.arg(frames.join("%06d.png"));
    let output = cmd.output().map_err(|e| DataError::Tool {
        tool: ffmpeg.display().to_string(),
        message: if e.kind() == std::io::ErrorKind::NotFound {
            format!(
                "not found ({e}). Video files are decoded with the ffmpeg command-line tool: install it \
                 (Debian/Ubuntu: `apt install ffmpeg`, macOS: `brew install ffmpeg`, Windows: ffmpeg.org), \
                 or extract the frames yourself into a folder of PNG/JPEG files and pass that folder instead"
            )
        } else {
            format!("could not be started: {e}")
        },
    })?;
    if !output.status.success() {
        return Err(DataError::Tool {
            tool: ffmpeg.display().to_string(),
            message: format!(
                "decoding {} failed ({}): {}",
                video.display(),
                output.status,
                String::from_utf8_lossy(&output.stderr).trim()
            ),
        });
    }
    let n = std::fs::read_dir(&frames)
        .map_err(|e| DataError::io(&frames, "listing", e))?
        .filter_map(|e| e.ok())
        .filter(|e| is_image(&e.path()))
        .count();
    if n == 0 {
        return Err(DataError::Missing {
            path: video.to_path_buf(),
            what: format!("frames: ffmpeg wrote none (start {} beyond the end?)", s.start),
        });
    }
    Ok(n)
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

    #[test]
    fn missing_ffmpeg_and_bad_frames_are_clear_errors() {
        let dir = std::env::temp_dir().join(format!("mocap-video-bad-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let video = dir.join("clip.mp4");
        std::fs::write(&video, b"not a video").unwrap();
        assert!(is_video_file(&video) && !is_video_file(&dir.join("a.png")));
        let e = decode_video_with(
            Path::new("/nonexistent/ffmpeg"),
            &video,
            &dir,
            &DecodeSettings::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("apt install ffmpeg") && e.contains("extract the frames yourself"),
            "{e}"
        );
        let e = decode_video(&dir.join("none.mp4"), &dir, &DecodeSettings::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.mp4") && e.contains("video file"), "{e}");
        // Frames of different sizes, then a corrupt frame.
        let f = dir.join("frames");
        RgbImage::new(8, 6).save(f.join("000000.png")).unwrap();
        RgbImage::new(6, 8).save(f.join("000001.png")).unwrap();
        let v = VideoFolder::open(&dir).unwrap();
        let e = v.all_frames().unwrap_err().to_string();
        assert!(e.contains("000001.png") && e.contains("6x8") && e.contains("8x6"), "{e}");
        std::fs::write(f.join("000001.png"), b"garbage").unwrap();
        let e = v.all_frames().unwrap_err().to_string();
        assert!(e.contains("000001.png"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
