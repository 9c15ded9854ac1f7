//! Sampling of body shapes and cameras.
//!
//! The world frame is SMPL's body frame (y up); the ground-plane trajectory of a motion lies
//! in x/z. A [`CameraPose`] maps world points to the OpenCV camera frame (x right, y down,
//! z forward) and projects them with a pinhole `(f, cx, cy)`.

use crate::rng::Rng;
use crate::rot::{self, Mat3};
use serde::{Deserialize, Serialize};

/// Distribution of SMPL shape coefficients: independent normals per component, clipped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ShapeDistribution {
    /// Number of coefficients drawn.
    pub num_betas: usize,
    /// Mean per component (missing entries are 0).
    pub mean: Vec<f32>,
    /// Standard deviation per component (missing entries use `default_std`).
    pub std: Vec<f32>,
    /// Standard deviation of components without an entry in `std`.
    pub default_std: f32,
    /// Every coefficient is clipped to `[-clip, clip]`.
    pub clip: f32,
}

impl Default for ShapeDistribution {
    fn default() -> Self {
        Self { num_betas: 10, mean: Vec::new(), std: vec![1.0, 0.8], default_std: 0.5, clip: 2.5 }
    }
}

impl ShapeDistribution {
    /// Draws one shape vector.
    pub fn sample(&self, rng: &mut Rng) -> Vec<f32> {
        (0..self.num_betas)
            .map(|k| {
                let m = self.mean.get(k).copied().unwrap_or(0.0);
                let s = self.std.get(k).copied().unwrap_or(self.default_std);
                rng.gauss(m, s).clamp(-self.clip, self.clip)
            })
            .collect()
    }
}

/// Ranges the camera is drawn from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CameraRanges {
    /// Image width and height in pixels.
    pub image_size: (u32, u32),
    /// Horizontal distance from the camera to the centre of the person's trajectory, metres.
    pub distance: (f32, f32),
    /// Camera height above the pelvis' standing height, metres.
    pub height: (f32, f32),
    /// Azimuth of the camera around the trajectory centre, radians (0: on the +z side).
    pub yaw: (f32, f32),
    /// Focal length in pixels.
    pub focal: (f32, f32),
    /// Aim-point jitter (metres, per axis) so the person is not always centred.
    pub aim_jitter: f32,
    /// Camera roll, radians.
    pub roll: (f32, f32),
}

impl Default for CameraRanges {
    fn default() -> Self {
        Self {
            image_size: (320, 240),
            distance: (3.0, 6.0),
            height: (-0.3, 0.8),
            yaw: (-std::f32::consts::PI, std::f32::consts::PI),
            focal: (300.0, 420.0),
            aim_jitter: 0.25,
            roll: (-0.05, 0.05),
        }
    }
}

/// A pinhole camera: `p_cam = rotation * X_world + translation`,
/// `u = focal * x / z + cx`, `v = focal * y / z + cy`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraPose {
    /// `cam_from_world` rotation, row-major.
    pub rotation: [[f32; 3]; 3],
    /// `cam_from_world` translation, metres.
    pub translation: [f32; 3],
    /// Focal length, pixels.
    pub focal: f32,
    /// Principal point, pixels.
    pub principal: [f32; 2],
    /// Image width and height, pixels.
    pub image_size: [u32; 2],
}

impl CameraPose {
    /// A camera at `position` looking at `target` (world y up), with `roll` about its axis.
    pub fn look_at(
        position: [f64; 3],
        target: [f64; 3],
        roll: f64,
        focal: f32,
        image_size: [u32; 2],
    ) -> Self {
        let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let norm = |a: [f64; 3]| {
            let n = libm::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).max(1e-12);
            [a[0] / n, a[1] / n, a[2] / n]
        };
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        };
        let z = norm(sub(target, position));
        let x = norm(cross(z, [0.0, 1.0, 0.0]));
        let y = cross(z, x);
        let r: Mat3 = rot::mul(&rot::rot_z(roll), &[x, y, z]);
        let t = rot::apply(&r, position);
        let mut rotation = [[0.0f32; 3]; 3];
        for (o, i) in rotation.iter_mut().zip(r.iter()) {
            *o = [i[0] as f32, i[1] as f32, i[2] as f32];
        }
        Self {
            rotation,
            translation: [-t[0] as f32, -t[1] as f32, -t[2] as f32],
            focal,
            principal: [(image_size[0] as f32 - 1.0) * 0.5, (image_size[1] as f32 - 1.0) * 0.5],
            image_size,
        }
    }

    /// A world point in the camera frame.
    pub fn to_camera(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }

    /// Projects a camera-frame point to pixels.
    pub fn project_camera(&self, c: [f32; 3]) -> [f32; 2] {
        [self.focal * c[0] / c[2] + self.principal[0], self.focal * c[1] / c[2] + self.principal[1]]
    }

    /// Projects a world point to pixels.
    pub fn project(&self, p: [f32; 3]) -> [f32; 2] {
        self.project_camera(self.to_camera(p))
    }

    /// The camera centre in world coordinates.
    pub fn centre(&self) -> [f32; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            -(r[0][0] * t[0] + r[1][0] * t[1] + r[2][0] * t[2]),
            -(r[0][1] * t[0] + r[1][1] * t[1] + r[2][1] * t[2]),
            -(r[0][2] * t[0] + r[1][2] * t[1] + r[2][2] * t[2]),
        ]
    }
}

impl CameraRanges {
    /// Draws a camera looking at a person whose pelvis follows `trajectory` (world points).
    ///
    /// The camera aims at the trajectory's bounding-box centre (plus jitter) and is moved back
    /// until every trajectory point projects well inside the image, so the
    /// person moves in the frame but stays in view.
    pub fn sample(&self, rng: &mut Rng, trajectory: &[[f32; 3]]) -> CameraPose {
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in trajectory {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if trajectory.is_empty() {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        let j = self.aim_jitter;
        let target = [
            (0.5 * (lo[0] + hi[0]) + rng.uniform(-j, j)) as f64,
            (rng.uniform(-0.5 * j, 0.5 * j) - 0.2) as f64,
            (0.5 * (lo[2] + hi[2]) + rng.uniform(-j, j)) as f64,
        ];
        let yaw = rng.range(self.yaw) as f64;
        let height = rng.range(self.height) as f64;
        let focal = rng.range(self.focal);
        let roll = rng.range(self.roll) as f64;
        let mut distance = rng.range(self.distance).max(0.5) as f64;
        let size = [self.image_size.0.max(1), self.image_size.1.max(1)];
        for _ in 0..40 {
            let position = [
                target[0] + distance * libm::sin(yaw),
                height,
                target[2] + distance * libm::cos(yaw),
            ];
            let cam = CameraPose::look_at(position, target, roll, focal, size);
            // Check the pelvis and the head/feet extent around it.
            let inside = trajectory.iter().all(|p| {
                [-0.9f32, 0.0, 0.7].iter().all(|dy| {
                    let c = cam.to_camera([p[0], p[1] + dy, p[2]]);
                    if c[2] < 0.5 {
                        return false;
                    }
                    let uv = cam.project_camera(c);
                    let (w, h) = (size[0] as f32, size[1] as f32);
                    (uv[0] - cam.principal[0]).abs() < 0.4 * w
                        && (uv[1] - cam.principal[1]).abs() < 0.46 * h
                })
            });
            if inside {
                return cam;
            }
            distance *= 1.12;
        }
        let position =
            [target[0] + distance * libm::sin(yaw), height, target[2] + distance * libm::cos(yaw)];
        CameraPose::look_at(position, target, roll, focal, size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_puts_the_target_in_the_centre_with_y_down() {
        let cam = CameraPose::look_at([0.0, 0.0, 5.0], [0.0, 0.0, 0.0], 0.0, 300.0, [320, 240]);
        let uv = cam.project([0.0, 0.0, 0.0]);
        assert!((uv[0] - 159.5).abs() < 1e-4 && (uv[1] - 119.5).abs() < 1e-4);
        // World up projects upwards (smaller v); the body's left (+x, facing the camera)
        // appears on the image right.
        assert!(cam.project([0.0, 1.0, 0.0])[1] < 119.0);
        assert!(cam.project([1.0, 0.0, 0.0])[0] > 160.0);
        let c = cam.centre();
        assert!((c[2] - 5.0).abs() < 1e-5 && c[0].abs() < 1e-5);
    }

    #[test]
    fn sampled_cameras_keep_the_trajectory_in_view() {
        let ranges = CameraRanges::default();
        let traj: Vec<[f32; 3]> = (0..50).map(|i| [0.0, 0.0, i as f32 * 0.08]).collect();
        for seed in 0..20 {
            let cam = ranges.sample(&mut Rng::new(seed), &traj);
            for p in &traj {
                let uv = cam.project(*p);
                assert!(uv[0] > 0.0 && uv[0] < 320.0 && uv[1] > 0.0 && uv[1] < 240.0, "{uv:?}");
            }
        }
    }

    #[test]
    fn shapes_follow_the_distribution() {
        let d = ShapeDistribution { clip: 1.0, ..Default::default() };
        let mut rng = Rng::new(5);
        let s: Vec<Vec<f32>> = (0..2000).map(|_| d.sample(&mut rng)).collect();
        assert!(s.iter().all(|b| b.len() == 10 && b.iter().all(|v| v.abs() <= 1.0)));
        let m0 = s.iter().map(|b| b[0]).sum::<f32>() / 2000.0;
        assert!(m0.abs() < 0.08);
        assert!(s.iter().any(|b| b[0] == 1.0), "clipping reached");
    }
}
