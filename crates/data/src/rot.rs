//! Small rotation helpers in f64 with platform-independent `libm` trigonometry.
//!
//! Matrices are row-major `[[f64; 3]; 3]` and act on column vectors (`y = M x`).

/// Row-major 3x3 matrix.
pub type Mat3 = [[f64; 3]; 3];

/// Identity matrix.
pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Rotation about x by `a` radians.
pub fn rot_x(a: f64) -> Mat3 {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

/// Rotation about y by `a` radians.
pub fn rot_y(a: f64) -> Mat3 {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

/// Rotation about z by `a` radians.
pub fn rot_z(a: f64) -> Mat3 {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Matrix product `a * b`.
pub fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    r
}

/// Matrix times vector.
pub fn apply(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// Transpose.
pub fn transpose(m: &Mat3) -> Mat3 {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in m.iter().enumerate() {
        for (j, &v) in row.iter().enumerate() {
            r[j][i] = v;
        }
    }
    r
}

/// `Rx(x) * Ry(y) * Rz(z)`: z is applied first, then y, then x (all about the parent's axes).
pub fn euler_xyz(e: [f64; 3]) -> Mat3 {
    mul(&rot_x(e[0]), &mul(&rot_y(e[1]), &rot_z(e[2])))
}

/// Rotation matrix of an axis-angle vector (Rodrigues).
pub fn from_axis_angle(r: [f64; 3]) -> Mat3 {
    let theta = libm::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
    if theta < 1e-12 {
        return IDENTITY;
    }
    let k = [r[0] / theta, r[1] / theta, r[2] / theta];
    let (s, c) = (libm::sin(theta), libm::cos(theta));
    let t = 1.0 - c;
    [
        [c + k[0] * k[0] * t, k[0] * k[1] * t - k[2] * s, k[0] * k[2] * t + k[1] * s],
        [k[1] * k[0] * t + k[2] * s, c + k[1] * k[1] * t, k[1] * k[2] * t - k[0] * s],
        [k[2] * k[0] * t - k[1] * s, k[2] * k[1] * t + k[0] * s, c + k[2] * k[2] * t],
    ]
}

/// Axis-angle vector (angle in `[0, pi]`) of a rotation matrix.
pub fn to_axis_angle(m: &Mat3) -> [f64; 3] {
    let trace = m[0][0] + m[1][1] + m[2][2];
    let cos = ((trace - 1.0) * 0.5).clamp(-1.0, 1.0);
    let theta = libm::acos(cos);
    let w = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]];
    if theta < 1e-9 {
        return [w[0] * 0.5, w[1] * 0.5, w[2] * 0.5];
    }
    if theta > std::f64::consts::PI - 1e-4 {
        // Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        let mut axis = [0.0; 3];
        let d = [m[0][0], m[1][1], m[2][2]];
        let i = if d[0] >= d[1] && d[0] >= d[2] {
            0
        } else if d[1] >= d[2] {
            1
        } else {
            2
        };
        axis[i] = libm::sqrt(((d[i] - cos) / (1.0 - cos)).max(0.0));
        for j in 0..3 {
            if j != i {
                axis[j] = (m[i][j] + m[j][i]) / (2.0 * (1.0 - cos) * axis[i]);
            }
        }
        // Fix the sign with the (small) antisymmetric part.
        if axis[0] * w[0] + axis[1] * w[1] + axis[2] * w[2] < 0.0 {
            axis = [-axis[0], -axis[1], -axis[2]];
        }
        let n = libm::sqrt(axis.iter().map(|a| a * a).sum());
        return [axis[0] / n * theta, axis[1] / n * theta, axis[2] / n * theta];
    }
    let k = theta / (2.0 * libm::sin(theta));
    [w[0] * k, w[1] * k, w[2] * k]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Mat3, b: &Mat3, tol: f64) -> bool {
        (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < tol))
    }

    #[test]
    fn axis_angle_round_trips() {
        for e in
            [[0.1, -0.4, 0.7], [0.0, 0.0, 0.0], [1.5, 0.2, -1.0], [3.1, 0.0, 0.0], [0.0, 3.1, 0.2]]
        {
            let m = euler_xyz(e);
            let r = to_axis_angle(&m);
            assert!(close(&from_axis_angle(r), &m, 1e-9), "{e:?}");
        }
        let m = rot_y(std::f64::consts::PI);
        assert!(close(&from_axis_angle(to_axis_angle(&m)), &m, 1e-9));
    }

    #[test]
    fn elementary_rotations_turn_the_right_way() {
        // Rz(+90 deg) maps x to y.
        let v = apply(&rot_z(std::f64::consts::FRAC_PI_2), [1.0, 0.0, 0.0]);
        assert!((v[1] - 1.0).abs() < 1e-12 && v[0].abs() < 1e-12);
        let m = euler_xyz([0.3, 0.2, 0.1]);
        assert!(close(&mul(&m, &transpose(&m)), &IDENTITY, 1e-12));
    }
}
