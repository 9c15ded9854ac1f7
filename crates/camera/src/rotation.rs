//! Rotation conversions: Euler angles `R = Rx(a) Ry(b) Rz(c)` <-> matrix <-> axis-angle.
//!
//! Matrices are row-major `[[f; 3]; 3]` (`m[row][col]`) and act on column vectors (`y = M x`).
//!
//! # The gimbal case
//! With `R = Rx(a) Ry(b) Rz(c)`, the entry `R[0][2] = sin b`. [`matrix_to_euler`] returns
//! `b = asin(R[0][2])` in `[-pi/2, pi/2]` and `a, c` in `(-pi, pi]`. When `|cos b|` is below
//! [`GIMBAL_EPS`] (`b = +-pi/2`), only `a + c` (for `b = pi/2`) or `a - c` (for `b = -pi/2`) is
//! determined by the matrix; the function then returns `c = 0` and puts the whole in-plane
//! rotation into `a`. The matrix round-trip is still exact; the angle round-trip is not (and
//! cannot be) there.

use crate::real::Real;

/// A row-major 3x3 matrix.
pub type Mat3<T = f32> = [[T; 3]; 3];

/// `|cos b|` below which [`matrix_to_euler`] treats a matrix as gimbal-locked.
pub const GIMBAL_EPS: f64 = 1e-9;

/// `Rx(a)`, `Ry(b)`, `Rz(c)` and their derivatives with respect to their angle.
pub(crate) struct EulerFactors<T> {
    pub rx: Mat3<T>,
    pub ry: Mat3<T>,
    pub rz: Mat3<T>,
    pub drx: Mat3<T>,
    pub dry: Mat3<T>,
    pub drz: Mat3<T>,
}

impl<T: Real> EulerFactors<T> {
    pub fn new(angles: [T; 3]) -> Self {
        let (z, o) = (T::ZERO, T::ONE);
        let (sa, ca) = (angles[0].sin(), angles[0].cos());
        let (sb, cb) = (angles[1].sin(), angles[1].cos());
        let (sc, cc) = (angles[2].sin(), angles[2].cos());
        Self {
            rx: [[o, z, z], [z, ca, -sa], [z, sa, ca]],
            ry: [[cb, z, sb], [z, o, z], [-sb, z, cb]],
            rz: [[cc, -sc, z], [sc, cc, z], [z, z, o]],
            drx: [[z, z, z], [z, -sa, -ca], [z, ca, -sa]],
            dry: [[-sb, z, cb], [z, z, z], [-cb, z, -sb]],
            drz: [[-sc, -cc, z], [cc, -sc, z], [z, z, z]],
        }
    }

    /// `R = Rx Ry Rz`.
    pub fn matrix(&self) -> Mat3<T> {
        matmul(&self.rx, &matmul(&self.ry, &self.rz))
    }

    /// `dR/da`, `dR/db`, `dR/dc`.
    pub fn derivatives(&self) -> [Mat3<T>; 3] {
        [
            matmul(&self.drx, &matmul(&self.ry, &self.rz)),
            matmul(&self.rx, &matmul(&self.dry, &self.rz)),
            matmul(&self.rx, &matmul(&self.ry, &self.drz)),
        ]
    }
}

/// `A B` for 3x3 matrices.
pub fn matmul<T: Real>(a: &Mat3<T>, b: &Mat3<T>) -> Mat3<T> {
    let mut m = [[T::ZERO; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    m
}

/// `M x`.
pub fn mat_vec<T: Real>(m: &Mat3<T>, x: [T; 3]) -> [T; 3] {
    [
        m[0][0] * x[0] + m[0][1] * x[1] + m[0][2] * x[2],
        m[1][0] * x[0] + m[1][1] * x[1] + m[1][2] * x[2],
        m[2][0] * x[0] + m[2][1] * x[1] + m[2][2] * x[2],
    ]
}

/// The transpose of `m`.
pub fn transpose<T: Real>(m: &Mat3<T>) -> Mat3<T> {
    let mut t = *m;
    for (i, row) in t.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = m[j][i];
        }
    }
    t
}

/// `R = Rx(a) Ry(b) Rz(c)` for `angles = [a, b, c]` (radians).
pub fn euler_to_matrix<T: Real>(angles: [T; 3]) -> Mat3<T> {
    EulerFactors::new(angles).matrix()
}

/// Chains a gradient with respect to the matrix `R = Rx(a) Ry(b) Rz(c)` through the Euler
/// angles: given `grad_r[i][j] = d loss / d R[i][j]`, returns `d loss / d [a, b, c]`.
///
/// ```
/// use mocap_camera::rotation::{euler_to_matrix, euler_vjp};
/// // loss = R[0][2] = sin b: d loss / d b = cos b, the other two are 0.
/// let mut g = [[0.0f64; 3]; 3];
/// g[0][2] = 1.0;
/// let d = euler_vjp([0.3, 0.4, -1.0], &g);
/// assert!((d[1] - 0.4f64.cos()).abs() < 1e-12 && d[0].abs() < 1e-12 && d[2].abs() < 1e-12);
/// ```
pub fn euler_vjp<T: Real>(angles: [T; 3], grad_r: &Mat3<T>) -> [T; 3] {
    let d = EulerFactors::new(angles).derivatives();
    let mut g = [T::ZERO; 3];
    for (k, dk) in d.iter().enumerate() {
        for i in 0..3 {
            for j in 0..3 {
                g[k] += grad_r[i][j] * dk[i][j];
            }
        }
    }
    g
}

/// The squared chordal (Frobenius) distance `|R(angles) - target|^2` between the rotation of
/// Euler angles and a target rotation, with its gradient with respect to the angles.
///
/// For rotations it equals `4 (1 - cos theta)` for the angle `theta` of `R^T target`: a
/// function of the rotation only, smooth everywhere, so a regression to it has none of the
/// jumps of comparing Euler angles (a body turning past side-on jumps from `(pi, b, 0)` to
/// `(0, pi - b, pi)`) and is the same at the gimbal angles `b = +-pi/2`.
///
/// ```
/// use mocap_camera::rotation::{euler_to_matrix, euler_chordal};
/// let a = [0.2f64, -1.3, 2.9];
/// // The same rotation through other angles: distance 0.
/// let b = [a[0] + std::f64::consts::PI, std::f64::consts::PI - a[1], a[2] + std::f64::consts::PI];
/// let (d, _) = euler_chordal(b, &euler_to_matrix(a));
/// assert!(d < 1e-20);
/// ```
pub fn euler_chordal<T: Real>(angles: [T; 3], target: &Mat3<T>) -> (T, [T; 3]) {
    let (value, grad_r) = chordal(&euler_to_matrix(angles), target);
    (value, euler_vjp(angles, &grad_r))
}

/// The squared chordal (Frobenius) distance `|r - target|^2` of two matrices and its gradient
/// `2 (r - target)` with respect to `r` (its negative is the gradient with respect to
/// `target`): [`euler_chordal`] before the chain rule to the angles, for a predictor that
/// takes a matrix gradient.
///
/// ```
/// use mocap_camera::rotation::{chordal, euler_to_matrix};
/// let (a, b) = (euler_to_matrix([0.1f64, 0.2, 0.3]), euler_to_matrix([0.1f64, 0.2, 0.4]));
/// let (d, g) = chordal(&a, &b);
/// assert!(d > 0.0 && (g[0][0] - 2.0 * (a[0][0] - b[0][0])).abs() < 1e-15);
/// assert_eq!(chordal(&a, &a).0, 0.0);
/// ```
pub fn chordal<T: Real>(r: &Mat3<T>, target: &Mat3<T>) -> (T, Mat3<T>) {
    let mut value = T::ZERO;
    let mut grad = [[T::ZERO; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let e = r[i][j] - target[i][j];
            value += e * e;
            grad[i][j] = e + e;
        }
    }
    (value, grad)
}

/// Euler angles `[a, b, c]` with `R = Rx(a) Ry(b) Rz(c)` (see the module docs for ranges and
/// the gimbal case). `m` should be a rotation; entries are clamped so a slightly non-orthogonal
/// input gives finite angles.
pub fn matrix_to_euler<T: Real>(m: &Mat3<T>) -> [T; 3] {
    let r = |i: usize, j: usize| m[i][j].to_f64();
    let sb = r(0, 2).clamp(-1.0, 1.0);
    let b = sb.asin();
    let cb = b.cos();
    let (a, c) = if cb > GIMBAL_EPS {
        ((-r(1, 2)).atan2(r(2, 2)), (-r(0, 1)).atan2(r(0, 0)))
    } else if sb > 0.0 {
        // b = pi/2: row 1 is [sin(a + c), cos(a + c), 0].
        (r(1, 0).atan2(r(1, 1)), 0.0)
    } else {
        // b = -pi/2: row 1 is [sin(c - a), cos(c - a), 0].
        ((-r(1, 0)).atan2(r(1, 1)), 0.0)
    };
    [T::from_f64(a), T::from_f64(b), T::from_f64(c)]
}

/// Chains a gradient with respect to the Euler angles of [`matrix_to_euler`] back to the
/// matrix: given `grad_angles = d loss / d [a, b, c]`, returns `d loss / d m[i][j]` (row-major).
///
/// The angles read three entries' worth of the matrix (`a = atan2(-m12, m22)`,
/// `b = asin(m02)`, `c = atan2(-m01, m00)`), so only `m00, m01, m02, m12, m22` receive a
/// gradient. At the gimbal (`|cos b|` below [`GIMBAL_EPS`]) the angles are not differentiable
/// functions of the matrix; the gradient there is taken as 0.
///
/// ```
/// use mocap_camera::rotation::{euler_to_matrix, matrix_to_euler_vjp};
/// // d b / d m02 = 1 / cos b.
/// let m = euler_to_matrix([0.3f64, 0.4, -1.0]);
/// let g = matrix_to_euler_vjp(&m, [0.0, 1.0, 0.0]);
/// assert!((g[0][2] - 1.0 / 0.4f64.cos()).abs() < 1e-12);
/// ```
pub fn matrix_to_euler_vjp<T: Real>(m: &Mat3<T>, grad_angles: [T; 3]) -> Mat3<T> {
    let r = |i: usize, j: usize| m[i][j].to_f64();
    let g = grad_angles.map(|x| x.to_f64());
    let mut out = [[0.0f64; 3]; 3];
    let sb = r(0, 2).clamp(-1.0, 1.0);
    let cb = (1.0 - sb * sb).sqrt();
    if cb > GIMBAL_EPS {
        // atan2(y, x): d/dy = x / (x^2 + y^2), d/dx = -y / (x^2 + y^2).
        let na = (r(1, 2) * r(1, 2) + r(2, 2) * r(2, 2)).max(f64::MIN_POSITIVE);
        out[1][2] = -g[0] * r(2, 2) / na;
        out[2][2] = g[0] * r(1, 2) / na;
        out[0][2] = g[1] / cb;
        let nc = (r(0, 1) * r(0, 1) + r(0, 0) * r(0, 0)).max(f64::MIN_POSITIVE);
        out[0][1] = -g[2] * r(0, 0) / nc;
        out[0][0] = g[2] * r(0, 1) / nc;
    }
    out.map(|row| row.map(T::from_f64))
}

/// The rotation matrix of an axis-angle vector (direction = axis, norm = angle in radians);
/// Rodrigues' formula, with its second-order expansion near zero.
pub fn axis_angle_to_matrix<T: Real>(aa: [T; 3]) -> Mat3<T> {
    let w = [aa[0].to_f64(), aa[1].to_f64(), aa[2].to_f64()];
    let th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    let th = th2.sqrt();
    // R = I + s [w]x + k [w]x^2 with s = sin(th)/th, k = (1 - cos th)/th^2.
    let (s, k) = if th < 1e-6 {
        (1.0 - th2 / 6.0, 0.5 - th2 / 24.0)
    } else {
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    let kx = [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]];
    let kx2 = matmul(&kx, &kx);
    let mut m = [[T::ZERO; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let id = if i == j { 1.0 } else { 0.0 };
            m[i][j] = T::from_f64(id + s * kx[i][j] + k * kx2[i][j]);
        }
    }
    m
}

/// The axis-angle vector of a rotation matrix, angle in `[0, pi]`. Stable near 0 and near pi
/// (at exactly pi the sign of the axis is arbitrary: both signs give the same rotation).
pub fn matrix_to_axis_angle<T: Real>(m: &Mat3<T>) -> [T; 3] {
    let r = |i: usize, j: usize| m[i][j].to_f64();
    let tr = r(0, 0) + r(1, 1) + r(2, 2);
    let cos = ((tr - 1.0) * 0.5).clamp(-1.0, 1.0);
    let v = [r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1)]; // 2 sin(th) axis
    let sin2 = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let th = (sin2 * 0.5).atan2(cos);
    let out = if th < 1e-6 {
        // th / sin th ~ 1 + th^2/6.
        let f = 0.5 * (1.0 + th * th / 6.0);
        [v[0] * f, v[1] * f, v[2] * f]
    } else if th < std::f64::consts::PI - 1e-3 {
        let f = th / sin2;
        [v[0] * f, v[1] * f, v[2] * f]
    } else {
        // Near pi: the symmetric part is cos(th) I + (1 - cos th) n n^T; take the column of
        // n n^T with the largest diagonal entry.
        let d = [r(0, 0), r(1, 1), r(2, 2)];
        let k = if d[0] >= d[1] && d[0] >= d[2] {
            0
        } else if d[1] >= d[2] {
            1
        } else {
            2
        };
        let mut n = [0.0; 3];
        for (i, ni) in n.iter_mut().enumerate() {
            let id = if i == k { cos } else { 0.0 };
            *ni = (0.5 * (r(i, k) + r(k, i)) - id) / (1.0 - cos);
        }
        let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let mut n = [n[0] / norm, n[1] / norm, n[2] / norm];
        // Choose the sign that agrees with the (small) antisymmetric part.
        if n[0] * v[0] + n[1] * v[1] + n[2] * v[2] < 0.0 {
            n = [-n[0], -n[1], -n[2]];
        }
        [n[0] * th, n[1] * th, n[2] * th]
    };
    [T::from_f64(out[0]), T::from_f64(out[1]), T::from_f64(out[2])]
}

/// Euler angles `[a, b, c]` (`R = Rx(a) Ry(b) Rz(c)`) to axis-angle.
pub fn euler_to_axis_angle<T: Real>(angles: [T; 3]) -> [T; 3] {
    matrix_to_axis_angle(&euler_to_matrix(angles))
}

/// Axis-angle to Euler angles `[a, b, c]` (`R = Rx(a) Ry(b) Rz(c)`; gimbal case as in the module
/// docs).
pub fn axis_angle_to_euler<T: Real>(aa: [T; 3]) -> [T; 3] {
    matrix_to_euler(&axis_angle_to_matrix(aa))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Mat3<f64>, b: &Mat3<f64>, tol: f64) -> bool {
        (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < tol))
    }

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64)
    }

    #[test]
    fn euler_factor_order_and_orthogonality() {
        let ang = [0.3, -0.7, 1.9];
        let r = euler_to_matrix(ang);
        let f = EulerFactors::new(ang);
        let expect = matmul(&f.rx, &matmul(&f.ry, &f.rz));
        assert!(close(&r, &expect, 1e-15));
        let rtr = matmul(&transpose(&r), &r);
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(close(&rtr, &id, 1e-14));
        // A pure x rotation by 90 degrees maps y to z.
        let rx = euler_to_matrix([std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        let y = mat_vec(&rx, [0.0, 1.0, 0.0]);
        assert!((y[2] - 1.0).abs() < 1e-15 && y[1].abs() < 1e-15);
    }

    #[test]
    fn chordal_distance_gradient_matches_finite_differences() {
        let mut seed = 11;
        for _ in 0..50 {
            let mut rnd = |s: f64| (lcg(&mut seed) * 2.0 - 1.0) * s;
            let ang = [rnd(3.1), rnd(1.55), rnd(3.1)];
            let target = euler_to_matrix([rnd(3.1), rnd(1.55), rnd(3.1)]);
            let (d, g) = euler_chordal(ang, &target);
            // 4 (1 - cos theta) for the relative rotation.
            let rel = matmul(&transpose(&euler_to_matrix(ang)), &target);
            let cos = 0.5 * (rel[0][0] + rel[1][1] + rel[2][2] - 1.0);
            assert!((d - 4.0 * (1.0 - cos)).abs() < 1e-12, "{d} vs {cos}");
            for k in 0..3 {
                let h = 1e-6;
                let (mut p, mut m) = (ang, ang);
                p[k] += h;
                m[k] -= h;
                let fd = (euler_chordal(p, &target).0 - euler_chordal(m, &target).0) / (2.0 * h);
                assert!(
                    (g[k] - fd).abs() < 1e-7 * fd.abs().max(1.0),
                    "angle {k}: {} vs {fd}",
                    g[k]
                );
            }
        }
        // At the gimbal angle the gradient stays finite and exact.
        let ang = [0.4, std::f64::consts::FRAC_PI_2, -0.2];
        let target = euler_to_matrix([0.1, 1.2, 0.3]);
        let (_, g) = euler_chordal(ang, &target);
        let h = 1e-6;
        let mut p = ang;
        p[0] += h;
        let mut m = ang;
        m[0] -= h;
        let fd = (euler_chordal(p, &target).0 - euler_chordal(m, &target).0) / (2.0 * h);
        assert!((g[0] - fd).abs() < 1e-7);
    }

    #[test]
    fn matrix_to_euler_vjp_matches_finite_differences() {
        let mut seed = 11u64;
        for _ in 0..20 {
            let a = [0, 1, 2].map(|k| {
                let x = lcg(&mut seed);
                if k == 1 {
                    1.4 * x
                } else {
                    3.0 * x
                }
            });
            let m = euler_to_matrix(a);
            let g = [lcg(&mut seed), lcg(&mut seed), lcg(&mut seed)];
            let loss = |m: &Mat3<f64>| {
                let e = matrix_to_euler(m);
                (0..3).map(|k| g[k] * e[k]).sum::<f64>()
            };
            let d = matrix_to_euler_vjp(&m, g);
            for i in 0..3 {
                for j in 0..3 {
                    let h = 1e-6;
                    let (mut p, mut q) = (m, m);
                    p[i][j] += h;
                    q[i][j] -= h;
                    let fd = (loss(&p) - loss(&q)) / (2.0 * h);
                    assert!(
                        (fd - d[i][j]).abs() < 1e-6 * fd.abs().max(1.0),
                        "{a:?} [{i}][{j}]: fd {fd} vjp {}",
                        d[i][j]
                    );
                }
            }
        }
    }

    #[test]
    fn round_trips_random() {
        let mut seed = 7;
        for _ in 0..500 {
            let ang = [
                (lcg(&mut seed) * 2.0 - 1.0) * 3.1,
                (lcg(&mut seed) * 2.0 - 1.0) * 1.55,
                (lcg(&mut seed) * 2.0 - 1.0) * 3.1,
            ];
            let back = matrix_to_euler(&euler_to_matrix(ang));
            for k in 0..3 {
                assert!((back[k] - ang[k]).abs() < 1e-9, "{ang:?} -> {back:?}");
            }
            let aa = euler_to_axis_angle(ang);
            let r1 = axis_angle_to_matrix(aa);
            assert!(close(&r1, &euler_to_matrix(ang), 1e-12));
            let ang2 = axis_angle_to_euler(aa);
            for k in 0..3 {
                assert!((ang2[k] - ang[k]).abs() < 1e-9);
            }
            let aa2 = matrix_to_axis_angle(&r1);
            for k in 0..3 {
                assert!((aa2[k] - aa[k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn axis_angle_edge_cases() {
        // Zero and tiny angles.
        let z = axis_angle_to_matrix([0.0f64; 3]);
        assert!(close(&z, &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], 1e-15));
        let tiny: [f64; 3] = [1e-9, -2e-9, 3e-9];
        let back = matrix_to_axis_angle(&axis_angle_to_matrix(tiny));
        for k in 0..3 {
            assert!((back[k] - tiny[k]).abs() < 1e-15);
        }
        // Angles near and at pi.
        for th in [std::f64::consts::PI, std::f64::consts::PI - 1e-5, std::f64::consts::PI - 0.01] {
            let n = [0.48, -0.6, 0.64];
            let aa = [n[0] * th, n[1] * th, n[2] * th];
            let m = axis_angle_to_matrix(aa);
            let back = matrix_to_axis_angle(&m);
            assert!(close(&axis_angle_to_matrix(back), &m, 1e-9), "th {th}");
            let norm = (back[0] * back[0] + back[1] * back[1] + back[2] * back[2]).sqrt();
            assert!((norm - th).abs() < 1e-9);
        }
    }

    #[test]
    fn gimbal_lock_is_defined_and_matrix_exact() {
        for b in [std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2] {
            let ang = [0.4, b, -1.1];
            let m = euler_to_matrix(ang);
            let e = matrix_to_euler(&m);
            assert_eq!(e[2], 0.0, "c is set to zero in the gimbal case");
            assert!((e[1] - b).abs() < 1e-7);
            assert!(close(&euler_to_matrix(e), &m, 1e-7));
            // Only a + c (b = pi/2) or a - c (b = -pi/2) is recovered.
            let expect = if b > 0.0 { ang[0] + ang[2] } else { ang[0] - ang[2] };
            assert!((e[0] - expect).abs() < 1e-7, "{e:?}");
        }
    }
}
