//! SURREAL's camera, and a SURREAL frame's ground truth expressed in this crate's camera model.
//!
//! Facts taken from SURREAL's data-generation scripts (Varol et al., CVPR 2017):
//! - every clip is rendered at 320 x 240 with a 60 mm lens on a 32 mm sensor, so
//!   `fx = fy = 600` px, and the principal point is the image centre, `(160, 120)` in the
//!   coordinates those scripts (and the released `joints2D`) use, where pixel centres lie at
//!   half-integers. In this project's convention (pixel `(0, 0)` is the centre of the top-left
//!   pixel) the same point is `(159.5, 119.5)`: [`SURREAL_PRINCIPAL_POINT_CENTRED`].
//! - the extrinsics depend only on the per-clip camera location `camLoc` (world, metres):
//!   `p = R_w (x - camLoc)` with the fixed matrix [`SURREAL_WORLD_TO_CV`]. That matrix has
//!   determinant -1 (SURREAL's own demo notes that left and right are swapped): the released
//!   frames are a mirror image of the 3D scene.
//! - the body's global rotation is `Rx(pi/2) Rz(zrot) R(pose[0..3])` (`zrot` per clip, `pose`
//!   per frame, both from `_info.mat`), and the SMPL translation is `joints3D[0] - J0_template`,
//!   where `J0_template` is the root joint of the model at zero shape and pose.
//!
//! Because this crate's cameras are proper rotations, the ground truth is expressed for the
//! **left-right flipped** frame: flip SURREAL's RGB, segmentation and flow images horizontally
//! (column `c -> 319 - c`; negate the flow's u component) and the camera returned by
//! [`surreal_ground_truth`] projects the body exactly onto them. A SURREAL pixel position
//! `(x, y)` (e.g. a released `joints2D` entry) is `(319.5 - x, y - 0.5)` in the flipped frame in
//! this project's convention ([`surreal_pixel_to_flipped`]).

use crate::camera::{Camera, CameraParams, Projection};
use crate::error::{CameraError, Result};
use crate::rotation::{
    axis_angle_to_matrix, mat_vec, matmul, matrix_to_axis_angle, matrix_to_euler, Mat3,
};

/// SURREAL frame width in pixels.
pub const SURREAL_WIDTH: u32 = 320;
/// SURREAL frame height in pixels.
pub const SURREAL_HEIGHT: u32 = 240;
/// SURREAL focal length in pixels (`fx = fy`).
pub const SURREAL_FOCAL: f32 = 600.0;
/// SURREAL's principal point as its scripts state it (pixel centres at half-integers).
pub const SURREAL_PRINCIPAL_POINT: [f32; 2] = [160.0, 120.0];
/// The same principal point in this project's pixel convention.
pub const SURREAL_PRINCIPAL_POINT_CENTRED: [f32; 2] = [159.5, 119.5];
/// SURREAL's world-to-camera rotation (OpenCV axes, applied to `x - camLoc`); determinant -1.
pub const SURREAL_WORLD_TO_CV: Mat3<f64> = [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]];

/// The ground truth of one SURREAL frame, as stored in its `_info.mat`.
#[derive(Debug, Clone, PartialEq)]
pub struct SurrealFrame {
    /// `pose[:, t]`: 72 axis-angle values, the root's first, *before* SURREAL's `zrot`.
    pub pose: [f32; 72],
    /// `zrot`: the clip's rotation of the body about the world z axis (radians).
    pub zrot: f32,
    /// `joints3D[:, 0, t]`: the world position of the root joint (metres).
    pub joints3d_root: [f32; 3],
    /// `camLoc`: the camera location in the world (metres).
    pub cam_loc: [f32; 3],
}

/// A SURREAL frame's ground truth in this crate's camera model (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct SurrealGroundTruth {
    /// The camera (`Projection::FreeDepth`, focal 600, principal point
    /// [`SURREAL_PRINCIPAL_POINT_CENTRED`]) whose `R X + (tx, ty, D)` maps the body frame into
    /// the camera of the flipped frame.
    pub camera: Camera,
    /// The 23 body-joint rotations (`pose[3..72]`, unchanged): the network's theta.
    pub body_pose: [f32; 69],
    /// SMPL's world global orientation as SURREAL's scripts compute it (axis-angle of
    /// `Rx(pi/2) Rz(zrot) R(pose[0..3])`).
    pub world_global_orient: [f32; 3],
    /// SMPL's world translation as SURREAL's scripts set it (`joints3D[0] - J0_template`).
    pub world_transl: [f32; 3],
}

/// SURREAL's extrinsics for a camera at `cam_loc`: `(R_w, T_w)` with `p = R_w x + T_w`
/// (`R_w` = [`SURREAL_WORLD_TO_CV`], improper).
pub fn surreal_extrinsic(cam_loc: [f64; 3]) -> (Mat3<f64>, [f64; 3]) {
    let r = SURREAL_WORLD_TO_CV;
    let t = mat_vec(&r, cam_loc);
    (r, [-t[0], -t[1], -t[2]])
}

/// A SURREAL pixel position (its scripts' convention, unflipped frame) in this project's
/// convention on the left-right flipped frame: `(319.5 - x, y - 0.5)`.
pub fn surreal_pixel_to_flipped(p: [f32; 2]) -> [f32; 2] {
    [(SURREAL_WIDTH as f32 - 0.5) - p[0], p[1] - 0.5]
}

/// Expresses a SURREAL frame's ground truth in this crate's camera model.
///
/// The body frame `X` is the SMPL body with `body_pose`, the clip's shape, **zero global
/// orientation and zero translation** (what the network's theta and a `BodyModel` forward with
/// a zero root rotation give). `root_joint` is that body's root joint `J0` (it depends on the
/// shape only: the smpl crate's rest joints at the clip's betas), and `template_root_joint` the
/// root joint at zero shape (SURREAL's scripts subtract it from `joints3D[0]` to get SMPL's
/// translation). The result satisfies, for every body point `X`,
/// `camera.to_camera(X) = M R_w (R_g (X - J0) + J0 + transl - camLoc)` with
/// `M = diag(-1, 1, 1)` (the flip), `R_g` the world global rotation and `transl` as above.
pub fn surreal_ground_truth(
    frame: &SurrealFrame,
    root_joint: [f32; 3],
    template_root_joint: [f32; 3],
) -> Result<SurrealGroundTruth> {
    let named: [(&'static str, &[f32]); 6] = [
        ("pose", &frame.pose),
        ("zrot", std::slice::from_ref(&frame.zrot)),
        ("joints3d_root", &frame.joints3d_root),
        ("cam_loc", &frame.cam_loc),
        ("root_joint", &root_joint),
        ("template_root_joint", &template_root_joint),
    ];
    for (name, vals) in named {
        if let Some(&v) = vals.iter().find(|v| !v.is_finite()) {
            return Err(CameraError::BadParameter {
                parameter: name,
                value: v,
                expected: "finite values",
            });
        }
    }
    let d = |v: [f32; 3]| v.map(|x| x as f64);
    let (sz, cz) = (frame.zrot as f64).sin_cos();
    let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    let r90 = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]; // Rx(pi/2)
    let rp = axis_angle_to_matrix(d([frame.pose[0], frame.pose[1], frame.pose[2]]));
    let rg = matmul(&r90, &matmul(&rz, &rp));
    let j0 = d(root_joint);
    let transl = sub(d(frame.joints3d_root), d(template_root_joint));
    // World position of the body origin X = 0: R_g (0 - J0) + J0 + transl.
    let rj = mat_vec(&rg, j0);
    let origin_world =
        [j0[0] - rj[0] + transl[0], j0[1] - rj[1] + transl[1], j0[2] - rj[2] + transl[2]];
    let (rw, tw) = surreal_extrinsic(d(frame.cam_loc));
    let flip = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let r = matmul(&flip, &matmul(&rw, &rg));
    let o = mat_vec(&rw, origin_world);
    let t = mat_vec(&flip, [o[0] + tw[0], o[1] + tw[1], o[2] + tw[2]]);
    let angles = matrix_to_euler(&r).map(|x| x as f32);
    let mut body_pose = [0.0; 69];
    body_pose.copy_from_slice(&frame.pose[3..]);
    Ok(SurrealGroundTruth {
        camera: Camera {
            params: CameraParams {
                angles,
                tx: t[0] as f32,
                ty: t[1] as f32,
                depth: t[2] as f32,
                focal: SURREAL_FOCAL,
            },
            principal_point: SURREAL_PRINCIPAL_POINT_CENTRED,
            projection: Projection::FreeDepth,
        },
        body_pose,
        world_global_orient: matrix_to_axis_angle(&rg).map(|x| x as f32),
        world_transl: transl.map(|x| x as f32),
    })
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::euler_to_matrix;

    fn det(m: &Mat3<f64>) -> f64 {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    }

    #[test]
    fn surreal_extrinsic_is_the_scripts_matrix() {
        // R_world2bcam = M^T with Blender's matrix_world rotation M, then R_bcam2cv = diag(1,-1,-1).
        let m = [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]];
        let mt = crate::rotation::transpose(&m);
        let bcam2cv = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        assert_eq!(matmul(&bcam2cv, &mt), SURREAL_WORLD_TO_CV);
        assert_eq!(det(&SURREAL_WORLD_TO_CV), -1.0);
        let (_, t) = surreal_extrinsic([4.5, -1.0, 0.2]);
        assert_eq!(t, [0.2, 1.0, 4.5]);
    }

    #[test]
    fn ground_truth_projects_like_surreal_on_the_flipped_frame() {
        let mut pose = [0.0f32; 72];
        pose[0..3].copy_from_slice(&[0.3, -2.0, 0.4]);
        pose[10] = 0.5;
        let frame = SurrealFrame {
            pose,
            zrot: 0.7,
            joints3d_root: [0.1, -0.3, 0.95],
            cam_loc: [5.2, -1.1, 1.0],
        };
        let j0 = [0.0015, -0.21, 0.028];
        let j0_template = [-0.002, -0.23, 0.03];
        let gt = surreal_ground_truth(&frame, j0, j0_template).unwrap();
        let r = euler_to_matrix(gt.camera.params.angles.map(|x| x as f64));
        assert!((det(&r) - 1.0).abs() < 1e-6);
        assert_eq!(gt.body_pose[7], 0.5);
        // SURREAL's pipeline, step by step, in f64.
        let rg = axis_angle_to_matrix(gt.world_global_orient.map(|x| x as f64));
        let (rw, tw) = surreal_extrinsic(frame.cam_loc.map(|x| x as f64));
        for x in [[0.0, 0.0, 0.0], [0.3, 0.5, -0.1], [-0.4, -1.1, 0.2], [0.0, 0.6, 0.15]] {
            let xj = sub(x, j0.map(|v| v as f64));
            let rx = mat_vec(&rg, xj);
            let world: Vec<f64> =
                (0..3).map(|k| rx[k] + j0[k] as f64 + gt.world_transl[k] as f64).collect();
            let p = mat_vec(&rw, [world[0], world[1], world[2]]);
            let p = [p[0] + tw[0], p[1] + tw[1], p[2] + tw[2]];
            let us = 600.0 * p[0] / p[2] + 160.0;
            let vs = 600.0 * p[1] / p[2] + 120.0;
            let ours = gt.camera.project(&[x.map(|v| v as f32)])[0];
            let expect = surreal_pixel_to_flipped([us as f32, vs as f32]);
            assert!(
                (ours[0] - expect[0]).abs() < 2e-3 && (ours[1] - expect[1]).abs() < 2e-3,
                "{ours:?} {expect:?}"
            );
        }
    }

    #[test]
    fn rejects_non_finite_input() {
        let frame = SurrealFrame {
            pose: [0.0; 72],
            zrot: f32::NAN,
            joints3d_root: [0.0; 3],
            cam_loc: [5.0, 0.0, 1.0],
        };
        let e = surreal_ground_truth(&frame, [0.0; 3], [0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("zrot"), "{e}");
    }
}
