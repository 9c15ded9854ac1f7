//! Axis-angle to rotation matrix exactly as smplx's `batch_rodrigues`, and its gradient.
//!
//! smplx computes `theta = |r + 1e-8 (1,1,1)|` (the shift is added to each component before
//! the norm), `k = r / theta` (numerator not shifted) and `R = I + sin(theta) K + (1 - cos
//! theta) K K` with `K = [k]x`. So `r = 0` gives `R = I` exactly, tiny angles are dominated by
//! the shift, and the formula is smooth for every angle, including angles above pi. We copy
//! the shift so results (and gradients) match smplx.
//!
//! Deliberate deviation: at the single point `r = -1e-8 (1,1,1)` smplx divides by zero and
//! returns NaN; we return the first-order rotation `I + [r]x` there (and its derivative), which
//! is within 2e-8 of the exact rotation.

/// The shift smplx adds to each axis-angle component before taking the norm.
const EPS: f64 = 1e-8;

/// Rotation matrix (row-major 3x3) of the axis-angle vector `r`, as smplx computes it.
pub(crate) fn rodrigues(r: [f64; 3]) -> [f64; 9] {
    let theta = shifted_norm(r);
    if theta == 0.0 {
        return [1.0, -r[2], r[1], r[2], 1.0, -r[0], -r[1], r[0], 1.0];
    }
    let k = [r[0] / theta, r[1] / theta, r[2] / theta];
    let (a, b) = (theta.sin(), 1.0 - theta.cos());
    let kk = skew(k);
    let k2 = mul3(&kk, &kk);
    let mut out = [0.0; 9];
    for i in 0..9 {
        out[i] = a * kk[i] + b * k2[i];
    }
    out[0] += 1.0;
    out[4] += 1.0;
    out[8] += 1.0;
    out
}

/// Gradient of a scalar loss with respect to `r`, given its gradient `g` with respect to
/// `rodrigues(r)` (row-major 3x3).
pub(crate) fn rodrigues_vjp(r: [f64; 3], g: &[f64; 9]) -> [f64; 3] {
    let theta = shifted_norm(r);
    if theta == 0.0 {
        return unskew(g);
    }
    let k = [r[0] / theta, r[1] / theta, r[2] / theta];
    let (sin, cos) = theta.sin_cos();
    let (a, b) = (sin, 1.0 - cos);
    let kk = skew(k);
    let k2 = mul3(&kk, &kk);
    let dot = |x: &[f64; 9], y: &[f64; 9]| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>();
    // R = I + a K + b K^2: dL/dtheta through a and b, dL/dK through K and K^2.
    let g_theta = cos * dot(g, &kk) + sin * dot(g, &k2);
    let kt = transpose3(&kk);
    let gkt = mul3(g, &kt);
    let ktg = mul3(&kt, g);
    let mut m = [0.0; 9];
    for i in 0..9 {
        m[i] = a * g[i] + b * (gkt[i] + ktg[i]);
    }
    let gk = unskew(&m);
    // k = r / theta, theta = |r + eps|: dtheta/dr = (r + eps) / theta.
    let s = [r[0] + EPS, r[1] + EPS, r[2] + EPS];
    let gk_dot_r = gk[0] * r[0] + gk[1] * r[1] + gk[2] * r[2];
    let coef = g_theta / theta - gk_dot_r / (theta * theta * theta);
    [gk[0] / theta + s[0] * coef, gk[1] / theta + s[1] * coef, gk[2] / theta + s[2] * coef]
}

fn shifted_norm(r: [f64; 3]) -> f64 {
    let s = [r[0] + EPS, r[1] + EPS, r[2] + EPS];
    (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt()
}

/// `[k]x` row-major.
fn skew(k: [f64; 3]) -> [f64; 9] {
    [0.0, -k[2], k[1], k[2], 0.0, -k[0], -k[1], k[0], 0.0]
}

/// Gradient with respect to `k` of `<m, [k]x>`.
fn unskew(m: &[f64; 9]) -> [f64; 3] {
    [m[7] - m[5], m[2] - m[6], m[3] - m[1]]
}

/// Product of two row-major 3x3 matrices.
pub(crate) fn mul3(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    let mut out = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            out[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
        }
    }
    out
}

/// Transpose of a row-major 3x3 matrix.
pub(crate) fn transpose3(a: &[f64; 9]) -> [f64; 9] {
    [a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd_check(r: [f64; 3], g: [f64; 9]) {
        let an = rodrigues_vjp(r, &g);
        let loss = |r: [f64; 3]| rodrigues(r).iter().zip(&g).map(|(x, y)| x * y).sum::<f64>();
        // smooth in r everywhere (theta enters via sin(theta)/theta and (1-cos)/theta^2)
        let h = 1e-6;
        for i in 0..3 {
            let (mut rp, mut rm) = (r, r);
            rp[i] += h;
            rm[i] -= h;
            let fd = (loss(rp) - loss(rm)) / (2.0 * h);
            assert!(
                (fd - an[i]).abs() <= 1e-6 * (1.0 + fd.abs()),
                "r={r:?} i={i}: fd {fd} an {}",
                an[i]
            );
        }
    }

    #[test]
    fn zero_is_identity_and_orthonormal_elsewhere() {
        assert_eq!(rodrigues([0.0; 3]), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        for r in [[0.3, -0.2, 0.9], [2.0, 2.5, -1.0], [0.0, std::f64::consts::PI, 0.0]] {
            let m = rodrigues(r);
            let mmt = mul3(&m, &transpose3(&m));
            for i in 0..3 {
                for j in 0..3 {
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((mmt[3 * i + j] - want).abs() < 1e-7);
                }
            }
        }
        // a rotation by pi/2 about z
        let m = rodrigues([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        assert!((m[1] + 1.0).abs() < 1e-7 && (m[3] - 1.0).abs() < 1e-7 && m[0].abs() < 1e-7);
    }

    #[test]
    fn shift_singularity_is_finite() {
        let r = [-EPS; 3];
        assert!(rodrigues(r).iter().all(|x| x.is_finite()));
        assert!(rodrigues_vjp(r, &[1.0; 9]).iter().all(|x| x.is_finite()));
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let g = [0.7, -1.3, 0.2, 0.5, 0.9, -0.4, 1.1, -0.6, 0.3];
        for r in [
            [0.3, -0.2, 0.9],
            [2.0, 2.5, -1.0],
            [0.0, 3.5, 0.0],
            [-2.9, 1.2, 3.1],
            [1e-7, -3e-8, 2e-9],
            [0.0, 0.0, 0.0],
        ] {
            fd_check(r, g);
        }
    }
}
