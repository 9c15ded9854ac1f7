//! Helpers shared by the unit tests.

pub(crate) use crate::synthetic::SplitMix64 as Rng;

pub(crate) fn random_points(rng: &mut Rng, n: usize, lo: f64, hi: f64) -> Vec<[f32; 2]> {
    (0..n).map(|_| [rng.uniform(lo, hi) as f32, rng.uniform(lo, hi) as f32]).collect()
}

/// Central finite differences of `f` at `points`, per coordinate, against `grad`; coordinates
/// for which `skip(i, d)` is true are not checked. Returns how many were checked.
pub(crate) fn check_gradient_skipping<const D: usize>(
    points: &[[f32; D]],
    grad: &[[f32; D]],
    h: f32,
    mut f: impl FnMut(&[[f32; D]]) -> f64,
    skip: impl Fn(&[[f32; D]], usize, usize) -> bool,
) -> usize {
    let mut p = points.to_vec();
    let mut checked = 0;
    for i in 0..points.len() {
        for d in 0..D {
            let x = points[i][d];
            p[i][d] = x + h;
            if skip(&p, i, d) {
                p[i][d] = x;
                continue;
            }
            let plus = f(&p);
            p[i][d] = x - h;
            if skip(&p, i, d) {
                p[i][d] = x;
                continue;
            }
            let minus = f(&p);
            p[i][d] = x;
            let fd = (plus - minus) / (2.0 * f64::from(h));
            let g = f64::from(grad[i][d]);
            let tol = 1e-4 * fd.abs().max(g.abs()) + 1e-11 * plus.abs().max(1.0) / f64::from(h);
            assert!(
                (fd - g).abs() <= tol,
                "point {i} coord {d}: analytic {g}, finite difference {fd}"
            );
            checked += 1;
        }
    }
    checked
}

/// [`check_gradient_skipping`] checking every coordinate.
pub(crate) fn check_gradient<const D: usize>(
    points: &[[f32; D]],
    grad: &[[f32; D]],
    h: f32,
    f: impl FnMut(&[[f32; D]]) -> f64,
) {
    let n = check_gradient_skipping(points, grad, h, f, |_, _, _| false);
    assert_eq!(n, points.len() * D);
}
