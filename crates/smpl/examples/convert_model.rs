//! Converts an SMPL model file (`.npz` or `.pkl`, or the word `builtin`) to an SMPL `.npz`.
//!
//! ```text
//! cargo run --release -p mocap-smpl --example convert_model -- IN.pkl OUT.npz [FORWARD.json]
//! ```
//!
//! With a third argument it also runs the forward pass of the loaded model on a fixed,
//! deterministic pose and shape and writes the inputs and vertices as JSON, so another tool
//! (see `scripts/check_smplx_load.py`) can compare its own forward pass on `OUT.npz`.

use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (input, output) = match args.as_slice() {
        [i, o] | [i, o, _] => (i, o),
        _ => return Err("usage: convert_model IN.(npz|pkl)|builtin OUT.npz [FORWARD.json]".into()),
    };
    let t0 = Instant::now();
    let model = if input == "builtin" { BodyModel::builtin() } else { BodyModel::load(input)? };
    let loaded = t0.elapsed();
    model.save_npz(output)?;
    println!(
        "{input}: {} vertices, {} faces, {} betas; loaded in {:.1} ms, saved {output}",
        model.num_vertices(),
        model.faces().len(),
        model.num_betas(),
        loaded.as_secs_f64() * 1e3
    );
    if let Some(json) = args.get(2) {
        // A fixed, moderately bent pose and shape (no randomness: reproducible anywhere).
        let nb = model.num_betas();
        let betas: Vec<f32> = (0..nb).map(|i| 0.8 * ((i as f32) * 1.7).sin()).collect();
        let pose: Vec<f32> = (0..72).map(|i| 0.4 * ((i as f32) * 0.9 + 0.3).sin()).collect();
        let transl = [0.05f32, -0.1, 0.3];
        let mut ws = Workspace::new();
        let out = model.forward(
            &ForwardInput::new(1, &betas, Pose::Full(&pose)).with_transl(&transl),
            &mut ws,
        )?;
        let list = |v: &[f32]| v.iter().map(|x| format!("{x:e}")).collect::<Vec<_>>().join(",");
        let text = format!(
            "{{\"betas\":[{}],\"pose\":[{}],\"transl\":[{}],\"vertices\":[{}],\"joints24\":[{}]}}",
            list(&betas),
            list(&pose),
            list(&transl),
            list(out.vertices),
            list(&out.joints[..72])
        );
        std::fs::write(json, text)?;
        println!("forward pass written to {json}");
    }
    Ok(())
}
