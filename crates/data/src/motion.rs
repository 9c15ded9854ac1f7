//! Procedural motion library: smooth, joint-limit-respecting SMPL poses per frame.
//!
//! A motion is a sequence of [`MotionClip`]s (walk, run, jump, ...), each with its own speed,
//! amplitude, phase, mirroring and turn rate, cross-faded into each other with a smoothstep
//! over [`MotionConfig::transition`] seconds. Every clip is a smooth (C1 or better) function of
//! time, so the blended motion is smooth too. Root motion (ground-plane translation along the
//! facing direction, yaw, and the pelvis height that keeps the lower foot on the ground) is
//! integrated frame by frame.
//!
//! # Joint angle convention and limits
//!
//! Poses are built as per-joint Euler angles `(x, y, z)` in SMPL's joint frames (body frame y
//! up, the body facing +z, its left side at +x) and converted to axis-angle. For every joint but
//! the root the rotation is `Rx(x) * Ry(y) * Rz(z)` (z applied first); the root is
//! `Ry(yaw) * Rx(pitch) * Rz(roll)` with `(pitch, yaw, roll)` stored as `(x, y, z)`.
//! [`JOINT_LIMITS`] gives the allowed range of each angle; the main ones:
//!
//! | joint | x | y | z |
//! |---|---|---|---|
//! | hips | flexion -2.0 (leg forward) .. 0.6 (back) | twist ±0.6 | abduction 0.9 out, 0.3 in |
//! | knees | 0 (straight) .. 2.4 (bent) | ±0.1 | ±0.1 |
//! | ankles | -0.6 .. 0.8 | ±0.3 | ±0.3 |
//! | spine1-3 | -0.4 (back) .. 0.8 (forward) | ±0.5 | ±0.4 |
//! | neck, head | -0.5 .. 0.7 | ±0.8 | ±0.4 |
//! | shoulders | -1.6 (forward) .. 0.9 (back) | 1.6 forward .. 0.5 back | -1.5 (down) .. 1.6 (up) |
//! | elbows | ±0.3 | 0 .. 2.6 flexion | ±0.2 |
//! | wrists | ±0.8 | ±0.5 | ±0.8 |
//!
//! Right-side ranges mirror the left (y and z change sign). Clips are designed inside the
//! limits at amplitudes up to [`MAX_DESIGN_AMPLITUDE`]; the synthesiser also clamps to the
//! limits, so sampled motions always respect them.

use crate::rng::Rng;
use crate::rot;
use mocap_types::{NUM_JOINTS, POSE_DIM};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Per-joint Euler angles `(x, y, z)` for the 24 SMPL joints (root first), radians.
pub type JointAngles = [[f32; 3]; NUM_JOINTS];

/// The motions of the library.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionKind {
    /// Standing with a slight weight shift.
    Idle,
    /// Walking forward (optionally along a curve).
    Walk,
    /// Running forward.
    Run,
    /// Repeated vertical jumps with crouch and arm swing.
    Jump,
    /// Repeated squats with the arms forward.
    Squat,
    /// Waving with one raised arm.
    Wave,
    /// Reaching forward and up with alternating arms.
    Reach,
    /// Stepping while turning on the spot.
    TurnInPlace,
    /// Repeated front kicks with one leg.
    Kick,
    /// Swaying dance with raised arms.
    Dance,
    /// Arm circles with both arms out to the sides.
    ArmCircles,
    /// Sitting down on an (invisible) seat, holding, standing up.
    SitDown,
}

impl MotionKind {
    /// Every motion kind.
    pub const ALL: [MotionKind; 12] = [
        MotionKind::Idle,
        MotionKind::Walk,
        MotionKind::Run,
        MotionKind::Jump,
        MotionKind::Squat,
        MotionKind::Wave,
        MotionKind::Reach,
        MotionKind::TurnInPlace,
        MotionKind::Kick,
        MotionKind::Dance,
        MotionKind::ArmCircles,
        MotionKind::SitDown,
    ];
}

/// Largest amplitude at which every clip stays inside [`JOINT_LIMITS`] without clamping.
pub const MAX_DESIGN_AMPLITUDE: f32 = 1.2;

const INF: f32 = f32::INFINITY;

/// Allowed `(min, max)` of each Euler angle `(x, y, z)` per SMPL joint (see the module docs).
/// The root's yaw is unbounded.
pub const JOINT_LIMITS: [[(f32, f32); 3]; NUM_JOINTS] = [
    [(-0.5, 0.5), (-INF, INF), (-0.3, 0.3)], // pelvis (pitch, yaw, roll)
    [(-2.0, 0.6), (-0.6, 0.6), (-0.3, 0.9)], // left_hip
    [(-2.0, 0.6), (-0.6, 0.6), (-0.9, 0.3)], // right_hip
    [(-0.4, 0.8), (-0.5, 0.5), (-0.4, 0.4)], // spine1
    [(0.0, 2.4), (-0.1, 0.1), (-0.1, 0.1)],  // left_knee
    [(0.0, 2.4), (-0.1, 0.1), (-0.1, 0.1)],  // right_knee
    [(-0.4, 0.8), (-0.5, 0.5), (-0.4, 0.4)], // spine2
    [(-0.6, 0.8), (-0.3, 0.3), (-0.3, 0.3)], // left_ankle
    [(-0.6, 0.8), (-0.3, 0.3), (-0.3, 0.3)], // right_ankle
    [(-0.4, 0.8), (-0.5, 0.5), (-0.4, 0.4)], // spine3
    [(-0.3, 0.3), (-0.2, 0.2), (-0.2, 0.2)], // left_foot
    [(-0.3, 0.3), (-0.2, 0.2), (-0.2, 0.2)], // right_foot
    [(-0.5, 0.7), (-0.8, 0.8), (-0.4, 0.4)], // neck
    [(-0.3, 0.3), (-0.3, 0.3), (-0.3, 0.4)], // left_collar
    [(-0.3, 0.3), (-0.3, 0.3), (-0.4, 0.3)], // right_collar
    [(-0.5, 0.7), (-0.8, 0.8), (-0.4, 0.4)], // head
    [(-1.6, 0.9), (-1.6, 0.5), (-1.5, 1.6)], // left_shoulder
    [(-1.6, 0.9), (-0.5, 1.6), (-1.6, 1.5)], // right_shoulder
    [(-0.3, 0.3), (-2.6, 0.0), (-0.2, 0.2)], // left_elbow
    [(-0.3, 0.3), (0.0, 2.6), (-0.2, 0.2)],  // right_elbow
    [(-0.8, 0.8), (-0.5, 0.5), (-0.8, 0.8)], // left_wrist
    [(-0.8, 0.8), (-0.5, 0.5), (-0.8, 0.8)], // right_wrist
    [(-0.3, 0.3), (-0.3, 0.3), (-0.3, 0.3)], // left_hand
    [(-0.3, 0.3), (-0.3, 0.3), (-0.3, 0.3)], // right_hand
];

/// Left/right partner of each SMPL joint (itself for the midline joints).
pub const MIRROR_JOINT: [usize; NUM_JOINTS] =
    [0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22];

/// Approximate thigh and shin lengths (metres) used to keep the feet on the ground.
const THIGH: f64 = 0.38;
const SHIN: f64 = 0.41;

/// One segment of a motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionClip {
    /// Which motion.
    pub kind: MotionKind,
    /// Length in seconds (not counting the cross-fade into the next clip).
    pub duration: f32,
    /// Tempo multiplier (1 = nominal).
    pub speed: f32,
    /// Amplitude multiplier of the joint excursions (1 = nominal).
    pub amplitude: f32,
    /// Phase offset of the cycle, radians.
    pub phase: f32,
    /// Swap left and right (e.g. kick with the other leg).
    pub mirror: bool,
    /// Extra yaw rate of the root, rad/s (curved walks, turning direction).
    pub turn_rate: f32,
}

/// Settings of the motion sampler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MotionConfig {
    /// Motions to draw from (uniformly).
    pub kinds: Vec<MotionKind>,
    /// Frames per second.
    pub fps: f32,
    /// Range of clip durations, seconds.
    pub clip_duration: (f32, f32),
    /// Range of tempo multipliers.
    pub speed: (f32, f32),
    /// Range of amplitude multipliers.
    pub amplitude: (f32, f32),
    /// Largest extra turn rate magnitude, rad/s.
    pub max_turn_rate: f32,
    /// Cross-fade length between clips, seconds.
    pub transition: f32,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            kinds: MotionKind::ALL.to_vec(),
            fps: 30.0,
            clip_duration: (2.0, 4.0),
            speed: (0.8, 1.25),
            amplitude: (0.7, 1.15),
            max_turn_rate: 0.4,
            transition: 0.6,
        }
    }
}

/// The pose of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionFrame {
    /// Per-joint Euler angles (module docs), within [`JOINT_LIMITS`].
    pub angles: JointAngles,
    /// SMPL axis-angle pose (72 values, root first), the same rotations as `angles`.
    pub pose: [f32; POSE_DIM],
    /// Root translation in metres (SMPL body frame, y up): ground-plane position in x/z,
    /// pelvis height offset in y (0 when standing straight).
    pub transl: [f32; 3],
}

/// What a clip contributes at one instant.
#[derive(Clone, Copy)]
struct ClipSample {
    angles: [[f64; 3]; NUM_JOINTS],
    /// Forward speed along the facing direction, m/s.
    forward: f64,
    /// Yaw rate, rad/s.
    yaw_rate: f64,
    /// Vertical offset on top of the leg-derived pelvis height (jump flight), metres.
    lift: f64,
}

/// Smooth window: 1 at `c`, falling to 0 at `c +- w` as a squared cosine (C1), 0 outside.
fn bump(p: f64, c: f64, w: f64) -> f64 {
    let d = (p - c) / w;
    if d.abs() >= 1.0 {
        0.0
    } else {
        let v = libm::cos(0.5 * PI * d);
        v * v
    }
}

/// Hermite smoothstep on `[0, 1]`.
fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Relaxed standing pose: arms down at the sides, elbows slightly bent.
fn rest_angles() -> [[f64; 3]; NUM_JOINTS] {
    let mut a = [[0.0; 3]; NUM_JOINTS];
    a[16][2] = -1.25;
    a[17][2] = 1.25;
    a[18][1] = -0.2;
    a[19][1] = 0.2;
    a
}

const L_HIP: usize = 1;
const R_HIP: usize = 2;
const SPINE1: usize = 3;
const L_KNEE: usize = 4;
const R_KNEE: usize = 5;
const SPINE2: usize = 6;
const L_ANKLE: usize = 7;
const R_ANKLE: usize = 8;
const SPINE3: usize = 9;
const HEAD: usize = 15;
const L_SHOULDER: usize = 16;
const R_SHOULDER: usize = 17;
const L_ELBOW: usize = 18;
const R_ELBOW: usize = 19;
const L_WRIST: usize = 20;

/// Evaluates one clip at local time `t` (seconds since its start), before mirroring.
fn clip_sample(kind: MotionKind, t: f64, speed: f64, amp: f64, phase: f64) -> ClipSample {
    let mut a = rest_angles();
    let mut forward = 0.0;
    let mut yaw_rate = 0.0;
    let mut lift = 0.0;
    let cycle = |hz: f64| 2.0 * PI * hz * speed * t + phase;
    // Cycle position in [0, 1) for non-sinusoidal periodic motions of period `period` seconds.
    let frac = |period: f64| {
        let x = t * speed / period + phase / (2.0 * PI);
        x - libm::floor(x)
    };
    match kind {
        MotionKind::Idle => {
            let p = cycle(0.25);
            a[0][2] = 0.03 * amp * libm::sin(p);
            a[SPINE1][2] = -0.04 * amp * libm::sin(p);
            a[L_HIP][2] = 0.04 * amp * libm::sin(p);
            a[R_HIP][2] = 0.04 * amp * libm::sin(p);
            a[HEAD][1] = 0.15 * amp * libm::sin(0.7 * p + 1.0);
            a[L_SHOULDER][0] = 0.05 * amp * libm::sin(p + 0.5);
            a[R_SHOULDER][0] = 0.05 * amp * libm::sin(p + 2.0);
        }
        MotionKind::Walk | MotionKind::Run | MotionKind::TurnInPlace => {
            let (hz, hip, knee0, knee, arm, elbow, lean) = match kind {
                MotionKind::Walk => (0.9, 0.42, 0.12, 0.6, 0.35, 0.25, 0.05),
                MotionKind::Run => (1.35, 0.48, 0.3, 1.25, 0.6, 1.35, 0.22),
                _ => (1.1, 0.2, 0.15, 0.5, 0.1, 0.25, 0.03),
            };
            let p = cycle(hz);
            let s = libm::sin(p);
            // Knee flexes most in the swing phase (hip moving forward: cos p > 0 for the left).
            let swing_l = 0.5 + 0.5 * libm::cos(p);
            let swing_r = 0.5 - 0.5 * libm::cos(p);
            a[L_HIP][0] = -hip * amp * s;
            a[R_HIP][0] = hip * amp * s;
            a[L_KNEE][0] = knee0 + knee * amp * swing_l * swing_l;
            a[R_KNEE][0] = knee0 + knee * amp * swing_r * swing_r;
            a[L_ANKLE][0] = 0.2 * amp * libm::sin(p - 0.8);
            a[R_ANKLE][0] = -0.2 * amp * libm::sin(p - 0.8);
            a[L_SHOULDER][0] = arm * amp * s;
            a[R_SHOULDER][0] = -arm * amp * s;
            a[L_ELBOW][1] = -elbow - 0.15 * amp * (1.0 + s);
            a[R_ELBOW][1] = elbow + 0.15 * amp * (1.0 - s);
            a[SPINE1][0] = lean * amp;
            a[SPINE2][1] = 0.08 * amp * s;
            a[0][2] = 0.03 * amp * libm::sin(p);
            let stride = 2.0 * (THIGH + SHIN) * libm::sin(hip * amp);
            match kind {
                MotionKind::Walk => forward = 2.0 * stride * hz * speed,
                MotionKind::Run => {
                    forward = 3.2 * stride * hz * speed;
                    lift = 0.05 * amp * (0.5 - 0.5 * libm::cos(2.0 * p));
                }
                _ => yaw_rate = 1.2 * speed,
            }
        }
        MotionKind::Jump => {
            let f = frac(1.5);
            let crouch = 0.55 * amp * (bump(f, 0.14, 0.14) + bump(f, 0.72, 0.16));
            let flight = bump(f, 0.43, 0.15);
            a[L_HIP][0] = -0.9 * crouch - 0.2 * flight;
            a[R_HIP][0] = -0.9 * crouch - 0.2 * flight;
            a[L_KNEE][0] = 1.7 * crouch + 0.25 * flight;
            a[R_KNEE][0] = 1.7 * crouch + 0.25 * flight;
            a[L_ANKLE][0] = -0.8 * crouch + 0.4 * flight;
            a[R_ANKLE][0] = -0.8 * crouch + 0.4 * flight;
            a[SPINE1][0] = 0.5 * crouch;
            // Arms swing back in the crouch and up in the flight.
            a[L_SHOULDER][0] = 0.6 * crouch - 1.0 * amp * flight;
            a[R_SHOULDER][0] = 0.6 * crouch - 1.0 * amp * flight;
            lift = 0.3 * amp * flight;
        }
        MotionKind::Squat => {
            let c = amp * (0.5 - 0.5 * libm::cos(cycle(0.4)));
            a[L_HIP][0] = -1.3 * c;
            a[R_HIP][0] = -1.3 * c;
            a[L_KNEE][0] = 1.9 * c;
            a[R_KNEE][0] = 1.9 * c;
            a[L_ANKLE][0] = -0.45 * c;
            a[R_ANKLE][0] = -0.45 * c;
            a[SPINE1][0] = 0.35 * c;
            a[L_HIP][2] = 0.15 * c;
            a[R_HIP][2] = -0.15 * c;
            // Arms rise forward to horizontal.
            a[L_SHOULDER][1] = -1.25 * c.min(1.0);
            a[R_SHOULDER][1] = 1.25 * c.min(1.0);
            a[L_SHOULDER][2] = -1.25 * (1.0 - c.min(1.0));
            a[R_SHOULDER][2] = 1.25 * (1.0 - c.min(1.0));
        }
        MotionKind::Wave => {
            let p = cycle(1.6);
            let up = smoothstep(t * speed / 0.6);
            // Right arm raised to the side and twisted so the elbow bends upwards.
            a[R_SHOULDER][2] = 1.25 - 1.55 * up;
            a[R_SHOULDER][0] = -1.3 * up;
            a[R_ELBOW][1] = 0.2 + up * (1.2 + 0.35 * amp * libm::sin(p));
            a[HEAD][1] = -0.2 * up;
            a[SPINE2][2] = 0.06 * up * amp * libm::sin(0.5 * p);
        }
        MotionKind::Reach => {
            let f = frac(3.0);
            for (shoulder, elbow, sign, centre) in
                [(L_SHOULDER, L_ELBOW, 1.0, 0.25), (R_SHOULDER, R_ELBOW, -1.0, 0.75)]
            {
                let c = amp.min(1.15) * bump(f, centre, 0.25);
                a[shoulder][1] = -sign * 1.3 * c;
                a[shoulder][2] = sign * (-1.25 * (1.0 - c) + 0.35 * c);
                a[elbow][1] = -sign * 0.2 * (1.0 - c).max(0.0);
                a[SPINE1][0] += 0.3 * c;
                a[SPINE2][1] += -sign * 0.15 * c;
            }
        }
        MotionKind::Kick => {
            let f = frac(1.8);
            let chamber = bump(f, 0.38, 0.2);
            let extend = bump(f, 0.5, 0.14);
            a[R_HIP][0] = -amp * (0.9 * chamber + 0.6 * extend);
            a[R_KNEE][0] = 1.5 * chamber * (1.0 - extend) + 0.1;
            a[R_ANKLE][0] = 0.4 * extend;
            a[L_KNEE][0] = 0.1 + 0.15 * chamber;
            a[SPINE1][0] = -0.2 * amp * extend;
            a[L_SHOULDER][2] = -1.25 + 0.6 * chamber;
            a[R_SHOULDER][2] = 1.25 - 0.6 * chamber;
            a[L_SHOULDER][0] = -0.3 * chamber;
        }
        MotionKind::Dance => {
            let p = cycle(0.9);
            let s = libm::sin(p);
            let bounce = 0.5 - 0.5 * libm::cos(2.0 * p);
            a[0][2] = 0.1 * amp * s;
            a[SPINE1][2] = -0.12 * amp * s;
            a[SPINE3][2] = -0.08 * amp * s;
            a[L_KNEE][0] = 0.1 + 0.35 * amp * bounce;
            a[R_KNEE][0] = 0.1 + 0.35 * amp * bounce;
            a[L_HIP][0] = -0.15 * amp * bounce;
            a[R_HIP][0] = -0.15 * amp * bounce;
            a[L_SHOULDER][2] = 0.2 + 0.45 * amp * s;
            a[R_SHOULDER][2] = -0.2 + 0.45 * amp * s;
            a[L_ELBOW][1] = -0.9 - 0.3 * amp * libm::cos(p);
            a[R_ELBOW][1] = 0.9 - 0.3 * amp * libm::cos(p);
            a[HEAD][0] = 0.12 * amp * libm::sin(2.0 * p);
            a[L_WRIST][2] = 0.3 * amp * libm::sin(2.0 * p);
            yaw_rate = 0.3 * amp * libm::cos(0.5 * p);
        }
        MotionKind::ArmCircles => {
            let p = cycle(0.8);
            let up = smoothstep(t * speed / 0.7);
            let r = 0.42 * amp.min(1.15);
            a[L_SHOULDER][2] = -1.25 * (1.0 - up) + up * r * libm::sin(p);
            a[L_SHOULDER][1] = up * r * libm::cos(p);
            a[R_SHOULDER][2] = 1.25 * (1.0 - up) - up * r * libm::sin(p);
            a[R_SHOULDER][1] = -up * r * libm::cos(p);
            a[L_ELBOW][1] = -0.1;
            a[R_ELBOW][1] = 0.1;
        }
        MotionKind::SitDown => {
            // Down in the first 30 % of a 5 s cycle, hold, up in the last 30 %.
            let f = frac(5.0);
            let c = smoothstep(f / 0.3) * (1.0 - smoothstep((f - 0.7) / 0.3)) * amp.min(1.1);
            let lean = bump(f, 0.15, 0.15) + bump(f, 0.85, 0.15);
            a[L_HIP][0] = -1.45 * c;
            a[R_HIP][0] = -1.45 * c;
            a[L_KNEE][0] = 1.5 * c;
            a[R_KNEE][0] = 1.5 * c;
            a[SPINE1][0] = 0.15 * c + 0.35 * lean;
            a[L_SHOULDER][0] = -0.5 * c;
            a[R_SHOULDER][0] = -0.5 * c;
            a[L_ELBOW][1] = -0.2 - 0.5 * c;
            a[R_ELBOW][1] = 0.2 + 0.5 * c;
        }
    }
    ClipSample { angles: a, forward, yaw_rate, lift }
}

/// Swaps left and right of a clip sample (mirror about the body's sagittal plane).
fn mirror_sample(s: &ClipSample) -> ClipSample {
    let mut m = *s;
    for (j, &k) in MIRROR_JOINT.iter().enumerate() {
        let v = s.angles[k];
        m.angles[j] = [v[0], -v[1], -v[2]];
    }
    m.yaw_rate = -s.yaw_rate;
    m
}

fn eval_clip(clip: &MotionClip, t: f64) -> ClipSample {
    let mut s =
        clip_sample(clip.kind, t, clip.speed as f64, clip.amplitude as f64, clip.phase as f64);
    if clip.mirror {
        s = mirror_sample(&s);
    }
    s.yaw_rate += clip.turn_rate as f64;
    s
}

/// Evaluates a clip's joint angles at local time `t` without clamping (for tests and tools).
pub fn clip_angles(clip: &MotionClip, t: f32) -> JointAngles {
    let s = eval_clip(clip, t as f64);
    to_f32_angles(&s.angles)
}

fn to_f32_angles(a: &[[f64; 3]; NUM_JOINTS]) -> JointAngles {
    let mut r = [[0.0f32; 3]; NUM_JOINTS];
    for (o, i) in r.iter_mut().zip(a) {
        *o = [i[0] as f32, i[1] as f32, i[2] as f32];
    }
    r
}

/// Draws a list of clips covering at least `seconds`.
pub fn sample_clips(rng: &mut Rng, cfg: &MotionConfig, seconds: f32) -> Vec<MotionClip> {
    let kinds: &[MotionKind] = if cfg.kinds.is_empty() { &MotionKind::ALL } else { &cfg.kinds };
    let mut clips = Vec::new();
    let mut covered = 0.0f32;
    while covered < seconds || clips.is_empty() {
        let kind = kinds[rng.below(kinds.len())];
        let duration = rng.range(cfg.clip_duration).max(0.5);
        let clip = MotionClip {
            kind,
            duration,
            speed: rng.range(cfg.speed),
            amplitude: rng.range(cfg.amplitude),
            phase: rng.uniform(0.0, 2.0 * std::f32::consts::PI),
            mirror: rng.chance(0.5),
            turn_rate: match kind {
                MotionKind::Walk | MotionKind::Run => {
                    rng.uniform(-cfg.max_turn_rate, cfg.max_turn_rate)
                }
                _ => 0.0,
            },
        };
        covered += duration;
        clips.push(clip);
    }
    clips
}

/// Pelvis height offset that keeps the lower foot on the ground for the given leg angles.
fn leg_drop(a: &[[f64; 3]; NUM_JOINTS]) -> f64 {
    let extent = |hip: usize, knee: usize| {
        let h = a[hip][0];
        let k = a[knee][0];
        libm::cos(a[hip][2]) * (THIGH * libm::cos(h) + SHIN * libm::cos(h + k))
    };
    let reach = extent(L_HIP, L_KNEE).max(extent(R_HIP, R_KNEE));
    THIGH + SHIN - reach
}

/// Clamps every angle to [`JOINT_LIMITS`].
pub fn clamp_to_limits(a: &mut JointAngles) {
    for (angles, limits) in a.iter_mut().zip(JOINT_LIMITS.iter()) {
        for (v, &(lo, hi)) in angles.iter_mut().zip(limits.iter()) {
            *v = v.clamp(lo, hi);
        }
    }
}

/// Converts per-joint Euler angles (module docs' convention) to SMPL axis-angle.
pub fn angles_to_pose(a: &JointAngles) -> [f32; POSE_DIM] {
    let mut pose = [0.0f32; POSE_DIM];
    for (j, e) in a.iter().enumerate() {
        let e = [e[0] as f64, e[1] as f64, e[2] as f64];
        let m = if j == 0 {
            rot::mul(&rot::rot_y(e[1]), &rot::mul(&rot::rot_x(e[0]), &rot::rot_z(e[2])))
        } else {
            rot::euler_xyz(e)
        };
        let r = rot::to_axis_angle(&m);
        pose[3 * j..3 * j + 3].copy_from_slice(&[r[0] as f32, r[1] as f32, r[2] as f32]);
    }
    pose
}

/// Synthesises `num_frames` frames at `fps` from a clip list (cross-fading consecutive clips
/// over `transition` seconds), starting at the origin facing `initial_yaw`.
pub fn synthesize(
    clips: &[MotionClip],
    fps: f32,
    transition: f32,
    num_frames: usize,
    initial_yaw: f32,
) -> Vec<MotionFrame> {
    let fps = if fps > 0.0 { fps as f64 } else { 30.0 };
    let dt = 1.0 / fps;
    let blend = (transition as f64).max(1e-3);
    // Clip k starts at starts[k]; it fades in over `blend` seconds.
    let mut starts = Vec::with_capacity(clips.len());
    let mut t0 = 0.0;
    for c in clips {
        starts.push(t0);
        t0 += c.duration.max(0.1) as f64;
    }
    let mut yaw = initial_yaw as f64;
    let (mut x, mut z) = (0.0f64, 0.0f64);
    let mut frames = Vec::with_capacity(num_frames);
    for i in 0..num_frames {
        let t = i as f64 * dt;
        // The latest clip that has started, and the weights of it and its predecessor.
        let k = starts.iter().rposition(|&s| s <= t).unwrap_or(0);
        let mut s = if clips.is_empty() {
            ClipSample { angles: rest_angles(), forward: 0.0, yaw_rate: 0.0, lift: 0.0 }
        } else {
            eval_clip(&clips[k], t - starts[k])
        };
        if k > 0 {
            let w = smoothstep((t - starts[k]) / blend);
            if w < 1.0 {
                let p = eval_clip(&clips[k - 1], t - starts[k - 1]);
                for (a, b) in s.angles.iter_mut().zip(p.angles.iter()) {
                    for (x, y) in a.iter_mut().zip(b) {
                        *x = w * *x + (1.0 - w) * y;
                    }
                }
                s.forward = w * s.forward + (1.0 - w) * p.forward;
                s.yaw_rate = w * s.yaw_rate + (1.0 - w) * p.yaw_rate;
                s.lift = w * s.lift + (1.0 - w) * p.lift;
            }
        }
        if i > 0 {
            yaw += s.yaw_rate * dt;
            x += s.forward * dt * libm::sin(yaw);
            z += s.forward * dt * libm::cos(yaw);
        }
        s.angles[0][1] += yaw;
        let mut angles = to_f32_angles(&s.angles);
        clamp_to_limits(&mut angles);
        let y = -leg_drop(&s.angles) + s.lift;
        frames.push(MotionFrame {
            angles,
            pose: angles_to_pose(&angles),
            transl: [x as f32, y as f32, z as f32],
        });
    }
    frames
}

/// Samples a random motion of `num_frames` frames (clips, then [`synthesize`]).
pub fn sample_motion(rng: &mut Rng, cfg: &MotionConfig, num_frames: usize) -> Vec<MotionFrame> {
    let fps = if cfg.fps > 0.0 { cfg.fps } else { 30.0 };
    let seconds = num_frames as f32 / fps;
    let clips = sample_clips(rng, cfg, seconds);
    let yaw = rng.uniform(-std::f32::consts::PI, std::f32::consts::PI);
    synthesize(&clips, fps, cfg.transition, num_frames, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn within(a: &JointAngles) -> Option<(usize, usize, f32)> {
        for (j, (angles, limits)) in a.iter().zip(JOINT_LIMITS.iter()).enumerate() {
            for (c, (&v, &(lo, hi))) in angles.iter().zip(limits.iter()).enumerate() {
                if !(lo - 1e-6..=hi + 1e-6).contains(&v) {
                    return Some((j, c, v));
                }
            }
        }
        None
    }

    #[test]
    fn clips_are_designed_inside_the_limits() {
        // Without the synthesiser's clamp: every kind, both sides, at the largest design
        // amplitude and speed, over several cycles.
        for kind in MotionKind::ALL {
            for mirror in [false, true] {
                let clip = MotionClip {
                    kind,
                    duration: 10.0,
                    speed: 1.3,
                    amplitude: MAX_DESIGN_AMPLITUDE,
                    phase: 0.7,
                    mirror,
                    turn_rate: 0.0,
                };
                for i in 0..600 {
                    let a = clip_angles(&clip, i as f32 / 60.0);
                    if let Some((j, c, v)) = within(&a) {
                        panic!("{kind:?} mirror={mirror} t={i}: joint {j} angle {c} = {v} out of limits");
                    }
                }
            }
        }
    }

    #[test]
    fn sampled_motions_respect_limits_are_smooth_and_move() {
        let cfg = MotionConfig::default();
        let dt = 1.0 / cfg.fps;
        for seed in 0..6 {
            let mut rng = Rng::new(seed);
            let frames = sample_motion(&mut rng, &cfg, 300);
            assert_eq!(frames.len(), 300);
            let mut total_motion = 0.0;
            for (i, f) in frames.iter().enumerate() {
                assert!(within(&f.angles).is_none(), "seed {seed} frame {i}");
                if i == 0 {
                    continue;
                }
                let p = &frames[i - 1];
                for j in 0..NUM_JOINTS {
                    for c in 0..3 {
                        let d = (f.angles[j][c] - p.angles[j][c]).abs();
                        total_motion += d;
                        // 16 rad/s: a fast running knee; anything faster is a jump in the data.
                        assert!(d <= 16.0 * dt, "seed {seed} frame {i} joint {j}: step {d}");
                        if i >= 2 {
                            let a =
                                f.angles[j][c] - 2.0 * p.angles[j][c] + frames[i - 2].angles[j][c];
                            assert!(
                                a.abs() <= 400.0 * dt * dt,
                                "seed {seed} frame {i} joint {j}: accel {a}"
                            );
                        }
                    }
                }
                let step: f32 =
                    (0..3).map(|c| (f.transl[c] - p.transl[c]).powi(2)).sum::<f32>().sqrt();
                assert!(step <= 6.0 * dt, "root moved {step} m in one frame");
            }
            assert!(total_motion > 10.0, "seed {seed}: motion too still ({total_motion})");
        }
    }

    #[test]
    fn same_seed_same_motion_bytes() {
        let cfg = MotionConfig::default();
        let a = sample_motion(&mut Rng::new(11), &cfg, 120);
        let b = sample_motion(&mut Rng::new(11), &cfg, 120);
        let c = sample_motion(&mut Rng::new(12), &cfg, 120);
        let bytes = |f: &[MotionFrame]| -> Vec<u32> {
            f.iter()
                .flat_map(|m| m.pose.iter().chain(m.transl.iter()).map(|v| v.to_bits()))
                .collect()
        };
        assert_eq!(bytes(&a), bytes(&b));
        assert_ne!(bytes(&a), bytes(&c));
    }

    #[test]
    fn pose_matches_angles_and_walk_moves_forward() {
        let clip = MotionClip {
            kind: MotionKind::Walk,
            duration: 5.0,
            speed: 1.0,
            amplitude: 1.0,
            phase: 0.0,
            mirror: false,
            turn_rate: 0.0,
        };
        let frames = synthesize(&[clip], 30.0, 0.5, 90, 0.0);
        // Facing +z with yaw 0: walking moves along +z about 1.1 m/s.
        let last = frames[89].transl;
        assert!(last[2] > 2.0 && last[2] < 4.5 && last[0].abs() < 0.01, "{last:?}");
        for f in &frames {
            for j in 1..NUM_JOINTS {
                let e = f.angles[j];
                let m = rot::euler_xyz([e[0] as f64, e[1] as f64, e[2] as f64]);
                let r = rot::from_axis_angle([
                    f.pose[3 * j] as f64,
                    f.pose[3 * j + 1] as f64,
                    f.pose[3 * j + 2] as f64,
                ]);
                for (ra, ma) in r.iter().zip(m.iter()) {
                    for (x, y) in ra.iter().zip(ma) {
                        assert!((x - y).abs() < 1e-5);
                    }
                }
            }
        }
        // Sitting lowers the pelvis by about a thigh length.
        let sit = MotionClip { kind: MotionKind::SitDown, phase: 0.0, amplitude: 1.0, ..clip };
        let frames = synthesize(&[sit], 30.0, 0.5, 150, 0.0);
        let lowest = frames.iter().map(|f| f.transl[1]).fold(f32::INFINITY, f32::min);
        assert!(lowest < -0.25 && lowest > -0.5, "{lowest}");
    }
}
