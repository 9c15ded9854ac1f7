//! What flows from a source into the graph: frames with their evidence and ground truth, and
//! the conversion of the generator's world-frame truth into the paper's parameters.
//!
//! # The ground-truth parameters
//!
//! The network predicts, per crop, the 23 body-joint rotations, the shape, a camera rotation
//! `R` (which stands in for SMPL's global orientation), a translation `(tx, ty)` at a fixed depth
//! `D` and a focal length `f`, with the principal point at the crop centre
//! (DESIGN.md section 3). The generator instead records a world pose (root orientation `R0`,
//! translation) and a real camera (`Rc`, `tc`, its own focal length and principal point). The
//! equivalent parameters are:
//!
//! - `R = Rc R0`, converted to the Euler angles of `Rx(a) Ry(b) Rz(c)`;
//! - with `X_j` the joints of the root-identity body (so `R X_j` equals the true camera-frame
//!   joint up to a translation), `(f, f tx, f ty)` are the linear least-squares fit of the
//!   crop-pixel projections `u_j - c = (f (R X_j)_x + f tx) / ((R X_j)_z + D)` (and `v`) to the
//!   true 2D joints mapped into the crop. The fit is exact for the root and up to the
//!   difference between the true depth and `D` elsewhere (a few pixels at most).

use mocap_camera::{axis_angle_to_matrix, matrix_to_euler, Mat3};
use mocap_net::Prediction;
use mocap_types::{Crop, FlowField, Keypoints2d, Mask};
use std::sync::Arc;

/// The paper's per-frame parameters (the network's output layout).
pub type Params = Prediction;

/// Ground truth of one frame, in the frame the metrics compare in.
#[derive(Debug, Clone)]
pub struct FrameTruth {
    /// The equivalent paper parameters (see the module docs).
    pub params: Params,
    /// The 24 joints in the camera's orientation (metres; origin arbitrary, metrics align it).
    pub joints: Vec<[f32; 3]>,
    /// The mesh vertices in the camera's orientation, when the source has them.
    pub vertices: Option<Vec<[f32; 3]>>,
}

/// One frame, as a source delivers it.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Index of the sequence within the source.
    pub sequence: usize,
    /// Index of the frame within its sequence.
    pub frame: usize,
    /// The person crop's transform (full image <-> crop pixels).
    pub crop: Crop,
    /// The network input: planar channels (RGB then one heat map per keypoint), `size x size`.
    pub input: Arc<Vec<f32>>,
    /// Detected (or exact) keypoints in SMPL joint order, full-image pixels.
    pub keypoints: Keypoints2d,
    /// Foreground mask of the full image.
    pub mask: Option<Arc<Mask>>,
    /// Optical flow from this frame to the next, full-image pixels.
    pub flow: Option<Arc<FlowField>>,
    /// The full RGB frame, for overlays.
    pub rgb: Option<Arc<image::RgbImage>>,
    /// Ground truth, when known.
    pub truth: Option<FrameTruth>,
}

/// One sequence of consecutive frames.
#[derive(Debug, Clone)]
pub struct SequenceSamples {
    /// Sequence name (for output files).
    pub name: String,
    /// Index within the source.
    pub index: usize,
    /// The frames in order.
    pub frames: Vec<Sample>,
}

/// Heat-map channels the network input carries (one per SMPL joint).
pub const HEATMAPS: usize = 24;

/// Builds the planar network input: RGB in `[-0.5, 0.5]`, then one Gaussian heat map per
/// keypoint (crop pixels, standard deviation `size / 32`, peak = confidence).
pub fn network_input(crop_rgb: &image::RgbImage, keypoints_in_crop: &Keypoints2d) -> Vec<f32> {
    let (w, h) = (crop_rgb.width() as usize, crop_rgb.height() as usize);
    let plane = w * h;
    let mut out = vec![0.0f32; (3 + HEATMAPS) * plane];
    for (i, p) in crop_rgb.pixels().enumerate() {
        for c in 0..3 {
            out[c * plane + i] = f32::from(p.0[c]) / 255.0 - 0.5;
        }
    }
    let sigma = w as f32 / 32.0;
    let inv = 1.0 / (2.0 * sigma * sigma);
    let reach = (3.0 * sigma).ceil() as i64;
    for (k, (pt, &conf)) in
        keypoints_in_crop.points().iter().zip(keypoints_in_crop.confidences()).enumerate()
    {
        if k >= HEATMAPS || conf <= 0.0 || !(pt[0].is_finite() && pt[1].is_finite()) {
            continue;
        }
        let map = &mut out[(3 + k) * plane..(4 + k) * plane];
        let (cx, cy) = (pt[0].round() as i64, pt[1].round() as i64);
        for y in (cy - reach).max(0)..(cy + reach + 1).min(h as i64) {
            for x in (cx - reach).max(0)..(cx + reach + 1).min(w as i64) {
                let d2 = (x as f32 - pt[0]).powi(2) + (y as f32 - pt[1]).powi(2);
                map[y as usize * w + x as usize] = conf * (-d2 * inv).exp();
            }
        }
    }
    out
}

/// `a * b` for 3x3 matrices.
pub(crate) fn mat_mul(a: &Mat3<f32>, b: &Mat3<f32>) -> Mat3<f32> {
    let mut m = [[0.0f32; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// `m * x`.
pub fn mat_vec(m: &Mat3<f32>, x: [f32; 3]) -> [f32; 3] {
    [
        m[0][0] * x[0] + m[0][1] * x[1] + m[0][2] * x[2],
        m[1][0] * x[0] + m[1][1] * x[1] + m[1][2] * x[2],
        m[2][0] * x[0] + m[2][1] * x[1] + m[2][2] * x[2],
    ]
}

/// The world-frame truth of one frame, as the generator (or a loader) records it.
#[derive(Debug, Clone, Copy)]
pub struct WorldTruth<'a> {
    /// SMPL pose, 72 values (root orientation first).
    pub pose: &'a [f32],
    /// Shape.
    pub betas: &'a [f32],
    /// The 24 joints in the world frame.
    pub joints_world: &'a [[f32; 3]],
    /// The 24 joints projected into the full image.
    pub joints2d: &'a [[f32; 2]],
    /// Camera rotation, `cam_from_world`.
    pub cam_rotation: Mat3<f32>,
    /// The shaped rest-pose root joint `J0` of the body model.
    pub rest_root: [f32; 3],
}

/// The paper's parameters equivalent to a world-frame truth (module docs), for a crop and a
/// fixed depth; also returns the joints in the camera's orientation.
pub fn paper_params(t: &WorldTruth<'_>, crop: &Crop, depth: f32) -> (Params, Vec<[f32; 3]>) {
    let root = [t.pose[0], t.pose[1], t.pose[2]];
    let r0 = axis_angle_to_matrix(root);
    let r = mat_mul(&t.cam_rotation, &r0);
    let angles = matrix_to_euler(&r);
    // R X_j = Rc (world_j - world_0) + R J0.
    let rj0 = mat_vec(&r, t.rest_root);
    let w0 = t.joints_world[0];
    let joints_cam: Vec<[f32; 3]> = t
        .joints_world
        .iter()
        .map(|w| mat_vec(&t.cam_rotation, [w[0] - w0[0], w[1] - w0[1], w[2] - w0[2]]))
        .map(|d| [d[0] + rj0[0], d[1] + rj0[1], d[2] + rj0[2]])
        .collect();
    let (focal, trans) = fit_focal_translation(&joints_cam, t.joints2d, crop, depth);
    let params =
        Params { pose: t.pose[3..72].to_vec(), betas: t.betas.to_vec(), angles, trans, focal };
    (params, joints_cam)
}

/// The focal length (crop pixels) and translation `(tx, ty)` of the paper's camera at the fixed
/// `depth` that best project `joints_cam` (`R X_j`: the root-identity body's joints in the
/// camera's orientation) onto `joints2d` (full-image pixels): the linear least-squares fit of
/// the module docs.
pub fn fit_focal_translation(
    joints_cam: &[[f32; 3]],
    joints2d: &[[f32; 2]],
    crop: &Crop,
    depth: f32,
) -> (f32, [f32; 2]) {
    // Least squares in (a, b, c) = (f, f tx, f ty):
    // (u - cx) z = a X + b, (v - cy) z = a Y + c, with z = Z + D.
    let cc = 0.5 * (crop.size as f32 - 1.0);
    let (mut sxx, mut sx, mut n) = (0.0f64, 0.0f64, 0.0f64);
    let (mut sxu, mut su, mut sv, mut sy) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (x, p) in joints_cam.iter().zip(joints2d) {
        let q = crop.full_to_crop(*p);
        let z = f64::from(x[2] + depth);
        let (u, v) = (f64::from(q[0] - cc) * z, f64::from(q[1] - cc) * z);
        let (xx, yy) = (f64::from(x[0]), f64::from(x[1]));
        sxx += xx * xx + yy * yy;
        sx += xx;
        sy += yy;
        n += 1.0;
        sxu += xx * u + yy * v;
        su += u;
        sv += v;
    }
    // Normal equations of [a b c]: rows from u (X, 1, 0) and v (Y, 0, 1).
    // [sxx sx sy; sx n 0; sy 0 n] [a b c]^T = [sxu su sv]^T
    let det = sxx * n * n - sx * sx * n - sy * sy * n;
    let a = if det.abs() > 1e-12 { (sxu * n * n - sx * su * n - sy * sv * n) / det } else { 300.0 };
    let b = (su - sx * a) / n.max(1.0);
    let c = (sv - sy * a) / n.max(1.0);
    let focal = a.max(1.0);
    (focal as f32, [(b / focal) as f32, (c / focal) as f32])
}

/// Maps world-frame points into the camera's orientation with the same origin as
/// [`paper_params`]' joints (`Rc (x - world_0) + R J0`).
pub fn world_to_cam_orientation(t: &WorldTruth<'_>, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let r = mat_mul(&t.cam_rotation, &axis_angle_to_matrix([t.pose[0], t.pose[1], t.pose[2]]));
    let rj0 = mat_vec(&r, t.rest_root);
    let w0 = t.joints_world[0];
    points
        .iter()
        .map(|w| mat_vec(&t.cam_rotation, [w[0] - w0[0], w[1] - w0[1], w[2] - w0[2]]))
        .map(|d| [d[0] + rj0[0], d[1] + rj0[1], d[2] + rj0[2]])
        .collect()
}
