//! The built-in body's rest shape: joint positions, the implicit surface (a smooth union of
//! ellipsoids, tapered capsules and rounded boxes) and the landmark targets.
//!
//! Body frame as SMPL: metres, y up, +x = the subject's left, +z = front. The left half is
//! written out and mirrored, so the body is exactly symmetric about x = 0.

use super::math::{add, dot, lerp, mirror, norm, scale, segment_t, smoothstep, sub, V3};
use mocap_types::NUM_JOINTS;

/// Height of the soles (the feet are cut flat here).
pub(crate) const SOLE_Y: f64 = -1.165;

/// Rest joints, SMPL order. Left-side values; right side is their mirror image.
pub(crate) fn rest_joints() -> [V3; NUM_JOINTS] {
    let l_hip = [0.069, -0.314, 0.023];
    let l_knee = [0.104, -0.699, 0.031];
    let l_ankle = [0.090, -1.093, -0.015];
    let l_foot = [0.119, -1.140, 0.110];
    let l_collar = [0.078, 0.218, -0.003];
    let l_shoulder = [0.166, 0.241, -0.016];
    let l_elbow = [0.418, 0.226, -0.033];
    let l_wrist = [0.668, 0.236, -0.036];
    let l_hand = [0.753, 0.228, -0.040];
    [
        [0.0, -0.223, 0.026], // 0 pelvis
        l_hip,
        mirror(l_hip),
        [0.0, -0.105, -0.012], // 3 spine1
        l_knee,
        mirror(l_knee),
        [0.0, 0.035, -0.002], // 6 spine2
        l_ankle,
        mirror(l_ankle),
        [0.0, 0.095, 0.020], // 9 spine3
        l_foot,
        mirror(l_foot),
        [0.0, 0.300, -0.012], // 12 neck
        l_collar,
        mirror(l_collar),
        [0.0, 0.378, 0.036], // 15 head
        l_shoulder,
        mirror(l_shoulder),
        l_elbow,
        mirror(l_elbow),
        l_wrist,
        mirror(l_wrist),
        l_hand,
        mirror(l_hand),
    ]
}

/// One primitive of the implicit body.
#[derive(Clone, Copy, Debug)]
enum Shape {
    /// Axis-aligned ellipsoid (centre, radii).
    Ellipsoid(V3, V3),
    /// Tapered capsule from `a` (radius `ra`) to `b` (radius `rb`).
    Cone(V3, V3, f64, f64),
    /// Axis-aligned box (centre, half extents) with rounded edges (radius).
    RoundBox(V3, V3, f64),
}

impl Shape {
    fn mirrored(self) -> Self {
        match self {
            Shape::Ellipsoid(c, r) => Shape::Ellipsoid(mirror(c), r),
            Shape::Cone(a, b, ra, rb) => Shape::Cone(mirror(a), mirror(b), ra, rb),
            Shape::RoundBox(c, h, r) => Shape::RoundBox(mirror(c), h, r),
        }
    }

    fn eval(&self, p: V3) -> f64 {
        match *self {
            Shape::Ellipsoid(c, r) => {
                let q = sub(p, c);
                let k0 = norm([q[0] / r[0], q[1] / r[1], q[2] / r[2]]);
                let k1 = norm([q[0] / (r[0] * r[0]), q[1] / (r[1] * r[1]), q[2] / (r[2] * r[2])]);
                if k1 <= 1e-12 {
                    -r[0].min(r[1]).min(r[2])
                } else {
                    k0 * (k0 - 1.0) / k1
                }
            }
            Shape::Cone(a, b, ra, rb) => {
                let t = segment_t(p, a, b);
                norm(sub(p, lerp(a, b, t))) - (ra + (rb - ra) * t)
            }
            Shape::RoundBox(c, h, r) => {
                let q = sub(p, c);
                let q = [q[0].abs() - h[0], q[1].abs() - h[1], q[2].abs() - h[2]];
                let outside = norm([q[0].max(0.0), q[1].max(0.0), q[2].max(0.0)]);
                outside + q[0].max(q[1]).max(q[2]).min(0.0) - r
            }
        }
    }

    /// Bounding sphere and a factor so that `factor * (|p - c| - radius)` is a lower bound.
    fn bound(&self) -> (V3, f64, f64) {
        match *self {
            Shape::Ellipsoid(c, r) => {
                let mx = r[0].max(r[1]).max(r[2]);
                let mn = r[0].min(r[1]).min(r[2]);
                (c, mx, 0.5 * mn / mx)
            }
            Shape::Cone(a, b, ra, rb) => (lerp(a, b, 0.5), 0.5 * norm(sub(b, a)) + ra.max(rb), 1.0),
            Shape::RoundBox(c, h, r) => (c, norm(h) + r, 1.0),
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Prim {
    shape: Shape,
    /// Blend radius of the smooth union with everything before it.
    k: f64,
    centre: V3,
    radius: f64,
    factor: f64,
}

/// The implicit body: negative inside.
pub(crate) struct BodySdf {
    prims: Vec<Prim>,
    /// Shapes smoothly carved out of the union (eye sockets).
    cuts: Vec<Prim>,
}

fn smin(a: f64, b: f64, k: f64) -> f64 {
    if k <= 0.0 {
        return a.min(b);
    }
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

impl BodySdf {
    pub(crate) fn new() -> Self {
        use Shape::{Cone, Ellipsoid, RoundBox};
        // (shape, blend radius, mirrored pair?)
        let parts: Vec<(Shape, f64, bool)> = vec![
            // torso
            (Ellipsoid([0.0, -0.262, 0.0], [0.164, 0.105, 0.112]), 0.0, false),
            (Ellipsoid([0.066, -0.305, -0.045], [0.082, 0.092, 0.075]), 0.04, true),
            (Ellipsoid([0.0, -0.105, 0.012], [0.140, 0.150, 0.102]), 0.06, false),
            (Ellipsoid([0.0, 0.075, 0.0], [0.150, 0.160, 0.104]), 0.06, false),
            (Ellipsoid([0.0, 0.198, -0.012], [0.172, 0.080, 0.092]), 0.05, false),
            (Ellipsoid([0.072, 0.152, 0.040], [0.072, 0.060, 0.058]), 0.03, true),
            (Ellipsoid([0.0, 0.12, -0.05], [0.12, 0.14, 0.06]), 0.05, false),
            // shoulder slope (trapezius) and deltoid
            (Cone([0.0, 0.275, -0.03], [0.150, 0.252, -0.022], 0.055, 0.045), 0.04, true),
            (Ellipsoid([0.178, 0.236, -0.016], [0.062, 0.058, 0.056]), 0.04, true),
            // neck and head
            (Cone([0.0, 0.25, -0.02], [0.0, 0.40, 0.004], 0.058, 0.052), 0.04, false),
            (Ellipsoid([0.0, 0.462, 0.004], [0.078, 0.093, 0.099]), 0.04, false),
            (Ellipsoid([0.0, 0.402, 0.036], [0.060, 0.062, 0.068]), 0.04, false),
            (Cone([0.0, 0.447, 0.093], [0.0, 0.418, 0.112], 0.009, 0.013), 0.015, false),
            (Ellipsoid([0.0, 0.488, 0.07], [0.065, 0.022, 0.03]), 0.02, false),
            (Ellipsoid([0.078, 0.440, -0.004], [0.012, 0.029, 0.018]), 0.012, true),
            // arms
            (Cone([0.166, 0.238, -0.018], [0.418, 0.226, -0.033], 0.050, 0.038), 0.03, true),
            (Ellipsoid([0.290, 0.232, -0.022], [0.100, 0.044, 0.047]), 0.03, true),
            (Cone([0.418, 0.226, -0.033], [0.664, 0.236, -0.036], 0.038, 0.026), 0.02, true),
            (Ellipsoid([0.480, 0.229, -0.032], [0.085, 0.036, 0.042]), 0.03, true),
            // hand: palm, thenar pad, thumb, four fused fingers
            (RoundBox([0.710, 0.231, -0.042], [0.036, 0.005, 0.029], 0.012), 0.02, true),
            (Ellipsoid([0.690, 0.226, -0.004], [0.030, 0.016, 0.024]), 0.015, true),
            (Cone([0.682, 0.224, 0.000], [0.716, 0.218, 0.032], 0.015, 0.012), 0.012, true),
            (Cone([0.716, 0.218, 0.032], [0.752, 0.214, 0.053], 0.011, 0.009), 0.008, true),
            (Cone([0.748, 0.228, -0.014], [0.832, 0.223, -0.012], 0.0105, 0.0088), 0.01, true),
            (Cone([0.748, 0.229, -0.034], [0.843, 0.224, -0.034], 0.0108, 0.009), 0.01, true),
            (Cone([0.746, 0.229, -0.054], [0.834, 0.224, -0.056], 0.0105, 0.0088), 0.01, true),
            (Cone([0.742, 0.228, -0.072], [0.814, 0.223, -0.076], 0.0095, 0.008), 0.01, true),
            // legs
            (Cone([0.076, -0.300, 0.018], [0.104, -0.699, 0.030], 0.092, 0.058), 0.05, true),
            (Ellipsoid([0.097, -0.470, 0.026], [0.072, 0.185, 0.086]), 0.025, true),
            (Ellipsoid([0.104, -0.700, 0.038], [0.047, 0.052, 0.052]), 0.03, true),
            (Cone([0.104, -0.699, 0.030], [0.090, -1.080, -0.016], 0.052, 0.034), 0.03, true),
            (Ellipsoid([0.101, -0.830, -0.026], [0.049, 0.120, 0.052]), 0.03, true),
            (Ellipsoid([0.090, -1.093, -0.016], [0.036, 0.036, 0.040]), 0.02, true),
            // foot: heel, arch, ball and toes
            (Ellipsoid([0.090, -1.132, -0.042], [0.035, 0.040, 0.040]), 0.02, true),
            (Ellipsoid([0.104, -1.140, 0.050], [0.044, 0.032, 0.105]), 0.03, true),
            (Ellipsoid([0.117, -1.147, 0.135], [0.048, 0.020, 0.052]), 0.02, true),
        ];
        let cut_parts: Vec<(Shape, f64, bool)> =
            vec![(Ellipsoid([0.034, 0.458, 0.113], [0.022, 0.017, 0.02]), 0.012, true)];
        let expand = |list: Vec<(Shape, f64, bool)>| {
            let mut prims = Vec::new();
            for (shape, k, pair) in list {
                let mut push = |s: Shape| {
                    let (centre, radius, factor) = s.bound();
                    prims.push(Prim { shape: s, k, centre, radius, factor });
                };
                push(shape);
                if pair {
                    push(shape.mirrored());
                }
            }
            prims
        };
        Self { prims: expand(parts), cuts: expand(cut_parts) }
    }

    /// Signed distance (approximately; exact sign), negative inside the body.
    pub(crate) fn eval(&self, p: V3) -> f64 {
        let mut d = f64::INFINITY;
        for prim in &self.prims {
            // Skip when the lower bound factor * (|p - c| - radius) exceeds d + k: the smooth
            // union could not change d. Compared squared, without a square root.
            let t = (d + prim.k) / prim.factor + prim.radius;
            let q = sub(p, prim.centre);
            if t < 0.0 || dot(q, q) > t * t {
                continue;
            }
            d = smin(d, prim.shape.eval(p), prim.k);
        }
        // Smooth subtraction max(d, -cut): only where the cut is below k - d.
        for cut in &self.cuts {
            let lb = cut.factor * (norm(sub(p, cut.centre)) - cut.radius);
            if lb < cut.k - d {
                d = -smin(-d, cut.shape.eval(p), cut.k);
            }
        }
        // Flat soles: smooth intersection with the half space y >= SOLE_Y.
        let plane = SOLE_Y - p[1];
        -smin(-d, -plane, 0.008)
    }

    /// Gradient by forward differences from the known value `f = eval(p)`.
    fn grad_at(&self, p: V3, f: f64) -> V3 {
        let e = 1e-6;
        std::array::from_fn(|i| {
            let mut a = p;
            a[i] += e;
            (self.eval(a) - f) / e
        })
    }

    /// Moves `p` towards the surface by at most `steps` Newton steps along the gradient.
    pub(crate) fn project(&self, mut p: V3, steps: usize) -> V3 {
        for _ in 0..steps {
            let f = self.eval(p);
            if f.abs() < 1e-7 {
                break;
            }
            let g = self.grad_at(p, f);
            let g2 = dot(g, g);
            if g2 < 1e-12 {
                break;
            }
            p = sub(p, scale(g, f / g2));
        }
        p
    }
}

/// Desired relative edge length at `p` (1 on the trunk, finer on hands, face and feet).
pub(crate) fn sizing(p: V3) -> f64 {
    let hand = smoothstep(0.60, 0.68, p[0].abs());
    let head = smoothstep(0.33, 0.40, p[1]);
    let face = head * smoothstep(0.02, 0.08, p[2]);
    let foot = smoothstep(-1.0, -1.08, p[1]);
    1.0 - 0.55 * hand - 0.3 * head - 0.15 * face - 0.35 * foot
}

/// The extra keypoints of smplx's SMPL layout: (vertex id in SMPL's numbering, name, target
/// point on or near the built-in surface). The nearest vertex is given that id.
pub(crate) fn landmark_targets() -> Vec<(usize, &'static str, V3)> {
    let l_eye = [0.033, 0.455, 0.094];
    let l_ear = [0.092, 0.440, -0.004];
    let l_big_toe = [0.096, -1.150, 0.190];
    let l_small_toe = [0.150, -1.155, 0.150];
    let l_heel = [0.090, -1.165, -0.080];
    let l_thumb = [0.764, 0.213, 0.060];
    let l_index = [0.843, 0.223, -0.012];
    let l_middle = [0.854, 0.224, -0.034];
    let l_ring = [0.844, 0.224, -0.056];
    let l_pinky = [0.823, 0.223, -0.076];
    vec![
        (332, "nose", [0.0, 0.418, 0.130]),
        (6260, "right_eye", mirror(l_eye)),
        (2800, "left_eye", l_eye),
        (4071, "right_ear", mirror(l_ear)),
        (583, "left_ear", l_ear),
        (3216, "left_big_toe", l_big_toe),
        (3226, "left_small_toe", l_small_toe),
        (3387, "left_heel", l_heel),
        (6617, "right_big_toe", mirror(l_big_toe)),
        (6624, "right_small_toe", mirror(l_small_toe)),
        (6787, "right_heel", mirror(l_heel)),
        (2746, "left_thumb", l_thumb),
        (2319, "left_index", l_index),
        (2445, "left_middle", l_middle),
        (2556, "left_ring", l_ring),
        (2673, "left_pinky", l_pinky),
        (6191, "right_thumb", mirror(l_thumb)),
        (5782, "right_index", mirror(l_index)),
        (5905, "right_middle", mirror(l_middle)),
        (6016, "right_ring", mirror(l_ring)),
        (6133, "right_pinky", mirror(l_pinky)),
    ]
}

/// Axis-aligned bounds of the body, with a margin.
pub(crate) fn bounds() -> (V3, V3) {
    let m = 0.03;
    (add([-0.86, SOLE_Y, -0.13], [-m, -m, -m]), add([0.86, 0.56, 0.21], [m, m, m]))
}
