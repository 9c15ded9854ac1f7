//! Study probe: the losses' floors at the ground truth, and where the motion residual comes from.
//!
//! `cargo run --release -p mocap-graph --example probe -- pipelines/study/gt_floor.ron`
#![allow(clippy::needless_range_loop)] // per-vertex arrays indexed side by side

use anyhow::{Context, Result};
use mocap_data::generate::{Generator, GeneratorConfig, Preset};
use mocap_graph::nodes::CameraNode;
use mocap_graph::schema::{CameraSettings, NodeKind};
use mocap_graph::sources::{self, SourceOptions};
use mocap_losses::{sample_bilinear, MotionLoss};
use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};

fn main() -> Result<()> {
    let file = std::env::args().nth(1).unwrap_or("pipelines/study/gt_floor.ron".into());
    let p = mocap_graph::Pipeline::load(&file)?;
    let kind = p.spec.nodes["data"].kind.clone();
    let NodeKind::SyntheticSequences(s) = &kind else { anyhow::bail!("data is not synthetic") };
    let stream = sources::start(
        &kind,
        SourceOptions { seed: p.spec.seed, depth: 5.0, crop: 64, model: None, shard: None },
    )?;
    let mut cfg = GeneratorConfig::preset(Preset::SurrealTest).without_noise();
    cfg.num_frames = s.frames;
    cfg.crop_size = s.crop as u32;
    let model = BodyModel::builtin();
    let gen = Generator::new(model.clone(), cfg)?;
    let cam_node = CameraNode::new(&CameraSettings::default());
    let mut ws = Workspace::new();
    let (mut sums_true, mut sums_paper) = ([0.0f64; 6], [0.0f64; 3]);
    for seq in stream.iter() {
        let seq = seq?;
        let g = gen.sequence(p.spec.seed, seq.index)?;
        let verts = g.truth.vertices.as_ref().context("the synthetic source always has it")?;
        let cam = &g.truth.camera;
        let proj: Vec<Vec<[f32; 2]>> =
            verts.iter().map(|v| v.iter().map(|&x| cam.project(x)).collect()).collect();
        let camv: Vec<Vec<[f32; 3]>> =
            verts.iter().map(|v| v.iter().map(|&x| cam.to_camera(x)).collect()).collect();
        // Paper-parameter projections.
        let mut paper = Vec::new();
        let mut paper_cam = Vec::new();
        for smp in &seq.frames {
            let t = &smp.truth.as_ref().context("the synthetic source always has it")?.params;
            let out =
                model.forward(&ForwardInput::new(1, &t.betas, Pose::Body(&t.pose)), &mut ws)?;
            let x: Vec<[f32; 3]> = out.vertices.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
            let c = cam_node.camera(t, &smp.crop);
            paper.push(c.project(&x));
            paper_cam.push(x.iter().map(|&v| c.to_camera(v)).collect::<Vec<_>>());
        }
        // Keypoint residuals of the truth under FixedDepth(5) and KnownFocal(true focal).
        for proj_kind in [
            mocap_graph::schema::Projection::FixedDepth(5.0),
            mocap_graph::schema::Projection::KnownFocal(cam.focal),
        ] {
            let node = CameraNode::new(&CameraSettings { projection: proj_kind });
            let (mut bias, mut sq, mut n) = ([0.0f64; 2], 0.0f64, 0.0f64);
            let mut dz = 0.0f64;
            for smp in &seq.frames {
                let t = &smp.truth.as_ref().context("the synthetic source always has it")?.params;
                let out =
                    model.forward(&ForwardInput::new(1, &t.betas, Pose::Body(&t.pose)), &mut ws)?;
                let j: Vec<[f32; 3]> = out.joints.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
                let c = node.camera(t, &smp.crop);
                dz += f64::from(c.params.depth);
                for ((uv, k), _) in c
                    .project(&j[..24])
                    .iter()
                    .zip(smp.keypoints.points())
                    .zip(smp.keypoints.confidences())
                    .filter(|(_, &w)| w > 0.0)
                {
                    for d in 0..2 {
                        let r = f64::from(uv[d] - k[d]);
                        bias[d] += r;
                        sq += r * r;
                    }
                    n += 1.0;
                }
            }
            let pel: f64 = (0..seq.frames.len())
                .map(|t| f64::from(cam.to_camera(g.truth.frames[t].joints3d[0])[2]))
                .sum::<f64>()
                / seq.frames.len() as f64;
            println!(
                "seq {} {:?}: keypoint residual bias ({:.3}, {:.3}) px, mean squared {:.3} px^2; depth {:.2} (true pelvis depth {:.2})",
                seq.index, proj_kind, bias[0] / n, bias[1] / n, sq / n, dz / seq.frames.len() as f64, pel
            );
        }
        for t in 0..seq.frames.len() - 1 {
            let flow = seq.frames[t].flow.as_ref().context("the synthetic source always has it")?;
            let mask = seq.frames[t].mask.as_ref().context("the synthetic source always has it")?;
            let vis_true = mocap_visibility::visibility_batch(
                &[&camv[t]],
                model.faces(),
                &Default::default(),
            )?;
            let vis_paper = mocap_visibility::visibility_batch(
                &[&paper_cam[t]],
                model.faces(),
                &Default::default(),
            )?;
            let n = proj[t].len();
            let (mut ga, mut gb) = (vec![[0.0f32; 2]; n], vec![[0.0f32; 2]; n]);
            let a = MotionLoss.value_and_grad(
                &proj[t],
                &proj[t + 1],
                Some(&vis_true[0].vertices),
                flow,
                &mut ga,
                &mut gb,
            )?;
            let b = MotionLoss.value_and_grad(
                &paper[t],
                &paper[t + 1],
                Some(&vis_paper[0].vertices),
                flow,
                &mut ga,
                &mut gb,
            )?;
            // Split of the exact-geometry residual: interior (all 4 bilinear neighbours in the
            // mask) vs boundary; and the mean flow magnitude.
            let (mut ri, mut ni, mut rb, mut nb, mut fl) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
            for i in 0..n {
                if !vis_true[0].vertices[i] {
                    continue;
                }
                let x = proj[t][i];
                let Some(s) = sample_bilinear(flow, x) else { continue };
                let r = (f64::from(proj[t + 1][i][0] - x[0]) - s.value[0]).abs()
                    + (f64::from(proj[t + 1][i][1] - x[1]) - s.value[1]).abs();
                fl += s.value[0].abs() + s.value[1].abs();
                let (x0, y0) = (x[0].floor().max(0.0) as usize, x[1].floor().max(0.0) as usize);
                let inside = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .iter()
                    .all(|(dx, dy)| mask.is_foreground(x0 + dx, y0 + dy));
                if inside {
                    ri += r;
                    ni += 1.0;
                } else {
                    rb += r;
                    nb += 1.0;
                }
            }
            sums_true[0] += a.value;
            sums_true[1] += ri / ni.max(1.0);
            sums_true[2] += rb / nb.max(1.0);
            sums_true[3] += nb / (ni + nb);
            sums_true[4] += fl / (ni + nb);
            sums_true[5] += 1.0;
            sums_paper[0] += b.value;
            sums_paper[2] += 1.0;
        }
    }
    let k = sums_true[5];
    println!(
        "motion L1 at truth (true camera): {:.3} px; interior {:.3}, boundary {:.3} ({:.0}% of used \
         vertices); mean |flow|_1 {:.3} px",
        sums_true[0] / k,
        sums_true[1] / k,
        sums_true[2] / k,
        100.0 * sums_true[3] / k,
        sums_true[4] / k
    );
    println!("motion L1 at truth (paper parameters, D = 5): {:.3} px", sums_paper[0] / k);
    Ok(())
}
