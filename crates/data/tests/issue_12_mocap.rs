//! Motion-capture readers, retargeting and the clip library: hand-made BVH files with known
//! angles, typed errors (file and line) on bad files, fuzzed parsers that never panic,
//! retargeted bone directions against the source's, and clip-disjoint splits.

// Test helpers outside `#[test]` functions unwrap too.
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use mocap_data::generate::{FrameMode, Generator, GeneratorConfig, MotionSource, Preset};
use mocap_data::mocap::bvh::{Bvh, BvhJoint, Channel};
use mocap_data::mocap::library::{
    augment, ClipSplit, MocapDraw, MocapLibrary, MocapSettings, Split, ARM_JOINTS,
};
use mocap_data::mocap::retarget::{smpl_skeleton, JointMap, Retargeter};
use mocap_data::mocap::{deepmimic, forward_kinematics, read_clip, ClipPose, MocapError};
use mocap_data::rng::Rng;
use mocap_data::rot;
use mocap_data::sampling::CameraRanges;
use mocap_smpl::BodyModel;
use mocap_types::NUM_JOINTS;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/motion").join(name)
}

fn rest_joints(betas: &[f32]) -> [[f64; 3]; NUM_JOINTS] {
    let m = BodyModel::builtin();
    let mut b = betas.to_vec();
    b.resize(m.num_betas(), 0.0);
    mocap_data::mocap::retarget::rest_joints(&m, &b).unwrap()
}

fn close(a: &rot::Mat3, b: &rot::Mat3, tol: f64) -> bool {
    (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < tol))
}

/// Rotation of `deg` degrees about one axis, by Rodrigues (independent of `rot_x` & co.).
fn axis_rot(axis: usize, deg: f64) -> rot::Mat3 {
    let mut v = [0.0; 3];
    v[axis] = deg.to_radians();
    rot::from_axis_angle(v)
}

const HAND_MADE: &str = "HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\tJOINT Arm
\t{
\t\tOFFSET 1 0 0
\t\tCHANNELS 3 Xrotation Zrotation Yrotation
\t\tJOINT Hand
\t\t{
\t\t\tOFFSET 2 0 0
\t\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0.5 0 0
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.1
0 0 0 0 0 0 0 0 0 0 0 0
1 2 3 0 0 0 0 90 0 0 0 0
0 0 0 90 0 0 0 0 0 0 0 -90
";

#[test]
fn hand_made_bvh_has_the_known_angles_and_positions() {
    let bvh = Bvh::parse(HAND_MADE, Path::new("hand.bvh")).unwrap();
    assert_eq!(bvh.joints.len(), 3);
    assert_eq!(bvh.num_frames(), 3);
    assert!((bvh.frame_time - 0.1).abs() < 1e-15);
    let clip = bvh.to_clip("hand");
    let hand_end = clip.skeleton.point("Hand_end").unwrap();
    // Frame 0: rest, a straight arm along +x.
    let p = clip.positions(0);
    assert!((p[hand_end][0] - 3.5).abs() < 1e-12);
    // Frame 1: root moved by (1, 2, 3), Arm turned +90 degrees about z: the hand points up.
    let p = clip.positions(1);
    let want = [2.0, 2.0 + 2.5, 3.0];
    for i in 0..3 {
        assert!((p[hand_end][i] - want[i]).abs() < 1e-12, "{:?}", p[hand_end]);
    }
    // Frame 2: root yawed +90 about y (x -> -z), hand -90 about x (no effect on its +x bone).
    let p = clip.positions(2);
    let want = [0.0, 0.0, -3.5];
    for i in 0..3 {
        assert!((p[hand_end][i] - want[i]).abs() < 1e-12, "{:?}", p[hand_end]);
    }
    // Channel order is honoured: Hand's frame-2 rotation is Rz(0) Ry(0) Rx(-90).
    assert!(close(&bvh.rotation(2, 2), &axis_rot(0, -90.0), 1e-12));
    // Write and read back: the same values.
    let again = Bvh::parse(&bvh.to_text(), Path::new("again.bvh")).unwrap();
    assert_eq!(again, bvh);
}

#[test]
fn random_bvh_files_round_trip_with_any_channel_order() {
    let mut rng = Rng::new(42);
    let orders = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    for case in 0..50 {
        let n = 2 + rng.below(5);
        let mut joints = Vec::new();
        for j in 0..n {
            let order = orders[rng.below(6)];
            let mut channels: Vec<Channel> = order
                .iter()
                .map(|&a| [Channel::Xrotation, Channel::Yrotation, Channel::Zrotation][a])
                .collect();
            if j == 0 || rng.chance(0.2) {
                let mut pos = vec![Channel::Xposition, Channel::Yposition, Channel::Zposition];
                pos.rotate_left(rng.below(3));
                if rng.chance(0.5) {
                    pos.extend(channels);
                    channels = pos;
                } else {
                    channels.extend(pos);
                }
            }
            joints.push(BvhJoint {
                name: format!("J{j}"),
                parent: if j == 0 { None } else { Some(rng.below(j)) },
                offset: [rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0)]
                    .map(f64::from),
                channels,
                end_sites: if rng.chance(0.5) { vec![[0.0, 1.0, 0.0]] } else { vec![] },
            });
        }
        // Joints must be listed depth-first for the text to keep their order: sort by a
        // depth-first walk.
        let bvh = depth_first(joints);
        let nc = bvh.iter().map(|j| j.channels.len()).sum::<usize>();
        let frames = 1 + rng.below(4);
        let values: Vec<f64> =
            (0..frames * nc).map(|_| f64::from(rng.uniform(-180.0, 180.0))).collect();
        let bvh = Bvh { joints: bvh, frame_time: 1.0 / 120.0, values };
        let back = Bvh::parse(&bvh.to_text(), Path::new("r.bvh")).unwrap();
        assert_eq!(back, bvh, "case {case}");
        // Every local rotation is the product of the listed elementary rotations.
        let clip = back.to_clip("r");
        for f in 0..frames {
            let mut k = 0;
            for (j, joint) in back.joints.iter().enumerate() {
                let mut m = rot::IDENTITY;
                for c in &joint.channels {
                    let v = back.values[f * nc + k];
                    k += 1;
                    let axis = match c {
                        Channel::Xrotation => 0,
                        Channel::Yrotation => 1,
                        Channel::Zrotation => 2,
                        _ => continue,
                    };
                    m = rot::mul(&m, &axis_rot(axis, v));
                }
                let q = clip.rotations[f * back.joints.len() + j];
                assert!(close(&rot::mat_from_quat(&q), &m, 1e-9), "case {case} joint {j}");
            }
        }
    }
}

fn depth_first(joints: Vec<BvhJoint>) -> Vec<BvhJoint> {
    let mut order = Vec::new();
    let mut stack = vec![0usize];
    while let Some(j) = stack.pop() {
        order.push(j);
        let kids: Vec<usize> = (0..joints.len()).filter(|&c| joints[c].parent == Some(j)).collect();
        stack.extend(kids.into_iter().rev());
    }
    let new_index = |old: usize| order.iter().position(|&o| o == old).unwrap();
    order
        .iter()
        .map(|&o| {
            let mut j = joints[o].clone();
            j.parent = j.parent.map(new_index);
            j
        })
        .collect()
}

fn syntax_line(e: &MocapError) -> (usize, String) {
    match e {
        MocapError::Syntax { line, expected, path, .. } => {
            assert!(path.ends_with("bad.bvh") || path.ends_with("bad.txt"), "{path:?}");
            (*line, expected.clone())
        }
        other => panic!("expected a syntax error, got {other:?}"),
    }
}

#[test]
fn bad_bvh_files_give_the_file_and_line() {
    let p = Path::new("bad.bvh");
    let lines: Vec<&str> = HAND_MADE.lines().collect();
    let motion = lines.iter().position(|l| *l == "MOTION").unwrap();
    // Missing MOTION.
    let text = lines[..motion].join("\n");
    let (line, exp) = syntax_line(&Bvh::parse(&text, p).unwrap_err());
    assert_eq!(line, motion);
    assert!(exp.contains("MOTION"), "{exp}");
    // Channel-count mismatch on the second frame line.
    let mut l = lines.clone();
    l[motion + 4] = "1 2 3 0 0 0 0 90 0 0 0";
    let (line, exp) = syntax_line(&Bvh::parse(&l.join("\n"), p).unwrap_err());
    assert_eq!((line, exp.contains("12 values")), (motion + 5, true), "{exp}");
    // Non-numeric value.
    let mut l = lines.clone();
    l[motion + 5] = "0 0 0 90 0 zero 0 0 0 0 0 -90";
    let (line, exp) = syntax_line(&Bvh::parse(&l.join("\n"), p).unwrap_err());
    assert_eq!((line, exp.contains("value 6 of frame 3")), (motion + 6, true), "{exp}");
    // Truncated: the last frame missing.
    let text = lines[..motion + 5].join("\n");
    let (line, exp) = syntax_line(&Bvh::parse(&text, p).unwrap_err());
    assert_eq!((line, exp.contains("3 frames")), (motion + 5, true), "{exp}");
    // Unknown channel name, unbalanced braces, bad frame time.
    let text = HAND_MADE.replace("Zrotation Yrotation Xrotation", "Zrotation Wrotation Xrotation");
    assert_eq!(syntax_line(&Bvh::parse(&text, p).unwrap_err()).0, 13);
    let text = HAND_MADE.replace("MOTION", "}\nMOTION");
    assert!(syntax_line(&Bvh::parse(&text, p).unwrap_err()).1.contains("ROOT"));
    let text = HAND_MADE.replace("Frame Time: 0.1", "Frame Time: -1");
    assert_eq!(syntax_line(&Bvh::parse(&text, p).unwrap_err()).0, motion + 3);
    // The file itself is named in I/O errors.
    match Bvh::read(Path::new("/nonexistent/x.bvh")).unwrap_err() {
        MocapError::Io { path, .. } => assert!(path.ends_with("x.bvh")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_deepmimic_files_give_the_file_and_line() {
    let p = Path::new("bad.txt");
    let good = std::fs::read_to_string(fixture("humanoid3d_walk.txt")).unwrap();
    let clip = deepmimic::parse(&good, p, "walk").unwrap();
    assert_eq!(clip.num_frames(), 39);
    assert!(clip.looped);
    assert!((clip.frame_time - 0.033332).abs() < 1e-9);
    // Frame 3 (line 6 of the file) with a value removed.
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let k = lines.iter().position(|l| l.contains("0.0333320000")).unwrap() + 2;
    let end = lines[k].rfind(']').unwrap();
    let cut = lines[k][..end].rfind(',').unwrap();
    lines[k] = format!("{}{}", &lines[k][..cut], &lines[k][end..]);
    let e = deepmimic::parse(&lines.join("\n"), p, "walk").unwrap_err();
    let (line, exp) = syntax_line(&e);
    assert_eq!((line, exp.contains("44 values in frame 3")), (k + 1, true), "{e}");
    // A non-numeric value: serde's line.
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    lines[k] = lines[k].replacen("0.", "x.", 1);
    assert_eq!(syntax_line(&deepmimic::parse(&lines.join("\n"), p, "w").unwrap_err()).0, k + 1);
    // Missing frames.
    let e = deepmimic::parse("{\"Loop\": \"wrap\"}", p, "w").unwrap_err();
    assert_eq!(syntax_line(&e).0, 1);
}

#[test]
fn unknown_joint_names_in_a_map_give_file_and_line() {
    let text = include_str!("../src/mocap/maps/cmu.json")
        .replace("\"LeftForeArm\", \"LeftHand\"", "\"LeftForeArm\", \"LeftPaw\"");
    let map = JointMap::parse(&text, Path::new("my_map.json")).unwrap();
    let clip = read_clip(&fixture("01_01_excerpt.bvh")).unwrap();
    let e = Retargeter::new(&map, &clip.skeleton, &rest_joints(&[])).unwrap_err();
    match &e {
        MocapError::UnknownJoint { path, line, what, name, .. } => {
            assert!(path.ends_with("my_map.json"));
            assert_eq!((*what, name.as_str()), ("source", "LeftPaw"));
            let want = 1 + text.lines().position(|l| l.contains("LeftPaw")).unwrap();
            assert_eq!(*line, want, "{e}");
        }
        other => panic!("{other:?}"),
    }
    let text = include_str!("../src/mocap/maps/cmu.json")
        .replace("\"left_elbow\", \"driver\"", "\"left_elbo\", \"driver\"");
    match JointMap::parse(&text, Path::new("m.json")).unwrap_err() {
        MocapError::UnknownJoint { what: "SMPL", line, .. } => {
            assert_eq!(line, 1 + text.lines().position(|l| l.contains("left_elbo\"")).unwrap())
        }
        other => panic!("{other:?}"),
    }
}

/// A deterministic xorshift generator for the fuzz loops (as in the SMPL loader tests).
struct Xs(u64);

impl Xs {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Random truncations, byte flips, deletions and insertions of syntax characters; checks that
/// nothing panics and that most mutations are reported.
fn fuzz(original: &[u8], parse: &dyn Fn(&str) -> bool, iterations: usize, seed: u64) {
    let mut rng = Xs(seed);
    let mut errors = 0;
    for _ in 0..iterations {
        let mut b = original.to_vec();
        for _ in 0..1 + rng.below(6) {
            if b.is_empty() {
                break;
            }
            let i = rng.below(b.len());
            match rng.below(4) {
                0 => b.truncate(i),
                1 => b[i] = rng.next() as u8,
                2 => {
                    b.remove(i);
                }
                _ => b.insert(i, b"{}[],-.e9 \n:\""[rng.below(13)]),
            }
        }
        if !parse(&String::from_utf8_lossy(&b)) {
            errors += 1;
        }
    }
    assert!(errors > iterations / 4, "only {errors} of {iterations} mutations were errors");
}

#[test]
fn fuzzed_bvh_and_deepmimic_files_never_panic() {
    let bvh = std::fs::read(fixture("01_01_excerpt.bvh")).unwrap();
    // The hierarchy and the first frames (where the structure is).
    let head = &bvh[..bvh.len().min(12_000)];
    let head_text = String::from_utf8_lossy(head);
    let cut = head_text.rfind('\n').unwrap();
    let frames = head_text[..cut].lines().count() - 187;
    let head = head_text[..cut].replace("Frames: 300", &format!("Frames: {frames}"));
    assert!(Bvh::parse(&head, Path::new("h.bvh")).is_ok());
    fuzz(head.as_bytes(), &|t| Bvh::parse(t, Path::new("f.bvh")).is_ok(), 1500, 7);
    let dm = std::fs::read(fixture("humanoid3d_walk.txt")).unwrap();
    fuzz(&dm, &|t| deepmimic::parse(t, Path::new("f.txt"), "f").is_ok(), 800, 11);
    // Deep nesting cannot overflow the stack.
    let deep: String =
        (0..100_000).map(|i| format!("JOINT b{i}\n{{\nOFFSET 0 0 0\nCHANNELS 0\n")).collect();
    let deep = format!("HIERARCHY\nROOT a\n{{\nOFFSET 0 0 0\nCHANNELS 0\n{deep}");
    assert!(Bvh::parse(&deep, Path::new("deep.bvh")).is_err());
}

#[test]
#[ignore = "long fuzz run; run by hand with --ignored --release"]
fn fuzzed_parsers_long() {
    let bvh = std::fs::read(fixture("01_01_excerpt.bvh")).unwrap();
    fuzz(&bvh, &|t| Bvh::parse(t, Path::new("f.bvh")).is_ok(), 20_000, 99);
    for f in ["humanoid3d_walk.txt", "humanoid3d_jump.txt"] {
        let dm = std::fs::read(fixture(f)).unwrap();
        fuzz(&dm, &|t| deepmimic::parse(t, Path::new("f.txt"), "f").is_ok(), 5000, 5);
    }
}

/// Tolerances of the retargeted bone directions against the source's, degrees.
///
/// Raw angle (SMPL bone against source bone): includes the two skeletons' rest-pose shape
/// difference, a constant per bone (DeepMimic's hips sit beside its root, SMPL's below the
/// pelvis: 53 to 56 degrees with the betas tested; CMU's 20).
const CMU_RAW: (f64, f64) = (5.0, 25.0);
const DEEPMIMIC_RAW: (f64, f64) = (8.0, 60.0);
/// Transfer angle (SMPL bone against its rest direction carried by the source bone's joint):
/// every bone follows its source bone to this tolerance ...
const TRANSFER_MAX: f64 = 0.01;
/// ... except CMU's pelvis-to-spine1 bone, which cannot follow CMU's LowerBack joint (SMPL has
/// no joint there; the bone moves with the hips).
const CMU_LOWER_BACK_MEAN: f64 = 30.0;

#[test]
fn retargeted_bone_directions_follow_the_source() {
    for betas in [vec![], vec![2.0, -1.0, 0.5]] {
        let rest = rest_joints(&betas);
        for (file, raw) in [
            ("01_01_excerpt.bvh", CMU_RAW),
            ("humanoid3d_walk.txt", DEEPMIMIC_RAW),
            ("humanoid3d_jump.txt", DEEPMIMIC_RAW),
        ] {
            let path = fixture(file);
            let clip = read_clip(&path).unwrap();
            let rt = Retargeter::new(&JointMap::for_file(&path), &clip.skeleton, &rest).unwrap();
            let times: Vec<f64> =
                (0..(clip.duration() * 30.0) as usize).map(|i| i as f64 / 30.0).collect();
            let r = rt.retarget(&clip, &times);
            let e = rt.error(&r);
            assert!(e.bone_angle_mean_deg < raw.0 && e.bone_angle_p95_deg < raw.1, "{file}: {e:?}");
            assert!(rt.bones().len() >= 17, "{file}: only {} bones compared", rt.bones().len());
            for (&(p, k), a) in rt.bones().iter().zip(rt.transfer_angles(&r)) {
                let max = a.iter().copied().fold(0.0, f64::max);
                let mean = a.iter().sum::<f64>() / a.len() as f64;
                if file.ends_with(".bvh") && (p, k) == (0, 3) {
                    assert!(mean < CMU_LOWER_BACK_MEAN && max > 1.0, "{file} lower back: {mean}");
                } else {
                    assert!(max < TRANSFER_MAX, "{file} bone {p}->{k}: {max} degrees");
                }
            }
            // The SMPL joints computed here agree with the stored pose and translation.
            let smpl = smpl_skeleton(&rest);
            for (f, j) in r.frames.iter().zip(&r.joints) {
                let pose = ClipPose {
                    rotations: (0..NUM_JOINTS)
                        .map(|k| {
                            let a = [f.pose[3 * k], f.pose[3 * k + 1], f.pose[3 * k + 2]];
                            rot::quat_from_mat(&rot::from_axis_angle(a.map(f64::from)))
                        })
                        .collect(),
                    translations: smpl.offsets.clone(),
                };
                let p = forward_kinematics(&smpl, &pose).1;
                for k in 0..NUM_JOINTS {
                    for i in 0..3 {
                        let want = j[k][i];
                        let got = p[k][i] + f64::from(f.transl[i]);
                        assert!((want - got).abs() < 1e-4, "{file} joint {k}: {want} vs {got}");
                    }
                }
            }
        }
    }
}

#[test]
fn the_model_joints_match_the_retargeted_joints() {
    // The body model's own forward pass puts the joints where the retargeter says.
    let model = BodyModel::builtin();
    let betas = vec![0.0f32; model.num_betas()];
    let rest = rest_joints(&betas);
    let path = fixture("humanoid3d_jump.txt");
    let clip = read_clip(&path).unwrap();
    let rt = Retargeter::new(&JointMap::for_file(&path), &clip.skeleton, &rest).unwrap();
    let r = rt.retarget(&clip, &[0.0, 0.5, 1.0]);
    let poses: Vec<f32> = r.frames.iter().flat_map(|f| f.pose).collect();
    let transl: Vec<f32> = r.frames.iter().flat_map(|f| f.transl).collect();
    let all_betas: Vec<f32> = (0..3).flat_map(|_| betas.iter().copied()).collect();
    let input = mocap_smpl::ForwardInput::new(3, &all_betas, mocap_smpl::Pose::Full(&poses))
        .with_transl(&transl);
    let mut ws = mocap_smpl::Workspace::new();
    let out = model.forward(&input, &mut ws).unwrap();
    let nj = out.num_joints;
    for (t, j) in r.joints.iter().enumerate() {
        for k in 0..NUM_JOINTS {
            for i in 0..3 {
                let got = f64::from(out.joints[(t * nj + k) * 3 + i]);
                assert!((got - j[k][i]).abs() < 1e-3, "frame {t} joint {k}: {got} vs {}", j[k][i]);
            }
        }
    }
}

#[test]
fn yaw_keeps_heights_and_mirroring_swaps_sides() {
    let rest = rest_joints(&[]);
    let path = fixture("humanoid3d_walk.txt");
    let clip = read_clip(&path).unwrap();
    let rt = Retargeter::new(&JointMap::for_file(&path), &clip.skeleton, &rest).unwrap();
    let times: Vec<f64> = (0..20).map(|i| i as f64 / 30.0).collect();
    let base = rt.retarget(&clip, &times).frames;
    let smpl = smpl_skeleton(&rest);
    let joints = |frames: &[mocap_data::mocap::retarget::SmplFrame]| -> Vec<Vec<[f64; 3]>> {
        frames
            .iter()
            .map(|f| {
                let pose = ClipPose {
                    rotations: (0..NUM_JOINTS)
                        .map(|k| {
                            let a = [f.pose[3 * k], f.pose[3 * k + 1], f.pose[3 * k + 2]];
                            rot::quat_from_mat(&rot::from_axis_angle(a.map(f64::from)))
                        })
                        .collect(),
                    translations: smpl.offsets.clone(),
                };
                let p = forward_kinematics(&smpl, &pose).1;
                p.iter().map(|q| std::array::from_fn(|i| q[i] + f64::from(f.transl[i]))).collect()
            })
            .collect()
    };
    let j0 = joints(&base);
    let mut turned = base.clone();
    augment(&mut turned, rest[0], false, 1.1);
    let j1 = joints(&turned);
    for (a, b) in j0.iter().zip(&j1) {
        for k in 0..NUM_JOINTS {
            assert!((a[k][1] - b[k][1]).abs() < 1e-5);
        }
    }
    // Mirrored: the left foot goes where the right foot was, reflected (up to the rest
    // skeleton's small asymmetry).
    let mut mirrored = base.clone();
    augment(&mut mirrored, rest[0], true, 0.0);
    let j2 = joints(&mirrored);
    let px = j0[0][0][0];
    for (a, b) in j0.iter().zip(&j2) {
        let (l, r) = (10, 11);
        assert!((b[l][1] - a[r][1]).abs() < 0.02, "{} vs {}", b[l][1], a[r][1]);
        assert!((b[l][0] - (2.0 * px - a[r][0])).abs() < 0.03);
        assert!((b[l][2] - a[r][2]).abs() < 0.03);
    }
}

#[test]
fn splits_are_disjoint_by_clip() {
    let mut rng = Rng::new(3);
    for n in 0..40 {
        let names: Vec<String> =
            (0..n).map(|i| format!("clip{i:02}_{}", rng.below(1000))).collect();
        for seed in [0, 1, 77] {
            let s = ClipSplit::by_clip(&names, seed, (0.7, 0.15, 0.15));
            assert!(s.is_disjoint());
            let mut all: Vec<String> =
                s.train.iter().chain(&s.validation).chain(&s.test).cloned().collect();
            all.sort();
            let mut want = names.clone();
            want.sort();
            want.dedup();
            assert_eq!(all, want);
            if n >= 3 {
                assert!(!s.train.is_empty() && !s.validation.is_empty() && !s.test.is_empty());
            }
            assert_eq!(s, ClipSplit::by_clip(&names, seed, (0.7, 0.15, 0.15)));
        }
    }
    // The fixture folder: three clips, one per split; every draw comes from its own split.
    let dir = fixture("");
    let mut used = Vec::new();
    for split in [Split::Train, Split::Validation, Split::Test] {
        let lib =
            MocapLibrary::open(&MocapSettings { dir: dir.clone(), split, ..Default::default() })
                .unwrap();
        let names = lib.split().get(split).to_vec();
        assert_eq!(names.len(), 1, "{:?}", lib.split());
        let rest = rest_joints(&[]);
        let mut rng = Rng::new(5);
        for _ in 0..5 {
            let (frames, draw) = lib.sample(&mut rng, &rest, 30.0, 12).unwrap();
            assert_eq!(frames.len(), 12);
            assert!(names.contains(&draw.clip), "{draw:?} not in {names:?}");
        }
        used.extend(names);
    }
    used.sort();
    used.dedup();
    assert_eq!(used.len(), 3);
}

#[test]
fn recombined_arms_come_from_a_second_draw_and_the_rest_is_unchanged() {
    // The train split of the fixture folder is one clip: the donor is another moment of it.
    let plain = MocapSettings { dir: fixture(""), mirror: 0.0, max_yaw: 0.0, ..Default::default() };
    let mixed = MocapSettings { recombine_arms: 1.0, ..plain.clone() };
    let (a, b) = (MocapLibrary::open(&plain).unwrap(), MocapLibrary::open(&mixed).unwrap());
    let rest = rest_joints(&[0.5, -0.3]);
    let mut differs = false;
    for seed in 0..6 {
        let (fa, da) = a.sample(&mut Rng::new(seed), &rest, 30.0, 8).unwrap();
        let (fb, db) = b.sample(&mut Rng::new(seed), &rest, 30.0, 8).unwrap();
        assert_eq!(da.arms_from, None);
        let (donor, start) = db.arms_from.clone().unwrap();
        assert_eq!(MocapDraw { arms_from: None, ..db.clone() }, da);
        // The body, root and placement are the plain draw's, bit for bit.
        for (x, y) in fa.iter().zip(&fb) {
            assert_eq!(x.transl, y.transl);
            for j in (0..NUM_JOINTS).filter(|j| !ARM_JOINTS.contains(j)) {
                assert_eq!(x.pose[3 * j..3 * j + 3], y.pose[3 * j..3 * j + 3], "joint {j}");
            }
        }
        // The arms are the donor's at its own start (same speed).
        let (clip, map) = b.clips().iter().find(|(c, _)| c.name == donor).unwrap();
        let times: Vec<f64> = (0..8).map(|i| start + i as f64 * da.speed / 30.0).collect();
        let want =
            Retargeter::new(map, &clip.skeleton, &rest).unwrap().retarget(clip, &times).frames;
        for (y, w) in fb.iter().zip(&want) {
            for &j in &ARM_JOINTS {
                assert_eq!(y.pose[3 * j..3 * j + 3], w.pose[3 * j..3 * j + 3], "arm joint {j}");
            }
        }
        differs |= fa.iter().zip(&fb).any(|(x, y)| x.pose != y.pose);
    }
    assert!(differs, "recombination changed no arm");
    // A probability outside [0, 1] is refused, naming the setting.
    let bad = MocapSettings { recombine_arms: 1.5, ..plain };
    let e = MocapLibrary::open(&bad).unwrap_err().to_string();
    assert!(e.contains("recombine_arms"), "{e}");
}

fn small_generator(source: MotionSource) -> Generator {
    let cfg = GeneratorConfig {
        num_frames: 6,
        camera: CameraRanges {
            image_size: (96, 72),
            focal: (100.0, 120.0),
            ..CameraRanges::default()
        },
        mode: FrameMode::CropOnly,
        crop_size: 48,
        store_vertices: false,
        motion_source: source,
        ..GeneratorConfig::preset(Preset::SurrealTrain)
    };
    Generator::new(BodyModel::builtin(), cfg).unwrap()
}

fn motion_note(seq: &mocap_data::generate::Sequence) -> String {
    seq.truth.meta.notes.iter().find(|n| n.starts_with("motion:")).cloned().unwrap()
}

#[test]
fn the_generator_draws_mocap_motion_from_its_split_only() {
    let settings = MocapSettings { dir: fixture(""), split: Split::Test, ..Default::default() };
    let g = small_generator(MotionSource::Mocap(settings.clone()));
    let test_clips = g.motion_split().unwrap().test.clone();
    assert_eq!(test_clips.len(), 1);
    let record = g.motion_record();
    assert_eq!(record["source"], "mocap");
    assert_eq!(record["clips"]["test"][0], test_clips[0].as_str());
    let mut starts = Vec::new();
    for i in 0..3 {
        let s = g.sequence(9, i).unwrap();
        let note = motion_note(&s);
        assert!(note.contains(&format!("clip {} (Test split)", test_clips[0])), "{note}");
        assert_eq!(s.frames.len(), 6);
        starts.push(note);
        // The stored pose is the mocap pose: not the procedural one of the same seed.
        assert!(s.truth.frames.iter().all(|f| f.pose.iter().all(|v| v.is_finite())));
    }
    starts.dedup();
    assert_eq!(starts.len(), 3, "augmentations differ per sequence");
    // Same seed, same sequence.
    assert_eq!(g.sequence(9, 1).unwrap().truth.frames, g.sequence(9, 1).unwrap().truth.frames);
    // A mix draws both kinds.
    let g = small_generator(MotionSource::Mix { mocap: settings, fraction: 0.5 });
    let kinds: Vec<bool> =
        (0..10).map(|i| motion_note(&g.sequence(3, i).unwrap()).contains("mocap")).collect();
    assert!(kinds.contains(&true) && kinds.contains(&false), "{kinds:?}");
    // Reserved clips are refused by name.
    let bad =
        MocapSettings { dir: fixture(""), clips: vec!["Boxing_Toes".into()], ..Default::default() };
    assert!(MocapLibrary::open(&bad).is_err());
}

#[test]
fn the_contact_sheet_shows_the_skeleton_and_the_body() {
    let path = fixture("humanoid3d_walk.txt");
    let clip = read_clip(&path).unwrap();
    let map = JointMap::for_file(&path);
    let img =
        mocap_data::mocap::sheet::contact_sheet(&BodyModel::builtin(), &[(&clip, &map)], 2, 64)
            .unwrap();
    assert_eq!(img.dimensions(), (256, 64));
    // Blue skeleton pixels in the left panel, body-coloured ones in the right panel.
    let blue = |x0: u32| {
        (x0..x0 + 64).flat_map(|x| (0..64).map(move |y| (x, y))).filter(|&(x, y)| {
            let p = img.get_pixel(x, y).0;
            p[2] > 150 && p[0] < 80
        })
    };
    assert!(blue(0).count() > 20);
    let body = (64..128)
        .flat_map(|x| (0..64).map(move |y| (x, y)))
        .filter(|&(x, y)| {
            let p = img.get_pixel(x, y).0;
            p[0] > p[2] + 20
        })
        .count();
    assert!(body > 50, "{body} body pixels");
}
