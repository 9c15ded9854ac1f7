//! The brute-force reference: every ray against every triangle, in f64.
//!
//! This is the reference the BVH paths are tested against (and timed against in the
//! benchmark). It applies exactly the rules documented on [`crate::MeshBvh::facet_visibility`]
//! and [`crate::MeshBvh::render`], with the same edge-inclusive, two-sided Moeller-Trumbore
//! test, but in f64 and without any acceleration structure: O(rays x triangles).

use crate::mesh::NO_FACE;
use crate::render::{Intrinsics, Render};

type V = [f64; 3];

fn sub(a: V, b: V) -> V {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V, b: V) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V, b: V) -> V {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// A triangle in f64 as `(v0, e1, e2)`.
fn tri(vertices: &[[f32; 3]], f: [u32; 3]) -> (V, V, V) {
    let g = |i: u32| vertices[i as usize].map(|x| x as f64);
    let (a, b, c) = (g(f[0]), g(f[1]), g(f[2]));
    (a, sub(b, a), sub(c, a))
}

/// Edge-inclusive, two-sided Moeller-Trumbore in f64 from the origin along `d`:
/// `Some((t, u, v))` for a hit with `t` in `[tmin, tmax]`.
pub fn intersect_f64(v0: V, e1: V, e2: V, d: V, tmin: f64, tmax: f64) -> Option<(f64, f64, f64)> {
    let p = cross(d, e2);
    let det = dot(e1, p);
    if det == 0.0 {
        return None;
    }
    let inv = 1.0 / det;
    let s = [-v0[0], -v0[1], -v0[2]];
    let u = dot(s, p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = cross(s, e1);
    let v = dot(d, q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = dot(e2, q) * inv;
    (t >= tmin && t <= tmax).then_some((t, u, v))
}

/// The closest hit from the origin along `dir` over all faces: `(face, t, (u, v))`.
/// Faces are assumed valid (indices in range).
pub fn brute_force_closest_hit(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    dir: [f64; 3],
) -> Option<(u32, f64, [f64; 2])> {
    let mut best: Option<(u32, f64, [f64; 2])> = None;
    for (k, &f) in faces.iter().enumerate() {
        let (v0, e1, e2) = tri(vertices, f);
        let tmax = best.map_or(f64::INFINITY, |b| b.1);
        if let Some((t, u, v)) = intersect_f64(v0, e1, e2, dir, 0.0, tmax) {
            if best.is_none_or(|b| t < b.1) {
                best = Some((k as u32, t, [u, v]));
            }
        }
    }
    best
}

/// Facet visibility by the documented rule, every facet's segment against every triangle, in
/// f64. Faces are assumed valid.
pub fn brute_force_facet_visibility(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    eps: f64,
) -> Vec<bool> {
    let tris: Vec<(V, V, V)> = faces.iter().map(|&f| tri(vertices, f)).collect();
    tris.iter()
        .map(|&(v0, e1, e2)| {
            let n = cross(e1, e2);
            let c = [
                v0[0] + (e1[0] + e2[0]) / 3.0,
                v0[1] + (e1[1] + e2[1]) / 3.0,
                v0[2] + (e1[2] + e2[2]) / 3.0,
            ];
            if n == [0.0; 3] || c == [0.0; 3] {
                return false;
            }
            !tris.iter().any(|&(w0, f1, f2)| intersect_f64(w0, f1, f2, c, 0.0, 1.0 - eps).is_some())
        })
        .collect()
}

/// The paper's strict rule by brute force: facet `f` is visible when the closest hit of the ray
/// through its centroid is `f` itself.
pub fn brute_force_facet_visibility_strict(vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Vec<bool> {
    (0..faces.len())
        .map(|k| {
            let (v0, e1, e2) = tri(vertices, faces[k]);
            let c = [
                v0[0] + (e1[0] + e2[0]) / 3.0,
                v0[1] + (e1[1] + e2[1]) / 3.0,
                v0[2] + (e1[2] + e2[2]) / 3.0,
            ];
            brute_force_closest_hit(vertices, faces, c).is_some_and(|h| h.0 as usize == k)
        })
        .collect()
}

/// Per-pixel closest hit by brute force (same layout and conventions as
/// [`crate::MeshBvh::render`]).
pub fn brute_force_render(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    intrinsics: &Intrinsics,
) -> Render {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let mut r = Render {
        width: intrinsics.width,
        height: intrinsics.height,
        face: vec![NO_FACE; w * h],
        depth: vec![f32::INFINITY; w * h],
        bary: vec![[0.0; 3]; w * h],
    };
    for j in 0..h {
        for i in 0..w {
            let d = [
                (i as f64 - intrinsics.cx as f64) / intrinsics.fx as f64,
                (j as f64 - intrinsics.cy as f64) / intrinsics.fy as f64,
                1.0,
            ];
            if let Some((f, t, [u, v])) = brute_force_closest_hit(vertices, faces, d) {
                let k = j * w + i;
                r.face[k] = f;
                r.depth[k] = t as f32;
                r.bary[k] = [(1.0 - u - v) as f32, u as f32, v as f32];
            }
        }
    }
    r
}
