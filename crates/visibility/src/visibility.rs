//! Facet and vertex visibility from the camera centre (the paper's ray-casting rule, robust form).

use glam::Vec3A;
use rayon::prelude::*;

use crate::error::{Result, VisibilityError};
use crate::mesh::{check_faces, MeshBvh, UpdatePolicy};
use crate::packet::{Packet, W};

/// The default relative tolerance of the visibility rule (see [`MeshBvh::facet_visibility`]).
pub const DEFAULT_EPS: f32 = 1e-5;

/// Rays per parallel task inside one frame (a multiple of the packet width).
const RAYS_PER_TASK: usize = 1024;

/// How the facet rays are traced (the answers are the same; see [`MeshBvh::facet_visibility`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Traversal {
    /// Packets of 16 rays with neighbouring directions through this crate's flat BVH2 layout,
    /// SIMD box and triangle tests (AVX-512, AVX2 or baseline, chosen at run time); the fast
    /// path and the default.
    #[default]
    Packet,
    /// One ray at a time through obvhs's BVH2 traversal (`ray_traverse_miss`) with a
    /// last-occluder cache: the reference the packets are checked against.
    SingleRay,
}

pub(crate) fn check_eps(eps: f32) -> Result<()> {
    if !(eps.is_finite() && (0.0..1.0).contains(&eps)) {
        return Err(VisibilityError::BadSetting {
            setting: "eps",
            value: eps as f64,
            expected: "a finite tolerance in [0, 1) (default 1e-5)",
        });
    }
    Ok(())
}

impl MeshBvh {
    /// Facet visibility from the camera centre (the origin), written to `out[face]`.
    ///
    /// **Rule.** Facet `f` with centroid `c` is visible when nothing is hit on the segment from
    /// the camera to `c`, excluding its last `eps` fraction: no triangle intersects
    /// `t c` for `t` in `[0, 1 - eps]` (occlusion ray with early exit). This is the paper's rule
    /// ("the closest hit of the ray through the centroid is the facet itself") made robust:
    /// - *adjacent-facet ties*: a neighbour that shares an edge or vertex with `f` can only meet
    ///   the segment at its end `c` (t = 1) or, when the ray grazes the shared edge, within
    ///   `eps` of it; both are excluded, so `f` is not hidden by its own neighbourhood. The
    ///   ray/triangle test is watertight for rays from the camera (edge functions shared exactly
    ///   by neighbouring facets), so a ray through a shared edge of *other* facets never slips
    ///   through a crack between them.
    /// - *grazing facets* (camera in or near the facet's plane): the strict rule may or may not
    ///   hit `f` itself (determinant near 0); this rule does not need to hit `f`, so an
    ///   edge-on facet is visible when its centroid is unoccluded.
    /// - *degenerate facets* (zero area, or centroid at the camera) are never visible and never
    ///   occlude.
    ///
    /// Camera inside the mesh, points behind the camera: the rule applies unchanged (visibility
    /// is geometric, not limited to the image frustum).
    ///
    /// **Traversal.** Rays run as packets of 16 with neighbouring directions (facets sorted by
    /// the Morton code of their ray direction at the last build), in parallel (rayon) over
    /// chunks of 1024 facets. The answer does not depend on the traversal: each (ray,
    /// triangle) decision is the same f32 test, and box tests are conservative, so the result
    /// equals the exhaustive scan [`crate::brute::exhaustive_facet_visibility_f32`] (tested;
    /// a grazing ray with a badly rounded hit distance can differ: on the posed body during
    /// a demo optimisation, about one frame in 400 differed on 1-3 of 13776 facets between a
    /// refitted and a freshly built tree).
    pub fn facet_visibility(&self, eps: f32, out: &mut [bool]) -> Result<()> {
        self.facet_visibility_with(eps, Traversal::Packet, true, out)
    }

    /// [`MeshBvh::facet_visibility`] with a chosen traversal, on rayon's threads (`parallel`)
    /// or on the calling thread only.
    pub fn facet_visibility_with(
        &self,
        eps: f32,
        traversal: Traversal,
        parallel: bool,
        out: &mut [bool],
    ) -> Result<()> {
        self.check_out(out.len())?;
        check_eps(eps)?;
        let tmax = 1.0 - eps;
        if traversal == Traversal::SingleRay && !self.single_ray_tree_ok() {
            return Err(VisibilityError::BadSetting {
                setting: "traversal",
                value: 1.0,
                expected: "Traversal::Packet, or Traversal::SingleRay with \
                           MeshBvh::keep_single_ray_tree(true) set before the update (obvhs's \
                           own tree is not refitted otherwise)",
            });
        }
        match traversal {
            Traversal::Packet => self.packet_visibility(tmax, parallel, out),
            Traversal::SingleRay if parallel => self.single_ray_visibility(tmax, out),
            Traversal::SingleRay => {
                let mut last = u32::MAX;
                for slot in 0..self.tris.len() {
                    out[self.slot_face[slot] as usize] = self.slot_visible(slot, tmax, &mut last);
                }
            }
        }
        Ok(())
    }

    fn packet_visibility(&self, tmax: f32, parallel: bool, out: &mut [bool]) {
        let mut by_order = vec![false; self.tris.len()];
        let (nodes, tris) = (&self.flat.nodes, &self.tris);
        if parallel {
            by_order
                .par_chunks_mut(RAYS_PER_TASK)
                .zip(self.ray_order.par_chunks(RAYS_PER_TASK))
                .for_each(|(o, ord)| crate::packet::occlusion_chunk(nodes, tris, ord, tmax, o));
        } else {
            crate::packet::occlusion_chunk(nodes, tris, &self.ray_order, tmax, &mut by_order);
        }
        for (&f, &v) in self.ray_order_face.iter().zip(&by_order) {
            out[f as usize] = v;
        }
    }

    fn single_ray_visibility(&self, tmax: f32, out: &mut [bool]) {
        let mut by_slot = vec![false; self.tris.len()];
        by_slot.par_chunks_mut(RAYS_PER_TASK).enumerate().for_each(|(k, chunk)| {
            let base = k * RAYS_PER_TASK;
            let mut last = u32::MAX;
            for (j, o) in chunk.iter_mut().enumerate() {
                *o = self.slot_visible(base + j, tmax, &mut last);
            }
        });
        for (slot, &v) in by_slot.iter().enumerate() {
            out[self.slot_face[slot] as usize] = v;
        }
    }

    /// [`MeshBvh::facet_visibility`] on the calling thread only (no rayon), for callers that
    /// already parallelise over frames.
    pub fn facet_visibility_serial(&self, eps: f32, out: &mut [bool]) -> Result<()> {
        self.facet_visibility_with(eps, Traversal::Packet, false, out)
    }

    fn check_out(&self, len: usize) -> Result<()> {
        if len != self.faces.len() {
            return Err(VisibilityError::LengthMismatch {
                argument: "out",
                expected: self.faces.len(),
                got: len,
            });
        }
        Ok(())
    }

    /// One facet's occlusion ray. `last` caches the BVH slot of the previous occluder: rays run
    /// in BVH order, so neighbouring facets are usually hidden by the same triangle, and
    /// testing it first often answers without a traversal. The answer is the same either way
    /// (any hit on the segment hides the facet).
    #[inline]
    fn slot_visible(&self, slot: usize, tmax: f32, last: &mut u32) -> bool {
        let tri = &self.tris[slot];
        let c = tri.centroid();
        if tri.is_degenerate() || c == Vec3A::ZERO {
            return false;
        }
        if let Some(occ) = self.tris.get(*last as usize) {
            if occ.intersect_w(c, 0.0, tmax).is_some() {
                return false;
            }
        }
        match self.occluder_v(c, 0.0, tmax) {
            Some(o) => {
                *last = o;
                false
            }
            None => true,
        }
    }

    /// The paper's strict form, for comparison with other ray casters: per facet, the closest
    /// hit (face id, or [`crate::NO_FACE`], and `t`) of the ray from the camera through its
    /// centroid (direction = centroid, so the facet itself is at `t = 1`).
    pub fn facet_closest_hits(&self, ids: &mut [u32], ts: &mut [f32]) -> Result<()> {
        self.check_out(ids.len())?;
        if ts.len() != ids.len() {
            return Err(VisibilityError::LengthMismatch {
                argument: "ts",
                expected: ids.len(),
                got: ts.len(),
            });
        }
        // Packets of facet rays in direction order, closest hit.
        let mut packets: Vec<Packet> = self
            .ray_order
            .chunks(W)
            .map(|ord| {
                let mut p = Packet::new();
                for (i, &s) in ord.iter().enumerate() {
                    let c = self.tris[s as usize].c;
                    p.set(i, c, if c != [0.0; 3] { f32::INFINITY } else { f32::NEG_INFINITY });
                }
                p
            })
            .collect();
        packets.par_chunks_mut(RAYS_PER_TASK / W).for_each(|ps| {
            crate::packet::closest_packets(&self.flat.nodes, &self.tris, ps);
        });
        for (k, &face) in self.ray_order_face.iter().enumerate() {
            let p = &packets[k / W];
            let (slot, i) = (p.slot[k % W], k % W);
            let (id, t) = if slot == u32::MAX {
                (crate::NO_FACE, f32::INFINITY)
            } else {
                (self.slot_face[slot as usize], p.tmax[i])
            };
            ids[face as usize] = id;
            ts[face as usize] = t;
        }
        Ok(())
    }

    /// The facet centroids (camera frame) in face order.
    pub fn centroids(&self) -> Vec<[f32; 3]> {
        let mut c = vec![[0.0; 3]; self.faces.len()];
        for (t, &f) in self.tris.iter().zip(&self.slot_face) {
            c[f as usize] = t.centroid().to_array();
        }
        c
    }
}

/// Vertex visibility: a vertex is visible when at least one facet using it is visible.
/// `out` (length = number of vertices) is overwritten.
pub fn vertex_visibility(
    faces: &[[u32; 3]],
    facet_visible: &[bool],
    out: &mut [bool],
) -> Result<()> {
    if facet_visible.len() != faces.len() {
        return Err(VisibilityError::LengthMismatch {
            argument: "facet_visible",
            expected: faces.len(),
            got: facet_visible.len(),
        });
    }
    check_faces(faces, out.len())?;
    out.iter_mut().for_each(|o| *o = false);
    for (f, &v) in faces.iter().zip(facet_visible) {
        if v {
            for &i in f {
                out[i as usize] = true;
            }
        }
    }
    Ok(())
}

/// Facet and vertex visibility of one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Visibility {
    /// Per facet (face order).
    pub facets: Vec<bool>,
    /// Per vertex.
    pub vertices: Vec<bool>,
}

/// Settings of [`visibility_batch`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchOptions {
    /// Tolerance of the rule (see [`MeshBvh::facet_visibility`]); default [`DEFAULT_EPS`].
    pub eps: f32,
    /// How consecutive frames of one worker reuse the tree; default [`UpdatePolicy::default`].
    pub policy: UpdatePolicy,
}

impl Default for BatchOptions {
    fn default() -> Self {
        Self { eps: DEFAULT_EPS, policy: UpdatePolicy::default() }
    }
}

/// Checks a batch's settings and shapes; returns the vertex count per frame (0 when empty).
fn check_batch(
    frames: &[&[[f32; 3]]],
    faces: &[[u32; 3]],
    options: &BatchOptions,
) -> Result<usize> {
    check_eps(options.eps)?;
    let Some(first) = frames.first() else { return Ok(0) };
    let nv = first.len();
    check_faces(faces, nv)?;
    for f in frames.iter() {
        if f.len() != nv {
            return Err(VisibilityError::LengthMismatch {
                argument: "frames[b]",
                expected: nv,
                got: f.len(),
            });
        }
    }
    Ok(nv)
}

/// One frame's facet and vertex visibility on its (built or updated) tree, rays in parallel or
/// on the calling thread.
fn frame_visibility(
    bvh: &MeshBvh,
    eps: f32,
    parallel_rays: bool,
    v: &mut Visibility,
) -> Result<()> {
    let (faces, nv) = (bvh.faces(), bvh.num_vertices());
    v.facets.resize(faces.len(), false);
    v.vertices.resize(nv, false);
    if parallel_rays {
        bvh.facet_visibility(eps, &mut v.facets)?;
    } else {
        bvh.facet_visibility_serial(eps, &mut v.facets)?;
    }
    vertex_visibility(faces, &v.facets, &mut v.vertices)
}

/// Facet and vertex visibility of a batch of frames of one mesh (camera frame, camera at the
/// origin): `frames[b]` holds frame `b`'s vertices. Frames are split into contiguous runs, one
/// per rayon task; a task builds the BVH for its first frame and updates it (refit or rebuild
/// per `options.policy`) for the following, nearby frames. A single frame parallelises over
/// rays instead. For the same frames evaluated again and again (an iterative solver), see
/// [`FrameTrees`].
pub fn visibility_batch(
    frames: &[&[[f32; 3]]],
    faces: &[[u32; 3]],
    options: &BatchOptions,
) -> Result<Vec<Visibility>> {
    check_batch(frames, faces, options)?;
    if frames.is_empty() {
        return Ok(Vec::new());
    }
    let run = |vis: &mut [Visibility], frames: &[&[[f32; 3]]], parallel_rays: bool| -> Result<()> {
        let mut bvh: Option<MeshBvh> = None;
        for (v, verts) in vis.iter_mut().zip(frames) {
            let b = match &mut bvh {
                Some(b) => {
                    b.update(verts, options.policy)?;
                    b
                }
                None => bvh.insert(MeshBvh::build(verts, faces)?),
            };
            frame_visibility(b, options.eps, parallel_rays, v)?;
        }
        Ok(())
    };
    let mut out = vec![Visibility::default(); frames.len()];
    let threads = rayon::current_num_threads().max(1);
    if frames.len() == 1 || threads == 1 {
        run(&mut out, frames, frames.len() == 1)?;
        return Ok(out);
    }
    let per = frames.len().div_ceil(threads);
    out.par_chunks_mut(per).zip(frames.par_chunks(per)).try_for_each(|(v, f)| run(v, f, false))?;
    Ok(out)
}

/// One BVH per frame slot, kept between calls: for a solver that evaluates the same frames
/// again every step with slightly moved meshes, where slot `b` always holds frame `b`. Each
/// call updates slot `b`'s tree to `frames[b]` (refit, or rebuild when `options.policy` says
/// so); a tree is built only for a new slot or a new mesh topology. The visible sets are those
/// of [`visibility_batch`]; what differs is the cost: no builds after the first call, and
/// refits over one step's motion instead of from frame to frame.
///
/// ```
/// use mocap_visibility::{shapes, BatchOptions, FrameTrees};
///
/// let mesh = shapes::capsule_body(3.0, 1);
/// let mut trees = FrameTrees::default();
/// for step in 0..3 {
///     // Two frames, moved a little each step.
///     let moved: Vec<Vec<[f32; 3]>> = (0..2)
///         .map(|b| mesh.vertices.iter().map(|p| [p[0] + 0.01 * (step + b) as f32, p[1], p[2]]).collect())
///         .collect();
///     let frames: Vec<&[[f32; 3]]> = moved.iter().map(|f| f.as_slice()).collect();
///     let vis = trees.visibility(&frames, &mesh.faces, &BatchOptions::default())?;
///     assert_eq!(vis.len(), 2);
/// }
/// assert_eq!(trees.builds(), 2); // one per slot, at the first step
/// # Ok::<(), mocap_visibility::VisibilityError>(())
/// ```
#[derive(Debug, Clone, Default)]
pub struct FrameTrees {
    trees: Vec<MeshBvh>,
    builds: usize,
}

impl FrameTrees {
    /// Facet and vertex visibility of `frames` (as [`visibility_batch`]), slot `b` updating the
    /// tree it kept from the previous call. Frames run in parallel, one per rayon task; a
    /// single frame parallelises over rays.
    pub fn visibility(
        &mut self,
        frames: &[&[[f32; 3]]],
        faces: &[[u32; 3]],
        options: &BatchOptions,
    ) -> Result<Vec<Visibility>> {
        check_batch(frames, faces, options)?;
        // Trees of another topology (or beyond the batch) are dropped; missing ones are built.
        self.trees.truncate(frames.len());
        self.trees.retain(|t| t.faces() == faces && t.num_vertices() == frames[0].len());
        let kept = self.trees.len();
        let built = frames[kept..].par_iter().map(|v| MeshBvh::build(v, faces));
        self.trees.extend(built.collect::<Result<Vec<_>>>()?);
        let mut out = vec![Visibility::default(); frames.len()];
        let parallel_rays = frames.len() == 1;
        let one = |(b, (tree, v)): (usize, (&mut MeshBvh, &mut Visibility))| -> Result<bool> {
            let rebuilt = b < kept && tree.update(frames[b], options.policy)?;
            frame_visibility(tree, options.eps, parallel_rays, v)?;
            Ok(rebuilt)
        };
        let rebuilt = self.trees.par_iter_mut().zip(out.par_iter_mut()).enumerate().map(one);
        let rebuilt = rebuilt.collect::<Result<Vec<bool>>>()?;
        self.builds += frames.len() - kept + rebuilt.iter().filter(|&&r| r).count();
        Ok(out)
    }

    /// How many trees these calls have built: for new slots or a new topology, and the
    /// rebuilds `options.policy` chose.
    pub fn builds(&self) -> usize {
        self.builds
    }
}
