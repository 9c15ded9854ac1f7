//! The streamed Train form (`Train(steps: ..)`): sequences drawn fresh from the generator on
//! background threads. A run is a function of its seed alone (not of the number of generation
//! threads or their timing) and resumes exactly from its checkpoint.

// Helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use mocap_graph::{run_pipeline, Pipeline, RunOptions, RunSummary};
use std::path::{Path, PathBuf};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-stream-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Tiny network, 32 px crops, sequences of 3 frames: a window of 2 sequences is 6 frames, 3
/// steps of batch 2.
fn pipeline(seed: u64, schedule: &str) -> String {
    format!(
        r#"Pipeline(
    seed: {seed},
    nodes: {{
        "data": (kind: SyntheticSequences(preset: SurrealTrain, sequences: 1, frames: 3, crop: 32)),
        "net": (kind: Regressor(preset: Tiny), inputs: {{ "image": "data.crop", "heatmaps": "data.heatmaps" }}),
        "sup": (kind: ParameterSupervision(), inputs: {{ "params": "net.params", "gt": "data.gt" }}),
    }},
    schedule: {schedule},
)"#
    )
}

fn run(text: &str, dir: &Path, name: &str) -> RunSummary {
    let file = dir.join(format!("{name}.ron"));
    std::fs::write(&file, text).unwrap();
    let p = Pipeline::load(&file).unwrap();
    run_pipeline(&p, &dir.join(name), &RunOptions::default()).unwrap()
}

/// The network's raw output on a fixed input: equal weights give equal outputs, bit for bit.
fn outputs(ck: &Path) -> Vec<f32> {
    let net = mocap_net::Regressor::load(ck).unwrap();
    let n = net.config().input.sample_len();
    net.infer_raw(&vec![0.5; n]).unwrap()
}

fn final_weights(dir: &Path, stage: &str) -> Vec<f32> {
    outputs(&dir.join(stage).join("checkpoints").join("regressor.safetensors"))
}

fn state(dir: &Path, stage: &str) -> serde_json::Value {
    let p = dir.join(stage).join("checkpoints").join("state.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn streamed(steps: usize, workers: usize) -> String {
    format!(
        "Train(steps: {steps}, batch: 2, learning_rate: 1e-3, shuffle: 2, checkpoint_every: 2, \
         workers: {workers})"
    )
}

#[test]
fn streamed_training_depends_on_the_seed_not_on_the_threads() {
    let dir = temp_dir("threads");
    let one = run(&pipeline(4, &streamed(7, 1)), &dir, "one");
    let three = run(&pipeline(4, &streamed(7, 3)), &dir, "three");
    assert_eq!(one.curves[0].points.len(), 7);
    assert_eq!(one.curves[0].points, three.curves[0].points);
    assert_eq!(final_weights(&dir, "one"), final_weights(&dir, "three"));
    // Another seed draws other sequences (and other initial weights).
    let other = run(&pipeline(5, &streamed(7, 3)), &dir, "other");
    assert_ne!(one.curves[0].points, other.curves[0].points);
    // The state records the generator position: 7 steps of 3 per window end in window 2,
    // whose first sequence is 4.
    let s = state(&dir, "one");
    assert_eq!(s["steps"], 7);
    assert_eq!(s["stream"]["next_sequence"], 4);
    assert_eq!(s["stream"]["frames_seen"], 14);
    assert_eq!(s["stream"]["steps_per_window"], 3);
    let t: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("one").join("throughput.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(t["frames"], 14);
    assert!(t["sequences_generated"].as_u64().unwrap() >= 6);
}

#[test]
fn streamed_training_resumes_exactly_mid_window() {
    let dir = temp_dir("resume");
    let keep = |steps: usize| {
        pipeline(
            4,
            &format!(
                "Train(steps: {steps}, batch: 2, learning_rate: 1e-3, shuffle: 2, \
                 checkpoint_every: 2, keep_checkpoints: true)"
            ),
        )
    };
    // Stopped after step 4 (window 1, one batch into it) ...
    let a = run(&keep(4), &dir, "train");
    assert_eq!(a.curves[0].points.len(), 4);
    assert_eq!(state(&dir, "train")["stream"]["next_sequence"], 2);
    // ... and continued to 8 in the same folder (a constant rate: the count is not part of the
    // training's fingerprint) exactly as an uninterrupted run does: the window is regenerated
    // and its first batch skipped; Adam's state and the curves so far are in the checkpoint.
    let b = run(&keep(8), &dir, "train");
    assert_eq!(state(&dir, "train")["steps"], 8);
    let whole = run(&keep(8), &dir, "whole");
    assert_eq!(b.curves[0].points.len(), 8);
    assert_eq!(b.curves[0].points, whole.curves[0].points);
    assert_eq!(final_weights(&dir, "train"), final_weights(&dir, "whole"));
    // Every checkpoint's weights were kept, and the run's middle one matches step 4's.
    let ck = |stage: &str, step: usize| {
        dir.join(stage).join("checkpoints").join(format!("step_{step:07}.safetensors"))
    };
    for s in [2, 4, 6, 8] {
        assert!(ck("whole", s).exists(), "step {s}");
    }
    assert_eq!(outputs(&ck("train", 4)), outputs(&ck("whole", 4)));
    assert_ne!(outputs(&ck("whole", 4)), outputs(&ck("whole", 8)));
    // A finished run is reused as it is.
    // (Its curves come back from the JSON record: serde_json's default float parsing may
    // move the last bit, so they are compared to 1e-12 relative; the weights exactly.)
    let again = run(&keep(8), &dir, "whole");
    let (x, y) = (&again.curves[0].points, &whole.curves[0].points);
    assert_eq!(x.len(), y.len());
    for (a, b) in x.iter().zip(y) {
        assert!(a.0 == b.0 && (a.1 - b.1).abs() <= 1e-12 * b.1.abs(), "{a:?} vs {b:?}");
    }
    assert_eq!(final_weights(&dir, "whole"), final_weights(&dir, "train"));
    // The stream cannot continue with another layout, nor from an in-memory run's folder.
    let file = dir.join("other.ron");
    let other = pipeline(4, "Train(steps: 9, batch: 2, learning_rate: 1e-3, shuffle: 3)");
    std::fs::write(&file, other).unwrap();
    let p = Pipeline::load(&file).unwrap();
    let e = run_pipeline(&p, &dir.join("whole"), &RunOptions::default()).unwrap_err();
    assert!(e.to_string().contains("shuffle: 2 -> shuffle: 3"), "{e}");
    run(&pipeline(4, "Train(epochs: 1, batch: 2, learning_rate: 1e-3)"), &dir, "epochs");
    std::fs::write(&file, keep(8)).unwrap();
    let p = Pipeline::load(&file).unwrap();
    let e = run_pipeline(&p, &dir.join("epochs"), &RunOptions::default()).unwrap_err();
    assert!(e.to_string().contains("other settings"), "{e}");
}

#[test]
fn the_streamed_form_is_validated() {
    for (schedule, what) in [
        ("Train(epochs: 2, steps: 3, batch: 2, learning_rate: 1e-3)", "exactly one"),
        ("Train(batch: 2, learning_rate: 1e-3)", "exactly one"),
        ("Train(epochs: 2, batch: 2, learning_rate: 1e-3, shuffle: 4)", "`shuffle`"),
        ("Train(epochs: 2, batch: 2, learning_rate: 1e-3, keep_checkpoints: true)", "keep"),
        ("Train(steps: 0, batch: 2, learning_rate: 1e-3)", "`steps`"),
        ("Train(steps: 5, batch: 2, learning_rate: 1e-3, repeat: 0)", "`repeat`"),
        ("Train(steps: 5, batch: 2, learning_rate: 1e-3, workers: 0)", "`workers`"),
    ] {
        let e = Pipeline::parse(&pipeline(1, schedule), "p.ron").expect_err(schedule);
        assert!(e.to_string().contains(what), "{schedule}: {e}");
    }
    // Only the generator streams.
    let clips = r#"Pipeline(
    nodes: {
        "data": (kind: SurrealClips(root: "clips")),
        "net": (kind: Regressor(preset: Tiny), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),
        "sup": (kind: ParameterSupervision(), inputs: { "params": "net.params", "gt": "data.gt" }),
    },
    schedule: Train(steps: 5, batch: 2, learning_rate: 1e-3),
)"#;
    let e = Pipeline::parse(clips, "p.ron").unwrap_err();
    assert!(e.to_string().contains("SyntheticSequences"), "{e}");
    // The in-memory form still parses as before.
    Pipeline::parse(&pipeline(1, "Train(epochs: 2, batch: 2, learning_rate: 1e-3)"), "p.ron")
        .unwrap();
}
