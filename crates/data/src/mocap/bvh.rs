//! Biovision Hierarchy (BVH) files: reading, writing and conversion to a [`Clip`].
//!
//! ```text
//! HIERARCHY
//! ROOT Hips
//! {
//!     OFFSET 0 0 0
//!     CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
//!     JOINT LeftUpLeg
//!     {
//!         OFFSET 1.36 -1.79 0.84
//!         CHANNELS 3 Zrotation Yrotation Xrotation
//!         End Site
//!         {
//!             OFFSET 0 -7 0
//!         }
//!     }
//! }
//! MOTION
//! Frames: 2752
//! Frame Time: .0083333
//! <one line per frame: every joint's channels, in hierarchy order>
//! ```
//!
//! Any channel order is accepted, per joint. Rotation channels are degrees, and a joint's
//! local rotation is the product of the elementary rotations **in the order the channels are
//! listed** (`Zrotation Yrotation Xrotation` is `Rz * Ry * Rx`, x applied first), the common
//! reading of the format (CMU's conversion, MotionBuilder, Blender). Position channels are
//! added to the joint's offset. End sites are named `<joint>_end` (numbered `_end2`, ... when a
//! joint has several).
//!
//! The reader is a small hand-written one rather than the `bvh_anim` crate: `bvh_anim` 0.4 reads
//! the CMU files, but panics on some malformed files (about 1.5 % of random mutations of a CMU
//! header), reports a wrong value count without a line, and pulls in old `lexical-core`,
//! `bstr` and `smallvec` versions. Every failure here is a [`MocapError::Syntax`] with the file
//! and line; the hierarchy is parsed without recursion, so deep nesting cannot overflow the
//! stack.

use super::{Clip, MocapError, Result, Skeleton};
use crate::rot::{self, Mat3};
use std::path::{Path, PathBuf};

/// One channel of a BVH joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// Translation along x.
    Xposition,
    /// Translation along y.
    Yposition,
    /// Translation along z.
    Zposition,
    /// Rotation about x, degrees.
    Xrotation,
    /// Rotation about y, degrees.
    Yrotation,
    /// Rotation about z, degrees.
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Self> {
        // Case-insensitive, as some exporters write `XPOSITION` or `xrotation`.
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }

    /// The name as written in files.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }
}

/// One joint of the hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    /// Name.
    pub name: String,
    /// Parent (`None` for the root).
    pub parent: Option<usize>,
    /// Offset from the parent.
    pub offset: [f64; 3],
    /// Channels in file order.
    pub channels: Vec<Channel>,
    /// End-site offsets (usually zero or one).
    pub end_sites: Vec<[f64; 3]>,
}

/// A parsed BVH file.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    /// Joints in file order (parents first).
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame.
    pub frame_time: f64,
    /// Channel values, `frames x channels` row-major, in file order.
    pub values: Vec<f64>,
}

/// Line-aware tokenizer over the hierarchy section.
struct Lexer<'a> {
    path: &'a Path,
    lines: std::iter::Peekable<std::iter::Enumerate<std::str::Lines<'a>>>,
    tokens: std::collections::VecDeque<&'a str>,
    line: usize,
}

impl<'a> Lexer<'a> {
    fn new(text: &'a str, path: &'a Path) -> Self {
        Self {
            path,
            lines: text.lines().enumerate().peekable(),
            tokens: Default::default(),
            line: 1,
        }
    }

    fn next(&mut self) -> Option<&'a str> {
        loop {
            if let Some(t) = self.tokens.pop_front() {
                return Some(t);
            }
            let (i, l) = self.lines.next()?;
            self.line = i + 1;
            self.tokens.extend(l.split_ascii_whitespace());
        }
    }

    fn err(&self, expected: impl Into<String>, found: impl Into<String>) -> MocapError {
        MocapError::Syntax {
            path: self.path.to_path_buf(),
            line: self.line,
            expected: expected.into(),
            found: found.into(),
        }
    }

    fn expect_token(&mut self, what: &str) -> Result<&'a str> {
        self.next().ok_or_else(|| self.err(what, "the end of the file"))
    }

    fn keyword(&mut self, kw: &str) -> Result<()> {
        let t = self.expect_token(&format!("`{kw}`"))?;
        if t == kw {
            Ok(())
        } else {
            Err(self.err(format!("`{kw}`"), format!("`{}`", clip_token(t))))
        }
    }

    fn number(&mut self, what: &str) -> Result<f64> {
        let t = self.expect_token(what)?;
        parse_finite(t).ok_or_else(|| self.err(what, format!("`{}`", clip_token(t))))
    }

    fn offset(&mut self) -> Result<[f64; 3]> {
        self.keyword("OFFSET")?;
        Ok([
            self.number("the OFFSET's x value")?,
            self.number("the OFFSET's y value")?,
            self.number("the OFFSET's z value")?,
        ])
    }
}

/// A token shortened for error messages (fuzzed files can hold megabyte-long "tokens").
fn clip_token(t: &str) -> String {
    if t.chars().count() > 40 {
        format!("{}...", t.chars().take(40).collect::<String>())
    } else {
        t.to_string()
    }
}

fn parse_finite(t: &str) -> Option<f64> {
    t.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Largest number of joints accepted (the CMU skeleton has 31, large rigs a few hundred).
const MAX_JOINTS: usize = 4096;

impl Bvh {
    /// Reads and parses a BVH file.
    pub fn read(path: &Path) -> Result<Self> {
        Self::parse(&super::read_text(path)?, path)
    }

    /// Parses BVH text; `path` names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut lx = Lexer::new(text, path);
        lx.keyword("HIERARCHY")?;
        let mut joints: Vec<BvhJoint> = Vec::new();
        // Open braces: Some(joint) for a joint body, None for an End Site body.
        let mut stack: Vec<Option<usize>> = Vec::new();
        let mut root_done = false;
        loop {
            let t = lx.expect_token("`ROOT`, `JOINT`, `End Site`, `}` or `MOTION`")?;
            match t {
                "ROOT" | "JOINT" => {
                    let is_root = t == "ROOT";
                    if is_root != stack.is_empty() || (is_root && root_done) {
                        return Err(lx.err(
                            if stack.is_empty() {
                                "`ROOT` (one root) or `MOTION`"
                            } else {
                                "`JOINT`, `End Site` or `}` inside a joint"
                            },
                            format!("`{t}`"),
                        ));
                    }
                    if matches!(stack.last(), Some(None)) {
                        return Err(lx.err("`}` closing the End Site", format!("`{t}`")));
                    }
                    if joints.len() >= MAX_JOINTS {
                        return Err(lx.err(format!("at most {MAX_JOINTS} joints"), "more"));
                    }
                    let name = lx.expect_token("a joint name")?.to_string();
                    if joints.iter().any(|j| j.name == name) {
                        return Err(lx.err("a joint name not used before", format!("`{name}`")));
                    }
                    lx.keyword("{")?;
                    let offset = lx.offset()?;
                    lx.keyword("CHANNELS")?;
                    let nt = lx.expect_token("the number of channels")?;
                    let n = nt.parse::<usize>().ok().filter(|&n| n <= 6).ok_or_else(|| {
                        lx.err("a channel count from 0 to 6", format!("`{}`", clip_token(nt)))
                    })?;
                    let mut channels = Vec::with_capacity(n);
                    for _ in 0..n {
                        let c = lx.expect_token("a channel name")?;
                        let ch = Channel::parse(c).ok_or_else(|| {
                            lx.err(
                                "a channel name (Xposition ... Zrotation)",
                                format!("`{}`", clip_token(c)),
                            )
                        })?;
                        if channels.contains(&ch) {
                            return Err(
                                lx.err("each channel once per joint", format!("`{c}` twice"))
                            );
                        }
                        channels.push(ch);
                    }
                    let parent = stack.last().copied().flatten();
                    joints.push(BvhJoint { name, parent, offset, channels, end_sites: Vec::new() });
                    stack.push(Some(joints.len() - 1));
                    root_done |= is_root;
                }
                "End" => {
                    let Some(Some(j)) = stack.last().copied() else {
                        return Err(lx.err("`End Site` inside a joint", "`End`"));
                    };
                    lx.keyword("Site")?;
                    lx.keyword("{")?;
                    let o = lx.offset()?;
                    joints[j].end_sites.push(o);
                    stack.push(None);
                }
                "}" => {
                    if stack.pop().is_none() {
                        return Err(lx.err("`ROOT` or `MOTION`", "`}` without an open `{`"));
                    }
                }
                "MOTION" => {
                    if !stack.is_empty() || !root_done {
                        return Err(lx.err(
                            if root_done {
                                "`}` closing every joint before MOTION"
                            } else {
                                "`ROOT`"
                            },
                            "`MOTION`",
                        ));
                    }
                    break;
                }
                other => {
                    return Err(lx.err(
                        "`ROOT`, `JOINT`, `End Site`, `}` or `MOTION`",
                        format!("`{}`", clip_token(other)),
                    ))
                }
            }
        }
        // MOTION header: `Frames: N` and `Frame Time: t` (the colon may be spaced).
        let tok = lx.expect_token("`Frames:`")?;
        if tok == "Frames" {
            lx.keyword(":")?;
        } else if tok != "Frames:" {
            return Err(lx.err("`Frames:`", format!("`{}`", clip_token(tok))));
        }
        let nt = lx.expect_token("the number of frames")?;
        let frames = nt.parse::<usize>().ok().filter(|&n| n >= 1).ok_or_else(|| {
            lx.err("a frame count of at least 1", format!("`{}`", clip_token(nt)))
        })?;
        lx.keyword("Frame")?;
        let tok = lx.expect_token("`Time:`")?;
        if tok == "Time" {
            lx.keyword(":")?;
        } else if tok != "Time:" {
            return Err(lx.err("`Time:`", format!("`{}`", clip_token(tok))));
        }
        let frame_time = lx.number("the frame time in seconds")?;
        if frame_time <= 0.0 {
            return Err(lx.err("a positive frame time", format!("{frame_time}")));
        }
        if let Some(t) = lx.tokens.pop_front() {
            return Err(lx.err("the end of the `Frame Time` line", format!("`{}`", clip_token(t))));
        }
        // Frame lines.
        let nc: usize = joints.iter().map(|j| j.channels.len()).sum();
        let mut values = Vec::with_capacity(frames.min(1 << 16) * nc);
        let mut read = 0usize;
        let mut last_line = lx.line;
        for (i, l) in lx.lines.by_ref() {
            last_line = i + 1;
            if l.trim().is_empty() {
                continue;
            }
            let line_err = |expected: String, found: String| MocapError::Syntax {
                path: path.to_path_buf(),
                line: i + 1,
                expected,
                found,
            };
            if read == frames {
                return Err(line_err(
                    format!("the end of the file after {frames} frames"),
                    "another frame line".into(),
                ));
            }
            let start = values.len();
            for (k, t) in l.split_ascii_whitespace().enumerate() {
                if k >= nc {
                    return Err(line_err(
                        format!("{nc} values per frame (the channels of {} joints)", joints.len()),
                        format!("{} values", l.split_ascii_whitespace().count()),
                    ));
                }
                let v = parse_finite(t).ok_or_else(|| {
                    line_err(
                        format!("a number (value {} of frame {})", k + 1, read + 1),
                        format!("`{}`", clip_token(t)),
                    )
                })?;
                values.push(v);
            }
            if values.len() - start != nc {
                return Err(line_err(
                    format!("{nc} values per frame (the channels of {} joints)", joints.len()),
                    format!("{} values", values.len() - start),
                ));
            }
            read += 1;
        }
        if read != frames {
            return Err(MocapError::Syntax {
                path: path.to_path_buf(),
                line: last_line,
                expected: format!("{frames} frames (the `Frames:` count)"),
                found: format!("the end of the file after {read} frames"),
            });
        }
        Ok(Bvh { joints, frame_time, values })
    }

    /// Number of channels per frame.
    pub fn num_channels(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    /// Number of frames.
    pub fn num_frames(&self) -> usize {
        self.values.len() / self.num_channels().max(1)
    }

    /// The BVH text (numbers in Rust's shortest round-trip form, so parse(write(x)) == x).
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::from("HIERARCHY\n");
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); self.joints.len()];
        for (j, joint) in self.joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                children[p].push(j);
            }
        }
        let v3 = |v: &[f64; 3]| format!("{} {} {}", v[0], v[1], v[2]);
        // Iterative depth-first writer: (joint, depth, opened?).
        let mut todo: Vec<(usize, usize, bool)> = self
            .joints
            .iter()
            .enumerate()
            .filter(|(_, j)| j.parent.is_none())
            .map(|(i, _)| (i, 0, false))
            .collect();
        todo.reverse();
        while let Some((j, d, opened)) = todo.pop() {
            let ind = "\t".repeat(d);
            let joint = &self.joints[j];
            if opened {
                for e in &joint.end_sites {
                    let _ = write!(
                        s,
                        "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {}\n{ind}\t}}\n",
                        v3(e)
                    );
                }
                let _ = writeln!(s, "{ind}}}");
                continue;
            }
            let kw = if joint.parent.is_none() { "ROOT" } else { "JOINT" };
            let ch: Vec<&str> = joint.channels.iter().map(|c| c.name()).collect();
            let _ = write!(
                s,
                "{ind}{kw} {}\n{ind}{{\n{ind}\tOFFSET {}\n{ind}\tCHANNELS {} {}\n",
                joint.name,
                v3(&joint.offset),
                ch.len(),
                ch.join(" ")
            );
            todo.push((j, d, true));
            for &c in children[j].iter().rev() {
                todo.push((c, d + 1, false));
            }
        }
        let nc = self.num_channels();
        let _ =
            write!(s, "MOTION\nFrames: {}\nFrame Time: {}\n", self.num_frames(), self.frame_time);
        for f in 0..self.num_frames() {
            let row: Vec<String> =
                self.values[f * nc..(f + 1) * nc].iter().map(|v| v.to_string()).collect();
            let _ = writeln!(s, "{}", row.join(" "));
        }
        s
    }

    /// Writes the file atomically ([`mocap_smpl::write_atomic`]: a temporary file in the same
    /// folder, synced, then renamed).
    pub fn write(&self, path: &Path) -> Result<()> {
        mocap_smpl::write_atomic(path, self.to_text().as_bytes()).map_err(|e| match e {
            mocap_smpl::SmplError::Io { source, .. } => {
                MocapError::Io { path: path.to_path_buf(), source }
            }
            other => MocapError::Io {
                path: path.to_path_buf(),
                source: std::io::Error::other(other.to_string()),
            },
        })
    }

    /// Local rotation of joint `j` in frame `f` from its rotation channels.
    pub fn rotation(&self, f: usize, j: usize) -> Mat3 {
        let (start, joint) = self.channel_start(j);
        let mut m = rot::IDENTITY;
        for (k, c) in joint.channels.iter().enumerate() {
            let a = self.values[f * self.num_channels() + start + k].to_radians();
            let r = match c {
                Channel::Xrotation => rot::rot_x(a),
                Channel::Yrotation => rot::rot_y(a),
                Channel::Zrotation => rot::rot_z(a),
                _ => continue,
            };
            m = rot::mul(&m, &r);
        }
        m
    }

    /// Local translation of joint `j` in frame `f`: offset plus its position channels.
    pub fn translation(&self, f: usize, j: usize) -> [f64; 3] {
        let (start, joint) = self.channel_start(j);
        let mut t = joint.offset;
        for (k, c) in joint.channels.iter().enumerate() {
            let v = self.values[f * self.num_channels() + start + k];
            match c {
                Channel::Xposition => t[0] += v,
                Channel::Yposition => t[1] += v,
                Channel::Zposition => t[2] += v,
                _ => {}
            }
        }
        t
    }

    fn channel_start(&self, j: usize) -> (usize, &BvhJoint) {
        let start = self.joints[..j].iter().map(|x| x.channels.len()).sum();
        (start, &self.joints[j])
    }

    /// The skeleton (end sites named `<joint>_end`, `<joint>_end2`, ...).
    pub fn skeleton(&self) -> Skeleton {
        let mut end_sites = Vec::new();
        for (j, joint) in self.joints.iter().enumerate() {
            for (k, e) in joint.end_sites.iter().enumerate() {
                let name = if k == 0 {
                    format!("{}_end", joint.name)
                } else {
                    format!("{}_end{}", joint.name, k + 1)
                };
                end_sites.push((name, j, *e));
            }
        }
        Skeleton {
            names: self.joints.iter().map(|j| j.name.clone()).collect(),
            parents: self.joints.iter().map(|j| j.parent).collect(),
            offsets: self.joints.iter().map(|j| j.offset).collect(),
            end_sites,
        }
    }

    /// The motion as a [`Clip`] named `name`.
    pub fn to_clip(&self, name: &str) -> Clip {
        let n = self.joints.len();
        let frames = self.num_frames();
        let mut rotations = Vec::with_capacity(frames * n);
        let mut translations = Vec::with_capacity(frames * n);
        let starts: Vec<usize> = (0..n).map(|j| self.channel_start(j).0).collect();
        let nc = self.num_channels();
        for f in 0..frames {
            let row = &self.values[f * nc..(f + 1) * nc];
            for (j, joint) in self.joints.iter().enumerate() {
                let mut m = rot::IDENTITY;
                let mut t = joint.offset;
                for (k, c) in joint.channels.iter().enumerate() {
                    let v = row[starts[j] + k];
                    let r = match c {
                        Channel::Xrotation => rot::rot_x(v.to_radians()),
                        Channel::Yrotation => rot::rot_y(v.to_radians()),
                        Channel::Zrotation => rot::rot_z(v.to_radians()),
                        Channel::Xposition => {
                            t[0] += v;
                            continue;
                        }
                        Channel::Yposition => {
                            t[1] += v;
                            continue;
                        }
                        Channel::Zposition => {
                            t[2] += v;
                            continue;
                        }
                    };
                    m = rot::mul(&m, &r);
                }
                rotations.push(rot::quat_from_mat(&m));
                translations.push(t);
            }
        }
        Clip {
            name: name.to_string(),
            source: PathBuf::new(),
            skeleton: self.skeleton(),
            frame_time: self.frame_time,
            rotations,
            translations,
            looped: false,
        }
    }
}
