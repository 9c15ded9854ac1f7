//! Retargeting error per clip (bone-direction angles, foot skating) for every clip of a motion
//! folder, as a Markdown table; `--bones` adds the per-bone mean angles.
//!
//! `cargo run --release -p mocap-data --example mocap_report -- data/motion [--bones]`

use anyhow::{Context, Result};
use mocap_data::mocap::retarget::{JointMap, Retargeter};
use mocap_data::mocap::{library, read_clip};
use mocap_smpl::BodyModel;
use mocap_types::SMPL_JOINT_NAMES;
use std::path::PathBuf;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(args.first().map(String::as_str).unwrap_or("data/motion"));
    let per_bone = args.iter().any(|a| a == "--bones");
    let model = BodyModel::builtin();
    let rest = mocap_data::mocap::retarget::rest_joints(&model, &vec![0.0; model.num_betas()])?;
    let lib = library::MocapLibrary::open(&library::MocapSettings {
        dir: dir.clone(),
        fractions: (1.0, 0.0, 0.0),
        ..Default::default()
    })
    .with_context(|| format!("opening {}", dir.display()))?;
    println!("| clip | source frames | Hz | bone angle mean (deg) | p95 (deg) | max (deg) | transfer angle mean (deg) | p95 (deg) | foot skating SMPL (mm/frame at 30 fps) | source (mm/frame) | contact pairs |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (clip, _) in lib.clips() {
        let clip = read_clip(&clip.source)?;
        let map = JointMap::for_file(&clip.source);
        let rt = Retargeter::new(&map, &clip.skeleton, &rest)?;
        let times: Vec<f64> =
            (0..=(clip.duration() * 30.0) as usize).map(|i| i as f64 / 30.0).collect();
        let r = rt.retarget(&clip, &times);
        let e = rt.error(&r);
        println!(
            "| {} | {} | {:.0} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} |",
            clip.name,
            clip.num_frames(),
            1.0 / clip.frame_time,
            e.bone_angle_mean_deg,
            e.bone_angle_p95_deg,
            e.bone_angle_max_deg,
            e.transfer_angle_mean_deg,
            e.transfer_angle_p95_deg,
            e.skating_mm_per_frame,
            e.source_skating_mm_per_frame,
            e.contact_pairs
        );
        if per_bone {
            let mean = |a: &[f64]| a.iter().sum::<f64>() / a.len().max(1) as f64;
            for ((&(p, k), a), t) in
                rt.bones().iter().zip(rt.bone_angles(&r)).zip(rt.transfer_angles(&r))
            {
                println!(
                    "|   {} -> {} | | | {:.2} | | | {:.2} | | | | |",
                    SMPL_JOINT_NAMES[p],
                    SMPL_JOINT_NAMES[k],
                    mean(&a),
                    mean(&t)
                );
            }
        }
    }
    Ok(())
}
