//! Issue 17, sharding: a run split with `--shard K/N` and merged with `graph-run merge` writes
//! what the unsharded run writes, to the byte (curves, metrics, per-frame errors, parameters,
//! animation files, diagnostics); bad shard specifications and incomplete or mismatched sets
//! of shards are refused with a clear message.

// Helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use mocap_graph::shard::{merge, merge_run, Merged, Shard, ShardError};
use mocap_graph::suite::load_suite;
use mocap_graph::{run_pipeline, run_suite, GraphError, Pipeline, RunOptions};
use std::path::{Path, PathBuf};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-graph-shard-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Test-time adaptation of the tiny network on `sequences` small sequences, with every kind
/// of output the merge combines or copies.
fn adapt(sequences: usize, checkpoint: &str, schedule: &str) -> String {
    format!(
        r#"Pipeline(
    name: "adapt",
    seed: 5,
    plots: true,
    nodes: {{
        "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: {sequences}, frames: 3, crop: 32)),
        "net": (kind: Regressor(preset: Tiny{checkpoint}), inputs: {{ "image": "data.crop", "heatmaps": "data.heatmaps" }}),
        "body": (kind: Smpl(), inputs: {{ "params": "net.params" }}),
        "cam": (kind: Camera(projection: FixedDepth(5.0)), inputs: {{
            "params": "net.params", "crop": "data.crop", "vertices": "body.vertices", "joints": "body.joints",
        }}),
        "vis": (kind: Visibility(), inputs: {{ "vertices_cam": "cam.vertices_cam" }}),
        "kpt": (kind: KeypointLoss(), inputs: {{ "joints2d": "cam.joints2d", "keypoints": "data.keypoints" }}),
        "seg": (kind: SegmentationLoss(), inputs: {{ "vertices2d": "cam.vertices2d", "mask": "data.mask" }}),
        "motion": (kind: MotionLoss(), inputs: {{ "vertices2d": "cam.vertices2d", "flow": "data.flow", "visible": "vis.visible" }}),
        "metrics": (kind: Metrics(), inputs: {{ "vertices": "cam.vertices_cam", "joints": "cam.joints_cam", "gt": "data.gt" }}),
        "params": (kind: ParamWriter(), inputs: {{ "params": "net.params", "crop": "data.crop" }}),
        "bvh": (kind: BvhWriter(), inputs: {{ "params": "net.params", "crop": "data.crop" }}),
    }},
    schedule: {schedule},
)"#
    )
}

const ADAPT: &str = "Adapt(iterations: 2, learning_rate: 1e-4, pairs_per_batch: 1)";

fn load(dir: &Path, name: &str, text: &str) -> Pipeline {
    let file = dir.join(format!("{name}.ron"));
    std::fs::write(&file, text).unwrap();
    Pipeline::load(&file).unwrap()
}

fn sharded(shard: &str, diagnose: bool) -> RunOptions {
    RunOptions { shard: Some(shard.parse().unwrap()), diagnose, ..RunOptions::default() }
}

/// The files whose bytes must match between the unsharded and the merged run.
fn assert_same_outputs(unsharded: &Path, merged: &Path, files: &[&str]) {
    for f in files {
        let a = std::fs::read(unsharded.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        let b = std::fs::read(merged.join(f)).unwrap_or_else(|e| panic!("merged {f}: {e}"));
        assert!(a == b, "{f} differs between {} and {}", unsharded.display(), merged.display());
    }
}

const OUTPUTS: &[&str] = &[
    "metrics.json",
    "metrics.md",
    "frames.json",
    "curves.json",
    "diagnostics.json",
    "diagnostics.md",
    "params/params.json",
    "params/seq_00000.npz",
    "params/seq_00004.npz",
    "animation/seq_00003.bvh",
    "plots/loss.png",
    "pipeline.ron",
];

#[test]
fn two_and_three_shards_merge_to_the_unsharded_run_exactly() {
    let dir = temp_dir("adapt");
    let p = load(&dir, "adapt", &adapt(5, "", ADAPT));
    let diagnose = RunOptions { diagnose: true, ..RunOptions::default() };
    let whole = run_pipeline(&p, &dir.join("whole"), &diagnose).unwrap();
    for n in [2, 3] {
        let out = dir.join(format!("n{n}"));
        let mut seqs = Vec::new();
        for k in 1..=n {
            let s = run_pipeline(&p, &out, &sharded(&format!("{k}/{n}"), true)).unwrap();
            assert_eq!(s.out, out.join(format!("shard-{k}-of-{n}")));
            // Round robin: shard k runs the sequences k-1, k-1+n, ...
            seqs.push(s.metrics.unwrap().frames / 3);
        }
        assert_eq!(seqs.iter().sum::<usize>(), 5);
        assert!(seqs.iter().max().unwrap() - seqs.iter().min().unwrap() <= 1, "{seqs:?}");
        let merged = merge_run(&out).unwrap();
        assert_same_outputs(&dir.join("whole"), &out, OUTPUTS);
        // Not merely the files: the summary's numbers are the unsharded run's, bit for bit.
        let (a, b) = (whole.metrics.clone().unwrap(), merged.metrics.unwrap());
        assert_eq!(a.per_joint_mm.to_bits(), b.per_joint_mm.to_bits());
        assert_eq!(a.frames, b.frames);
        for ((ka, va), (kb, vb)) in whole.losses.iter().zip(&merged.losses) {
            assert_eq!((ka, va.to_bits()), (kb, vb.to_bits()));
        }
        assert_eq!(format!("{:?}", whole.curves), format!("{:?}", merged.curves));
    }
}

#[test]
fn a_shard_holds_only_its_sequences_and_the_same_numbers() {
    // Shard 2 of 2 of five sequences runs sequences 1 and 3; its per-frame errors are those of
    // the same sequences in the unsharded run (the per-sequence seed depends on the index alone).
    let dir = temp_dir("subset");
    let p = load(&dir, "eval", &adapt(5, "", "Evaluate"));
    run_pipeline(&p, &dir.join("whole"), &RunOptions::default()).unwrap();
    run_pipeline(&p, &dir.join("sharded"), &sharded("2/2", false)).unwrap();
    let frames = |f: &Path| -> Vec<serde_json::Value> {
        serde_json::from_str(&std::fs::read_to_string(f).unwrap()).unwrap()
    };
    let whole = frames(&dir.join("whole/frames.json"));
    let shard = frames(&dir.join("sharded/shard-2-of-2/frames.json"));
    let expected: Vec<_> = whole
        .iter()
        .filter(|f| matches!(f["sequence"].as_str(), Some("seq_00001" | "seq_00003")))
        .cloned()
        .collect();
    assert_eq!(expected.len(), 6);
    assert_eq!(shard, expected);
}

#[test]
fn bad_shard_specs_are_refused() {
    for (given, says) in [
        ("3/2", "1..=2"),
        ("0/2", "numbered from 1"),
        ("0/0", "at least 1"),
        ("a/b", "`a` is not a whole number"),
        ("1/x", "`x` is not a whole number"),
        ("2", "expected K/N"),
        ("-1/2", "not a whole number"),
        ("", "expected K/N"),
    ] {
        let e = given.parse::<Shard>().unwrap_err().to_string();
        assert!(e.contains(says) && e.contains(&format!("`{given}`")), "{given}: {e}");
    }
    let s: Shard = " 3 / 4 ".parse().unwrap();
    assert_eq!((s.index, s.count, s.folder()), (3, 4, "shard-3-of-4".to_string()));
    assert_eq!(Shard::from_folder("shard-3-of-4"), Some(s));
    for bad in ["shard-5-of-4", "shard-0-of-4", "shard-03-of-4", "shard-1-of-", "run"] {
        assert_eq!(Shard::from_folder(bad), None, "{bad}");
    }
    // Every sequence in exactly one shard, shard sizes within one of each other.
    for n in 1..=6 {
        for total in 0..=13usize {
            let sizes: Vec<usize> = (1..=n)
                .map(|k| (0..total).filter(|&i| Shard::new(k, n).unwrap().contains(i)).count())
                .collect();
            assert_eq!(sizes.iter().sum::<usize>(), total);
            assert!(sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1);
        }
    }
}

#[test]
fn train_is_not_sharded() {
    let dir = temp_dir("train");
    let p = load(&dir, "train", &pretrain());
    let e = run_pipeline(&p, &dir.join("out"), &sharded("1/2", false)).unwrap_err();
    assert!(matches!(e, GraphError::Shard(ShardError::NotShardable(_))), "{e}");
    assert!(e.to_string().contains("Train schedule cannot be sharded"), "{e}");
    assert!(!dir.join("out").exists(), "nothing is written");
}

fn merge_err(dir: &Path) -> String {
    match merge(dir) {
        Ok(_) => panic!("{} merged", dir.display()),
        Err(e) => mocap_graph::error_chain(&e).join(": "),
    }
}

#[test]
fn missing_unfinished_and_mismatched_shards_are_refused() {
    let dir = temp_dir("refuse");
    let p = load(&dir, "eval", &adapt(3, "", "Evaluate"));
    let out = dir.join("out");
    assert!(merge_err(&out).contains("No such file") || merge_err(&out).contains("listing"));
    std::fs::create_dir_all(&out).unwrap();
    assert!(merge_err(&out).contains("no shard folders"), "{}", merge_err(&out));
    for k in [1, 3] {
        run_pipeline(&p, &out, &sharded(&format!("{k}/3"), false)).unwrap();
    }
    let e = merge_err(&out);
    assert!(e.contains("shard 2 of 3 is missing") && e.contains("--shard 2/3"), "{e}");
    // A shard folder whose run did not finish (killed, or still running).
    std::fs::create_dir_all(out.join("shard-2-of-3")).unwrap();
    let e = merge_err(&out);
    assert!(e.contains("shard-2-of-3: the shard did not finish"), "{e}");
    // Shard 2 of another pipeline (another seed).
    let other = load(&dir, "other", &adapt(3, "", "Evaluate").replace("seed: 5", "seed: 6"));
    run_pipeline(&other, &out, &sharded("2/3", false)).unwrap();
    let e = merge_err(&out);
    assert!(e.contains("disagree") && e.contains("different pipelines"), "{e}");
    run_pipeline(&p, &out, &sharded("2/3", false)).unwrap();
    assert!(matches!(merge(&out).unwrap(), Merged::Run(_)));
    // Shards of another count beside them.
    run_pipeline(&p, &out, &sharded("1/2", false)).unwrap();
    let e = merge_err(&out);
    assert!(e.contains("shards of different counts (2 and 3)"), "{e}");
}

fn pretrain() -> String {
    r#"Pipeline(
    name: "pretrain",
    seed: 1,
    nodes: {
        "data": (kind: SyntheticSequences(preset: SurrealTrain, sequences: 2, frames: 3, crop: 32)),
        "net": (kind: Regressor(preset: Tiny), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),
        "sup": (kind: ParameterSupervision(), inputs: { "params": "net.params", "gt": "data.gt" }),
    },
    schedule: Train(epochs: 1, batch: 3, learning_rate: 1e-3),
)"#
    .into()
}

#[test]
fn a_sharded_suite_needs_its_training_and_merges_to_the_unsharded_report() {
    let dir = temp_dir("suite");
    std::fs::write(dir.join("pre.ron"), pretrain()).unwrap();
    let ck = r#", checkpoint: "@pre""#;
    std::fs::write(dir.join("eval.ron"), adapt(3, ck, "Evaluate").replace("\"adapt\"", "\"eval\""))
        .unwrap();
    std::fs::write(dir.join("adapt.ron"), adapt(3, ck, ADAPT)).unwrap();
    let file = dir.join("suite.ron");
    let text = r#"Suite(name: "mini", stages: [
        (name: "pre", pipeline: "pre.ron"),
        (name: "eval", pipeline: "eval.ron"),
        (name: "adapt", pipeline: "adapt.ron"),
    ])"#;
    std::fs::write(&file, text).unwrap();
    let suite = load_suite(&file, text).unwrap();
    run_suite(&suite, &dir.join("whole"), &RunOptions::default()).unwrap();

    let out = dir.join("sharded");
    let e = run_suite(&suite, &out, &sharded("1/2", false)).unwrap_err().to_string();
    assert!(e.contains("stage `pre` trains") && e.contains("--train-only"), "{e}");
    mocap_graph::shard::run_training_stages(&suite, &out, &RunOptions::default()).unwrap();
    for k in 1..=2 {
        run_suite(&suite, &out, &sharded(&format!("{k}/2"), false)).unwrap();
    }
    assert!(out.join("adapt/shard-2-of-2/shard.json").exists());
    let Merged::Suite(sums) = merge(&out).unwrap() else { panic!("not merged as a suite") };
    assert_eq!(sums.len(), 3);
    assert_same_outputs(&dir.join("whole"), &out, &["metrics.json", "metrics.md"]);
    for stage in ["eval", "adapt"] {
        assert_same_outputs(
            &dir.join("whole").join(stage),
            &out.join(stage),
            &["metrics.json", "frames.json", "curves.json", "params/params.json"],
        );
    }
    // The report is the unsharded one but for the stages' seconds.
    let report = |d: &Path| -> String {
        std::fs::read_to_string(d.join("report.md"))
            .unwrap()
            .lines()
            .map(|l| match l.split('|').collect::<Vec<_>>().as_slice() {
                [_, stage, sched, method, _, losses, _] => {
                    format!("{stage}|{sched}|{method}|{losses}")
                }
                _ => l.to_string(),
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(report(&dir.join("whole")), report(&out));
}

#[test]
fn a_sharded_sweep_merges_to_the_unsharded_table() {
    let dir = temp_dir("sweep");
    let file = dir.join("eval.ron");
    std::fs::write(&file, adapt(3, "", "Evaluate")).unwrap();
    let axes = [mocap_graph::sweep::parse_axis("seed=5,6").unwrap()];
    let sweep = |out: &Path, opts: &RunOptions| {
        mocap_graph::sweep::run_sweep(&file, &[], &axes, out, opts).unwrap()
    };
    sweep(&dir.join("whole"), &RunOptions::default());
    let out = dir.join("sharded");
    for k in 1..=2 {
        sweep(&out, &sharded(&format!("{k}/2"), false));
    }
    assert!(!out.join("sweep.md").exists(), "a shard writes no partial table");
    let Merged::Sweep(_, rows) = merge(&out).unwrap() else { panic!("not merged as a sweep") };
    assert_eq!(rows.len(), 2);
    assert_same_outputs(&dir.join("whole"), &out, &["sweep.md", "001/frames.json"]);
}
