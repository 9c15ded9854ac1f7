//! Real human motion: motion-capture readers, retargeting to SMPL, and a clip library with
//! clip-disjoint splits that drives the generator.
//!
//! - [`bvh`]: Biovision Hierarchy files (hierarchy, offsets, any channel order, frame time),
//!   read and written; the CMU database's BVH conversion is the main source;
//! - [`deepmimic`]: DeepMimic humanoid motion files (JSON frames of root position, quaternions
//!   and single knee/elbow angles) with the humanoid's skeleton;
//! - [`retarget`]: joint-name maps (CMU, DeepMimic; JSON files), rest-pose alignment against
//!   the SMPL T-pose of the subject's betas, rotation transfer, root translation scaled by leg
//!   length, slerp resampling, and the retargeting error (bone-direction angles, foot skating);
//! - [`sheet`]: contact sheets of the source skeleton beside the retargeted SMPL body;
//! - [`library`]: a folder of clips, the clip-disjoint train / validation / test split and the
//!   sampler with SURREAL's augmentations (random start, yaw, mirroring, speed jitter).
//!
//! Both readers produce a [`Clip`]: a [`Skeleton`] plus, per frame, every joint's local
//! rotation (a unit quaternion) and local translation (its offset, or the position channels).
//! A clip's rest pose is the skeleton with identity rotations.
//!
//! ```
//! use mocap_data::mocap::bvh::Bvh;
//!
//! let text = "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition \
//!             Zposition Zrotation Xrotation Yrotation\n JOINT Leg\n {\n  OFFSET 0 -10 0\n  \
//!             CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 -10 0\n  \
//!             }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n0 20 0 0 0 0 90 0 0\n";
//! let bvh = Bvh::parse(text, "leg.bvh".as_ref()).unwrap();
//! let clip = bvh.to_clip("leg");
//! // The knee turns 90 degrees about z: the foot (end site) swings from below it to +x.
//! let p = clip.positions(0);
//! let foot = p[clip.skeleton.point("Leg_end").unwrap()];
//! assert!((foot[0] - 10.0).abs() < 1e-9 && (foot[1] - 10.0).abs() < 1e-9);
//! ```

pub mod bvh;
pub mod deepmimic;
pub mod library;
pub mod mixture;
pub mod retarget;
pub mod sheet;

use crate::rot::{self, Mat3, Quat};
use std::path::{Path, PathBuf};

/// Errors of the motion-capture readers, joint maps and clip library. Every variant names the
/// file and, for text files, the 1-based line.
#[derive(Debug, thiserror::Error)]
pub enum MocapError {
    /// A file could not be read.
    #[error("{path}: reading failed: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file's text does not follow its format.
    #[error("{path}:{line}: expected {expected}, found {found}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What the format requires here.
        expected: String,
        /// What the file holds instead.
        found: String,
    },
    /// A joint map names a joint the skeleton does not have, or an SMPL joint that does not
    /// exist.
    #[error("{path}:{line}: unknown {what} joint `{name}` (the skeleton has: {available})")]
    UnknownJoint {
        /// The map file.
        path: PathBuf,
        /// 1-based line of the entry.
        line: usize,
        /// `source` or `SMPL`.
        what: &'static str,
        /// The name.
        name: String,
        /// The known names, comma-separated.
        available: String,
    },
    /// A value is out of range (frame time, frame count, clip list, split fractions).
    #[error("{path}: {message}")]
    Invalid {
        /// The file or folder (or the setting's name).
        path: PathBuf,
        /// What was expected and found.
        message: String,
    },
}

/// Result alias of the mocap module.
pub type Result<T> = std::result::Result<T, MocapError>;

/// Reads a whole text file with the mocap error type.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read(path)
        .map_err(|e| MocapError::Io { path: path.to_path_buf(), source: e })
        .map(|b| String::from_utf8_lossy(&b).into_owned())
}

/// A joint hierarchy: joints in an order where parents come first, plus end sites (points
/// fixed in a joint's frame that carry no rotation, such as BVH `End Site`s).
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    /// Joint names.
    pub names: Vec<String>,
    /// Parent of each joint (`None` for the root, which is joint 0).
    pub parents: Vec<Option<usize>>,
    /// Rest offset of each joint from its parent (the root's is its rest position).
    pub offsets: Vec<[f64; 3]>,
    /// End sites: name, the joint they hang from, offset in that joint's frame.
    pub end_sites: Vec<(String, usize, [f64; 3])>,
}

impl Skeleton {
    /// Number of joints (not counting end sites).
    pub fn num_joints(&self) -> usize {
        self.names.len()
    }

    /// Index of a joint by name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Index of a point (a joint, or an end site numbered after the joints) by name.
    pub fn point(&self, name: &str) -> Option<usize> {
        self.joint(name).or_else(|| {
            self.end_sites.iter().position(|(n, _, _)| n == name).map(|i| self.num_joints() + i)
        })
    }

    /// All point names (joints, then end sites).
    pub fn point_names(&self) -> Vec<&str> {
        self.names
            .iter()
            .map(String::as_str)
            .chain(self.end_sites.iter().map(|(n, _, _)| n.as_str()))
            .collect()
    }
}

/// A motion clip on its own skeleton, in the source's units and axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// Clip name (the file stem).
    pub name: String,
    /// The file it was read from.
    pub source: PathBuf,
    /// The skeleton.
    pub skeleton: Skeleton,
    /// Seconds per frame.
    pub frame_time: f64,
    /// Local rotations, `frames x joints`, row-major.
    pub rotations: Vec<Quat>,
    /// Local translations, `frames x joints` (the offset, plus position channels where the
    /// file has them; the root's is its position).
    pub translations: Vec<[f64; 3]>,
    /// Whether the clip is meant to loop (DeepMimic `"Loop": "wrap"`).
    pub looped: bool,
}

/// One instant of a clip: the local rotations and translations of every joint.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipPose {
    /// Local rotations.
    pub rotations: Vec<Quat>,
    /// Local translations.
    pub translations: Vec<[f64; 3]>,
}

impl Clip {
    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.rotations.len() / self.skeleton.num_joints().max(1)
    }

    /// Duration in seconds (from the first to the last frame).
    pub fn duration(&self) -> f64 {
        self.num_frames().saturating_sub(1) as f64 * self.frame_time
    }

    /// The pose of frame `f` (clamped to the last frame).
    pub fn frame(&self, f: usize) -> ClipPose {
        let n = self.skeleton.num_joints();
        let f = f.min(self.num_frames().saturating_sub(1));
        ClipPose {
            rotations: self.rotations[f * n..(f + 1) * n].to_vec(),
            translations: self.translations[f * n..(f + 1) * n].to_vec(),
        }
    }

    /// The pose at `t` seconds: slerp of the local rotations and linear interpolation of the
    /// translations between the two neighbouring frames (clamped to the clip's ends).
    pub fn sample(&self, t: f64) -> ClipPose {
        let last = self.num_frames().saturating_sub(1);
        let x = if self.frame_time > 0.0 { (t / self.frame_time).max(0.0) } else { 0.0 };
        let f0 = (x.floor() as usize).min(last);
        let f1 = (f0 + 1).min(last);
        let a = (x - f0 as f64).clamp(0.0, 1.0);
        let (p, q) = (self.frame(f0), self.frame(f1));
        if f0 == f1 || a == 0.0 {
            return p;
        }
        ClipPose {
            rotations: p
                .rotations
                .iter()
                .zip(&q.rotations)
                .map(|(r0, r1)| rot::slerp(r0, r1, a))
                .collect(),
            translations: p
                .translations
                .iter()
                .zip(&q.translations)
                .map(|(t0, t1)| std::array::from_fn(|k| t0[k] + a * (t1[k] - t0[k])))
                .collect(),
        }
    }

    /// World positions of every point (joints, then end sites) in frame `f`.
    pub fn positions(&self, f: usize) -> Vec<[f64; 3]> {
        forward_kinematics(&self.skeleton, &self.frame(f)).1
    }

    /// The rest pose: identity rotations, translations = offsets.
    pub fn rest_pose(&self) -> ClipPose {
        ClipPose {
            rotations: vec![rot::QUAT_IDENTITY; self.skeleton.num_joints()],
            translations: self.skeleton.offsets.clone(),
        }
    }
}

/// Global rotations of the joints and world positions of every point (joints, then end sites).
pub fn forward_kinematics(skel: &Skeleton, pose: &ClipPose) -> (Vec<Mat3>, Vec<[f64; 3]>) {
    let n = skel.num_joints();
    let mut g = vec![rot::IDENTITY; n];
    let mut p = vec![[0.0; 3]; n + skel.end_sites.len()];
    for j in 0..n {
        let local = rot::mat_from_quat(&pose.rotations[j]);
        let t = pose.translations[j];
        match skel.parents[j] {
            None => {
                g[j] = local;
                p[j] = t;
            }
            Some(par) => {
                g[j] = rot::mul(&g[par], &local);
                let o = rot::apply(&g[par], t);
                p[j] = [p[par][0] + o[0], p[par][1] + o[1], p[par][2] + o[2]];
            }
        }
    }
    for (i, (_, par, off)) in skel.end_sites.iter().enumerate() {
        let o = rot::apply(&g[*par], *off);
        p[n + i] = [p[*par][0] + o[0], p[*par][1] + o[1], p[*par][2] + o[2]];
    }
    (g, p)
}

/// Reads a clip by extension: `.bvh` ([`bvh`]) or a DeepMimic `.txt` / `.json`
/// ([`deepmimic`]).
pub fn read_clip(path: &Path) -> Result<Clip> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "bvh" => bvh::Bvh::read(path).map(|b| {
            let mut c = b.to_clip(&library::clip_name(path));
            c.source = path.to_path_buf();
            c
        }),
        "txt" | "json" => deepmimic::read(path),
        _ => Err(MocapError::Invalid {
            path: path.to_path_buf(),
            message: "unknown motion file type; expected .bvh or a DeepMimic .txt/.json".into(),
        }),
    }
}
