//! Every camera gradient against central finite differences of the f64 projection.

#![allow(clippy::unwrap_used)]

use mocap_camera::{Camera, CameraParams, Projection};

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
}

/// A scalar loss of the projected points: sum of w . uv, with fixed random weights (its gradient
/// with respect to uv is w).
fn loss(cam: &Camera, pts: &[[f64; 3]], w: &[[f64; 2]]) -> f64 {
    let mut uv = vec![[0.0; 2]; pts.len()];
    cam.project_generic::<f64>(pts, &mut uv);
    uv.iter().zip(w).map(|(a, b)| a[0] * b[0] + a[1] * b[1]).sum()
}

/// The loss with camera parameter `k` (0..7: a, b, c, tx, ty, depth, focal) shifted by `h`,
/// evaluated in f64 by an independent implementation of the projection formula (the camera
/// stores f32, which would round a small `h` away).
fn loss_at(cam: &Camera, k: usize, h: f64, pts: &[[f64; 3]], w: &[[f64; 2]]) -> f64 {
    let p = &cam.params;
    let mut v = [
        p.angles[0] as f64,
        p.angles[1] as f64,
        p.angles[2] as f64,
        p.tx as f64,
        p.ty as f64,
        p.depth as f64,
        p.focal as f64,
    ];
    v[k] += h;
    loss_with(cam, mocap_camera::euler_to_matrix([v[0], v[1], v[2]]), &v[3..], pts, w)
}

/// The loss with the rotation matrix replaced by `r` (any matrix: projection is defined for
/// all) and `v = [tx, ty, depth, focal]`, in f64.
fn loss_with(cam: &Camera, r: [[f64; 3]; 3], v: &[f64], pts: &[[f64; 3]], w: &[[f64; 2]]) -> f64 {
    let v = [0.0, 0.0, 0.0, v[0], v[1], v[2], v[3]];
    let weak = cam.projection == Projection::WeakPerspective;
    let (cx, cy) = (cam.principal_point[0] as f64, cam.principal_point[1] as f64);
    let mut s = 0.0;
    for (x, g) in pts.iter().zip(w) {
        let q: Vec<f64> =
            (0..3).map(|i| r[i][0] * x[0] + r[i][1] * x[1] + r[i][2] * x[2]).collect();
        let p = [q[0] + v[3], q[1] + v[4], q[2] + v[5]];
        let z = if weak { v[5] } else { p[2] };
        s += g[0] * (v[6] * p[0] / z + cx) + g[1] * (v[6] * p[1] / z + cy);
    }
    s
}

fn check(projection: Projection, seed0: u64) {
    let mut seed = seed0;
    let cam = Camera {
        params: CameraParams {
            angles: [
                lcg(&mut seed) as f32 * 2.0,
                lcg(&mut seed) as f32,
                lcg(&mut seed) as f32 * 2.5,
            ],
            tx: lcg(&mut seed) as f32 * 0.3,
            ty: lcg(&mut seed) as f32 * 0.3,
            depth: 4.0 + lcg(&mut seed) as f32,
            focal: 500.0 + 100.0 * lcg(&mut seed) as f32,
        },
        principal_point: [63.5, 60.0],
        projection,
    };
    let n = 40;
    let pts: Vec<[f64; 3]> =
        (0..n).map(|_| [lcg(&mut seed), lcg(&mut seed), lcg(&mut seed) * 0.5]).collect();
    let w: Vec<[f64; 2]> = (0..n).map(|_| [lcg(&mut seed), lcg(&mut seed)]).collect();

    // Analytic, in f64 and in f32.
    let mut gx64 = vec![[0.0; 3]; n];
    let g64 = cam.vjp_generic::<f64>(&pts, &w, Some(&mut gx64));
    let pts32: Vec<[f32; 3]> = pts.iter().map(|p| p.map(|x| x as f32)).collect();
    let w32: Vec<[f32; 2]> = w.iter().map(|p| p.map(|x| x as f32)).collect();
    let mut gx32 = vec![[0.0f32; 3]; n];
    let g32 = cam.vjp(&pts32, &w32, Some(&mut gx32)).unwrap();

    // The f64 reference loss must agree with the crate's own f64 projection.
    let l0 = loss(&cam, &pts, &w);
    assert!((l0 - loss_at(&cam, 0, 0.0, &pts, &w)).abs() < 1e-9 * l0.abs().max(1.0));

    let analytic = [
        g64.angles[0],
        g64.angles[1],
        g64.angles[2],
        g64.translation[0],
        g64.translation[1],
        g64.translation[2],
        g64.focal,
    ];
    let a32 = [g32.angles[0], g32.angles[1], g32.angles[2], g32.tx, g32.ty, g32.depth, g32.focal];
    for k in 0..7 {
        let h = if k == 6 { 1e-3 } else { 1e-6 };
        let fd = (loss_at(&cam, k, h, &pts, &w) - loss_at(&cam, k, -h, &pts, &w)) / (2.0 * h);
        let tol = 1e-6 * fd.abs().max(1.0);
        assert!(
            (analytic[k] - fd).abs() < tol,
            "{projection:?} param {k}: analytic {} fd {fd}",
            analytic[k]
        );
        let tol32 = 2e-3 * fd.abs().max(1.0);
        assert!(
            (a32[k] as f64 - fd).abs() < tol32,
            "{projection:?} f32 param {k}: {} vs {fd}",
            a32[k]
        );
    }
    // Points.
    for i in [0, 7, 39] {
        for j in 0..3 {
            let h = 1e-6;
            let mut pp = pts.clone();
            pp[i][j] += h;
            let lp = loss(&cam, &pp, &w);
            pp[i][j] -= 2.0 * h;
            let lm = loss(&cam, &pp, &w);
            let fd = (lp - lm) / (2.0 * h);
            assert!(
                (gx64[i][j] - fd).abs() < 1e-6 * fd.abs().max(1.0),
                "point {i} coord {j}: {} vs {fd}",
                gx64[i][j]
            );
            assert!((gx32[i][j] as f64 - fd).abs() < 1e-3 * fd.abs().max(1.0));
        }
    }
    // The rotation matrix, entry by entry.
    let p = &cam.params;
    let rest = [p.tx, p.ty, p.depth, p.focal].map(f64::from);
    let r0 = mocap_camera::euler_to_matrix(p.angles.map(f64::from));
    for i in 0..3 {
        for j in 0..3 {
            let h = 1e-6;
            let (mut rp, mut rm) = (r0, r0);
            rp[i][j] += h;
            rm[i][j] -= h;
            let fd = (loss_with(&cam, rp, &rest, &pts, &w) - loss_with(&cam, rm, &rest, &pts, &w))
                / (2.0 * h);
            let tol = 1e-6 * fd.abs().max(1.0);
            assert!(
                (g64.rotation[i][j] - fd).abs() < tol,
                "R[{i}][{j}]: {} vs {fd}",
                g64.rotation[i][j]
            );
            assert!((g32.rotation[i][j] as f64 - fd).abs() < 2e-3 * fd.abs().max(1.0));
        }
    }
}

#[test]
fn fixed_depth_gradients_match_finite_differences() {
    check(Projection::FixedDepth, 1);
    check(Projection::FixedDepth, 2);
}

#[test]
fn free_depth_gradients_match_finite_differences() {
    check(Projection::FreeDepth, 3);
}

#[test]
fn weak_perspective_gradients_match_finite_differences() {
    check(Projection::WeakPerspective, 4);
    check(Projection::WeakPerspective, 5);
}

#[test]
fn flat_api_matches_point_api_and_checks_lengths() {
    let cam = Camera {
        params: CameraParams {
            angles: [0.2, 0.3, -0.1],
            tx: 0.1,
            ty: 0.0,
            depth: 5.0,
            focal: 300.0,
        },
        principal_point: [10.0, 20.0],
        projection: Projection::FixedDepth,
    };
    let pts = [[0.1f32, 0.2, 0.3], [-0.5, 0.4, 0.0]];
    let flat: Vec<f32> = pts.iter().flatten().copied().collect();
    let mut uv = vec![0.0; 4];
    cam.project_flat(&flat, &mut uv).unwrap();
    let uv2 = cam.project(&pts);
    assert_eq!(uv, uv2.iter().flatten().copied().collect::<Vec<_>>());
    let g = [[1.0f32, -2.0], [0.5, 0.25]];
    let gflat: Vec<f32> = g.iter().flatten().copied().collect();
    let mut gx = vec![0.0; 6];
    let a = cam.vjp_flat(&flat, &gflat, Some(&mut gx)).unwrap();
    let mut gp = [[0.0; 3]; 2];
    let b = cam.vjp(&pts, &g, Some(&mut gp)).unwrap();
    assert_eq!(a, b);
    assert_eq!(gx, gp.iter().flatten().copied().collect::<Vec<_>>());
    assert!(cam.project_flat(&flat[..5], &mut uv).is_err());
    assert!(cam.project_flat(&flat, &mut uv[..3]).is_err());
    assert!(cam.vjp(&pts, &g[..1], None).is_err());
    let e = cam.vjp_flat(&flat, &gflat[..3], None).unwrap_err();
    assert!(e.to_string().contains("grad_uv"), "{e}");
}

#[test]
fn validate_rejects_bad_parameters() {
    let mut cam = Camera {
        params: CameraParams { angles: [0.0; 3], tx: 0.0, ty: 0.0, depth: 5.0, focal: 300.0 },
        principal_point: [10.0, 20.0],
        projection: Projection::WeakPerspective,
    };
    assert!(cam.validate().is_ok());
    cam.params.focal = -1.0;
    assert!(cam.validate().unwrap_err().to_string().contains("focal"));
    cam.params.focal = 1.0;
    cam.params.depth = 0.0;
    assert!(cam.validate().is_err());
    cam.params.depth = 1.0;
    cam.params.tx = f32::INFINITY;
    assert!(cam.validate().unwrap_err().to_string().contains("tx"));
}

#[test]
fn crop_camera_round_trip() {
    let cam = Camera {
        params: CameraParams {
            angles: [0.1, 0.5, -0.3],
            tx: 0.1,
            ty: -0.2,
            depth: 6.0,
            focal: 600.0,
        },
        principal_point: [159.5, 119.5],
        projection: Projection::FixedDepth,
    };
    let crop = mocap_camera::Crop::new([170.0, 100.0], 150.0, 128).unwrap();
    let pts = [[0.3f32, -0.8, 0.2], [0.0, 0.0, 0.0], [-0.4, 0.9, -0.1]];
    let full = cam.project(&pts);
    let c = cam.in_crop(&crop);
    for (a, b) in c.project(&pts).iter().zip(&full) {
        let m = crop.full_to_crop(*b);
        assert!((a[0] - m[0]).abs() < 1e-3 && (a[1] - m[1]).abs() < 1e-3);
    }
    let back = c.in_full_image(&crop);
    assert!((back.params.focal - 600.0).abs() < 1e-3);
    assert!(
        (back.principal_point[0] - 159.5).abs() < 1e-3
            && (back.principal_point[1] - 119.5).abs() < 1e-3
    );
}

/// `to_camera_vjp` against central differences of `sum w . (R X + t)` in f64.
#[test]
fn camera_frame_gradients_match_finite_differences() {
    let mut seed = 5;
    let cam = Camera {
        params: CameraParams {
            angles: [
                lcg(&mut seed) as f32 * 3.0,
                lcg(&mut seed) as f32 * 1.5,
                lcg(&mut seed) as f32 * 3.0,
            ],
            tx: 0.1,
            ty: -0.2,
            depth: 5.0,
            focal: 500.0,
        },
        principal_point: [0.0, 0.0],
        projection: Projection::FixedDepth,
    };
    let n = 24;
    let pts: Vec<[f32; 3]> = (0..n)
        .map(|_| [lcg(&mut seed) as f32, lcg(&mut seed) as f32, lcg(&mut seed) as f32])
        .collect();
    let w: Vec<[f32; 3]> = (0..n)
        .map(|_| [lcg(&mut seed) as f32, lcg(&mut seed) as f32, lcg(&mut seed) as f32])
        .collect();
    let mut gx = vec![[0.0f32; 3]; n];
    let g = cam.to_camera_vjp(&pts, &w, Some(&mut gx)).unwrap();
    let value = |v: [f64; 6], pts: &[[f64; 3]]| -> f64 {
        let r = mocap_camera::euler_to_matrix([v[0], v[1], v[2]]);
        pts.iter()
            .zip(&w)
            .map(|(x, w)| {
                (0..3)
                    .map(|i| {
                        let c = r[i][0] * x[0] + r[i][1] * x[1] + r[i][2] * x[2] + v[3 + i];
                        c * f64::from(w[i])
                    })
                    .sum::<f64>()
            })
            .sum()
    };
    let p = &cam.params;
    let v0 = [p.angles[0], p.angles[1], p.angles[2], p.tx, p.ty, p.depth].map(f64::from);
    let p64: Vec<[f64; 3]> = pts.iter().map(|x| x.map(f64::from)).collect();
    let analytic = [g.angles[0], g.angles[1], g.angles[2], g.tx, g.ty, g.depth];
    for k in 0..6 {
        let h = 1e-6;
        let (mut a, mut b) = (v0, v0);
        a[k] += h;
        b[k] -= h;
        let fd = (value(a, &p64) - value(b, &p64)) / (2.0 * h);
        assert!(
            (f64::from(analytic[k]) - fd).abs() < 1e-4 * fd.abs().max(1.0),
            "param {k}: {} vs {fd}",
            analytic[k]
        );
    }
    assert_eq!(g.focal, 0.0);
    for i in [0, 5, 23] {
        for j in 0..3 {
            let h = 1e-6;
            let mut a = p64.clone();
            a[i][j] += h;
            let mut b = p64.clone();
            b[i][j] -= h;
            let fd = (value(v0, &a) - value(v0, &b)) / (2.0 * h);
            assert!((f64::from(gx[i][j]) - fd).abs() < 1e-4 * fd.abs().max(1.0), "point {i} {j}");
        }
    }
    // d / d R[i][j] of sum w . (R X + t) is sum over points of w_i X_j.
    for i in 0..3 {
        for j in 0..3 {
            let want: f64 = p64.iter().zip(&w).map(|(x, w)| f64::from(w[i]) * x[j]).sum();
            assert!((f64::from(g.rotation[i][j]) - want).abs() < 1e-4 * want.abs().max(1.0));
        }
    }
    // A length mismatch is an error, not a panic.
    assert!(cam.to_camera_vjp(&pts, &w[..3], None).is_err());
}
