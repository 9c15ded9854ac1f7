//! A library of motion clips with a clip-disjoint split, and the augmented sampler.
//!
//! [`MocapSettings::dir`] is a folder of clips (`*.bvh`, DeepMimic `*.txt` / `*.json`, in the
//! folder or its direct subfolders; `scripts/fetch_motion.sh` fills one). Clips are split by
//! **clip**, never by frame: the sorted clip names are shuffled with
//! [`MocapSettings::split_seed`] and cut by [`MocapSettings::fractions`] into train,
//! validation and test (each non-empty when there are at least three clips), or taken from an
//! explicit [`ClipSplit`]. A sequence draws a clip of its split and applies SURREAL's
//! augmentations: a random start, a speed factor (the clip is resampled by slerp at
//! `speed x` the target rate), mirroring (left and right swapped, the motion reflected) and a
//! random yaw about the vertical axis. Optionally ([`MocapSettings::recombine_arms`]) a
//! sequence takes its arms (collars to hands) from a second, independent draw of the split, so
//! a few clips give many combinations of arm and body motion. Shapes, cameras and appearance
//! come from the generator as for procedural motion.
//!
//! ```
//! use mocap_data::generate::{GeneratorConfig, MotionSource, Preset};
//! use mocap_data::mocap::library::{MocapSettings, Split};
//!
//! let cfg = GeneratorConfig {
//!     motion_source: MotionSource::Mocap(MocapSettings { dir: "data/motion".into(), split: Split::Train, ..Default::default() }),
//!     ..GeneratorConfig::preset(Preset::SurrealTrain)
//! };
//! # let _ = cfg;
//! ```
//!
//! The held-out clips of the Debian `assimp-testmodels` BVH folder ([`RESERVED_CLIPS`]) are
//! skipped by name when a folder is listed and refused when named: they are never opened.

use super::retarget::{JointMap, Retargeter, SmplFrame};
use super::{read_clip, Clip, MocapError, Result};
use crate::motion::MIRROR_JOINT;
use crate::rng::Rng;
use crate::rot;
use mocap_types::NUM_JOINTS;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// File stems kept out of all development (an independent held-out check of the finished
/// system): never listed, opened, trained, tuned or tested on.
pub const RESERVED_CLIPS: [&str; 2] = ["01_03", "Boxing_Toes"];

/// The clip name of a file: its stem.
pub fn clip_name(path: &Path) -> String {
    path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Which part of the clip split a generator draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Split {
    /// Training clips.
    Train,
    /// Validation clips (choose settings here).
    Validation,
    /// Test clips (report here).
    Test,
}

/// Clip names per split.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ClipSplit {
    /// Training clips.
    pub train: Vec<String>,
    /// Validation clips.
    pub validation: Vec<String>,
    /// Test clips.
    pub test: Vec<String>,
}

impl ClipSplit {
    /// The names of one split.
    pub fn get(&self, s: Split) -> &[String] {
        match s {
            Split::Train => &self.train,
            Split::Validation => &self.validation,
            Split::Test => &self.test,
        }
    }

    /// Splits sorted `names` by clip: shuffled with `seed`, cut by `fractions` (train,
    /// validation, test; normalised). With three clips or more every split gets at least one.
    pub fn by_clip(names: &[String], seed: u64, fractions: (f32, f32, f32)) -> Self {
        let mut names = names.to_vec();
        names.sort();
        names.dedup();
        let mut rng = Rng::new(seed ^ 0x4d4f_4341_5053_504c);
        for i in (1..names.len()).rev() {
            names.swap(i, rng.below(i + 1));
        }
        let n = names.len();
        let total = (fractions.0 + fractions.1 + fractions.2).max(1e-9);
        let mut n_val = ((fractions.1 / total) * n as f32).round() as usize;
        let mut n_test = ((fractions.2 / total) * n as f32).round() as usize;
        if n >= 3 {
            n_val = n_val.clamp(usize::from(fractions.1 > 0.0), n - 2);
            n_test = n_test.clamp(usize::from(fractions.2 > 0.0), n - 1 - n_val);
        }
        n_test = n_test.min(n);
        n_val = n_val.min(n - n_test);
        let test = names.split_off(n - n_test);
        let validation = names.split_off(n - n_test - n_val);
        let mut s = Self { train: names, validation, test };
        s.train.sort();
        s.validation.sort();
        s.test.sort();
        s
    }

    /// Checks that no clip is in two splits.
    pub fn is_disjoint(&self) -> bool {
        let all: Vec<&String> =
            self.train.iter().chain(&self.validation).chain(&self.test).collect();
        let mut sorted = all.clone();
        sorted.sort();
        sorted.dedup();
        sorted.len() == all.len()
    }
}

/// Settings of the motion-capture motion source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MocapSettings {
    /// Folder of clips (and its direct subfolders).
    pub dir: PathBuf,
    /// Only these clips (file stems); empty: every clip in the folder.
    pub clips: Vec<String>,
    /// The split this generator draws from.
    pub split: Split,
    /// Seed of the clip shuffle that makes the split.
    pub split_seed: u64,
    /// Train, validation and test fractions of the clips.
    pub fractions: (f32, f32, f32),
    /// An explicit split instead of the seeded one.
    pub explicit_split: Option<ClipSplit>,
    /// Draw the start frame at random (else the clip's first frame).
    pub random_start: bool,
    /// Random yaw about the vertical axis, uniform in `[-max_yaw, max_yaw]` radians.
    pub max_yaw: f32,
    /// Probability of mirroring a sequence (left and right swapped).
    pub mirror: f32,
    /// Range of the speed factor (playback rate against the capture's).
    pub speed: (f32, f32),
    /// Probability that a sequence takes its arms ([`ARM_JOINTS`]: the local rotations of
    /// collars, shoulders, elbows, wrists and hands) from a second draw of the split (another
    /// clip or another moment of the same one, same speed), before mirroring and yaw. 0 (the
    /// default) draws exactly as without the setting.
    pub recombine_arms: f32,
}

impl Default for MocapSettings {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("data/motion"),
            clips: Vec::new(),
            split: Split::Train,
            split_seed: 0,
            fractions: (0.7, 0.15, 0.15),
            explicit_split: None,
            random_start: true,
            max_yaw: std::f32::consts::PI,
            mirror: 0.5,
            speed: (0.8, 1.2),
            recombine_arms: 0.0,
        }
    }
}

/// What one sampled sequence used (written into the sequence's notes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MocapDraw {
    /// Clip name.
    pub clip: String,
    /// Start time in the clip, seconds.
    pub start: f64,
    /// Speed factor.
    pub speed: f64,
    /// Mirrored.
    pub mirrored: bool,
    /// Yaw added about the vertical axis, radians.
    pub yaw: f64,
    /// The clip and start time (seconds) the arms came from, when recombined.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arms_from: Option<(String, f64)>,
}

/// Loaded clips, their split, and the sampler.
#[derive(Debug, Clone)]
pub struct MocapLibrary {
    settings: MocapSettings,
    clips: Vec<(Clip, JointMap)>,
    split: ClipSplit,
    active: Vec<usize>,
}

fn motion_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let io = |e| MocapError::Io { path: dir.to_path_buf(), source: e };
    let mut out = Vec::new();
    let mut dirs = vec![(dir.to_path_buf(), 0)];
    while let Some((d, depth)) = dirs.pop() {
        for e in std::fs::read_dir(&d).map_err(io)? {
            let p = e.map_err(io)?.path();
            if p.is_dir() {
                if depth == 0 {
                    dirs.push((p, 1));
                }
                continue;
            }
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
            if !matches!(ext.as_str(), "bvh" | "txt" | "json") {
                continue;
            }
            // Held-out clips: skipped by name, never opened.
            if RESERVED_CLIPS.contains(&clip_name(&p).as_str()) {
                continue;
            }
            // DeepMimic text files are named humanoid3d_*; other .txt files (licences,
            // sources) are not motions.
            if ext == "txt" && !clip_name(&p).starts_with("humanoid3d_") {
                continue;
            }
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

impl MocapSettings {
    /// Checks the settings that need no file: speed range, mirror probability, yaw, split
    /// fractions, no reserved clip named.
    pub fn check(&self) -> Result<()> {
        let invalid = |m: String| MocapError::Invalid { path: self.dir.clone(), message: m };
        for c in &self.clips {
            if RESERVED_CLIPS.contains(&c.as_str()) {
                return Err(invalid(format!("clip `{c}` is reserved for the held-out check")));
            }
        }
        let (lo, hi) = self.speed;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(invalid(format!("speed range {:?}: need 0 < lo <= hi", self.speed)));
        }
        if !(0.0..=1.0).contains(&self.mirror) || !self.max_yaw.is_finite() {
            return Err(invalid("mirror is a probability, max_yaw finite".into()));
        }
        if !(0.0..=1.0).contains(&self.recombine_arms) {
            return Err(invalid(format!(
                "recombine_arms = {} is a probability (0 to 1)",
                self.recombine_arms
            )));
        }
        let (a, b, c) = self.fractions;
        if [a, b, c].iter().any(|f| !f.is_finite() || *f < 0.0) || a + b + c <= 0.0 {
            return Err(invalid(format!(
                "fractions {:?}: non-negative, not all zero",
                self.fractions
            )));
        }
        Ok(())
    }

    /// The split of the clips `names`: the explicit one (checked against `names` and for
    /// overlaps) or the seeded one.
    pub fn split_of(&self, names: &[String]) -> Result<ClipSplit> {
        let invalid = |m: String| MocapError::Invalid { path: self.dir.clone(), message: m };
        let split = match &self.explicit_split {
            Some(s) => {
                for n in s.train.iter().chain(&s.validation).chain(&s.test) {
                    if !names.contains(n) {
                        return Err(invalid(format!("explicit split names unknown clip `{n}`")));
                    }
                }
                s.clone()
            }
            None => ClipSplit::by_clip(names, self.split_seed, self.fractions),
        };
        if !split.is_disjoint() {
            return Err(invalid("the explicit split has a clip in two splits".into()));
        }
        Ok(split)
    }

    /// The clip names the folder offers (listed, not parsed; reserved clips skipped, the
    /// `clips` filter applied).
    pub fn clip_names(&self) -> Result<Vec<String>> {
        let mut names: Vec<String> = motion_files(&self.dir)?
            .iter()
            .map(|p| clip_name(p))
            .filter(|n| self.clips.is_empty() || self.clips.contains(n))
            .collect();
        names.sort();
        names.dedup();
        Ok(names)
    }

    /// The split as [`MocapLibrary::open`] will make it, from the file names alone (for a
    /// run's resolved settings before the clips are read).
    pub fn resolve_split(&self) -> Result<ClipSplit> {
        self.check()?;
        self.split_of(&self.clip_names()?)
    }
}

impl MocapLibrary {
    /// Lists and reads the clips of `settings.dir`, and makes the split.
    pub fn open(settings: &MocapSettings) -> Result<Self> {
        let invalid = |m: String| MocapError::Invalid { path: settings.dir.clone(), message: m };
        settings.check()?;
        let mut clips = Vec::new();
        for p in motion_files(&settings.dir)? {
            let name = clip_name(&p);
            if !settings.clips.is_empty() && !settings.clips.contains(&name) {
                continue;
            }
            let clip = read_clip(&p)?;
            if clips.iter().any(|(c, _): &(Clip, JointMap)| c.name == clip.name) {
                return Err(invalid(format!("two clips are named `{name}`")));
            }
            clips.push((clip, JointMap::for_file(&p)));
        }
        for c in &settings.clips {
            if !clips.iter().any(|(k, _)| &k.name == c) {
                return Err(invalid(format!("clip `{c}` not found (*.bvh, humanoid3d_*.txt)")));
            }
        }
        if clips.is_empty() {
            return Err(invalid(
                "no motion clips (*.bvh, humanoid3d_*.txt); run scripts/fetch_motion.sh".into(),
            ));
        }
        let names: Vec<String> = clips.iter().map(|(c, _)| c.name.clone()).collect();
        let split = settings.split_of(&names)?;
        let active: Vec<usize> = split
            .get(settings.split)
            .iter()
            .filter_map(|n| clips.iter().position(|(c, _)| &c.name == n))
            .collect();
        if active.is_empty() {
            return Err(invalid(format!(
                "the {:?} split has no clips (clips: {}; split {:?})",
                settings.split,
                names.join(", "),
                split
            )));
        }
        Ok(Self { settings: settings.clone(), clips, split, active })
    }

    /// The split (clip names per part).
    pub fn split(&self) -> &ClipSplit {
        &self.split
    }

    /// The settings.
    pub fn settings(&self) -> &MocapSettings {
        &self.settings
    }

    /// All loaded clips with their joint maps.
    pub fn clips(&self) -> &[(Clip, JointMap)] {
        &self.clips
    }

    /// Draws an augmented, retargeted motion of `num_frames` frames at `fps` from the active
    /// split, for a body with SMPL rest joints `rest` (metres).
    pub fn sample(
        &self,
        rng: &mut Rng,
        rest: &[[f64; 3]; NUM_JOINTS],
        fps: f64,
        num_frames: usize,
    ) -> Result<(Vec<SmplFrame>, MocapDraw)> {
        let s = &self.settings;
        let clip = self.active[rng.below(self.active.len())];
        let speed = f64::from(rng.range(s.speed));
        let fps = if fps > 0.0 { fps } else { 30.0 };
        let start = self.draw_start(rng, clip, num_frames, speed, fps);
        let mirrored = rng.chance(s.mirror);
        let yaw = f64::from(rng.uniform(-s.max_yaw, s.max_yaw));
        let mut frames = self.retarget(clip, rest, Window { start, speed, fps, num_frames })?;
        // Drawn after the augmentations above, so a zero probability leaves the stream as it
        // was without the setting.
        let mut arms_from = None;
        if s.recombine_arms > 0.0 && rng.chance(s.recombine_arms) {
            let donor = self.active[rng.below(self.active.len())];
            let start = self.draw_start(rng, donor, num_frames, speed, fps);
            let arms = self.retarget(donor, rest, Window { start, speed, fps, num_frames })?;
            for (f, a) in frames.iter_mut().zip(&arms) {
                for &j in &ARM_JOINTS {
                    f.pose[3 * j..3 * j + 3].copy_from_slice(&a.pose[3 * j..3 * j + 3]);
                }
            }
            arms_from = Some((self.clips[donor].0.name.clone(), start));
        }
        augment(&mut frames, rest[0], mirrored, yaw);
        let name = self.clips[clip].0.name.clone();
        Ok((frames, MocapDraw { clip: name, start, speed, mirrored, yaw, arms_from }))
    }

    /// Every frame of the active split's clips at `fps` (capture speed), each also mirrored:
    /// the body poses a pose prior is fitted on, for a body with SMPL rest joints `rest`.
    pub fn split_frames(&self, rest: &[[f64; 3]; NUM_JOINTS], fps: f64) -> Result<Vec<SmplFrame>> {
        let fps = if fps > 0.0 { fps } else { 30.0 };
        let mut out = Vec::new();
        for &clip in &self.active {
            let num_frames = (self.clips[clip].0.duration() * fps).floor() as usize + 1;
            let mut frames =
                self.retarget(clip, rest, Window { start: 0.0, speed: 1.0, fps, num_frames })?;
            let mut mirrored = frames.clone();
            augment(&mut mirrored, rest[0], true, 0.0);
            frames.append(&mut mirrored);
            out.append(&mut frames);
        }
        Ok(out)
    }

    /// A start time in clip `clip` for `num_frames` frames played at `speed` x the capture
    /// rate and sampled at `fps` (random when the settings say so; a looped clip may start
    /// anywhere).
    fn draw_start(
        &self,
        rng: &mut Rng,
        clip: usize,
        num_frames: usize,
        speed: f64,
        fps: f64,
    ) -> f64 {
        let c = &self.clips[clip].0;
        let window = num_frames.saturating_sub(1) as f64 * speed / fps;
        let latest = if c.looped { c.duration() } else { (c.duration() - window).max(0.0) };
        if self.settings.random_start {
            rng.next_f64() * latest
        } else {
            0.0
        }
    }

    /// Clip `clip` retargeted to the body with rest joints `rest` over the window `w`.
    fn retarget(
        &self,
        clip: usize,
        rest: &[[f64; 3]; NUM_JOINTS],
        w: Window,
    ) -> Result<Vec<SmplFrame>> {
        let (c, map) = &self.clips[clip];
        let times: Vec<f64> =
            (0..w.num_frames).map(|i| w.start + i as f64 * w.speed / w.fps).collect();
        Ok(Retargeter::new(map, &c.skeleton, rest)?.retarget(c, &times).frames)
    }
}

/// The clip times one sequence reads: `num_frames` frames from `start` (seconds), played at
/// `speed` x the capture rate and sampled at `fps`.
struct Window {
    start: f64,
    speed: f64,
    fps: f64,
    num_frames: usize,
}

/// The SMPL joints [`MocapSettings::recombine_arms`] takes from the second draw: both
/// collars, shoulders, elbows, wrists and hands.
pub const ARM_JOINTS: [usize; 10] = [13, 14, 16, 17, 18, 19, 20, 21, 22, 23];

/// Mirrors (left and right swapped, reflected in the vertical plane through the first frame's
/// pelvis) and then turns a motion by `yaw` about the vertical through that pelvis.
/// `pelvis_rest` is the SMPL rest pelvis joint (the root rotation's centre).
pub fn augment(frames: &mut [SmplFrame], pelvis_rest: [f64; 3], mirror: bool, yaw: f64) {
    let Some(first) = frames.first() else { return };
    let pivot: [f64; 3] = std::array::from_fn(|i| pelvis_rest[i] + f64::from(first.transl[i]));
    let ry = rot::rot_y(yaw);
    for f in frames.iter_mut() {
        let mut p: [f64; 3] = std::array::from_fn(|i| pelvis_rest[i] + f64::from(f.transl[i]));
        if mirror {
            let src = f.pose;
            for (k, &m) in MIRROR_JOINT.iter().enumerate() {
                f.pose[3 * k] = src[3 * m];
                f.pose[3 * k + 1] = -src[3 * m + 1];
                f.pose[3 * k + 2] = -src[3 * m + 2];
            }
            p[0] = 2.0 * pivot[0] - p[0];
        }
        let r0 = rot::from_axis_angle([f.pose[0], f.pose[1], f.pose[2]].map(f64::from));
        let r = rot::to_axis_angle(&rot::mul(&ry, &r0));
        f.pose[..3].copy_from_slice(&r.map(|v| v as f32));
        let d: [f64; 3] = std::array::from_fn(|i| p[i] - pivot[i]);
        let d = rot::apply(&ry, d);
        f.transl = std::array::from_fn(|i| (pivot[i] + d[i] - pelvis_rest[i]) as f32);
    }
}
