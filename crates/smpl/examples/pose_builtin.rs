//! Writes OBJ files of the built-in body model in a few poses and shapes.
//!
//! ```text
//! cargo run --release -p mocap-smpl --example pose_builtin [OUT_DIR]
//! ```
//!
//! `OUT_DIR` defaults to `out/pose_builtin`. Also saves the model as `builtin_model.npz`
//! (SMPL's `.npz` layout, loadable by smplx through `data_struct`).

use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace, NUM_JOINTS};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Sets joint `k`'s axis-angle vector in a full 72-value pose.
fn set(pose: &mut [f32; 3 * NUM_JOINTS], k: usize, r: [f32; 3]) {
    pose[3 * k..3 * k + 3].copy_from_slice(&r);
}

/// Arms lowered about 70 degrees from the T-pose.
fn arms_down(p: &mut [f32; 3 * NUM_JOINTS]) {
    set(p, 16, [0.0, 0.0, -1.2]);
    set(p, 17, [0.0, 0.0, 1.2]);
}

fn poses() -> Vec<(&'static str, [f32; 3 * NUM_JOINTS])> {
    let t_pose = [0.0; 3 * NUM_JOINTS];
    let mut a_pose = t_pose;
    arms_down(&mut a_pose);
    let mut walk = a_pose;
    set(&mut walk, 1, [-0.5, 0.0, 0.0]); // left thigh forward
    set(&mut walk, 4, [0.35, 0.0, 0.0]); // left knee bent
    set(&mut walk, 2, [0.35, 0.0, 0.0]); // right thigh back
    set(&mut walk, 5, [0.5, 0.0, 0.0]);
    set(&mut walk, 16, [0.0, 0.35, -1.2]); // left arm back, right arm forward
    set(&mut walk, 17, [0.0, 0.35, 1.2]);
    set(&mut walk, 18, [0.0, -0.3, 0.0]);
    set(&mut walk, 19, [0.0, 0.5, 0.0]);
    let mut sit = a_pose;
    set(&mut sit, 1, [-1.5, 0.0, 0.0]);
    set(&mut sit, 2, [-1.5, 0.0, 0.0]);
    set(&mut sit, 4, [1.5, 0.0, 0.0]);
    set(&mut sit, 5, [1.5, 0.0, 0.0]);
    set(&mut sit, 18, [0.0, -0.9, 0.0]);
    set(&mut sit, 19, [0.0, 0.9, 0.0]);
    let mut wave = t_pose;
    set(&mut wave, 16, [0.0, 0.0, -1.2]);
    set(&mut wave, 17, [0.0, 0.0, -0.6]); // right arm raised
    set(&mut wave, 19, [0.0, 0.0, -1.4]); // right forearm up
    set(&mut wave, 15, [0.0, -0.3, 0.1]); // head turned
    vec![("t_pose", t_pose), ("a_pose", a_pose), ("walk", walk), ("sit", sit), ("wave", wave)]
}

fn write_obj(path: &Path, vertices: &[f32], faces: &[[u32; 3]]) -> std::io::Result<()> {
    let mut s = String::with_capacity(vertices.len() * 12 + faces.len() * 20);
    for v in vertices.chunks_exact(3) {
        let _ = writeln!(s, "v {:.6} {:.6} {:.6}", v[0], v[1], v[2]);
    }
    for f in faces {
        let _ = writeln!(s, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    std::fs::write(path, s)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out: PathBuf = std::env::args().nth(1).unwrap_or_else(|| "out/pose_builtin".into()).into();
    std::fs::create_dir_all(&out)?;
    let start = std::time::Instant::now();
    let model = BodyModel::builtin();
    println!("generated the built-in model in {:.0} ms", start.elapsed().as_secs_f64() * 1e3);
    let nb = model.num_betas();
    let mut ws = Workspace::new();
    let npz = out.join("builtin_model.npz");
    model.save_npz(&npz)?;
    println!("wrote {} (the model itself, SMPL .npz layout)", npz.display());
    let shaped = |beta: usize, value: f32| {
        let mut b = vec![0.0f32; nb];
        b[beta] = value;
        b
    };
    let mut jobs: Vec<(String, Vec<f32>, [f32; 3 * NUM_JOINTS])> = Vec::new();
    for (name, pose) in poses() {
        jobs.push((name.to_string(), vec![0.0; nb], pose));
    }
    let a_pose = poses()[1].1;
    for (name, beta, value) in [
        ("tall", 0, 2.5),
        ("short", 0, -2.5),
        ("heavy", 1, 2.5),
        ("thin", 1, -2.5),
        ("broad_shoulders", 2, 2.5),
        ("muscular", 9, 2.5),
    ] {
        jobs.push((format!("shape_{name}"), shaped(beta, value), a_pose));
    }
    for (name, betas, pose) in &jobs {
        let input = ForwardInput::new(1, betas, Pose::Full(pose));
        let output = model.forward(&input, &mut ws)?;
        let path = out.join(format!("{name}.obj"));
        write_obj(&path, output.vertices, model.faces())?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
