//! The output head: raw network outputs `z` to body and camera parameters, its vjp, and the
//! supervised loss.
//!
//! Raw layout per sample: `[pose 69 (axis-angle) or 138 (6D) | betas 10 | angles 3 (bounded),
//! 6 (sin0, cos0, sin1, ..) or 6 (the rotation's two columns) | tx, ty | log focal]`.

use serde::{Deserialize, Serialize};

use crate::config::{AngleForm, OutputScaling, PoseForm};
use mocap_camera::rotation::{euler_vjp, matrix_to_euler, matrix_to_euler_vjp};

/// Body pose values: 23 joints in axis-angle.
pub const BODY_POSE_DIM: usize = 69;
/// Shape coefficients.
pub const NUM_BETAS: usize = 10;

/// The parameters predicted for one sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Body pose of the 23 non-root joints, axis-angle, radians (69 values, SMPL joint order).
    pub pose: Vec<f32>,
    /// Shape coefficients (10).
    pub betas: Vec<f32>,
    /// Camera angles (a, b, c) of `R = Rx(a) Ry(b) Rz(c)`, radians.
    pub angles: [f32; 3],
    /// Camera translation (tx, ty), metres.
    pub trans: [f32; 2],
    /// Focal length, pixels.
    pub focal: f32,
    /// In a gradient ([`PredictionGrad`]) only: d loss / d R (row-major) of the rotation
    /// `R = Rx(a) Ry(b) Rz(c)`, for a loss defined on the matrix rather than on the angles (the
    /// projection, a chordal distance). The head chains it into its own rotation outputs, so
    /// a 6D head ([`crate::AngleForm::Rot6d`]) never meets the angles' gimbal; for the angle
    /// forms it adds `euler_vjp(angles, rotation_grad)` to `angles`. Zero in a prediction and
    /// not serialised.
    #[serde(skip)]
    pub rotation_grad: [[f32; 3]; 3],
}

impl Prediction {
    /// All-zero pose, betas, angles and translation with the given focal length.
    pub fn zeros(focal: f32) -> Self {
        Self {
            pose: vec![0.0; BODY_POSE_DIM],
            betas: vec![0.0; NUM_BETAS],
            angles: [0.0; 3],
            trans: [0.0; 2],
            focal,
            rotation_grad: [[0.0; 3]; 3],
        }
    }

    /// Moves [`Prediction::rotation_grad`] of this gradient into `angles` by the chain rule
    /// through `R(angles)` (for predictors whose rotation is the three angles themselves).
    ///
    /// ```
    /// use mocap_net::Prediction;
    /// let mut g = Prediction::zeros(0.0);
    /// g.rotation_grad[0][2] = 1.0; // loss = R[0][2] = sin b
    /// g.fold_rotation_grad([0.3, 0.4, -1.0]);
    /// assert!((g.angles[1] - 0.4f32.cos()).abs() < 1e-6 && g.rotation_grad == [[0.0; 3]; 3]);
    /// ```
    pub fn fold_rotation_grad(&mut self, angles: [f32; 3]) {
        let d = euler_vjp(angles, &self.rotation_grad);
        (0..3).for_each(|k| self.angles[k] += d[k]);
        self.rotation_grad = [[0.0; 3]; 3];
    }
}

/// d loss / d [`Prediction`] for one sample (same layout; `focal` is d loss / d focal, and
/// [`Prediction::rotation_grad`] carries a gradient with respect to the rotation matrix).
pub type PredictionGrad = Prediction;

/// Weights of the supervised loss terms (each a mean of squared errors over its values; focal
/// is compared as `ln f`, angles after wrapping the difference into (-pi, pi]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisionWeights {
    /// Body pose.
    pub pose: f32,
    /// Shape.
    pub betas: f32,
    /// Camera angles.
    pub angles: f32,
    /// Translation.
    pub trans: f32,
    /// Log focal length.
    pub focal: f32,
}

impl Default for SupervisionWeights {
    fn default() -> Self {
        Self { pose: 1.0, betas: 1.0, angles: 1.0, trans: 1.0, focal: 1.0 }
    }
}

/// Number of raw outputs for a scaling.
pub(crate) fn raw_len(s: &OutputScaling) -> usize {
    let angles = match s.angles {
        AngleForm::Bounded { .. } => 3,
        AngleForm::SinCos | AngleForm::Rot6d => 6,
    };
    pose_raw_len(s) + NUM_BETAS + angles + 3
}

/// Raw pose outputs for a scaling.
fn pose_raw_len(s: &OutputScaling) -> usize {
    match s.pose_form {
        PoseForm::AxisAngle => BODY_POSE_DIM,
        PoseForm::Rot6d => 2 * BODY_POSE_DIM,
    }
}

type V3 = [f32; 3];

fn dot3(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn axpy(a: f32, x: V3, y: V3) -> V3 {
    [a * x[0] + y[0], a * x[1] + y[1], a * x[2] + y[2]]
}
fn scale3(a: f32, x: V3) -> V3 {
    [a * x[0], a * x[1], a * x[2]]
}

/// Intermediate values of one joint's 6D -> rotation -> axis-angle map.
struct Rot6dFwd {
    gs: GramSchmidt,
    /// Antisymmetric part (R21 - R12, R02 - R20, R10 - R01).
    w: V3,
    /// (trace - 1) / 2.
    c: f32,
    theta: f32,
}

/// Gram-Schmidt of two vectors: the rotation with columns `b1 = a1 / |a1|`, `b2` (the part of
/// `a2` orthogonal to `b1`, normalised) and `b3 = b1 x b2`, with what its vjp needs.
struct GramSchmidt {
    a2: V3,
    /// The columns b1, b2, b3.
    b: [V3; 3],
    n1: f32,
    n2: f32,
    d: f32,
}

impl GramSchmidt {
    fn new(a1: V3, a2: V3) -> Self {
        let n1 = dot3(a1, a1).sqrt().max(1e-8);
        let b1 = scale3(1.0 / n1, a1);
        let d = dot3(b1, a2);
        let u = axpy(-d, b1, a2);
        let n2 = dot3(u, u).sqrt().max(1e-8);
        let b2 = scale3(1.0 / n2, u);
        Self { a2, b: [b1, b2, cross(b1, b2)], n1, n2, d }
    }

    /// The rotation, row-major: `R[i][j] = b_j[i]`.
    fn matrix(&self) -> [[f32; 3]; 3] {
        let b = &self.b;
        [0, 1, 2].map(|i| [b[0][i], b[1][i], b[2][i]])
    }

    /// d loss / d (a1, a2) from d loss / d columns (`gb[j]` = d loss / d b_j).
    fn vjp(&self, gb: &[V3; 3]) -> (V3, V3) {
        let [b1, b2, _] = self.b;
        // b3 = b1 x b2
        let gb1 = axpy(1.0, cross(b2, gb[2]), gb[0]);
        let gb2 = axpy(1.0, cross(gb[2], b1), gb[1]);
        // b2 = u / n2
        let gu = scale3(1.0 / self.n2, axpy(-dot3(b2, gb2), b2, gb2));
        // u = a2 - (b1 . a2) b1
        let b1_gu = dot3(b1, gu);
        let ga2 = axpy(-b1_gu, b1, gu);
        let gb1 = axpy(-b1_gu, self.a2, axpy(-self.d, gu, gb1));
        // b1 = a1 / n1
        let ga1 = scale3(1.0 / self.n1, axpy(-dot3(b1, gb1), b1, gb1));
        (ga1, ga2)
    }
}

/// The camera rotation of the 6D form ([`AngleForm::Rot6d`]): `z = 0` is `diag(1, -1, -1)`.
fn camera_rot6d(z: &[f32]) -> GramSchmidt {
    GramSchmidt::new([1.0 + z[0], z[1], z[2]], [z[3], -1.0 + z[4], z[5]])
}

fn rot6d_forward(z: &[f32], scale: f32) -> (V3, Rot6dFwd) {
    let a1 = [1.0 + scale * z[0], scale * z[1], scale * z[2]];
    let a2 = [scale * z[3], 1.0 + scale * z[4], scale * z[5]];
    let gs = GramSchmidt::new(a1, a2);
    let m = gs.matrix();
    let r = |i: usize, j: usize| m[i][j];
    let w = [r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1)];
    let c = 0.5 * (r(0, 0) + r(1, 1) + r(2, 2) - 1.0);
    let m = dot3(w, w).sqrt();
    let theta = (0.5 * m).atan2(c);
    let k = if m > 1e-6 { theta / m } else { 0.5 / c.max(1e-6) };
    let aa = scale3(k, w);
    (aa, Rot6dFwd { gs, w, c, theta })
}

/// vjp of [`rot6d_forward`]: d loss / d z (6 values) from d loss / d axis-angle.
fn rot6d_vjp(f: &Rot6dFwd, g: V3, scale: f32, dz: &mut [f32]) {
    let w = f.w;
    let m = dot3(w, w).sqrt();
    let (s, c) = (0.5 * m, f.c);
    let r2 = (s * s + c * c).max(1e-12);
    let gw_dot = dot3(g, w);
    // r = (theta / m) w with theta = atan2(m / 2, c).
    let (k, t2) = if m > 1e-6 {
        let dtheta_dm = 0.5 * c / r2;
        (f.theta / m, (dtheta_dm / m - f.theta / (m * m)) / m)
    } else {
        let cc = c.max(1e-6);
        (0.5 / cc, -1.0 / (12.0 * cc * cc * cc))
    };
    let gw = axpy(gw_dot * t2, w, scale3(k, g));
    let gc = if m > 1e-6 { gw_dot / m * (-s / r2) } else { -gw_dot / (2.0 * r2) };
    // d loss / d R[i][j] -> per column: gb[j][i].
    let mut gb = [[0.0f32; 3]; 3];
    gb[1][2] += gw[0]; // R21
    gb[2][1] -= gw[0]; // R12
    gb[2][0] += gw[1]; // R02
    gb[0][2] -= gw[1]; // R20
    gb[0][1] += gw[2]; // R10
    gb[1][0] -= gw[2]; // R01
    for (j, col) in gb.iter_mut().enumerate() {
        col[j] += 0.5 * gc;
    }
    let (ga1, ga2) = f.gs.vjp(&gb);
    for i in 0..3 {
        dz[i] = scale * ga1[i];
        dz[3 + i] = scale * ga2[i];
    }
}

/// Decodes one sample's raw outputs.
pub(crate) fn decode(s: &OutputScaling, z: &[f32]) -> Prediction {
    let pose = match s.pose_form {
        PoseForm::AxisAngle => z[..BODY_POSE_DIM].iter().map(|v| v * s.pose).collect(),
        PoseForm::Rot6d => z[..2 * BODY_POSE_DIM]
            .chunks_exact(6)
            .flat_map(|j| rot6d_forward(j, s.pose).0)
            .collect(),
    };
    let mut o = pose_raw_len(s);
    let betas = z[o..o + NUM_BETAS].iter().map(|v| v * s.betas).collect();
    o += NUM_BETAS;
    let mut angles = [0.0f32; 3];
    match s.angles {
        AngleForm::Bounded { max } => {
            for i in 0..3 {
                angles[i] = max[i] * z[o + i].tanh();
            }
            o += 3;
        }
        AngleForm::SinCos => {
            for (i, a) in angles.iter_mut().enumerate() {
                *a = z[o + 2 * i].atan2(z[o + 2 * i + 1]);
            }
            o += 6;
        }
        AngleForm::Rot6d => {
            angles = matrix_to_euler(&camera_rot6d(&z[o..o + 6]).matrix());
            o += 6;
        }
    }
    let trans = [z[o] * s.trans, z[o + 1] * s.trans];
    let focal = s.focal_nominal * (s.focal_log_scale * z[o + 2]).exp();
    Prediction { pose, betas, angles, trans, focal, rotation_grad: [[0.0; 3]; 3] }
}

/// vjp of [`decode`]: writes d loss / d z for one sample given d loss / d prediction.
pub(crate) fn decode_vjp(s: &OutputScaling, z: &[f32], g: &PredictionGrad, dz: &mut [f32]) {
    match s.pose_form {
        PoseForm::AxisAngle => {
            for (d, v) in dz[..BODY_POSE_DIM].iter_mut().zip(&g.pose) {
                *d = v * s.pose;
            }
        }
        PoseForm::Rot6d => {
            for (j, (dzj, zj)) in dz[..2 * BODY_POSE_DIM]
                .chunks_exact_mut(6)
                .zip(z[..2 * BODY_POSE_DIM].chunks_exact(6))
                .enumerate()
            {
                let (_, f) = rot6d_forward(zj, s.pose);
                let gj = [g.pose[3 * j], g.pose[3 * j + 1], g.pose[3 * j + 2]];
                rot6d_vjp(&f, gj, s.pose, dzj);
            }
        }
    }
    let mut o = pose_raw_len(s);
    for (d, v) in dz[o..o + NUM_BETAS].iter_mut().zip(&g.betas) {
        *d = v * s.betas;
    }
    o += NUM_BETAS;
    // The angle forms take the matrix gradient through R(angles); the 6D form takes the angle
    // gradient through the angles' read-out of its matrix.
    let euler_grad = |angles: [f32; 3]| {
        let d = euler_vjp(angles, &g.rotation_grad);
        [0, 1, 2].map(|k| g.angles[k] + d[k])
    };
    match s.angles {
        AngleForm::Bounded { max } => {
            let angles = [0, 1, 2].map(|i| max[i] * z[o + i].tanh());
            let ga = euler_grad(angles);
            for i in 0..3 {
                let t = z[o + i].tanh();
                dz[o + i] = ga[i] * max[i] * (1.0 - t * t);
            }
            o += 3;
        }
        AngleForm::SinCos => {
            let angles = [0, 1, 2].map(|i| z[o + 2 * i].atan2(z[o + 2 * i + 1]));
            let ga = euler_grad(angles);
            for i in 0..3 {
                let (sn, cs) = (z[o + 2 * i], z[o + 2 * i + 1]);
                let r2 = (sn * sn + cs * cs).max(1e-12);
                dz[o + 2 * i] = ga[i] * cs / r2;
                dz[o + 2 * i + 1] = -ga[i] * sn / r2;
            }
            o += 6;
        }
        AngleForm::Rot6d => {
            let gs = camera_rot6d(&z[o..o + 6]);
            let m = gs.matrix();
            let from_angles = matrix_to_euler_vjp(&m, g.angles);
            // d loss / d R[i][j] is d loss / d (column j)[i].
            let gb =
                [0, 1, 2].map(|j| [0, 1, 2].map(|i| g.rotation_grad[i][j] + from_angles[i][j]));
            let (ga1, ga2) = gs.vjp(&gb);
            dz[o..o + 3].copy_from_slice(&ga1);
            dz[o + 3..o + 6].copy_from_slice(&ga2);
            o += 6;
        }
    }
    dz[o] = g.trans[0] * s.trans;
    dz[o + 1] = g.trans[1] * s.trans;
    let f = s.focal_nominal * (s.focal_log_scale * z[o + 2]).exp();
    dz[o + 2] = g.focal * f * s.focal_log_scale;
}

/// Wraps an angle difference into (-pi, pi].
fn wrap(d: f32) -> f32 {
    d.sin().atan2(d.cos())
}

/// Supervised loss of one sample and its gradient with respect to the prediction.
pub(crate) fn supervised_loss(
    w: &SupervisionWeights,
    p: &Prediction,
    t: &Prediction,
) -> (f64, PredictionGrad) {
    let mut g = Prediction::zeros(0.0);
    let mut loss = 0.0f64;
    let mut sq = |wt: f32, pv: &[f32], tv: &[f32], gv: &mut [f32], wrapped: bool| {
        let n = pv.len() as f32;
        for ((a, b), gg) in pv.iter().zip(tv).zip(gv.iter_mut()) {
            let d = if wrapped { wrap(a - b) } else { a - b };
            loss += (wt * d * d / n) as f64;
            *gg = 2.0 * wt * d / n;
        }
    };
    sq(w.pose, &p.pose, &t.pose, &mut g.pose, false);
    sq(w.betas, &p.betas, &t.betas, &mut g.betas, false);
    sq(w.angles, &p.angles, &t.angles, &mut g.angles, true);
    sq(w.trans, &p.trans, &t.trans, &mut g.trans, false);
    let d = p.focal.ln() - t.focal.max(f32::MIN_POSITIVE).ln();
    loss += (w.focal * d * d) as f64;
    g.focal = 2.0 * w.focal * d / p.focal;
    (loss, g)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd_check(s: &OutputScaling) {
        let n = raw_len(s);
        let z: Vec<f32> = (0..n).map(|i| ((i * 37 % 17) as f32 / 17.0 - 0.5) * 1.5).collect();
        // A fixed random-ish upstream gradient: loss = sum(g . decode(z)).
        let mut g = Prediction::zeros(0.3);
        for (i, v) in g.pose.iter_mut().enumerate() {
            *v = ((i * 13 % 7) as f32 - 3.0) / 3.0;
        }
        for (i, v) in g.betas.iter_mut().enumerate() {
            *v = 0.1 * i as f32 - 0.4;
        }
        g.angles = [0.7, -0.2, 0.4];
        g.trans = [-0.5, 0.9];
        g.rotation_grad = [[0.3, -0.8, 0.1], [0.5, 0.2, -0.6], [-0.4, 0.9, 0.7]];
        let lin = |z: &[f64]| -> f64 {
            let zf: Vec<f32> = z.iter().map(|v| *v as f32).collect();
            let p = decode(s, &zf);
            let r = mocap_camera::euler_to_matrix(p.angles.map(f64::from));
            let mut acc: f64 = r
                .iter()
                .flatten()
                .zip(g.rotation_grad.iter().flatten())
                .map(|(a, b)| a * f64::from(*b))
                .sum();
            for (a, b) in p.pose.iter().zip(&g.pose) {
                acc += (*a as f64) * (*b as f64);
            }
            for (a, b) in p.betas.iter().zip(&g.betas) {
                acc += (*a as f64) * (*b as f64);
            }
            for i in 0..3 {
                acc += p.angles[i] as f64 * g.angles[i] as f64;
            }
            for i in 0..2 {
                acc += p.trans[i] as f64 * g.trans[i] as f64;
            }
            acc + p.focal as f64 * g.focal as f64
        };
        let mut dz = vec![0.0f32; n];
        decode_vjp(s, &z, &g, &mut dz);
        let z64: Vec<f64> = z.iter().map(|v| *v as f64).collect();
        for i in 0..n {
            let h = 1e-3;
            let (mut a, mut b) = (z64.clone(), z64.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (lin(&a) - lin(&b)) / (2.0 * h);
            let tol = 3e-3 * fd.abs().max(1.0);
            assert!((fd - dz[i] as f64).abs() < tol, "raw {i}: fd {fd} vjp {}", dz[i]);
        }
    }

    #[test]
    fn decode_vjp_matches_finite_differences() {
        fd_check(&OutputScaling::default());
        fd_check(&OutputScaling {
            pose_form: PoseForm::Rot6d,
            pose: 0.7,
            ..OutputScaling::default()
        });
        fd_check(&OutputScaling {
            angles: AngleForm::SinCos,
            pose: 0.5,
            betas: 2.0,
            trans: 0.3,
            ..OutputScaling::default()
        });
        fd_check(&OutputScaling { angles: AngleForm::Rot6d, ..OutputScaling::default() });
    }

    /// The 6D camera rotation: `z = 0` is an upright body facing the camera, and at the Euler
    /// gimbal (a body seen side-on, `b = pi/2`) a matrix gradient still reaches the outputs
    /// exactly (d / d z of `sum G . R(z)` against central differences).
    #[test]
    fn rot6d_camera_rotation_is_upright_at_zero_and_smooth_at_the_gimbal() {
        let s = OutputScaling { angles: AngleForm::Rot6d, ..OutputScaling::default() };
        let n = raw_len(&s);
        let o = BODY_POSE_DIM + NUM_BETAS;
        let p = decode(&s, &vec![0.0; n]);
        assert!((p.angles[0].abs() - std::f32::consts::PI).abs() < 1e-6, "{:?}", p.angles);
        assert!(p.angles[1].abs() < 1e-6 && p.angles[2].abs() < 1e-6, "{:?}", p.angles);
        // Side-on: R = Rx(pi) Ry(pi/2), columns b1 = (0, 0, 1), b2 = (0, -1, 0).
        let mut z = vec![0.0f32; n];
        z[o..o + 6].copy_from_slice(&[-1.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        let p = decode(&s, &z);
        assert!((p.angles[1] - std::f32::consts::FRAC_PI_2).abs() < 1e-3, "{:?}", p.angles);
        let mut g = Prediction::zeros(0.0);
        g.rotation_grad = [[0.3, -0.8, 0.1], [0.5, 0.2, -0.6], [-0.4, 0.9, 0.7]];
        let mut dz = vec![0.0f32; n];
        decode_vjp(&s, &z, &g, &mut dz);
        let lin = |z: &[f32]| -> f64 {
            let m = camera_rot6d(&z[o..o + 6]).matrix();
            (0..9)
                .map(|k| f64::from(m[k / 3][k % 3]) * f64::from(g.rotation_grad[k / 3][k % 3]))
                .sum()
        };
        for k in o..o + 6 {
            let h = 1e-3;
            let (mut a, mut b) = (z.clone(), z.clone());
            a[k] += h;
            b[k] -= h;
            let fd = (lin(&a) - lin(&b)) / (2.0 * f64::from(h));
            assert!(
                dz[k].is_finite() && (fd - f64::from(dz[k])).abs() < 2e-3,
                "{k}: {fd} {}",
                dz[k]
            );
        }
    }

    /// Rodrigues' formula in f64.
    fn rotation(aa: [f64; 3]) -> [[f64; 3]; 3] {
        let t = (aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2]).sqrt();
        let k = aa.map(|v| v / t);
        let (s, c) = (t.sin(), t.cos());
        let mut r = [[0.0; 3]; 3];
        let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
        for i in 0..3 {
            for j in 0..3 {
                let kk: f64 = (0..3).map(|l| kx[i][l] * kx[l][j]).sum();
                r[i][j] = f64::from(u8::from(i == j)) + s * kx[i][j] + (1.0 - c) * kk;
            }
        }
        r
    }

    #[test]
    fn rot6d_recovers_the_rotation_of_its_two_columns() {
        for aa in [[0.3f64, -0.5, 0.2], [1.2, 0.4, -0.9], [0.0, 2.5, 0.1], [1e-4, 0.0, 0.0]] {
            let r = rotation(aa);
            // z such that a1, a2 are the first two columns (scaled by 1.7, then skewed a2).
            let a1 = [1.7 * r[0][0], 1.7 * r[1][0], 1.7 * r[2][0]];
            let a2 = [
                0.8 * r[0][1] + 0.3 * a1[0],
                0.8 * r[1][1] + 0.3 * a1[1],
                0.8 * r[2][1] + 0.3 * a1[2],
            ];
            let z = [a1[0] - 1.0, a1[1], a1[2], a2[0], a2[1] - 1.0, a2[2]].map(|v| v as f32);
            let (got, _) = rot6d_forward(&z, 1.0);
            for i in 0..3 {
                assert!((got[i] as f64 - aa[i]).abs() < 1e-4, "{aa:?} -> {got:?}");
            }
        }
        let (id, _) = rot6d_forward(&[0.0; 6], 1.0);
        assert_eq!(id, [0.0; 3]);
    }

    #[test]
    fn decode_zero_gives_nominal_focal() {
        let s = OutputScaling::default();
        let p = decode(&s, &vec![0.0; raw_len(&s)]);
        assert_eq!(p.focal, s.focal_nominal);
        assert_eq!(p.angles, [0.0; 3]);
    }

    #[test]
    fn supervised_loss_gradient_matches_finite_differences() {
        let w = SupervisionWeights { pose: 0.5, focal: 2.0, ..Default::default() };
        let mut p = Prediction::zeros(480.0);
        let mut t = Prediction::zeros(520.0);
        for i in 0..BODY_POSE_DIM {
            p.pose[i] = (i as f32 * 0.1).sin();
            t.pose[i] = (i as f32 * 0.07).cos();
        }
        p.angles = [3.0, 0.2, -1.0];
        t.angles = [-3.0, 0.1, 0.5]; // wraps: the difference 6 - 2 pi is small
        let (l0, g) = supervised_loss(&w, &p, &t);
        assert!(l0 > 0.0);
        let h = 1e-2f32;
        let mut pa = p.clone();
        pa.angles[0] += h;
        let mut pb = p.clone();
        pb.angles[0] -= h;
        let fd =
            (supervised_loss(&w, &pa, &t).0 - supervised_loss(&w, &pb, &t).0) / (2.0 * h as f64);
        assert!((fd - g.angles[0] as f64).abs() < 1e-3, "{fd} {}", g.angles[0]);
        let mut pa = p.clone();
        pa.focal += 0.5;
        let mut pb = p.clone();
        pb.focal -= 0.5;
        let fd = (supervised_loss(&w, &pa, &t).0 - supervised_loss(&w, &pb, &t).0) / 1.0;
        assert!((fd - g.focal as f64).abs() < 1e-5, "{fd} {}", g.focal);
        let mut pa = p.clone();
        pa.pose[5] += h;
        let mut pb = p.clone();
        pb.pose[5] -= h;
        let fd =
            (supervised_loss(&w, &pa, &t).0 - supervised_loss(&w, &pb, &t).0) / (2.0 * h as f64);
        assert!((fd - g.pose[5] as f64).abs() < 1e-4, "{fd} {}", g.pose[5]);
    }
}
