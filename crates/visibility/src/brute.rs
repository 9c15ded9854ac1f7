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

/// A triangle's corners in f64.
fn tri(vertices: &[[f32; 3]], f: [u32; 3]) -> [V; 3] {
    f.map(|i| vertices[i as usize].map(|x| x as f64))
}

/// The edge-function test of [`crate::MeshBvh`] in f64, for the ray `t d` from the origin:
/// `Some((t, [wa, wb, wc]))` (barycentrics of the corners) for a hit with `t` in `[tmin, tmax]`.
pub fn intersect_f64(tri: [V; 3], d: V, tmin: f64, tmax: f64) -> Option<(f64, [f64; 3])> {
    let [a, b, c] = tri;
    let (wa, wb, wc) = (dot(d, cross(b, c)), dot(d, cross(c, a)), dot(d, cross(a, b)));
    let pos = wa >= 0.0 && wb >= 0.0 && wc >= 0.0;
    let neg = wa <= 0.0 && wb <= 0.0 && wc <= 0.0;
    let n = cross(sub(b, a), sub(c, a));
    let den = dot(d, n);
    if !(pos || neg) || den == 0.0 {
        return None;
    }
    let t = dot(n, a) / den;
    let s = wa + wb + wc;
    (t >= tmin && t <= tmax).then_some((t, [wa / s, wb / s, wc / s]))
}

fn centroid(t: [V; 3]) -> V {
    std::array::from_fn(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0)
}

fn degenerate(t: [V; 3]) -> bool {
    cross(sub(t[1], t[0]), sub(t[2], t[0])) == [0.0; 3]
}

/// The closest hit from the origin along `dir` over all faces: `(face, t, barycentrics)`.
/// Faces are assumed valid (indices in range).
pub fn brute_force_closest_hit(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    dir: [f64; 3],
) -> Option<(u32, f64, [f64; 3])> {
    let mut best: Option<(u32, f64, [f64; 3])> = None;
    for (k, &f) in faces.iter().enumerate() {
        let tmax = best.map_or(f64::INFINITY, |b| b.1);
        if let Some((t, w)) = intersect_f64(tri(vertices, f), dir, 0.0, tmax) {
            if best.is_none_or(|b| t < b.1) {
                best = Some((k as u32, t, w));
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
    let tris: Vec<[V; 3]> = faces.iter().map(|&f| tri(vertices, f)).collect();
    tris.iter()
        .map(|&t| {
            let c = centroid(t);
            if degenerate(t) || c == [0.0; 3] {
                return false;
            }
            !tris.iter().any(|&o| intersect_f64(o, c, 0.0, 1.0 - eps).is_some())
        })
        .collect()
}

/// The paper's strict rule by brute force: facet `f` is visible when the closest hit of the ray
/// through its centroid is `f` itself.
pub fn brute_force_facet_visibility_strict(vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Vec<bool> {
    (0..faces.len())
        .map(|k| {
            let c = centroid(tri(vertices, faces[k]));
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
            if let Some((f, t, b)) = brute_force_closest_hit(vertices, faces, d) {
                let k = j * w + i;
                r.face[k] = f;
                r.depth[k] = t as f32;
                r.bary[k] = b.map(|x| x as f32);
            }
        }
    }
    r
}

/// Facet visibility by the documented rule with the BVH's own f32 ray/triangle test, every
/// facet's segment against every triangle: the answer any correct traversal of the f32 BVH must
/// reproduce exactly (each per-triangle decision is the same; only the search differs). `None`
/// when a face index is out of range.
pub fn exhaustive_facet_visibility_f32(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    eps: f32,
) -> Option<Vec<bool>> {
    crate::mesh::check_faces(faces, vertices.len()).ok()?;
    let v = |i: u32| {
        let p = vertices[i as usize];
        glam::Vec3A::new(p[0], p[1], p[2])
    };
    let tris: Vec<crate::mesh::Tri> =
        faces.iter().map(|f| crate::mesh::Tri::new(v(f[0]), v(f[1]), v(f[2]))).collect();
    Some(
        tris.iter()
            .map(|t| {
                let c = t.centroid();
                if t.is_degenerate() || c == glam::Vec3A::ZERO {
                    return false;
                }
                !tris.iter().any(|o| o.intersect_w(c, 0.0, 1.0 - eps).is_some())
            })
            .collect(),
    )
}
