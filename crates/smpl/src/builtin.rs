//! The built-in body model: an SMPL-format model generated deterministically in code, so the
//! whole project runs without the licence-restricted SMPL file.
//!
//! See [`ModelData::builtin`] for how it is built and what its shape components do.

mod body;
mod math;
mod mesher;
mod rig;

use crate::body_model::BodyModel;
use crate::model::{ModelData, NUM_POSE_BLEND};
use math::{norm, sub, V3};
use mesher::Mesh;
use mocap_types::{NUM_JOINTS, SMPL_PARENTS};
use std::sync::OnceLock;

/// Number of vertices of the built-in model (SMPL's count).
pub(crate) const BUILTIN_NUM_VERTICES: usize = 6890;

/// Grid spacing of the marching-tetrahedra pass (metres).
const GRID_STEP: f64 = 0.01;

impl BodyModel {
    /// What each of the built-in model's ten shape components does at `beta = +1`
    /// (negative values do the opposite; about +-3 stays plausible, like SMPL's betas).
    pub const BUILTIN_SHAPE_COMPONENTS: [&'static str; 10] = rig::SHAPE_NAMES;

    /// The built-in body model (see [`ModelData::builtin`]).
    pub fn builtin() -> Self {
        BodyModel::new(ModelData::builtin())
            .expect("internal invariant: the generated built-in model data is valid")
    }
}

impl ModelData {
    /// The arrays of the built-in body model: SMPL's 24-joint tree, 6890 vertices and 13776
    /// faces forming one closed human surface in a T-pose, 10 shape components, 207
    /// pose-corrective blend shapes, smooth skinning weights and a joint regressor.
    ///
    /// Generated in code on first use and cached; every call returns the same values.
    ///
    /// Shape components (beta = +1; negative values do the opposite, +-3 stays plausible):
    /// 0 taller (uniform +4.4%, about +7.5 cm), 1 heavier (girth of trunk and limbs, belly,
    /// waist), 2 broader shoulders, 3 broader hips, 4 longer legs, 5 longer arms, 6 larger
    /// head, 7 belly, 8 deeper chest, 9 more muscular (limbs, neck, shoulders; slimmer waist).
    /// See [`BodyModel::BUILTIN_SHAPE_COMPONENTS`].
    ///
    /// # How it is built
    ///
    /// 1. **Surface.** An implicit body, a smooth union (polynomial smooth-min) of about 60
    ///    ellipsoids, tapered capsules and rounded boxes (trunk, buttocks, chest, shoulders,
    ///    neck, skull, jaw, nose, ears, arms, a hand with a thumb and four fused fingers, legs,
    ///    knees, calves, heels, feet with flat soles; shallow eye sockets carved out), exactly
    ///    mirror-symmetric, in SMPL's frame (metres, y up, +x = the subject's left, +z = front),
    ///    T-pose, 1.72 m tall, pelvis joint at (0, -0.22, 0.03), soles at y = -1.165 and the
    ///    top of the head at +0.555.
    /// 2. **Mesh.** Marching tetrahedra on a 1 cm grid give a watertight, consistently
    ///    oriented surface; shortest-edge collapses (link condition, no folds; finer on hands,
    ///    face and feet) reduce it to exactly 6890 vertices and 13776 faces (genus 0:
    ///    F = 2V - 4); edge flips even out the valences, tangential relaxation with
    ///    re-projection onto the implicit surface evens out the triangles, and the few slivers
    ///    left are collapsed and the vertex count restored by splitting the longest edges (every
    ///    triangle has quality above 0.1 and every edge is longer than 1 mm).
    /// 3. **Landmarks.** The vertices nearest the nose tip, eyes, ears, toes, heels and finger
    ///    tips are renumbered to smplx's extra-keypoint ids (nose 332, eyes 6260/2800, ears
    ///    4071/583, left big toe/small toe/heel 3216/3226/3387, right 6617/6624/6787, left
    ///    thumb/index/middle/ring/pinky tips 2746/2319/2445/2556/2673, right
    ///    6191/5782/5905/6016/6133), so smplx's 45-joint layout picks matching points.
    /// 4. **Rig.** Each joint owns a "core" capsule along the bone it moves. Skinning weights
    ///    are a Gaussian of the distance to each core's surface relative to the nearest core,
    ///    limited to the nearest core's joint and its tree neighbours and to four joints, then
    ///    smoothed over the mesh. The joint regressor takes the vertices in a ball around each
    ///    rest joint with Gaussian weights, exponentially tilted so that their weighted mean is
    ///    exactly the joint (nonnegative, rows sum to 1). Shape components move the cores'
    ///    ends (the skeleton) and grow the parts perpendicular to their cores, plus a few local
    ///    fields (belly, waist, chest, head). Pose correctives add, near each joint, a bulge
    ///    along the normal growing with the bend (`1 - cos`, from the trace of `R - I`) and an
    ///    inner-side-in, outer-side-out shift (`n . (R - I) b`, with `b` the bone direction);
    ///    at most about 1 cm at a right angle.
    ///
    /// Everything is computed in f64 until the final f32 conversion; the parallel steps (grid
    /// sampling, relaxation moves) compute each value independently, so the arrays are the same
    /// bytes on every run and for any thread count. Generation takes about half a second of CPU
    /// once per process; the result is cached and cloned.
    ///
    /// ```
    /// use mocap_smpl::ModelData;
    /// let m = ModelData::builtin();
    /// assert_eq!(m.num_vertices(), 6890);
    /// assert_eq!(m.faces.len(), 2 * 6890 - 4);
    /// assert_eq!(m.num_betas, 10);
    /// ```
    pub fn builtin() -> ModelData {
        static CACHE: OnceLock<ModelData> = OnceLock::new();
        CACHE.get_or_init(generate).clone()
    }
}

/// The rest-pose surface: polygonised, decimated to exactly [`BUILTIN_NUM_VERTICES`], with
/// the landmark vertices renumbered to smplx's ids.
fn template_mesh() -> Mesh {
    let sdf = body::BodySdf::new();
    let (lo, hi) = body::bounds();
    let raw = mesher::marching_tetrahedra(&sdf, lo, hi, GRID_STEP);
    let raw = mesher::largest_component(&raw);
    let mut mesh = mesher::decimate(&raw, BUILTIN_NUM_VERTICES);
    for _ in 0..2 {
        mesher::flip_for_valence(&mut mesh, 3);
        mesher::relax(&mut mesh, &sdf, 4, 0.5);
    }
    let mut mesh = mesher::fix_slivers(&mesh, &sdf, 0.2);
    mesher::relax(&mut mesh, &sdf, 2, 0.5);
    renumber_landmarks(&mesh)
}

/// Gives the vertex nearest each landmark target its smplx id; the other vertices keep their
/// relative order.
fn renumber_landmarks(mesh: &Mesh) -> Mesh {
    let nv = mesh.verts.len();
    let mut new_of_old = vec![usize::MAX; nv];
    let mut taken = vec![false; nv]; // new ids in use
    for (id, _name, target) in body::landmark_targets() {
        let old = (0..nv)
            .filter(|&o| new_of_old[o] == usize::MAX)
            .min_by(|&a, &b| {
                norm(sub(mesh.verts[a], target)).total_cmp(&norm(sub(mesh.verts[b], target)))
            })
            .unwrap_or(0);
        new_of_old[old] = id;
        taken[id] = true;
    }
    let mut next = 0;
    for slot in new_of_old.iter_mut() {
        if *slot == usize::MAX {
            while taken[next] {
                next += 1;
            }
            *slot = next;
            taken[next] = true;
        }
    }
    let mut verts = vec![[0.0; 3]; nv];
    for (old, &new) in new_of_old.iter().enumerate() {
        verts[new] = mesh.verts[old];
    }
    let faces = mesh.faces.iter().map(|f| f.map(|v| new_of_old[v as usize] as u32)).collect();
    Mesh { verts, faces }
}

fn generate() -> ModelData {
    let mesh = template_mesh();
    let joints = body::rest_joints();
    let cores = rig::cores(&joints);
    let weights = rig::skinning_weights(&mesh, &cores);
    let regressor = rig::joint_regressor(&mesh, &joints);
    let shapedirs = rig::shape_dirs(&mesh, &cores, &weights);
    let posedirs = rig::pose_dirs(&mesh, &joints, &cores, &weights);
    let nv = mesh.verts.len();
    let f32s = |x: &[f64]| x.iter().map(|&v| v as f32).collect::<Vec<f32>>();
    let mut j_regressor = vec![0.0f32; NUM_JOINTS * nv];
    for (j, row) in regressor.iter().enumerate() {
        for &(v, w) in row {
            j_regressor[j * nv + v] = w as f32;
        }
    }
    let v_template: Vec<f64> = mesh.verts.iter().flat_map(|v: &V3| v.iter().copied()).collect();
    let weights_flat: Vec<f64> = weights.iter().flat_map(|r| r.iter().copied()).collect();
    debug_assert_eq!(posedirs.len(), nv * 3 * NUM_POSE_BLEND);
    ModelData {
        v_template: f32s(&v_template),
        shapedirs: f32s(&shapedirs),
        num_betas: rig::SHAPE_NAMES.len(),
        posedirs: f32s(&posedirs),
        j_regressor,
        weights: f32s(&weights_flat),
        faces: mesh.faces,
        parents: SMPL_PARENTS,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_deterministic() {
        // Two runs, one on a single thread: the same bytes.
        let a = generate();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let b = pool.install(generate);
        assert!(a == b, "two generations differ");
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
        assert_eq!(bits(&a.v_template), bits(&b.v_template));
        assert_eq!(bits(&a.posedirs), bits(&b.posedirs));
    }
}
