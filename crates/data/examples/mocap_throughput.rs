//! Throughput of motion capture, side by side in one run (alternating, repeated):
//! BVH parse + retarget (source frames per second), and synthetic data generation with mocap
//! motion against procedural motion (frames per second, 128 x 128 crops, one thread).
//!
//! `cargo run --release -p mocap-data --example mocap_throughput -- [MOTION_DIR] [ROUNDS]`
//! (default `data/motion`, falling back to the test fixtures; 5 rounds).

use anyhow::{Context, Result};
use mocap_data::generate::{FrameMode, Generator, GeneratorConfig, MotionSource, Preset};
use mocap_data::mocap::bvh::Bvh;
use mocap_data::mocap::library::MocapSettings;
use mocap_data::mocap::retarget::{JointMap, Retargeter};
use mocap_smpl::BodyModel;
use std::path::{Path, PathBuf};
use std::time::Instant;

const SEQS: usize = 4;
const FRAMES: usize = 30;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut dir = PathBuf::from(args.first().map(String::as_str).unwrap_or("data/motion"));
    if !dir.is_dir() {
        dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/motion");
    }
    let rounds: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(5).max(1);
    let bvh_path = [dir.join("cmu/01_01.bvh"), dir.join("01_01_excerpt.bvh")]
        .into_iter()
        .find(|p| p.is_file())
        .context("no CMU BVH file in the motion folder")?;
    let text = std::fs::read_to_string(&bvh_path)?;
    let model = BodyModel::builtin();
    let rest = mocap_data::mocap::retarget::rest_joints(&model, &vec![0.0; model.num_betas()])?;
    let map = JointMap::cmu();

    let gen = |source: MotionSource| -> Result<Generator> {
        let cfg = GeneratorConfig {
            num_frames: FRAMES,
            mode: FrameMode::CropOnly,
            store_vertices: false,
            motion_source: source,
            ..GeneratorConfig::preset(Preset::SurrealTrain)
        };
        Ok(Generator::new(model.clone(), cfg)?)
    };
    let procedural = gen(MotionSource::Procedural)?;
    let mocap = gen(MotionSource::Mocap(MocapSettings {
        dir: dir.clone(),
        fractions: (1.0, 0.0, 0.0),
        ..Default::default()
    }))?;

    let (mut parse, mut full, mut proc_t, mut mocap_t) = (vec![], vec![], vec![], vec![]);
    let mut frames = 0;
    for round in 0..rounds {
        // BVH parse + retarget of every source frame.
        let t0 = Instant::now();
        let bvh = Bvh::parse(&text, &bvh_path)?;
        let clip = bvh.to_clip("01_01");
        let t1 = Instant::now();
        let rt = Retargeter::new(&map, &clip.skeleton, &rest)?;
        let times: Vec<f64> = (0..clip.num_frames()).map(|f| f as f64 * clip.frame_time).collect();
        let r = rt.retarget(&clip, &times);
        let t2 = Instant::now();
        frames = r.frames.len();
        parse.push((t1 - t0).as_secs_f64());
        full.push((t2 - t0).as_secs_f64());
        // Generation, alternating which goes first.
        let run = |g: &Generator| -> Result<f64> {
            let t = Instant::now();
            g.generate_parallel(round as u64, SEQS, 1, |i, _| Ok(i))?;
            Ok(t.elapsed().as_secs_f64())
        };
        if round % 2 == 0 {
            proc_t.push(run(&procedural)?);
            mocap_t.push(run(&mocap)?);
        } else {
            mocap_t.push(run(&mocap)?);
            proc_t.push(run(&procedural)?);
        }
    }
    let (p_min, p_med) = stats(parse);
    let (f_min, f_med) = stats(full);
    let n = frames as f64;
    println!("BVH {} ({frames} frames at 120 Hz), {rounds} rounds:", bvh_path.display());
    println!(
        "  parse only:        {:>9.0} frames/s (best)  {:>9.0} (median)",
        n / p_min,
        n / p_med
    );
    println!(
        "  parse + retarget:  {:>9.0} frames/s (best)  {:>9.0} (median)",
        n / f_min,
        n / f_med
    );
    let g = (SEQS * FRAMES) as f64;
    let (a_min, a_med) = stats(proc_t);
    let (b_min, b_med) = stats(mocap_t);
    println!("generation, {SEQS} x {FRAMES} frames, 128 x 128 crops, 1 thread, {rounds} rounds:");
    println!(
        "  procedural motion: {:>9.1} frames/s (best)  {:>9.1} (median)",
        g / a_min,
        g / a_med
    );
    println!(
        "  mocap motion:      {:>9.1} frames/s (best)  {:>9.1} (median)",
        g / b_min,
        g / b_med
    );
    println!("  mocap / procedural time (medians): {:.3}", b_med / a_med);
    Ok(())
}
