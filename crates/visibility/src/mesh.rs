//! The BVH over a triangle mesh: build, refit, and the ray/triangle kernel.

use std::time::Duration;

use glam::Vec3A;
use obvhs::bvh2::builder::build_bvh2_from_tris;
use obvhs::bvh2::Bvh2;
use obvhs::ray::Ray;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;

use crate::error::{Result, VisibilityError};
use crate::packet::{Flat, Packet};

/// Face id of background pixels and of rays that hit nothing.
pub const NO_FACE: u32 = u32::MAX;

/// A triangle stored for intersecting rays from the origin (the camera centre): the normals
/// of the three planes through the origin and one edge each, `na = b x c`, `nb = c x a`,
/// `nc = a x b`, the plane normal `n = (b - a) x (c - a)` and `det = n . a`.
///
/// A ray `t d` hits the triangle when the three edge functions `d . na`, `d . nb`, `d . nc` are
/// all `>= 0` or all `<= 0` (not all zero), at `t = det / (d . n)`; the edge functions divided
/// by their sum are the barycentrics of `a, b, c`. Two triangles sharing an edge compute that
/// edge's function from the same cross product with opposite sign (exactly, in floating point),
/// so a ray through a shared edge hits at least one of them: the inside test is watertight, no
/// cracks between neighbouring facets. The distance uses the plane normal from the short edges
/// (not the sum of the long cross products, which cancels badly for small, distant triangles).
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub(crate) struct Tri {
    pub na: [f32; 3],
    pub nb: [f32; 3],
    pub nc: [f32; 3],
    pub n: [f32; 3],
    pub det: f32,
    /// The centroid `(a + b + c) / 3` (the facet ray's direction), in the cache line's spare
    /// bytes.
    pub c: [f32; 3],
}

/// `d . v` evaluated as `(x + y) + z` (the order of glam's SSE2 `Vec3A::dot` and of the packet
/// kernels in `packet.rs`, so all paths round identically).
#[inline(always)]
fn dot3(d: Vec3A, v: &[f32; 3]) -> f32 {
    (d.x * v[0] + d.y * v[1]) + d.z * v[2]
}

impl Tri {
    pub fn new(a: Vec3A, b: Vec3A, c: Vec3A) -> Self {
        let n = (b - a).cross(c - a);
        Self {
            na: b.cross(c).to_array(),
            nb: c.cross(a).to_array(),
            nc: a.cross(b).to_array(),
            n: n.to_array(),
            det: n.dot(a),
            c: ((a + b + c) * (1.0 / 3.0)).to_array(),
        }
    }

    /// Whether the triangle has zero area (in f32): it is never visible, never hit.
    pub fn is_degenerate(&self) -> bool {
        self.n == [0.0; 3]
    }

    /// The centroid.
    pub fn centroid(&self) -> Vec3A {
        Vec3A::from_array(self.c)
    }

    /// `(t, [wa, wb, wc])` of the hit of the ray `t d`, `t` in `[tmin, tmax]`.
    #[inline(always)]
    pub fn intersect_w(&self, d: Vec3A, tmin: f32, tmax: f32) -> Option<(f32, [f32; 3])> {
        let (wa, wb, wc) = (dot3(d, &self.na), dot3(d, &self.nb), dot3(d, &self.nc));
        let pos = wa >= 0.0 && wb >= 0.0 && wc >= 0.0;
        let neg = wa <= 0.0 && wb <= 0.0 && wc <= 0.0;
        let den = dot3(d, &self.n);
        if !(pos || neg) || den == 0.0 {
            return None;
        }
        let t = self.det / den;
        if t >= tmin && t <= tmax {
            let inv = 1.0 / (wa + wb + wc);
            Some((t, [wa * inv, wb * inv, wc * inv]))
        } else {
            None
        }
    }

    /// Hit distance only (infinity for a miss), as obvhs's traversal wants it.
    #[inline(always)]
    pub fn intersect(&self, ray: &Ray) -> f32 {
        let d = ray.direction;
        let (wa, wb, wc) = (dot3(d, &self.na), dot3(d, &self.nb), dot3(d, &self.nc));
        let pos = wa >= 0.0 && wb >= 0.0 && wc >= 0.0;
        let neg = wa <= 0.0 && wb <= 0.0 && wc <= 0.0;
        let den = dot3(d, &self.n);
        if (pos || neg) && den != 0.0 {
            let t = self.det / den;
            if t >= ray.tmin && t <= ray.tmax {
                return t;
            }
        }
        f32::INFINITY
    }
}

/// Quality preset of a BVH build (obvhs's `BvhBuildParams` presets, PLOC based): slower builds
/// give trees that trace faster. The default, `Fast`, traced the body's facet rays about 30%
/// faster than `VeryFast` with obvhs's single-ray traversal at a similar build time on this
/// project's machine; with the packet traversal the presets trace within a few percent of each
/// other (BENCHMARKS.md). Since frames are refitted, the build cost is paid rarely.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BuildQuality {
    /// obvhs `very_fast_build` (PLOC search distance 1, little reinsertion).
    VeryFast,
    /// obvhs `fast_build`.
    #[default]
    Fast,
    /// obvhs `medium_build`.
    Medium,
    /// obvhs `slow_build` (with spatial pre-splits disabled, so primitives stay unique).
    Slow,
}

impl BuildQuality {
    fn params(self) -> BvhBuildParams {
        match self {
            BuildQuality::VeryFast => BvhBuildParams::very_fast_build(),
            BuildQuality::Fast => BvhBuildParams::fast_build(),
            BuildQuality::Medium => BvhBuildParams::medium_build(),
            BuildQuality::Slow => {
                BvhBuildParams { pre_split: false, ..BvhBuildParams::slow_build() }
            }
        }
    }
}

/// When to rebuild the BVH and when to refit it for a new pose of the same mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdatePolicy {
    /// Always rebuild (PLOC, with the tree's [`BuildQuality`]).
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
    /// `Auto { max_cost_growth: 1.3 }`. Chosen by measurement (BENCHMARKS.md): a refit costs
    /// about 2% of a build, and after 15 frames of walking motion the refitted tree traced only
    /// about 9% slower than a fresh one (SAH cost +9%), so refitting wins by far between nearby
    /// frames; the threshold rebuilds after large motion.
    fn default() -> Self {
        UpdatePolicy::Auto { max_cost_growth: 1.3 }
    }
}

/// A BVH2 over a triangle mesh in the camera frame, built by obvhs (PLOC) and kept in this
/// crate's flat layout for the packet traversal, with the triangles stored in BVH order. The
/// mesh topology (`faces`) is fixed; vertex positions change with [`MeshBvh::update`].
#[derive(Clone)]
pub struct MeshBvh {
    pub(crate) bvh: Option<Bvh2>,
    /// Triangles in BVH slot order (intersection data).
    pub(crate) tris: Vec<Tri>,
    /// BVH slot -> face index.
    pub(crate) slot_face: Vec<u32>,
    pub(crate) faces: Vec<[u32; 3]>,
    pub(crate) num_vertices: usize,
    /// The same tree in this crate's flat layout, for the packet traversal.
    pub(crate) flat: Flat,
    /// BVH slots in packet order (Morton order of the facet-ray directions at the last build).
    pub(crate) ray_order: Vec<u32>,
    /// `slot_face[ray_order[k]]`.
    pub(crate) ray_order_face: Vec<u32>,
    quality: BuildQuality,
    /// Refit obvhs's tree too (for [`crate::Traversal::SingleRay`]).
    keep_single_ray_tree: bool,
    /// Whether obvhs's tree matches the current vertices.
    single_ray_tree_fresh: bool,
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
        Self::build_with(vertices, faces, BuildQuality::default())
    }

    /// [`MeshBvh::build`] with a chosen build quality (used by this build and later rebuilds).
    pub fn build_with(
        vertices: &[[f32; 3]],
        faces: &[[u32; 3]],
        quality: BuildQuality,
    ) -> Result<Self> {
        check_faces(faces, vertices.len())?;
        check_vertices(vertices)?;
        let mut m = MeshBvh {
            bvh: None,
            tris: Vec::new(),
            slot_face: Vec::new(),
            faces: faces.to_vec(),
            num_vertices: vertices.len(),
            flat: Flat::default(),
            ray_order: Vec::new(),
            ray_order_face: Vec::new(),
            quality,
            keep_single_ray_tree: false,
            single_ray_tree_fresh: false,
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
            self.flat = Flat::default();
            self.ray_order.clear();
            self.ray_order_face.clear();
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
        let bvh = build_bvh2_from_tris(&tris, self.quality.params(), &mut Duration::default());
        self.slot_face.clear();
        self.slot_face.extend_from_slice(&bvh.primitive_indices);
        self.tris.clear();
        self.tris.extend(self.slot_face.iter().map(|&i| {
            let t = &tris[i as usize];
            Tri::new(t.v0, t.v1, t.v2)
        }));
        self.flat = Flat::from_bvh2(&bvh);
        let slot_face = &self.slot_face;
        self.flat.refit(|first, count| {
            let mut lo = Vec3A::splat(f32::INFINITY);
            let mut hi = Vec3A::splat(f32::NEG_INFINITY);
            for &f in &slot_face[first..first + count] {
                let t = &tris[f as usize];
                lo = lo.min(t.v0.min(t.v1).min(t.v2));
                hi = hi.max(t.v0.max(t.v1).max(t.v2));
            }
            (lo, hi)
        });
        self.ray_order = direction_order(&self.tris);
        self.ray_order_face.clear();
        self.ray_order_face.extend(self.ray_order.iter().map(|&s| self.slot_face[s as usize]));
        self.bvh = Some(bvh);
        self.single_ray_tree_fresh = true;
        self.built_cost = self.cost();
    }

    /// The normalised surface-area cost: sum of inner-node box half-areas (root included) over
    /// the root's.
    pub fn cost(&self) -> f32 {
        self.flat.sah_cost()
    }

    /// Whether [`MeshBvh::update`] also refits obvhs's own tree, which
    /// [`crate::Traversal::SingleRay`] (the reference traversal) walks. Off by default: the
    /// packet traversal uses this crate's flat copy of the tree, and the extra refit would
    /// cost about as much as the rest of an update. Switching it on refits obvhs's tree now.
    pub fn keep_single_ray_tree(&mut self, keep: bool) {
        self.keep_single_ray_tree = keep;
        if keep && !self.single_ray_tree_fresh {
            self.refit_obvhs();
        }
    }

    /// Whether [`crate::Traversal::SingleRay`] can run (obvhs's tree matches the vertices).
    pub(crate) fn single_ray_tree_ok(&self) -> bool {
        self.single_ray_tree_fresh || self.bvh.is_none()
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
        if self.bvh.is_none() {
            return;
        }
        self.refits += 1;
        // One pass, leaf by leaf: the new intersection data of each slot and the leaf's box.
        let (tris, slot_face, faces) = (&mut self.tris, &self.slot_face, &self.faces);
        self.flat.refit(|first, count| {
            let mut lo = Vec3A::splat(f32::INFINITY);
            let mut hi = Vec3A::splat(f32::NEG_INFINITY);
            for s in first..first + count {
                let f = faces[slot_face[s] as usize];
                let (a, b, c) = (
                    v3(vertices[f[0] as usize]),
                    v3(vertices[f[1] as usize]),
                    v3(vertices[f[2] as usize]),
                );
                tris[s] = Tri::new(a, b, c);
                lo = lo.min(a.min(b).min(c));
                hi = hi.max(a.max(b).max(c));
            }
            (lo, hi)
        });
        self.single_ray_tree_fresh = false;
        if self.keep_single_ray_tree {
            self.refit_obvhs();
        }
    }

    fn refit_obvhs(&mut self) {
        let Some(bvh) = &mut self.bvh else { return };
        // The flat tree has the same leaves (padded boxes: conservative for obvhs too).
        let mut by_first = vec![None; self.tris.len()];
        for (first, lo, hi) in self.flat.leaf_boxes() {
            by_first[first] = Some((lo, hi));
        }
        for node in bvh.nodes.iter_mut() {
            if node.is_leaf() {
                if let Some(&Some((lo, hi))) = by_first.get(node.first_index as usize) {
                    node.set_aabb(obvhs::aabb::Aabb::new(lo, hi));
                }
            }
        }
        bvh.refit_all();
        self.single_ray_tree_fresh = true;
    }

    /// The closest hit of the ray `t dir` from the camera centre (the origin), `t` in
    /// `[tmin, tmax]`: `(face, t, [w0, w1, w2])` with the hit at `w0 v0 + w1 v1 + w2 v2` of the
    /// face's vertices in face order. With `dir.z = 1`, `t` is the depth.
    pub fn closest_hit(&self, dir: [f32; 3], tmin: f32, tmax: f32) -> Option<(u32, f32, [f32; 3])> {
        self.closest_hit_v(v3(dir), tmin, tmax)
    }

    /// One ray through the packet traversal (the other lanes unused): the BVH slot of the
    /// closest hit, or for an any-hit query `Some(_)` when something is hit.
    fn single_packet(&self, d: Vec3A, tmin: f32, tmax: f32, closest: bool) -> Option<usize> {
        if tmin.is_nan() || tmax.is_nan() || tmin > tmax {
            return None;
        }
        if self.flat.nodes.is_empty() || !d.is_finite() {
            return None;
        }
        let mut p = Packet::new();
        p.tmin = tmin;
        p.set(0, d.to_array(), tmax);
        let mut stack = Vec::new();
        crate::packet::trace_packet(&self.flat.nodes, &self.tris, closest, &mut p, &mut stack);
        if closest {
            (p.slot[0] != u32::MAX).then_some(p.slot[0] as usize)
        } else {
            // An any-hit query only changes `tmax` (to -inf) on a hit; the slot is not kept.
            (p.tmax[0] != tmax).then_some(0)
        }
    }

    #[inline]
    pub(crate) fn closest_hit_v(
        &self,
        d: Vec3A,
        tmin: f32,
        tmax: f32,
    ) -> Option<(u32, f32, [f32; 3])> {
        let slot = self.single_packet(d, tmin, tmax, true)?;
        let (t, w) = self.tris[slot].intersect_w(d, tmin, tmax)?;
        Some((self.slot_face[slot], t, w))
    }

    /// Whether nothing is hit on the segment `t dir` from the camera centre, `t` in
    /// `[tmin, tmax]` (occlusion query with early exit).
    pub fn segment_is_free(&self, dir: [f32; 3], tmin: f32, tmax: f32) -> bool {
        self.single_packet(v3(dir), tmin, tmax, false).is_none()
    }

    /// The BVH slot of some triangle hit on the segment (early exit), if any.
    #[inline]
    pub(crate) fn occluder_v(&self, d: Vec3A, tmin: f32, tmax: f32) -> Option<u32> {
        let bvh = self.bvh.as_ref()?;
        let mut found = None;
        let free = bvh.ray_traverse_miss(Ray::new(Vec3A::ZERO, d, tmin, tmax), |r, id| {
            let t = self.tris[id].intersect(r);
            if t < r.tmax {
                found = Some(id as u32);
            }
            t
        });
        if free {
            None
        } else {
            found
        }
    }
}

/// Spreads the low 10 bits of `x` to every third bit.
fn spread3(x: u32) -> u64 {
    let mut x = (x & 0x3ff) as u64;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    (x | (x << 2)) & 0x0924_9249
}

/// BVH slots sorted by the Morton code of their facet ray's unit direction (camera centre to
/// centroid), so that consecutive rays, traced as one packet, point almost the same way.
pub(crate) fn direction_order(tris: &[Tri]) -> Vec<u32> {
    let mut keys: Vec<u64> = tris
        .iter()
        .enumerate()
        .map(|(s, c)| {
            let d = c.centroid().normalize_or_zero();
            let q = |x: f32| ((x + 1.0) * 511.5).clamp(0.0, 1023.0) as u32;
            let code = spread3(q(d.x)) | (spread3(q(d.y)) << 1) | (spread3(q(d.z)) << 2);
            (code << 32) | s as u64
        })
        .collect();
    keys.sort_unstable();
    keys.into_iter().map(|k| k as u32).collect()
}
