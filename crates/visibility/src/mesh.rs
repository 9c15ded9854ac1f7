//! The BVH over a triangle mesh: build, refit, and the ray/triangle kernel.

use std::time::Duration;

use glam::Vec3A;
use obvhs::bvh2::builder::build_bvh2_from_tris;
use obvhs::bvh2::Bvh2;
use obvhs::ray::{Ray, RayHit};
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;

use crate::error::{Result, VisibilityError};

/// Face id of background pixels and of rays that hit nothing.
pub const NO_FACE: u32 = u32::MAX;

/// A triangle stored for intersection: first vertex and the two edges from it.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Tri {
    pub v0: Vec3A,
    pub e1: Vec3A,
    pub e2: Vec3A,
}

impl Tri {
    pub fn new(a: Vec3A, b: Vec3A, c: Vec3A) -> Self {
        Self { v0: a, e1: b - a, e2: c - a }
    }

    /// Whether the triangle has zero area (in f32): it can never be hit.
    pub fn is_degenerate(&self) -> bool {
        self.e1.cross(self.e2) == Vec3A::ZERO
    }

    /// The centroid.
    pub fn centroid(&self) -> Vec3A {
        self.v0 + (self.e1 + self.e2) * (1.0 / 3.0)
    }

    /// Moeller-Trumbore, edges and vertices inclusive (a ray through a shared edge hits both
    /// triangles), two-sided. Returns `(t, u, v)` with the hit at `v0 + u e1 + v e2`, or `None`
    /// when there is no hit with `tmin <= t <= tmax` (a ray parallel to the plane never hits).
    #[inline(always)]
    pub fn intersect_uv(
        &self,
        origin: Vec3A,
        dir: Vec3A,
        tmin: f32,
        tmax: f32,
    ) -> Option<(f32, f32, f32)> {
        let p = dir.cross(self.e2);
        let det = self.e1.dot(p);
        if det == 0.0 {
            return None;
        }
        let inv = 1.0 / det;
        let s = origin - self.v0;
        let u = s.dot(p) * inv;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        let q = s.cross(self.e1);
        let v = dir.dot(q) * inv;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        let t = self.e2.dot(q) * inv;
        if t >= tmin && t <= tmax {
            Some((t, u, v))
        } else {
            None
        }
    }

    /// [`Tri::intersect_uv`] as obvhs's traversal wants it: `t`, or infinity for a miss.
    #[inline(always)]
    pub fn intersect(&self, ray: &Ray) -> f32 {
        match self.intersect_uv(ray.origin, ray.direction, ray.tmin, ray.tmax) {
            Some((t, _, _)) => t,
            None => f32::INFINITY,
        }
    }
}

/// When to rebuild the BVH and when to refit it for a new pose of the same mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdatePolicy {
    /// Always rebuild (PLOC, `very_fast_build`).
    Rebuild,
    /// Always refit the existing tree to the new vertex positions (topology unchanged).
    Refit,
    /// Refit, but rebuild when the refitted tree's surface-area cost (sum of inner-node box
    /// areas over the root box area) exceeds the cost right after the last build by more than
    /// the factor `max_cost_growth` (e.g. 1.3).
    Auto {
        /// Allowed growth of the normalised SAH cost before a rebuild.
        max_cost_growth: f32,
    },
}

impl Default for UpdatePolicy {
    /// `Auto { max_cost_growth: 1.3 }` (chosen by measurement, see BENCHMARKS.md).
    fn default() -> Self {
        UpdatePolicy::Auto { max_cost_growth: 1.3 }
    }
}

/// A BVH2 (obvhs, PLOC) over a triangle mesh in the camera frame, with the triangles stored in
/// BVH order. The mesh topology (`faces`) is fixed; vertex positions change with
/// [`MeshBvh::update`].
#[derive(Clone)]
pub struct MeshBvh {
    pub(crate) bvh: Option<Bvh2>,
    /// Triangles in BVH slot order.
    pub(crate) tris: Vec<Tri>,
    /// BVH slot -> face index.
    pub(crate) slot_face: Vec<u32>,
    pub(crate) faces: Vec<[u32; 3]>,
    pub(crate) num_vertices: usize,
    built_cost: f32,
    rebuilds: usize,
    refits: usize,
}

impl std::fmt::Debug for MeshBvh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshBvh")
            .field("faces", &self.faces.len())
            .field("vertices", &self.num_vertices)
            .field("rebuilds", &self.rebuilds)
            .field("refits", &self.refits)
            .finish()
    }
}

pub(crate) fn check_vertices(vertices: &[[f32; 3]]) -> Result<()> {
    for (i, v) in vertices.iter().enumerate() {
        if let Some(&x) = v.iter().find(|x| !x.is_finite()) {
            return Err(VisibilityError::NonFinite { vertex: i, value: x });
        }
    }
    Ok(())
}

pub(crate) fn check_faces(faces: &[[u32; 3]], num_vertices: usize) -> Result<()> {
    for (k, f) in faces.iter().enumerate() {
        if let Some(&i) = f.iter().find(|&&i| i as usize >= num_vertices) {
            return Err(VisibilityError::FaceIndex { face: k, index: i, num_vertices });
        }
    }
    Ok(())
}

#[inline]
fn v3(p: [f32; 3]) -> Vec3A {
    Vec3A::new(p[0], p[1], p[2])
}

impl MeshBvh {
    /// Builds the BVH of a mesh given in the camera frame (camera at the origin looking down +z,
    /// OpenCV axes). Errors on out-of-range face indices and non-finite vertices. An empty mesh
    /// (no faces) is valid: every ray misses.
    pub fn build(vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Result<Self> {
        check_faces(faces, vertices.len())?;
        check_vertices(vertices)?;
        let mut m = MeshBvh {
            bvh: None,
            tris: Vec::new(),
            slot_face: Vec::new(),
            faces: faces.to_vec(),
            num_vertices: vertices.len(),
            built_cost: 0.0,
            rebuilds: 0,
            refits: 0,
        };
        m.rebuild_unchecked(vertices);
        Ok(m)
    }

    /// The faces (topology) of the mesh.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// The number of vertices the mesh expects.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }

    /// How many times the tree was built and refitted so far.
    pub fn counts(&self) -> (usize, usize) {
        (self.rebuilds, self.refits)
    }

    fn rebuild_unchecked(&mut self, vertices: &[[f32; 3]]) {
        self.rebuilds += 1;
        if self.faces.is_empty() {
            self.bvh = None;
            self.tris.clear();
            self.slot_face.clear();
            return;
        }
        let tris: Vec<Triangle> = self
            .faces
            .iter()
            .map(|f| Triangle {
                v0: v3(vertices[f[0] as usize]),
                v1: v3(vertices[f[1] as usize]),
                v2: v3(vertices[f[2] as usize]),
            })
            .collect();
        let bvh = build_bvh2_from_tris(
            &tris,
            BvhBuildParams::very_fast_build(),
            &mut Duration::default(),
        );
        self.slot_face.clear();
        self.slot_face.extend_from_slice(&bvh.primitive_indices);
        self.tris.clear();
        self.tris.extend(self.slot_face.iter().map(|&i| {
            let t = &tris[i as usize];
            Tri::new(t.v0, t.v1, t.v2)
        }));
        self.bvh = Some(bvh);
        self.built_cost = self.cost();
    }

    /// The normalised surface-area cost: sum of inner-node box half-areas over the root's.
    pub fn cost(&self) -> f32 {
        let Some(bvh) = &self.bvh else { return 0.0 };
        let root = bvh.nodes[0].aabb().half_area().max(f32::MIN_POSITIVE);
        let inner: f32 =
            bvh.nodes.iter().filter(|n| !n.is_leaf()).map(|n| n.aabb().half_area()).sum();
        inner / root
    }

    /// Moves the mesh to new vertex positions (same topology), refitting or rebuilding the BVH
    /// as `policy` says. Returns whether the tree was rebuilt.
    pub fn update(&mut self, vertices: &[[f32; 3]], policy: UpdatePolicy) -> Result<bool> {
        if vertices.len() != self.num_vertices {
            return Err(VisibilityError::LengthMismatch {
                argument: "vertices",
                expected: self.num_vertices,
                got: vertices.len(),
            });
        }
        check_vertices(vertices)?;
        match policy {
            UpdatePolicy::Rebuild => {
                self.rebuild_unchecked(vertices);
                Ok(true)
            }
            UpdatePolicy::Refit => {
                self.refit_unchecked(vertices);
                Ok(false)
            }
            UpdatePolicy::Auto { max_cost_growth } => {
                self.refit_unchecked(vertices);
                if self.cost() > self.built_cost * max_cost_growth {
                    self.rebuild_unchecked(vertices);
                    Ok(true)
                } else {
                    Ok(false)
                }
            }
        }
    }

    fn refit_unchecked(&mut self, vertices: &[[f32; 3]]) {
        let Some(bvh) = &mut self.bvh else { return };
        self.refits += 1;
        for (t, &fi) in self.tris.iter_mut().zip(&self.slot_face) {
            let f = self.faces[fi as usize];
            *t = Tri::new(
                v3(vertices[f[0] as usize]),
                v3(vertices[f[1] as usize]),
                v3(vertices[f[2] as usize]),
            );
        }
        for node in bvh.nodes.iter_mut() {
            if node.is_leaf() {
                let (a, n) = (node.first_index as usize, node.prim_count as usize);
                let mut lo = Vec3A::splat(f32::INFINITY);
                let mut hi = Vec3A::splat(f32::NEG_INFINITY);
                for t in &self.tris[a..a + n] {
                    let (p1, p2) = (t.v0 + t.e1, t.v0 + t.e2);
                    lo = lo.min(t.v0).min(p1).min(p2);
                    hi = hi.max(t.v0).max(p1).max(p2);
                }
                node.set_aabb(obvhs::aabb::Aabb::new(lo, hi));
            }
        }
        bvh.refit_all();
    }

    /// The closest hit of the ray `origin + t dir`, `t` in `[tmin, tmax]`: `(face, t, (u, v))`
    /// with the hit at `v0 + u (v1 - v0) + v (v2 - v0)` of the face's vertices in face order.
    pub fn closest_hit(
        &self,
        origin: [f32; 3],
        dir: [f32; 3],
        tmin: f32,
        tmax: f32,
    ) -> Option<(u32, f32, [f32; 2])> {
        self.closest_hit_v(v3(origin), v3(dir), tmin, tmax)
    }

    #[inline]
    pub(crate) fn closest_hit_v(
        &self,
        o: Vec3A,
        d: Vec3A,
        tmin: f32,
        tmax: f32,
    ) -> Option<(u32, f32, [f32; 2])> {
        let bvh = self.bvh.as_ref()?;
        let ray = Ray::new(o, d, tmin, tmax);
        let mut hit = RayHit::none();
        if bvh.ray_traverse(ray, &mut hit, |r, id| self.tris[id].intersect(r)) {
            let slot = hit.primitive_id as usize;
            let (t, u, v) = self.tris[slot].intersect_uv(o, d, tmin, tmax)?;
            Some((self.slot_face[slot], t, [u, v]))
        } else {
            None
        }
    }

    /// Whether nothing is hit on the segment `origin + t dir`, `t` in `[tmin, tmax]` (occlusion
    /// query with early exit).
    pub fn segment_is_free(&self, origin: [f32; 3], dir: [f32; 3], tmin: f32, tmax: f32) -> bool {
        self.segment_is_free_v(v3(origin), v3(dir), tmin, tmax)
    }

    #[inline]
    pub(crate) fn segment_is_free_v(&self, o: Vec3A, d: Vec3A, tmin: f32, tmax: f32) -> bool {
        let Some(bvh) = &self.bvh else { return true };
        bvh.ray_traverse_miss(Ray::new(o, d, tmin, tmax), |r, id| self.tris[id].intersect(r))
    }
}
