//! The benchmark scene shared by the criterion bench and the peer-comparison example: the
//! built-in 6890-vertex / 13776-face body of `mocap-smpl` (SMPL's topology and counts), posed
//! through a short walking-like motion by its forward pass, placed 3 m in front of the camera (body frame rotated by
//! pi about x into OpenCV axes).

use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};

/// Frames of one mesh, in the camera frame.
pub struct Scene {
    /// Triangles.
    pub faces: Vec<[u32; 3]>,
    /// `frames[t]`: vertices of frame `t`.
    pub frames: Vec<Vec<[f32; 3]>>,
}

/// Joint indices (SMPL order) and the per-frame angle of a motion about one axis.
fn motion(t: usize) -> [f32; 69] {
    let mut p = [0.0f32; 69];
    let ph = t as f32 * 0.12; // ~30 fps walking-ish
    let set = |p: &mut [f32; 69], joint: usize, axis: usize, v: f32| p[3 * (joint - 1) + axis] = v;
    set(&mut p, 1, 0, 0.5 * ph.sin()); // left hip
    set(&mut p, 2, 0, -0.5 * ph.sin()); // right hip
    set(&mut p, 4, 0, 0.4 + 0.4 * ph.cos()); // left knee
    set(&mut p, 5, 0, 0.4 - 0.4 * ph.cos()); // right knee
    set(&mut p, 16, 2, -1.2); // left shoulder down
    set(&mut p, 17, 2, 1.0); // right shoulder down
    set(&mut p, 17, 1, 0.9 + 0.3 * ph.sin()); // right arm swings forward, across the torso
    set(&mut p, 19, 1, 1.2); // right elbow
    set(&mut p, 18, 1, -0.3 * ph.sin()); // left elbow
    p
}

/// `n` consecutive frames of the motion.
pub fn body_scene(n: usize) -> Scene {
    let model = BodyModel::builtin();
    let nb = model.num_betas();
    let betas = vec![0.0; n * nb];
    let pose: Vec<f32> = (0..n).flat_map(motion).collect();
    let mut ws = Workspace::new();
    let out =
        model.forward(&ForwardInput::new(n, &betas, Pose::Body(&pose)), &mut ws).expect("forward");
    let nv = out.num_vertices;
    let frames = (0..n)
        .map(|t| {
            out.vertices[t * nv * 3..(t + 1) * nv * 3]
                .chunks_exact(3)
                .map(|v| [v[0], -(v[1] + 0.3), 3.0 - v[2]])
                .collect()
        })
        .collect();
    Scene { faces: model.faces().to_vec(), frames }
}
