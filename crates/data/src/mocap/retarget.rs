//! Retargeting a source skeleton's motion onto SMPL's 24 joints, and its error.
//!
//! # Joint maps
//!
//! A [`JointMap`] is a JSON file (the built-in ones are [`JointMap::cmu`] and
//! [`JointMap::deepmimic`], `src/mocap/maps/*.json`) with the source-to-SMPL axes and one entry
//! per SMPL joint:
//!
//! - `driver`: the source joint whose global rotation the SMPL joint follows;
//! - `point` (optional): the source point (joint or end site) at the SMPL joint's place, used
//!   for the root translation, the error measures and the contact sheet;
//! - `aim` (optional) `[smpl_to, source_from, source_to]`: the rest-pose alignment direction,
//!   SMPL `joint -> smpl_to` against source `source_from -> source_to`;
//! - `secondary` (optional) `[smpl_a, smpl_b, source_a, source_b]`: a second direction that
//!   fixes the twist about the aim (pelvis, upper trunk).
//!
//! The CMU map follows the chain joint by joint (LeftUpLeg -> left_hip, LeftLeg -> left_knee,
//! LeftFoot -> left_ankle, LeftToeBase -> left_foot, Spine -> spine1 and spine2, Neck ->
//! spine3, Neck1 -> neck, Head -> head, LeftShoulder -> left_collar, LeftArm ->
//! left_shoulder, LeftForeArm -> left_elbow, LeftHand -> left_wrist, LFingers -> left_hand;
//! CMU's zero-length LHipJoint, LowerBack, LeftFingerBase and thumbs have no SMPL joint, so
//! LowerBack's rotation is not reproduced on the pelvis-to-spine1 bone). The DeepMimic map:
//! root -> pelvis and spine1, chest -> spine2, spine3 and the collars, neck -> neck and head,
//! hips, knees, ankles (also the feet), shoulders, elbows (also wrists and hands).
//!
//! # Method
//!
//! With `C` the source-to-SMPL axes, `G_s(t)` the source driver's global rotation (identity in
//! the source rest pose) and `A_k` the rest alignment of SMPL joint `k` (the rotation taking
//! the SMPL T-pose direction of its aim, for the subject's betas, onto the source rest
//! direction; TRIAD with the secondary direction where one is given; the parent's `A` for
//! joints without an aim), the SMPL joint's global rotation is `G_k = C G_s C^T A_k`, so the
//! aim bone points exactly where the source bone does whenever the source bone is rigid in the
//! driver's frame. Local rotations follow from the parents'. The root translation is the
//! source pelvis point's trajectory in SMPL axes, scaled by the ratio of SMPL's leg length
//! (hip-knee-ankle, both legs averaged) to the source's, started at the origin, and raised or
//! lowered so the feet stand on SMPL's rest-pose ground. Time is resampled to the target frame
//! rate by slerp of the source's local rotations (linear for translations).
//!
//! # Error
//!
//! [`RetargetError`] compares, frame by frame, every SMPL bone (joint to nearest ancestor with
//! a `point`; bones whose source points coincide are skipped) with the source bone between the
//! two points (in SMPL axes):
//!
//! - the **bone angle**: the angle between the two directions (mean, 95th percentile, max,
//!   degrees). It includes the skeletons' rest-pose shape difference, a constant per bone
//!   (DeepMimic's hip joints sit beside its root, SMPL's below the pelvis);
//! - the **transfer angle**: the angle between the SMPL bone and its source-rest-pose
//!   direction carried by the source bone's own joint, i.e. how far the SMPL bone's motion
//!   departs from the source bone's. It is zero (to rounding) wherever the source bone is rigid
//!   in its driver's frame; CMU's pelvis-to-spine1 bone, which CMU bends with `LowerBack` and
//!   SMPL cannot, is the exception.
//!
//! Foot skating is the horizontal motion (mm per frame at the target rate) of an SMPL foot
//! joint in ground contact (within [`CONTACT_HEIGHT`] of that foot's 5th-percentile height)
//! in two consecutive frames; the same measure on the scaled source foot points is reported
//! beside it, as the skating already in the capture.

use super::{forward_kinematics, Clip, ClipPose, MocapError, Result, Skeleton};
use crate::rot::{self, Mat3};
use mocap_types::{NUM_JOINTS, SMPL_JOINT_NAMES, SMPL_PARENTS};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

const L_HIP: usize = 1;
const R_HIP: usize = 2;
const L_KNEE: usize = 4;
const R_KNEE: usize = 5;
const L_ANKLE: usize = 7;
const R_ANKLE: usize = 8;
const L_FOOT: usize = 10;
const R_FOOT: usize = 11;

/// Height above the standing height (metres) within which a foot counts as in contact.
pub const CONTACT_HEIGHT: f64 = 0.03;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    name: String,
    #[serde(default)]
    description: String,
    axes: [[f64; 3]; 3],
    joints: Vec<MapEntry>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct MapEntry {
    smpl: String,
    driver: String,
    #[serde(default)]
    point: Option<String>,
    #[serde(default)]
    aim: Option<[String; 3]>,
    #[serde(default)]
    secondary: Option<[String; 4]>,
}

/// A joint map as read from its file (names, not yet checked against a skeleton).
#[derive(Debug, Clone)]
pub struct JointMap {
    /// Map name (`cmu`, `deepmimic`, ...).
    pub name: String,
    /// One line on the source skeleton.
    pub description: String,
    /// Where the map was read from (`<built-in>/cmu.json` for the built-in ones).
    pub path: PathBuf,
    text: String,
    file: MapFile,
}

impl JointMap {
    /// Parses a map from JSON text; `path` names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let file: MapFile = serde_json::from_str(text).map_err(|e| MocapError::Syntax {
            path: path.to_path_buf(),
            line: e.line().max(1),
            expected:
                "a joint map: {\"name\", \"axes\", \"joints\": [{\"smpl\", \"driver\", ...}]}"
                    .into(),
            found: e.to_string(),
        })?;
        let m = JointMap {
            name: file.name.clone(),
            description: file.description.clone(),
            path: path.to_path_buf(),
            text: text.to_string(),
            file,
        };
        // SMPL names: known, each exactly once.
        let mut seen = [false; NUM_JOINTS];
        for e in &m.file.joints {
            let k = m.smpl_index(&e.smpl)?;
            if seen[k] {
                return Err(m.invalid(format!("SMPL joint `{}` is mapped twice", e.smpl)));
            }
            seen[k] = true;
            for n in e.aim.iter().map(|a| &a[0]).chain(e.secondary.iter().flat_map(|s| &s[..2])) {
                m.smpl_index(n)?;
            }
        }
        if let Some(k) = seen.iter().position(|s| !s) {
            return Err(m.invalid(format!("SMPL joint `{}` has no entry", SMPL_JOINT_NAMES[k])));
        }
        let c = &m.file.axes;
        let ok = (0..3).all(|i| {
            (0..3).all(|j| {
                let d: f64 = (0..3).map(|k| c[i][k] * c[j][k]).sum();
                (d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-6
            })
        });
        let det = c[0][0] * (c[1][1] * c[2][2] - c[1][2] * c[2][1])
            - c[0][1] * (c[1][0] * c[2][2] - c[1][2] * c[2][0])
            + c[0][2] * (c[1][0] * c[2][1] - c[1][1] * c[2][0]);
        if !ok || det < 0.0 {
            return Err(
                m.invalid("`axes` must be a rotation matrix (orthonormal rows, det +1)".into())
            );
        }
        Ok(m)
    }

    /// Reads a map file.
    pub fn read(path: &Path) -> Result<Self> {
        Self::parse(&super::read_text(path)?, path)
    }

    /// The built-in CMU map (`maps/cmu.json`).
    pub fn cmu() -> Self {
        Self::builtin(include_str!("maps/cmu.json"), "cmu.json")
    }

    /// The built-in DeepMimic humanoid map (`maps/deepmimic.json`).
    pub fn deepmimic() -> Self {
        Self::builtin(include_str!("maps/deepmimic.json"), "deepmimic.json")
    }

    fn builtin(text: &str, name: &str) -> Self {
        // The built-in maps are checked by a unit test; a failure here is a build defect.
        Self::parse(text, &Path::new("<built-in>").join(name))
            .unwrap_or_else(|e| panic!("internal invariant: built-in joint map is valid: {e}"))
    }

    /// The built-in map for a clip read from `path` (`.bvh`: CMU, otherwise DeepMimic).
    pub fn for_file(path: &Path) -> Self {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("bvh") => Self::cmu(),
            _ => Self::deepmimic(),
        }
    }

    fn line_of(&self, name: &str) -> usize {
        let q = format!("\"{name}\"");
        self.text.find(&q).map(|i| 1 + self.text[..i].matches('\n').count()).unwrap_or(1)
    }

    fn invalid(&self, message: String) -> MocapError {
        MocapError::Invalid { path: self.path.clone(), message }
    }

    fn smpl_index(&self, name: &str) -> Result<usize> {
        SMPL_JOINT_NAMES.iter().position(|n| *n == name).ok_or_else(|| MocapError::UnknownJoint {
            path: self.path.clone(),
            line: self.line_of(name),
            what: "SMPL",
            name: name.to_string(),
            available: SMPL_JOINT_NAMES.join(", "),
        })
    }

    fn source_point(&self, skel: &Skeleton, name: &str, joint_only: bool) -> Result<usize> {
        let i = if joint_only { skel.joint(name) } else { skel.point(name) };
        i.ok_or_else(|| MocapError::UnknownJoint {
            path: self.path.clone(),
            line: self.line_of(name),
            what: "source",
            name: name.to_string(),
            available: if joint_only {
                skel.names.join(", ")
            } else {
                skel.point_names().join(", ")
            },
        })
    }
}

/// The SMPL rest joints of `model` with shape `betas`, per joint in metres, as the
/// [`Retargeter`] and the clip library take them.
///
/// ```
/// let model = mocap_smpl::BodyModel::builtin();
/// let rest = mocap_data::mocap::retarget::rest_joints(&model, &vec![0.0; model.num_betas()]).unwrap();
/// assert!(rest[15][1] > rest[0][1]); // the head above the pelvis
/// ```
pub fn rest_joints(
    model: &mocap_smpl::BodyModel,
    betas: &[f32],
) -> std::result::Result<[[f64; 3]; NUM_JOINTS], mocap_smpl::SmplError> {
    let j = model.rest_joints(betas)?;
    Ok(std::array::from_fn(|k| [j[3 * k], j[3 * k + 1], j[3 * k + 2]].map(f64::from)))
}

/// SMPL's rest skeleton for given rest joint positions (from [`rest_joints`]).
pub fn smpl_skeleton(rest_joints: &[[f64; 3]; NUM_JOINTS]) -> Skeleton {
    let parents: Vec<Option<usize>> =
        SMPL_PARENTS.iter().map(|&p| usize::try_from(p).ok()).collect();
    let offsets = (0..NUM_JOINTS)
        .map(|k| match parents[k] {
            None => rest_joints[k],
            Some(p) => std::array::from_fn(|i| rest_joints[k][i] - rest_joints[p][i]),
        })
        .collect();
    Skeleton {
        names: SMPL_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        parents,
        offsets,
        end_sites: Vec::new(),
    }
}

/// A joint map resolved against one source skeleton and one SMPL rest pose.
#[derive(Debug, Clone)]
pub struct Retargeter {
    axes: Mat3,
    drivers: [usize; NUM_JOINTS],
    points: [Option<usize>; NUM_JOINTS],
    align: [Mat3; NUM_JOINTS],
    /// SMPL leg length over source leg length.
    scale: f64,
    smpl: Skeleton,
    /// Source points of the SMPL feet (for the source-side skating measure).
    source_feet: [Option<usize>; 2],
    /// Metric bones: (SMPL parent-with-point, SMPL joint).
    bones: Vec<(usize, usize)>,
    /// Per bone: the source joint that carries the source bone (the parent of its end point).
    carriers: Vec<usize>,
    /// Per bone: the SMPL bone's direction when the source is in its rest pose.
    rest_dirs: Vec<[f64; 3]>,
    rest_foot_height: f64,
}

/// One retargeted frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmplFrame {
    /// SMPL axis-angle pose (72 values, root first).
    pub pose: [f32; 72],
    /// Root translation (added to every joint after posing), metres.
    pub transl: [f32; 3],
}

/// A retargeted clip window, with the source points it came from (for errors and pictures).
#[derive(Debug, Clone)]
pub struct Retargeted {
    /// SMPL frames at the target rate.
    pub frames: Vec<SmplFrame>,
    /// SMPL joint positions per frame (posed, translated).
    pub joints: Vec<[[f64; 3]; NUM_JOINTS]>,
    /// Source point positions per frame in SMPL axes and scale, aligned to the SMPL pelvis
    /// trajectory (joints, then end sites).
    pub source_points: Vec<Vec<[f64; 3]>>,
    /// Per frame, per compared bone: the SMPL bone's rest-retargeted direction carried by the
    /// source bone's own joint (where the SMPL bone would point if it moved exactly as the
    /// source bone does, the two skeletons' rest-pose shape difference removed).
    pub carried: Vec<Vec<[f64; 3]>>,
}

/// Retargeting error of one clip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RetargetError {
    /// Mean bone-direction angle, degrees.
    pub bone_angle_mean_deg: f64,
    /// 95th percentile of the bone-direction angle, degrees.
    pub bone_angle_p95_deg: f64,
    /// Largest bone-direction angle, degrees.
    pub bone_angle_max_deg: f64,
    /// Mean angle between the SMPL bone and its direction carried by the source bone's joint
    /// (the motion-transfer error, without the rest-pose shape difference), degrees.
    pub transfer_angle_mean_deg: f64,
    /// 95th percentile of that angle, degrees.
    pub transfer_angle_p95_deg: f64,
    /// SMPL foot skating: mean horizontal motion of a foot in contact, mm per frame.
    pub skating_mm_per_frame: f64,
    /// The same on the scaled source feet (skating already present in the capture).
    pub source_skating_mm_per_frame: f64,
    /// Frame pairs with a foot in contact (SMPL side), summed over both feet.
    pub contact_pairs: usize,
}

impl Retargeter {
    /// Resolves `map` against the clip skeleton `src` and SMPL rest joints `rest` (metres,
    /// for the subject's betas).
    pub fn new(map: &JointMap, src: &Skeleton, rest: &[[f64; 3]; NUM_JOINTS]) -> Result<Self> {
        let axes = map.file.axes;
        let mut drivers = [0usize; NUM_JOINTS];
        let mut points = [None; NUM_JOINTS];
        let mut aims: [Option<(usize, usize, usize)>; NUM_JOINTS] = [None; NUM_JOINTS];
        let mut secondaries: [Option<(usize, usize, usize, usize)>; NUM_JOINTS] =
            [None; NUM_JOINTS];
        for e in &map.file.joints {
            let k = map.smpl_index(&e.smpl)?;
            drivers[k] = map.source_point(src, &e.driver, true)?;
            if let Some(p) = &e.point {
                points[k] = Some(map.source_point(src, p, false)?);
            }
            if let Some([to, a, b]) = &e.aim {
                aims[k] = Some((
                    map.smpl_index(to)?,
                    map.source_point(src, a, false)?,
                    map.source_point(src, b, false)?,
                ));
            }
            if let Some([a, b, c, d]) = &e.secondary {
                secondaries[k] = Some((
                    map.smpl_index(a)?,
                    map.smpl_index(b)?,
                    map.source_point(src, c, false)?,
                    map.source_point(src, d, false)?,
                ));
            }
        }
        let rest_src = forward_kinematics(
            src,
            &ClipPose {
                rotations: vec![rot::QUAT_IDENTITY; src.num_joints()],
                translations: src.offsets.clone(),
            },
        )
        .1;
        let sub = |a: [f64; 3], b: [f64; 3]| -> [f64; 3] { std::array::from_fn(|i| a[i] - b[i]) };
        let src_dir = |a: usize, b: usize| rot::apply(&axes, sub(rest_src[b], rest_src[a]));
        let mut align = [rot::IDENTITY; NUM_JOINTS];
        for k in 0..NUM_JOINTS {
            let parent = usize::try_from(SMPL_PARENTS[k]).ok();
            align[k] = match aims[k] {
                Some((to, a, b)) => {
                    let d = sub(rest[to], rest[k]);
                    let e = src_dir(a, b);
                    if rot::unit(e).is_none() {
                        return Err(map.invalid(format!(
                            "aim of `{}`: source points `{}` and `{}` coincide in the rest pose",
                            SMPL_JOINT_NAMES[k],
                            src.point_names()[a],
                            src.point_names()[b]
                        )));
                    }
                    match secondaries[k] {
                        Some((sa, sb, qa, qb)) => {
                            rot::triad(d, sub(rest[sb], rest[sa]), e, src_dir(qa, qb))
                        }
                        None => rot::rotation_between(d, e),
                    }
                }
                None => parent.map(|p| align[p]).unwrap_or(rot::IDENTITY),
            };
        }
        // Leg lengths: hip -> knee -> ankle.
        let len = |v: [f64; 3]| libm::sqrt(v.iter().map(|x| x * x).sum());
        let smpl_leg = 0.5
            * (len(sub(rest[L_KNEE], rest[L_HIP]))
                + len(sub(rest[L_ANKLE], rest[L_KNEE]))
                + len(sub(rest[R_KNEE], rest[R_HIP]))
                + len(sub(rest[R_ANKLE], rest[R_KNEE])));
        let leg_pts = [L_HIP, L_KNEE, L_ANKLE, R_HIP, R_KNEE, R_ANKLE].map(|k| points[k]);
        let src_leg = match leg_pts {
            [Some(a), Some(b), Some(c), Some(d), Some(e), Some(f)] => {
                0.5 * (len(sub(rest_src[b], rest_src[a]))
                    + len(sub(rest_src[c], rest_src[b]))
                    + len(sub(rest_src[e], rest_src[d]))
                    + len(sub(rest_src[f], rest_src[e])))
            }
            _ => {
                return Err(map.invalid(
                    "the hips, knees and ankles need a `point` (for the leg-length scale)".into(),
                ))
            }
        };
        if !(src_leg > 1e-9 && smpl_leg > 1e-9) {
            return Err(map.invalid("a leg has zero length in the rest pose".into()));
        }
        if points[0].is_none() {
            return Err(map.invalid("the pelvis needs a `point` (the root trajectory)".into()));
        }
        let mut bones = Vec::new();
        for k in 1..NUM_JOINTS {
            let Some(pk) = points[k] else { continue };
            let mut a = usize::try_from(SMPL_PARENTS[k]).ok();
            while let Some(p) = a {
                if points[p].is_some() {
                    break;
                }
                a = usize::try_from(SMPL_PARENTS[p]).ok();
            }
            if let Some(p) = a {
                let pp = points[p].unwrap_or(0);
                if len(sub(rest_src[pk], rest_src[pp])) > 1e-6 * src_leg {
                    bones.push((p, k));
                }
            }
        }
        let smpl = smpl_skeleton(rest);
        let rest_foot_height = rest[L_FOOT][1].min(rest[R_FOOT][1]);
        let n = src.num_joints();
        let carriers = bones
            .iter()
            .map(|&(_, k)| {
                let pk = points[k].unwrap_or(0);
                if pk < n {
                    src.parents[pk].unwrap_or(0)
                } else {
                    src.end_sites[pk - n].1
                }
            })
            .collect();
        let mut rt = Self {
            axes,
            drivers,
            points,
            align,
            scale: smpl_leg / src_leg,
            smpl,
            source_feet: [points[L_FOOT], points[R_FOOT]],
            bones,
            carriers,
            rest_dirs: Vec::new(),
            rest_foot_height,
        };
        let rest_pose =
            ClipPose { rotations: vec![rot::QUAT_IDENTITY; n], translations: src.offsets.clone() };
        let (g, _, _) = rt.globals(src, &rest_pose);
        let j = rt.smpl_joints(&g, [0.0; 3]);
        rt.rest_dirs =
            rt.bones.iter().map(|&(p, k)| std::array::from_fn(|i| j[k][i] - j[p][i])).collect();
        Ok(rt)
    }

    /// SMPL leg length over source leg length (the root-translation scale).
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// SMPL bones (nearest mapped ancestor, joint) compared in [`RetargetError`].
    pub fn bones(&self) -> &[(usize, usize)] {
        &self.bones
    }

    /// SMPL global rotations and the source pelvis point (SMPL axes, scaled) of one source
    /// pose.
    #[allow(clippy::type_complexity)]
    fn globals(
        &self,
        src: &Skeleton,
        pose: &ClipPose,
    ) -> ([Mat3; NUM_JOINTS], Vec<[f64; 3]>, Vec<Mat3>) {
        let (g, p) = forward_kinematics(src, pose);
        let ct = rot::transpose(&self.axes);
        let mut out = [rot::IDENTITY; NUM_JOINTS];
        for k in 0..NUM_JOINTS {
            let m = rot::mul(&self.axes, &rot::mul(&g[self.drivers[k]], &ct));
            out[k] = rot::mul(&m, &self.align[k]);
        }
        let pts = p.iter().map(|&x| rot::apply(&self.axes, x).map(|v| v * self.scale)).collect();
        (out, pts, g)
    }

    /// Retargets `clip` sampled at `times` (seconds, resampled by slerp; times past the end of a
    /// looped clip wrap around with the root carried forward). The first frame's pelvis is
    /// placed over the origin; the vertical offset puts the feet on SMPL's rest-pose ground
    /// (measured over the whole clip, so windows of one clip agree).
    pub fn retarget(&self, clip: &Clip, times: &[f64]) -> Retargeted {
        let ground_shift = self.ground_shift(clip);
        let mut frames = Vec::with_capacity(times.len());
        let mut joints = Vec::with_capacity(times.len());
        let mut source_points = Vec::with_capacity(times.len());
        let mut carried = Vec::with_capacity(times.len());
        let ct = rot::transpose(&self.axes);
        let mut origin: Option<[f64; 3]> = None;
        let j0 = self.smpl.offsets[0];
        for &t in times {
            let pose = self.sample_looped(clip, t);
            let (g, pts, src_g) = self.globals(&clip.skeleton, &pose);
            carried.push(
                self.carriers
                    .iter()
                    .zip(&self.rest_dirs)
                    .map(|(&c, d)| {
                        let m = rot::mul(&self.axes, &rot::mul(&src_g[c], &ct));
                        rot::apply(&m, *d)
                    })
                    .collect(),
            );
            let pelvis = pts[self.points[0].unwrap_or(0)];
            let o = *origin.get_or_insert([pelvis[0], 0.0, pelvis[2]]);
            // Pelvis world position = scaled source pelvis, moved to start over the origin.
            let world =
                [pelvis[0] - o[0] + j0[0], pelvis[1] + ground_shift, pelvis[2] - o[2] + j0[2]];
            let transl: [f64; 3] = std::array::from_fn(|i| world[i] - j0[i]);
            let mut axis_angle = [0.0f32; 72];
            for k in 0..NUM_JOINTS {
                let local = match self.smpl.parents[k] {
                    None => g[k],
                    Some(p) => rot::mul(&rot::transpose(&g[p]), &g[k]),
                };
                let r = rot::to_axis_angle(&local);
                for i in 0..3 {
                    axis_angle[3 * k + i] = r[i] as f32;
                }
            }
            let posed = self.smpl_joints(&g, transl);
            let shift: [f64; 3] = std::array::from_fn(|i| world[i] - pelvis[i]);
            source_points
                .push(pts.iter().map(|p| std::array::from_fn(|i| p[i] + shift[i])).collect());
            joints.push(posed);
            frames.push(SmplFrame { pose: axis_angle, transl: transl.map(|v| v as f32) });
        }
        Retargeted { frames, joints, source_points, carried }
    }

    /// SMPL joint positions from global rotations and a translation.
    fn smpl_joints(&self, g: &[Mat3; NUM_JOINTS], transl: [f64; 3]) -> [[f64; 3]; NUM_JOINTS] {
        let mut p = [[0.0; 3]; NUM_JOINTS];
        for k in 0..NUM_JOINTS {
            p[k] = match self.smpl.parents[k] {
                None => std::array::from_fn(|i| self.smpl.offsets[0][i] + transl[i]),
                Some(par) => {
                    let o = rot::apply(&g[par], self.smpl.offsets[k]);
                    std::array::from_fn(|i| p[par][i] + o[i])
                }
            };
        }
        p
    }

    /// Vertical offset that puts the clip's feet on the SMPL rest-pose foot height: the 5th
    /// percentile, over up to 200 evenly spread frames, of the lower SMPL foot joint.
    fn ground_shift(&self, clip: &Clip) -> f64 {
        let n = clip.num_frames();
        let step = n.div_ceil(200).max(1);
        let mut lows: Vec<f64> = (0..n)
            .step_by(step)
            .map(|f| {
                let (g, pts, _) = self.globals(&clip.skeleton, &clip.frame(f));
                let pelvis = pts[self.points[0].unwrap_or(0)];
                let p = self.smpl_joints(&g, [0.0; 3]);
                let rel = |k: usize| p[k][1] - p[0][1] + pelvis[1];
                rel(L_FOOT).min(rel(R_FOOT))
            })
            .collect();
        lows.sort_by(f64::total_cmp);
        let low = lows.get(lows.len() / 20).copied().unwrap_or(0.0);
        self.rest_foot_height - low
    }

    /// Angle (degrees) between each SMPL bone of [`Retargeter::bones`] and its source bone,
    /// per bone, per frame.
    pub fn bone_angles(&self, r: &Retargeted) -> Vec<Vec<f64>> {
        self.bones
            .iter()
            .map(|&(p, k)| {
                let (sp, sk) = (self.points[p].unwrap_or(0), self.points[k].unwrap_or(0));
                r.joints
                    .iter()
                    .zip(&r.source_points)
                    .map(|(j, s)| {
                        let d: [f64; 3] = std::array::from_fn(|i| j[k][i] - j[p][i]);
                        let e: [f64; 3] = std::array::from_fn(|i| s[sk][i] - s[sp][i]);
                        rot::angle_between(d, e).to_degrees()
                    })
                    .collect()
            })
            .collect()
    }

    /// Angle (degrees) between each SMPL bone and its carried rest direction
    /// ([`Retargeted::carried`]), per bone, per frame.
    pub fn transfer_angles(&self, r: &Retargeted) -> Vec<Vec<f64>> {
        self.bones
            .iter()
            .enumerate()
            .map(|(b, &(p, k))| {
                r.joints
                    .iter()
                    .zip(&r.carried)
                    .map(|(j, c)| {
                        let d: [f64; 3] = std::array::from_fn(|i| j[k][i] - j[p][i]);
                        rot::angle_between(d, c[b]).to_degrees()
                    })
                    .collect()
            })
            .collect()
    }

    /// The retargeting error of a retargeted window.
    pub fn error(&self, r: &Retargeted) -> RetargetError {
        let mut angles: Vec<f64> = self.bone_angles(r).into_iter().flatten().collect();
        angles.sort_by(f64::total_cmp);
        let mean = angles.iter().sum::<f64>() / angles.len().max(1) as f64;
        let p95 = percentile(&angles, 95);
        let max = angles.last().copied().unwrap_or(0.0);
        let mut transfer: Vec<f64> = self.transfer_angles(r).into_iter().flatten().collect();
        transfer.sort_by(f64::total_cmp);
        let t_mean = transfer.iter().sum::<f64>() / transfer.len().max(1) as f64;
        let t_p95 = percentile(&transfer, 95);
        let smpl_feet: Vec<Vec<[f64; 3]>> =
            [L_FOOT, R_FOOT].iter().map(|&k| r.joints.iter().map(|j| j[k]).collect()).collect();
        let (skate, pairs) = skating(&smpl_feet);
        let src_feet: Vec<Vec<[f64; 3]>> = self
            .source_feet
            .iter()
            .flatten()
            .map(|&k| r.source_points.iter().map(|s| s[k]).collect())
            .collect();
        let (src_skate, _) = skating(&src_feet);
        RetargetError {
            bone_angle_mean_deg: mean,
            bone_angle_p95_deg: p95,
            bone_angle_max_deg: max,
            transfer_angle_mean_deg: t_mean,
            transfer_angle_p95_deg: t_p95,
            skating_mm_per_frame: skate,
            source_skating_mm_per_frame: src_skate,
            contact_pairs: pairs,
        }
    }

    /// Source point index of each SMPL joint (from the map's `point`s).
    pub fn points(&self) -> &[Option<usize>; NUM_JOINTS] {
        &self.points
    }

    /// The pose of a clip at `t` seconds; a looped clip wraps around with its root carried
    /// forward by the clip's horizontal displacement per cycle, others hold their last frame.
    pub fn sample_looped(&self, clip: &Clip, t: f64) -> ClipPose {
        let d = clip.duration();
        if !clip.looped || d <= 0.0 || t <= d {
            return clip.sample(t);
        }
        let cycles = libm::floor(t / d);
        let mut pose = clip.sample(t - cycles * d);
        let (first, last) = (clip.frame(0), clip.frame(clip.num_frames() - 1));
        // The source's vertical is the direction the map sends to SMPL's y (row 1 of the axes).
        let up = self.axes[1];
        let disp: [f64; 3] =
            std::array::from_fn(|i| last.translations[0][i] - first.translations[0][i]);
        let v = disp[0] * up[0] + disp[1] * up[1] + disp[2] * up[2];
        for i in 0..3 {
            pose.translations[0][i] += cycles * (disp[i] - v * up[i]);
        }
        pose
    }
}

/// The `q`-th percentile of sorted values (nearest rank).
fn percentile(sorted: &[f64], q: usize) -> f64 {
    sorted.get((sorted.len() * q).div_ceil(100).saturating_sub(1)).copied().unwrap_or(0.0)
}

/// Mean horizontal displacement (mm per frame) of feet in contact in consecutive frames:
/// contact is a height within [`CONTACT_HEIGHT`] of that foot track's 5th-percentile height.
fn skating(feet: &[Vec<[f64; 3]>]) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0usize);
    for track in feet {
        let mut ys: Vec<f64> = track.iter().map(|p| p[1]).collect();
        ys.sort_by(f64::total_cmp);
        let Some(&ground) = ys.get(ys.len() / 20) else { continue };
        for w in track.windows(2) {
            if w[0][1] - ground < CONTACT_HEIGHT && w[1][1] - ground < CONTACT_HEIGHT {
                let (dx, dz) = (w[1][0] - w[0][0], w[1][2] - w[0][2]);
                sum += libm::sqrt(dx * dx + dz * dz) * 1000.0;
                n += 1;
            }
        }
    }
    (if n > 0 { sum / n as f64 } else { 0.0 }, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_maps_parse_and_resolve() {
        let (cmu, dm) = (JointMap::cmu(), JointMap::deepmimic());
        assert_eq!((cmu.name.as_str(), dm.name.as_str()), ("cmu", "deepmimic"));
        // Rest joints of a plausible T-pose skeleton (metres) for the DeepMimic humanoid.
        let mut rest = [[0.0; 3]; NUM_JOINTS];
        for (k, p) in SMPL_PARENTS.iter().enumerate().skip(1) {
            let p = *p as usize;
            let side = if SMPL_JOINT_NAMES[k].starts_with("left") { 1.0 } else { -1.0 };
            let step = match SMPL_JOINT_NAMES[k] {
                n if n.contains("hip") => [0.08 * side, -0.08, 0.0],
                n if n.contains("knee") || n.contains("ankle") => [0.0, -0.4, 0.0],
                n if n.contains("foot") => [0.0, -0.05, 0.12],
                n if n.contains("collar") => [0.08 * side, 0.1, 0.0],
                n if n.contains("shoulder") => [0.1 * side, 0.02, 0.0],
                n if n.contains("elbow") || n.contains("wrist") || n.contains("hand") => {
                    [0.25 * side, 0.0, 0.0]
                }
                _ => [0.0, 0.12, 0.0],
            };
            rest[k] = std::array::from_fn(|i| rest[p][i] + step[i]);
        }
        let rt = Retargeter::new(&dm, &super::super::deepmimic::humanoid_skeleton(), &rest);
        assert!(rt.is_ok(), "{:?}", rt.err());
    }
}
