//! 3D error metrics in millimetres.
//!
//! # The frame of comparison
//!
//! The camera model fixes the depth and lets the focal length absorb the person's scale, so a
//! prediction carries no metric 3D position; and the predicted camera rotation stands in for the
//! global orientation. Both the predicted and the true body are therefore compared **in the
//! camera's orientation**: the predicted mesh is `R_pred X_pred` (the root-identity SMPL body
//! rotated by the predicted camera rotation), the true one is the true mesh rotated into the true
//! camera (`R_gt X_gt`, see [`crate::sample`]). A wrong camera rotation thus counts as a wrong
//! global orientation, as in the paper. Then:
//!
//! - `per_joint_mm` (MPJPE): mean distance over the 24 SMPL joints after translating the
//!   prediction so that its root joint (pelvis) meets the true one;
//! - `surface_mm`: mean distance over the mesh vertices under the same pelvis alignment;
//! - `recon_mm`: mean joint distance after the best 3D translation, i.e. after aligning the
//!   joint centroids (the paper's reconstruction error);
//! - `pa_mpjpe_mm`: mean joint distance after the best similarity transform (rotation, uniform
//!   scale, translation; Umeyama / Horn), as reported by later work.
//!
//! Every value is the mean over frames of the per-frame mean.

use crate::error::GraphError;
use serde::Serialize;

/// Errors of one frame, in millimetres (`surface_mm` is NaN when either mesh is absent).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameErrors {
    /// Mean vertex distance, pelvis aligned.
    pub surface_mm: f64,
    /// MPJPE, pelvis aligned.
    pub per_joint_mm: f64,
    /// Joint error after aligning centroids.
    pub recon_mm: f64,
    /// Joint error after a similarity Procrustes alignment.
    pub pa_mpjpe_mm: f64,
    /// Angle of the rotation of that alignment, degrees: the error of the global orientation
    /// (about 180 for a body facing the wrong way), for failure analyses.
    pub rotation_deg: f64,
    /// Fraction of the bones whose depth direction (towards or away from the camera) is the
    /// opposite of the truth's, among the bones whose true depth extent exceeds 3 cm: the
    /// limb-direction ambiguity of 2D evidence (NaN without such bones or with other than the
    /// 24 SMPL joints).
    pub depth_flips: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
fn to64(p: &[f32; 3]) -> [f64; 3] {
    [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]
}
fn centroid(p: &[[f64; 3]]) -> [f64; 3] {
    let n = p.len().max(1) as f64;
    let s = p.iter().fold([0.0; 3], |s, x| [s[0] + x[0], s[1] + x[1], s[2] + x[2]]);
    [s[0] / n, s[1] / n, s[2] / n]
}

/// Mean distance between corresponding points after translating `pred` by `shift`.
fn mean_dist(pred: &[[f64; 3]], truth: &[[f64; 3]], shift: [f64; 3]) -> f64 {
    let s: f64 = pred
        .iter()
        .zip(truth)
        .map(|(p, t)| norm(sub([p[0] + shift[0], p[1] + shift[1], p[2] + shift[2]], *t)))
        .sum();
    s / pred.len().max(1) as f64
}

/// The errors of one frame from predicted and true joints (and optionally vertices), in metres.
pub fn frame_errors(
    pred_joints: &[[f32; 3]],
    true_joints: &[[f32; 3]],
    pred_vertices: Option<&[[f32; 3]]>,
    true_vertices: Option<&[[f32; 3]]>,
) -> FrameErrors {
    let pj: Vec<[f64; 3]> = pred_joints.iter().map(to64).collect();
    let tj: Vec<[f64; 3]> = true_joints.iter().map(to64).collect();
    let root_shift = sub(tj[0], pj[0]);
    let per_joint = mean_dist(&pj, &tj, root_shift);
    let recon = mean_dist(&pj, &tj, sub(centroid(&tj), centroid(&pj)));
    let pa = procrustes_error(&pj, &tj);
    let rotation = rotation_angle(&best_rotation(
        &pj.iter().map(|x| sub(*x, centroid(&pj))).collect::<Vec<_>>(),
        &tj.iter().map(|x| sub(*x, centroid(&tj))).collect::<Vec<_>>(),
    ));
    let surface = match (pred_vertices, true_vertices) {
        (Some(p), Some(t)) if p.len() == t.len() && !p.is_empty() => {
            let pv: Vec<[f64; 3]> = p.iter().map(to64).collect();
            let tv: Vec<[f64; 3]> = t.iter().map(to64).collect();
            mean_dist(&pv, &tv, root_shift)
        }
        _ => f64::NAN,
    };
    FrameErrors {
        surface_mm: 1e3 * surface,
        per_joint_mm: 1e3 * per_joint,
        recon_mm: 1e3 * recon,
        pa_mpjpe_mm: 1e3 * pa,
        rotation_deg: rotation.to_degrees(),
        depth_flips: depth_flips(&pj, &tj),
    }
}

/// True depth extent (metres) a bone needs to count in [`FrameErrors::depth_flips`].
const FLIP_MIN_DEPTH: f64 = 0.03;

/// [`FrameErrors::depth_flips`] of camera-frame joints.
fn depth_flips(pred: &[[f64; 3]], truth: &[[f64; 3]]) -> f64 {
    let parents = mocap_types::SMPL_PARENTS;
    if pred.len() != parents.len() || truth.len() != parents.len() {
        return f64::NAN;
    }
    let (mut counted, mut flipped) = (0usize, 0usize);
    for (j, &p) in parents.iter().enumerate() {
        let Ok(p) = usize::try_from(p) else { continue };
        let dt = truth[j][2] - truth[p][2];
        if dt.abs() < FLIP_MIN_DEPTH {
            continue;
        }
        counted += 1;
        if (pred[j][2] - pred[p][2]) * dt < 0.0 {
            flipped += 1;
        }
    }
    if counted == 0 {
        f64::NAN
    } else {
        flipped as f64 / counted as f64
    }
}

/// The angle of a rotation matrix, radians in [0, pi].
pub fn rotation_angle(r: &[[f64; 3]; 3]) -> f64 {
    ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Mean distance after the similarity transform that best maps `pred` onto `truth`.
pub fn procrustes_error(pred: &[[f64; 3]], truth: &[[f64; 3]]) -> f64 {
    let (cp, ct) = (centroid(pred), centroid(truth));
    let p: Vec<[f64; 3]> = pred.iter().map(|x| sub(*x, cp)).collect();
    let t: Vec<[f64; 3]> = truth.iter().map(|x| sub(*x, ct)).collect();
    let r = best_rotation(&p, &t);
    let rp: Vec<[f64; 3]> = p.iter().map(|x| rot(&r, *x)).collect();
    let num: f64 = rp.iter().zip(&t).map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).sum();
    let den: f64 = p.iter().map(|a| a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sum();
    let s = if den > 0.0 { num / den } else { 1.0 };
    let aligned: Vec<[f64; 3]> = rp.iter().map(|a| [s * a[0], s * a[1], s * a[2]]).collect();
    mean_dist(&aligned, &t, [0.0; 3])
}

fn rot(r: &[[f64; 3]; 3], x: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * x[0] + r[0][1] * x[1] + r[0][2] * x[2],
        r[1][0] * x[0] + r[1][1] * x[1] + r[1][2] * x[2],
        r[2][0] * x[0] + r[2][1] * x[1] + r[2][2] * x[2],
    ]
}

/// The rotation minimising `sum |R p_i - t_i|^2` for centred point sets (Horn's quaternion
/// method: the eigenvector of the largest eigenvalue of a symmetric 4x4 matrix, by Jacobi).
#[allow(clippy::needless_range_loop)] // Jacobi rotations index rows and columns alike.
pub fn best_rotation(p: &[[f64; 3]], t: &[[f64; 3]]) -> [[f64; 3]; 3] {
    let mut s = [[0.0f64; 3]; 3];
    for (a, b) in p.iter().zip(t) {
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += a[i] * b[j];
            }
        }
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let mut n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let mut v = [[0.0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .filter(|(i, j)| i != j)
            .map(|(i, j)| n[i][j] * n[i][j])
            .sum();
        if off < 1e-30 {
            break;
        }
        for pi in 0..4 {
            for qi in pi + 1..4 {
                if n[pi][qi].abs() < 1e-300 {
                    continue;
                }
                let theta = (n[qi][qi] - n[pi][pi]) / (2.0 * n[pi][qi]);
                let tt = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let tt = if theta == 0.0 { 1.0 } else { tt };
                let c = 1.0 / (tt * tt + 1.0).sqrt();
                let sn = tt * c;
                for k in 0..4 {
                    let (a, b) = (n[k][pi], n[k][qi]);
                    n[k][pi] = c * a - sn * b;
                    n[k][qi] = sn * a + c * b;
                }
                for k in 0..4 {
                    let (a, b) = (n[pi][k], n[qi][k]);
                    n[pi][k] = c * a - sn * b;
                    n[qi][k] = sn * a + c * b;
                }
                for row in v.iter_mut() {
                    let (a, b) = (row[pi], row[qi]);
                    row[pi] = c * a - sn * b;
                    row[qi] = sn * a + c * b;
                }
            }
        }
    }
    let best = (0..4).max_by(|&a, &b| n[a][a].total_cmp(&n[b][b])).unwrap_or(0);
    let q = [v[0][best], v[1][best], v[2][best], v[3][best]];
    let qn = (q.iter().map(|x| x * x).sum::<f64>()).sqrt().max(1e-300);
    let [w, x, y, z] = q.map(|a| a / qn);
    [
        [w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ]
}

/// The averaged metrics of one method.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct MethodMetrics {
    /// Method name (the pipeline's name).
    pub method: String,
    /// Mean surface error, mm.
    pub surface_mm: f64,
    /// Mean per-joint error, mm.
    pub per_joint_mm: f64,
    /// Mean reconstruction error, mm.
    pub recon_mm: f64,
    /// Mean PA-MPJPE, mm.
    pub pa_mpjpe_mm: f64,
    /// Number of frames averaged.
    pub frames: usize,
}

/// Largest mean error, in mm, a converged run can report: 100 m. Beyond it (or non-finite) the
/// fit diverged (a learning rate of 1e6 gave 141,855,844 mm with exit status 0).
pub const MAX_PLAUSIBLE_ERROR_MM: f64 = 1e5;

impl MethodMetrics {
    /// An error when a mean error is non-finite (with frames evaluated) or above
    /// [`MAX_PLAUSIBLE_ERROR_MM`]: the run diverged, and its numbers must not pass for a result.
    ///
    /// # Errors
    /// [`GraphError::Invalid`] naming the metric, its value and what to change.
    pub fn check_plausible(&self) -> Result<(), GraphError> {
        let all = [("per-joint", self.per_joint_mm), ("reconstruction", self.recon_mm)];
        for (what, v) in all {
            if self.frames > 0 && (!v.is_finite() || v > MAX_PLAUSIBLE_ERROR_MM) {
                return Err(GraphError::Invalid(format!(
                    "`{}` diverged: mean {what} error {v:.0} mm over {} frames (more than \
                     {MAX_PLAUSIBLE_ERROR_MM} mm); the metrics were written, but lower the \
                     schedule's `learning_rate` (or check the losses' weights)",
                    self.method, self.frames
                )));
            }
        }
        Ok(())
    }

    /// Averages per-frame errors (NaN surface errors are skipped).
    pub fn average(method: &str, frames: &[FrameErrors]) -> Self {
        let mean = |f: fn(&FrameErrors) -> f64| {
            let v: Vec<f64> = frames.iter().map(f).filter(|x| x.is_finite()).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        Self {
            method: method.to_string(),
            surface_mm: mean(|e| e.surface_mm),
            per_joint_mm: mean(|e| e.per_joint_mm),
            recon_mm: mean(|e| e.recon_mm),
            pa_mpjpe_mm: mean(|e| e.pa_mpjpe_mm),
            frames: frames.len(),
        }
    }
}

/// A Markdown table of methods.
pub fn markdown_table(rows: &[MethodMetrics]) -> String {
    let mut s = String::from(
        "| method | surface (mm) | per-joint (mm) | reconstruction (mm) | PA-MPJPE (mm) | frames |\n|---|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {} |\n",
            r.method, r.surface_mm, r.per_joint_mm, r.recon_mm, r.pa_mpjpe_mm, r.frames
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rz(a: f64) -> [[f64; 3]; 3] {
        [[a.cos(), -a.sin(), 0.0], [a.sin(), a.cos(), 0.0], [0.0, 0.0, 1.0]]
    }

    #[test]
    fn procrustes_undoes_a_similarity_exactly() {
        let p: Vec<[f64; 3]> = (0..24)
            .map(|i| [(i as f64 * 0.37).sin(), (i as f64 * 0.71).cos(), 0.1 * i as f64])
            .collect();
        let r = rz(0.7);
        let t: Vec<[f64; 3]> = p
            .iter()
            .map(|x| {
                let y = rot(&r, *x);
                [1.3 * y[0] + 0.2, 1.3 * y[1] - 0.1, 1.3 * y[2] + 3.0]
            })
            .collect();
        assert!(procrustes_error(&p, &t) < 1e-9, "{}", procrustes_error(&p, &t));
        // The alignment's rotation is the one applied (0.7 rad about z), and frame_errors
        // reports its angle.
        let c = |v: &[[f64; 3]]| v.iter().map(|x| sub(*x, centroid(v))).collect::<Vec<_>>();
        assert!((rotation_angle(&best_rotation(&c(&p), &c(&t))) - 0.7).abs() < 1e-9);
        let f32s = |v: &[[f64; 3]]| v.iter().map(|x| x.map(|a| a as f32)).collect::<Vec<_>>();
        let e = frame_errors(&f32s(&p), &f32s(&t), None, None);
        assert!((e.rotation_deg - 0.7f64.to_degrees()).abs() < 1e-2, "{e:?}");
        // Not invariant to a non-similarity change: a shear leaves an error.
        let sheared: Vec<[f64; 3]> = t.iter().map(|x| [x[0] + 0.5 * x[1], x[1], x[2]]).collect();
        assert!(procrustes_error(&p, &sheared) > 1e-3);
    }

    #[test]
    fn alignments_remove_what_they_claim() {
        let truth: Vec<[f32; 3]> =
            (0..24).map(|i| [0.01 * i as f32, (i as f32).sin(), 0.0]).collect();
        // A pure translation: every aligned error is 0.
        let moved: Vec<[f32; 3]> =
            truth.iter().map(|p| [p[0] + 1.0, p[1] - 2.0, p[2] + 0.5]).collect();
        let e = frame_errors(&moved, &truth, Some(&moved), Some(&truth));
        assert!(e.per_joint_mm < 1e-3 && e.recon_mm < 1e-3 && e.surface_mm < 1e-3);
        // One joint off by 24 mm: MPJPE 1 mm after pelvis alignment (joint 5 moved).
        let mut off = truth.clone();
        off[5][2] += 0.024;
        let e = frame_errors(&off, &truth, None, None);
        assert!((e.per_joint_mm - 1.0).abs() < 1e-3, "{e:?}");
        assert!(e.surface_mm.is_nan());
        // The centroid alignment spreads it: 1 mm shift for all, joint 5 keeps 23 mm.
        assert!((e.recon_mm - 46.0 / 24.0).abs() < 1e-3, "{e:?}");
    }

    #[test]
    fn depth_flips_count_bones_pointing_the_other_way_in_depth() {
        // Every joint 5 cm deeper than its parent: all 23 bones count.
        let parents = mocap_types::SMPL_PARENTS;
        let mut truth = vec![[0.0f32; 3]; 24];
        for j in 1..24 {
            let p = parents[j] as usize;
            truth[j] = [truth[p][0] + 0.01, truth[p][1] + 0.1, truth[p][2] + 0.05];
        }
        assert_eq!(frame_errors(&truth, &truth, None, None).depth_flips, 0.0);
        // Mirror the left elbow's bone (joint 18, parent 16) in depth: one flip in 23.
        let mut pred = truth.clone();
        let d = truth[18][2] - truth[16][2];
        for j in [18, 20, 22] {
            pred[j][2] -= 2.0 * d;
        }
        let e = frame_errors(&pred, &truth, None, None);
        assert!((e.depth_flips - 1.0 / 23.0).abs() < 1e-12, "{e:?}");
        assert!(frame_errors(&pred[..10], &truth[..10], None, None).depth_flips.is_nan());
    }
}
