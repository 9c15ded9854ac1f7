//! Per-pixel ray casting: face id, depth and barycentric coordinates.

use glam::Vec3A;
use rayon::prelude::*;

use crate::error::{Result, VisibilityError};
use crate::mesh::{MeshBvh, NO_FACE};
use crate::packet::{Packet, W};

/// Side of the square pixel tiles traced as one packet.
const TILE: usize = 4;

/// A pinhole camera at the origin looking down +z (OpenCV axes): pixel `(i, j)` (column, row;
/// `(0, 0)` is the centre of the top-left pixel) sees the ray direction
/// `((i - cx) / fx, (j - cy) / fy, 1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Intrinsics {
    /// Square pixels (`fx = fy = focal`).
    pub fn new(focal: f32, principal_point: [f32; 2], width: u32, height: u32) -> Self {
        Self { fx: focal, fy: focal, cx: principal_point[0], cy: principal_point[1], width, height }
    }

    /// The ray direction of pixel `(i, j)` (z component 1, so a hit's `t` is its depth).
    pub fn pixel_dir(&self, i: f32, j: f32) -> [f32; 3] {
        [(i - self.cx) / self.fx, (j - self.cy) / self.fy, 1.0]
    }

    fn validate(&self) -> Result<()> {
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v != 0.0) {
                return Err(VisibilityError::BadSetting {
                    setting: name,
                    value: v as f64,
                    expected: "a finite non-zero focal length in pixels",
                });
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(VisibilityError::BadSetting {
                    setting: name,
                    value: v as f64,
                    expected: "finite",
                });
            }
        }
        let n = self.width as u64 * self.height as u64;
        if n > (1 << 28) {
            return Err(VisibilityError::BadSetting {
                setting: "width * height",
                value: n as f64,
                expected: "at most 2^28 pixels",
            });
        }
        Ok(())
    }
}

/// A rendered frame, row-major (`index = row * width + column`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Render {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Face id of the closest hit per pixel, [`NO_FACE`] (`u32::MAX`) for background.
    pub face: Vec<u32>,
    /// Depth (camera z, metres) of the closest hit, `f32::INFINITY` for background.
    pub depth: Vec<f32>,
    /// Barycentric coordinates `(w0, w1, w2)` of the hit with respect to the face's vertices in
    /// face order (`point = w0 v0 + w1 v1 + w2 v2`); zeros for background.
    pub bary: Vec<[f32; 3]>,
}

impl Render {
    /// Whether pixel `index` shows the mesh.
    pub fn is_foreground(&self, index: usize) -> bool {
        self.face.get(index).is_some_and(|&f| f != NO_FACE)
    }

    /// The foreground mask (true where the mesh is hit).
    pub fn mask(&self) -> Vec<bool> {
        self.face.iter().map(|&f| f != NO_FACE).collect()
    }

    /// Interpolates a per-vertex attribute (e.g. colour, or the next frame's projected pixel
    /// position for exact optical flow) with the barycentrics: per pixel
    /// `w0 a[v0] + w1 a[v1] + w2 a[v2]`, `background` where nothing is hit. `faces` must be the
    /// mesh's faces; errors when a face index is outside `attr`.
    pub fn interpolate<const N: usize>(
        &self,
        faces: &[[u32; 3]],
        attr: &[[f32; N]],
        background: [f32; N],
    ) -> Result<Vec<[f32; N]>> {
        crate::mesh::check_faces(faces, attr.len())?;
        let mut out = vec![background; self.face.len()];
        for ((o, &f), w) in out.iter_mut().zip(&self.face).zip(&self.bary) {
            if f == NO_FACE {
                continue;
            }
            let Some(tri) = faces.get(f as usize) else {
                return Err(VisibilityError::LengthMismatch {
                    argument: "faces",
                    expected: f as usize + 1,
                    got: faces.len(),
                });
            };
            let mut acc = [0.0; N];
            for (k, &vi) in tri.iter().enumerate() {
                let a = &attr[vi as usize];
                for (x, y) in acc.iter_mut().zip(a) {
                    *x += w[k] * y;
                }
            }
            *o = acc;
        }
        Ok(out)
    }
}

impl MeshBvh {
    /// Renders face id, depth and barycentrics at the given intrinsics (closest hit per pixel
    /// centre; 4 x 4 pixel tiles traced as packets, bands of 4 rows in parallel).
    pub fn render(&self, intrinsics: &Intrinsics) -> Result<Render> {
        let mut r = Render::default();
        self.render_into(intrinsics, &mut r)?;
        Ok(r)
    }

    /// [`MeshBvh::render`] into a reusable [`Render`] (its buffers are resized as needed).
    pub fn render_into(&self, intrinsics: &Intrinsics, out: &mut Render) -> Result<()> {
        intrinsics.validate()?;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        out.width = intrinsics.width;
        out.height = intrinsics.height;
        out.face.resize(w * h, NO_FACE);
        out.depth.resize(w * h, f32::INFINITY);
        out.bary.resize(w * h, [0.0; 3]);
        if w == 0 || h == 0 {
            return Ok(());
        }
        // Tiles of 4 x 4 pixels are the packets; a task renders a band of 4 rows.
        let band = TILE * w;
        let (nodes, tris) = (&self.flat.nodes, &self.tris);
        let bands = out
            .face
            .par_chunks_mut(band)
            .zip(out.depth.par_chunks_mut(band))
            .zip(out.bary.par_chunks_mut(band));
        bands.enumerate().for_each(|(b, ((face, depth), bary))| {
            let rows = face.len() / w;
            let mut packets: Vec<Packet> = (0..w.div_ceil(TILE))
                .map(|ti| {
                    let mut p = Packet::new();
                    for l in 0..W {
                        let (i, j) = (ti * TILE + l % TILE, l / TILE);
                        if i < w && j < rows {
                            let d = intrinsics.pixel_dir(i as f32, (b * TILE + j) as f32);
                            p.set(l, d, f32::INFINITY);
                        }
                    }
                    p
                })
                .collect();
            crate::packet::closest_packets(nodes, tris, &mut packets);
            for (ti, p) in packets.iter().enumerate() {
                for l in 0..W {
                    let (i, j) = (ti * TILE + l % TILE, l / TILE);
                    if i >= w || j >= rows {
                        continue;
                    }
                    let k = j * w + i;
                    let d = Vec3A::new(p.d[0][l], p.d[1][l], p.d[2][l]);
                    let hit = (p.slot[l] != u32::MAX)
                        .then(|| p.slot[l] as usize)
                        .and_then(|s| Some((s, tris[s].intersect_w(d, 0.0, f32::INFINITY)?)));
                    match hit {
                        Some((s, (t, wts))) => {
                            face[k] = self.slot_face[s];
                            depth[k] = t;
                            bary[k] = wts;
                        }
                        None => {
                            face[k] = NO_FACE;
                            depth[k] = f32::INFINITY;
                            bary[k] = [0.0; 3];
                        }
                    }
                }
            }
        });
        Ok(())
    }
}
