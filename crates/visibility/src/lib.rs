//! Ray-cast visibility and rendering with a BVH built by obvhs and traced by ray packets.
//!
//! The camera sits at the origin looking down +z with OpenCV axes (x right, y down); meshes are
//! given in that camera frame (e.g. `Camera::to_camera` of the camera crate applied to the SMPL
//! vertices). [`MeshBvh`] holds a BVH2 over the triangles, built by obvhs (PLOC,
//! [`BuildQuality`]) and copied into this crate's flat layout, which it refits per frame
//! ([`UpdatePolicy`]). Queries run as packets of 16 rays with neighbouring directions, with
//! SIMD box and triangle tests (AVX-512, AVX2 or baseline, chosen at run time:
//! [`simd_name`]) and a watertight ray/triangle test for rays from the camera. On it:
//! - [`MeshBvh::facet_visibility`]: the paper's facet visibility (a ray from the camera centre
//!   through each facet centroid), in a robust, documented form; [`vertex_visibility`] derives
//!   the vertices of visible facets; [`visibility_batch`] runs a batch of frames in parallel,
//!   [`FrameTrees`] keeps one tree per frame across the steps of an iterative solver;
//!   [`Traversal::SingleRay`] is obvhs's single-ray traversal, kept as a reference;
//! - [`MeshBvh::render`]: per-pixel face id, depth and barycentrics ([`Render`]), from which RGB,
//!   masks, part labels and exact optical flow follow ([`Render::interpolate`]).
//!
//! The module [`brute`] holds the brute-force f64 reference both are tested against (and the
//! exhaustive f32 scan that any traversal must match exactly);
//! [`shapes`] makes procedural test meshes.
//!
//! ```
//! use mocap_visibility::{shapes, vertex_visibility, Intrinsics, MeshBvh, DEFAULT_EPS, NO_FACE};
//!
//! let mesh = shapes::capsule_body(3.0, 1);
//! let bvh = MeshBvh::build(&mesh.vertices, &mesh.faces).unwrap();
//! let mut facets = vec![false; mesh.faces.len()];
//! bvh.facet_visibility(DEFAULT_EPS, &mut facets).unwrap();
//! let mut verts = vec![false; mesh.vertices.len()];
//! vertex_visibility(&mesh.faces, &facets, &mut verts).unwrap();
//! let seen = facets.iter().filter(|&&v| v).count();
//! assert!(seen > 0 && seen < mesh.faces.len());
//!
//! let img = bvh.render(&Intrinsics::new(200.0, [31.5, 31.5], 64, 64)).unwrap();
//! let centre = 32 * 64 + 32;
//! assert_ne!(img.face[centre], NO_FACE); // the forearm crosses the torso in the middle
//! assert!(img.depth[centre] > 2.6 && img.depth[centre] < 2.85);
//! ```

pub mod brute;
mod error;
mod mesh;
mod packet;
mod render;
pub mod shapes;
mod visibility;

pub use error::{Result, VisibilityError};
pub use mesh::{BuildQuality, MeshBvh, UpdatePolicy, NO_FACE};
pub use packet::simd_name;
pub use render::{Intrinsics, Render};
pub use visibility::{
    vertex_visibility, visibility_batch, BatchOptions, FrameTrees, Traversal, Visibility,
    DEFAULT_EPS,
};
