//! The Euler-angle perspective camera, batched projection and its reverse-mode gradient.

// 3x3 index arithmetic reads clearer with explicit indices.
#![allow(clippy::needless_range_loop)]

use crate::error::{CameraError, Result};
use crate::real::Real;
use crate::rotation::{euler_to_matrix, euler_vjp, mat_vec, transpose, Mat3};
use mocap_types::Crop;

/// Which projection a [`Camera`] uses and which of its parameters a pipeline treats as free.
///
/// In every variant `p = R X + (tx, ty, D)` with `R = Rx(a) Ry(b) Rz(c)`. The gradient
/// ([`Camera::vjp`]) reports all parameters exactly in every variant; the variant only says which
/// ones are meant to be optimised (`free_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Projection {
    /// Perspective, depth `D` fixed by the pipeline, focal length free (the paper's setting:
    /// the focal length absorbs the person's scale). `u = f p.x / p.z + cx`.
    #[default]
    FixedDepth,
    /// Perspective, focal length known, depth `D` free. Same formula as `FixedDepth`.
    FreeDepth,
    /// Weak perspective: `u = f p.x / D + cx`, `v = f p.y / D + cy` (every point at the
    /// reference depth `D`). Only `f / D` matters; `D` is fixed and `f` free.
    WeakPerspective,
}

impl Projection {
    /// Whether the focal length is a free parameter.
    pub fn free_focal(self) -> bool {
        !matches!(self, Projection::FreeDepth)
    }
    /// Whether the depth is a free parameter.
    pub fn free_depth(self) -> bool {
        matches!(self, Projection::FreeDepth)
    }
}

/// The camera parameters a predictor outputs (the camera model of `ARCHITECTURE.md`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraParams {
    /// Euler angles `[a, b, c]` (radians), `R = Rx(a) Ry(b) Rz(c)` maps body to camera.
    pub angles: [f32; 3],
    /// Translation along the camera x axis (metres).
    pub tx: f32,
    /// Translation along the camera y axis (metres).
    pub ty: f32,
    /// Depth `D` of the body origin along the camera z axis (metres).
    pub depth: f32,
    /// Focal length in pixels.
    pub focal: f32,
}

/// The gradient of a scalar loss with respect to the camera parameters (same layout as
/// [`CameraParams`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraGrad {
    /// d loss / d angles: [`CameraGrad::rotation`] chained through `R(a, b, c)`.
    pub angles: [f32; 3],
    /// d loss / d R (row-major) of the rotation `R = Rx(a) Ry(b) Rz(c)`: the gradient a
    /// predictor with another rotation form (a 6D output, say) chains through its own map.
    pub rotation: [[f32; 3]; 3],
    /// d loss / d tx.
    pub tx: f32,
    /// d loss / d ty.
    pub ty: f32,
    /// d loss / d depth.
    pub depth: f32,
    /// d loss / d focal.
    pub focal: f32,
}

/// An Euler-angle camera: parameters, principal point and projection variant.
///
/// ```
/// use mocap_camera::{Camera, CameraParams, Projection};
/// let cam = Camera {
///     params: CameraParams { angles: [0.0; 3], tx: 0.0, ty: 0.0, depth: 5.0, focal: 500.0 },
///     principal_point: [63.5, 63.5],
///     projection: Projection::FixedDepth,
/// };
/// let uv = cam.project(&[[0.1, -0.2, 0.0]]);
/// assert!((uv[0][0] - (63.5 + 10.0)).abs() < 1e-4);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Rotation, translation, depth and focal length.
    pub params: CameraParams,
    /// Principal point `(cx, cy)` in pixels (the crop centre for a crop camera).
    pub principal_point: [f32; 2],
    /// Projection variant.
    pub projection: Projection,
}

/// The camera parameters converted to `T`, plus everything derived from them that the
/// per-point loops need.
struct Prepared<T> {
    r: Mat3<T>,
    t: [T; 3],
    f: T,
    c: [T; 2],
    weak: bool,
}

/// Running sums of d loss / d (R, t, f) over points.
struct Accum<T> {
    r: Mat3<T>,
    t: [T; 3],
    f: T,
}

impl<T: Real> Default for Accum<T> {
    fn default() -> Self {
        Self { r: [[T::ZERO; 3]; 3], t: [T::ZERO; 3], f: T::ZERO }
    }
}

impl<T: Real> Prepared<T> {
    #[inline]
    fn project(&self, x: [T; 3]) -> [T; 2] {
        let q = mat_vec(&self.r, x);
        let p = [q[0] + self.t[0], q[1] + self.t[1], q[2] + self.t[2]];
        let z = if self.weak { self.t[2] } else { p[2] };
        [self.f * p[0] / z + self.c[0], self.f * p[1] / z + self.c[1]]
    }

    /// Adds one point's contribution to `acc` and returns d loss / d X for it.
    #[inline]
    fn vjp_point(&self, acc: &mut Accum<T>, x: [T; 3], g: [T; 2]) -> [T; 3] {
        let q = mat_vec(&self.r, x);
        let p = [q[0] + self.t[0], q[1] + self.t[1], q[2] + self.t[2]];
        let (gu, gv) = (g[0], g[1]);
        let gp = if self.weak {
            // u = f p.x / D: D is the translation's z, p.z does not enter.
            let inv = T::ONE / self.t[2];
            acc.f += (gu * p[0] + gv * p[1]) * inv;
            acc.t[2] += -(gu * p[0] + gv * p[1]) * self.f * inv * inv;
            [gu * self.f * inv, gv * self.f * inv, T::ZERO]
        } else {
            let inv = T::ONE / p[2];
            acc.f += (gu * p[0] + gv * p[1]) * inv;
            let fz = self.f * inv;
            [gu * fz, gv * fz, -(gu * p[0] + gv * p[1]) * fz * inv]
        };
        for k in 0..3 {
            acc.t[k] += gp[k];
            for j in 0..3 {
                acc.r[k][j] += gp[k] * x[j];
            }
        }
        // R^T gp.
        let r = &self.r;
        [
            r[0][0] * gp[0] + r[1][0] * gp[1] + r[2][0] * gp[2],
            r[0][1] * gp[0] + r[1][1] * gp[1] + r[2][1] * gp[2],
            r[0][2] * gp[0] + r[1][2] * gp[1] + r[2][2] * gp[2],
        ]
    }
}

impl Camera {
    /// Checks that the parameters are finite, the focal length positive and (for the weak
    /// perspective) the depth non-zero.
    pub fn validate(&self) -> Result<()> {
        let p = &self.params;
        let named = [
            ("angles[0]", p.angles[0]),
            ("angles[1]", p.angles[1]),
            ("angles[2]", p.angles[2]),
            ("tx", p.tx),
            ("ty", p.ty),
            ("depth", p.depth),
            ("principal_point[0]", self.principal_point[0]),
            ("principal_point[1]", self.principal_point[1]),
        ];
        for (name, v) in named {
            if !v.is_finite() {
                return Err(CameraError::BadParameter {
                    parameter: name,
                    value: v,
                    expected: "a finite number",
                });
            }
        }
        if !(p.focal.is_finite() && p.focal > 0.0) {
            return Err(CameraError::BadParameter {
                parameter: "focal",
                value: p.focal,
                expected: "a positive finite number of pixels",
            });
        }
        if self.projection == Projection::WeakPerspective && p.depth == 0.0 {
            return Err(CameraError::BadParameter {
                parameter: "depth",
                value: p.depth,
                expected: "non-zero for the weak perspective",
            });
        }
        Ok(())
    }

    /// The rotation `R = Rx(a) Ry(b) Rz(c)` (`cam_from_body` without translation).
    pub fn rotation(&self) -> Mat3 {
        euler_to_matrix(self.params.angles)
    }

    /// A point of the body frame in the camera frame: `R X + (tx, ty, D)`.
    pub fn to_camera(&self, x: [f32; 3]) -> [f32; 3] {
        let p = mat_vec(&self.rotation(), x);
        [p[0] + self.params.tx, p[1] + self.params.ty, p[2] + self.params.depth]
    }

    fn prepare<T: Real>(&self) -> Prepared<T> {
        let p = &self.params;
        let a = p.angles.map(|x| T::from_f64(x as f64));
        Prepared {
            r: euler_to_matrix(a),
            t: [p.tx, p.ty, p.depth].map(|x| T::from_f64(x as f64)),
            f: T::from_f64(p.focal as f64),
            c: self.principal_point.map(|x| T::from_f64(x as f64)),
            weak: self.projection == Projection::WeakPerspective,
        }
    }

    /// Projects body-frame points to pixels. Points on or behind the camera plane (`p.z <= 0`,
    /// perspective only) give non-finite or mirrored pixels: this is not checked in the hot path.
    pub fn project(&self, points: &[[f32; 3]]) -> Vec<[f32; 2]> {
        let mut out = vec![[0.0; 2]; points.len()];
        self.project_generic::<f32>(points, &mut out);
        out
    }

    /// [`Camera::project`] into a caller's buffer (`out.len() == points.len()`).
    pub fn project_into(&self, points: &[[f32; 3]], out: &mut [[f32; 2]]) -> Result<()> {
        check_len("out", points.len(), out.len())?;
        self.project_generic::<f32>(points, out);
        Ok(())
    }

    /// [`Camera::project`] on flat buffers: `xyz` holds `3 N` coordinates, `uv` receives `2 N`.
    pub fn project_flat(&self, xyz: &[f32], uv: &mut [f32]) -> Result<()> {
        let n = num_points(xyz)?;
        check_len("uv", 2 * n, uv.len())?;
        let pr = self.prepare::<f32>();
        for (x, o) in xyz.chunks_exact(3).zip(uv.chunks_exact_mut(2)) {
            o.copy_from_slice(&pr.project([x[0], x[1], x[2]]));
        }
        Ok(())
    }

    /// Projection in any float type (`f64` gives the reference used in tests).
    pub fn project_generic<T: Real>(&self, points: &[[T; 3]], out: &mut [[T; 2]]) {
        let pr = self.prepare::<T>();
        for (x, o) in points.iter().zip(out.iter_mut()) {
            *o = pr.project(*x);
        }
    }

    /// The exact reverse-mode gradient of projection: given `grad_uv = d loss / d (u, v)` per
    /// point, returns `d loss / d camera parameters` and, when `grad_points` is given, writes
    /// (overwrites) `d loss / d X` per point.
    pub fn vjp(
        &self,
        points: &[[f32; 3]],
        grad_uv: &[[f32; 2]],
        grad_points: Option<&mut [[f32; 3]]>,
    ) -> Result<CameraGrad> {
        check_len("grad_uv", points.len(), grad_uv.len())?;
        if let Some(g) = &grad_points {
            check_len("grad_points", points.len(), g.len())?;
        }
        Ok(self.vjp_generic::<f32>(points, grad_uv, grad_points).to_grad())
    }

    /// [`Camera::vjp`] on flat buffers (`xyz`: `3 N`, `grad_uv`: `2 N`, `grad_xyz`: `3 N`).
    pub fn vjp_flat(
        &self,
        xyz: &[f32],
        grad_uv: &[f32],
        grad_xyz: Option<&mut [f32]>,
    ) -> Result<CameraGrad> {
        let n = num_points(xyz)?;
        check_len("grad_uv", 2 * n, grad_uv.len())?;
        let pr = self.prepare::<f32>();
        let mut acc = Accum::default();
        let pts = xyz.chunks_exact(3).zip(grad_uv.chunks_exact(2));
        match grad_xyz {
            Some(gx) => {
                check_len("grad_xyz", xyz.len(), gx.len())?;
                for ((x, g), o) in pts.zip(gx.chunks_exact_mut(3)) {
                    let d = pr.vjp_point(&mut acc, [x[0], x[1], x[2]], [g[0], g[1]]);
                    o.copy_from_slice(&d);
                }
            }
            None => {
                for (x, g) in pts {
                    pr.vjp_point(&mut acc, [x[0], x[1], x[2]], [g[0], g[1]]);
                }
            }
        }
        Ok(self.finish(acc).to_grad())
    }

    /// The exact reverse-mode gradient of [`Camera::to_camera`] (`R X + (tx, ty, D)`): given
    /// `grad_cam = d loss / d (camera-frame point)` per point, returns `d loss / d camera
    /// parameters` (angles, `tx`, `ty`, `depth`; `focal` is 0) and, when `grad_points` is
    /// given, writes (overwrites) `d loss / d X = R^T grad_cam` per point.
    ///
    /// ```
    /// use mocap_camera::{Camera, CameraParams, Projection};
    /// let cam = Camera {
    ///     params: CameraParams { angles: [0.0; 3], tx: 0.0, ty: 0.0, depth: 5.0, focal: 500.0 },
    ///     principal_point: [0.0, 0.0],
    ///     projection: Projection::FixedDepth,
    /// };
    /// let g = cam.to_camera_vjp(&[[1.0, 0.0, 0.0]], &[[0.0, 0.0, 1.0]], None).unwrap();
    /// assert_eq!(g.depth, 1.0);
    /// ```
    ///
    /// # Errors
    /// [`crate::CameraError`] when the lengths differ.
    pub fn to_camera_vjp(
        &self,
        points: &[[f32; 3]],
        grad_cam: &[[f32; 3]],
        grad_points: Option<&mut [[f32; 3]]>,
    ) -> Result<CameraGrad> {
        check_len("grad_cam", points.len(), grad_cam.len())?;
        let rt = transpose(&self.rotation());
        let mut acc = Accum::<f32>::default();
        let mut out = grad_points;
        if let Some(o) = &out {
            check_len("grad_points", points.len(), o.len())?;
        }
        for (i, (x, g)) in points.iter().zip(grad_cam).enumerate() {
            for k in 0..3 {
                acc.t[k] += g[k];
                for j in 0..3 {
                    acc.r[k][j] += g[k] * x[j];
                }
            }
            if let Some(o) = out.as_deref_mut() {
                o[i] = mat_vec(&rt, *g);
            }
        }
        Ok(self.finish(acc).to_grad())
    }

    /// The gradient in any float type (`f64` gives the reference used in tests); the buffers
    /// are zipped, so the shortest length wins (the public wrappers check lengths).
    pub fn vjp_generic<T: Real>(
        &self,
        points: &[[T; 3]],
        grad_uv: &[[T; 2]],
        grad_points: Option<&mut [[T; 3]]>,
    ) -> GradGeneric<T> {
        let pr = self.prepare::<T>();
        let mut acc = Accum::default();
        match grad_points {
            Some(gx) => {
                for ((x, g), o) in points.iter().zip(grad_uv).zip(gx.iter_mut()) {
                    *o = pr.vjp_point(&mut acc, *x, *g);
                }
            }
            None => {
                for (x, g) in points.iter().zip(grad_uv) {
                    pr.vjp_point(&mut acc, *x, *g);
                }
            }
        }
        self.finish(acc)
    }

    /// Chains the accumulated d loss / d R through the Euler angles.
    fn finish<T: Real>(&self, acc: Accum<T>) -> GradGeneric<T> {
        let g_ang = euler_vjp(self.params.angles.map(|x| T::from_f64(x as f64)), &acc.r);
        GradGeneric { angles: g_ang, rotation: acc.r, translation: acc.t, focal: acc.f }
    }

    /// This camera (a full-image camera) expressed in the pixels of `crop`: the focal length is
    /// scaled by `crop.scale()` and the principal point mapped with `crop.full_to_crop`, so
    /// `crop_camera.project(X) == crop.full_to_crop(camera.project(X))` for every point.
    pub fn in_crop(&self, crop: &Crop) -> Camera {
        let mut c = *self;
        c.params.focal = self.params.focal * crop.scale();
        c.principal_point = crop.full_to_crop(self.principal_point);
        c
    }

    /// The inverse of [`Camera::in_crop`]: a camera predicted in crop pixels expressed in the
    /// full image.
    pub fn in_full_image(&self, crop: &Crop) -> Camera {
        let mut c = *self;
        c.params.focal = self.params.focal / crop.scale();
        c.principal_point = crop.crop_to_full(self.principal_point);
        c
    }
}

/// The gradient computed in a generic float type (see [`Camera::vjp_generic`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GradGeneric<T> {
    /// d loss / d angles.
    pub angles: [T; 3],
    /// d loss / d R (row-major).
    pub rotation: [[T; 3]; 3],
    /// d loss / d (tx, ty, depth).
    pub translation: [T; 3],
    /// d loss / d focal.
    pub focal: T,
}

impl<T: Real> GradGeneric<T> {
    fn to_grad(self) -> CameraGrad {
        let f = |x: T| x.to_f64() as f32;
        CameraGrad {
            angles: self.angles.map(f),
            rotation: self.rotation.map(|row| row.map(f)),
            tx: f(self.translation[0]),
            ty: f(self.translation[1]),
            depth: f(self.translation[2]),
            focal: f(self.focal),
        }
    }
}

fn check_len(argument: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(CameraError::LengthMismatch { argument, expected, got })
    }
}

fn num_points(xyz: &[f32]) -> Result<usize> {
    if !xyz.len().is_multiple_of(3) {
        return Err(CameraError::NotMultiple { argument: "xyz", len: xyz.len(), stride: 3 });
    }
    Ok(xyz.len() / 3)
}
