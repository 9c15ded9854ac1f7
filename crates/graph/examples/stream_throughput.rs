//! Throughput of the streamed Train form beside generation alone, side by side in one
//! invocation: each round generates the frames of `STEPS x batch` with the schedule's workers
//! and nothing else, then runs the pipeline's streamed training for `STEPS` steps (fresh output
//! folder; generation overlapping the steps), alternating which goes first.
//!
//! `cargo run --release -p mocap-graph --example stream_throughput -- PIPELINE OUT [STEPS] [ROUNDS]`
//!
//! `PIPELINE` must have a streamed Train schedule (`Train(steps: ..)`); `--set`-style
//! overrides may follow as `PATH=VALUE` arguments after `ROUNDS`.

use anyhow::{bail, Context, Result};
use mocap_graph::schema::Schedule;
use mocap_graph::sources::{self, SourceOptions};
use mocap_graph::{run_pipeline, Pipeline, RunOptions};
use std::time::Instant;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(file), Some(out)) = (args.first(), args.get(1)) else {
        bail!("usage: stream_throughput PIPELINE OUT [STEPS] [ROUNDS] [PATH=VALUE ...]");
    };
    let steps: usize = args.get(2).map_or(Ok(200), |s| s.parse()).context("STEPS")?;
    let rounds: usize = args.get(3).map_or(Ok(3), |s| s.parse()).context("ROUNDS")?;
    let mut set: Vec<(String, String)> = args
        .iter()
        .skip(4)
        .map(|a| mocap_graph::compose::parse_assignment(a))
        .collect::<Result<_, _>>()?;
    set.push(("schedule.steps".into(), steps.to_string()));
    let p = Pipeline::load_with(file, &set)?;
    let Schedule::Train { steps: Some(_), batch, workers, .. } = &p.spec.schedule else {
        bail!("{file}: not a streamed Train schedule (`Train(steps: ..)`)");
    };
    let workers = workers.unwrap_or(2);
    let frames = steps * batch;
    let (source_id, source) = p
        .spec
        .nodes
        .iter()
        .find(|(_, n)| n.kind.role() == mocap_graph::Role::Source)
        .context("no source node")?;
    let crop = match &source.kind {
        mocap_graph::schema::NodeKind::SyntheticSequences(s) => s.crop as u32,
        _ => bail!("`{source_id}` is not SyntheticSequences"),
    };
    println!(
        "{}: {steps} steps x batch {batch} = {frames} frames per measurement, {workers} workers, \
         {} rayon threads",
        p.name,
        rayon::current_num_threads()
    );
    let mut gen_rates = Vec::new();
    let mut train_rates = Vec::new();
    for round in 0..rounds {
        for which in [round % 2, 1 - round % 2] {
            if which == 0 {
                let opts =
                    SourceOptions { seed: p.spec.seed, depth: 5.0, crop, model: None, shard: None };
                let t = Instant::now();
                let rx = sources::stream(&source.kind, opts, 0, workers)?;
                let mut n = 0;
                for seq in rx.iter() {
                    n += seq?.frames.len();
                    if n >= frames {
                        break;
                    }
                }
                let rate = n as f64 / t.elapsed().as_secs_f64();
                println!("round {round}: generation alone   {rate:8.1} frames/s");
                gen_rates.push(rate);
            } else {
                let dir = std::path::Path::new(out).join(format!("round_{round}"));
                let _ = std::fs::remove_dir_all(&dir);
                run_pipeline(&p, &dir, &RunOptions::default())?;
                let t: serde_json::Value =
                    serde_json::from_str(&std::fs::read_to_string(dir.join("throughput.json"))?)?;
                let rate = t["frames_per_second"].as_f64().unwrap_or(f64::NAN);
                let wait = t["waiting_seconds"].as_f64().unwrap_or(f64::NAN);
                let secs = t["seconds"].as_f64().unwrap_or(f64::NAN);
                println!(
                    "round {round}: streamed training {rate:8.1} frames/s (waited {wait:.1} of \
                     {secs:.1} s for the generator)"
                );
                train_rates.push(rate);
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 2])
    };
    let (g0, gm) = median(&mut gen_rates);
    let (t0, tm) = median(&mut train_rates);
    println!("generation alone:   min {g0:.1}, median {gm:.1} frames/s");
    println!("streamed training:  min {t0:.1}, median {tm:.1} frames/s");
    Ok(())
}
