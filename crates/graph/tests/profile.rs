//! `--profile` (`RunOptions::profile`): every optimisation step of an Adapt run is timed per
//! node, evaluation passes are not, and the table names every live node that did work.

use mocap_graph::{run_pipeline, Pipeline, RunOptions};

const PIPELINE: &str = r#"Pipeline(
    seed: 3,
    nodes: {
        "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 2, frames: 3, crop: 32)),
        "net": (kind: Regressor(preset: Tiny), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),
        "body": (kind: Smpl(), inputs: { "params": "net.params" }),
        "cam": (kind: Camera(projection: FixedDepth(5.0)), inputs: {
            "params": "net.params", "crop": "data.crop", "joints": "body.joints", "vertices": "body.vertices",
        }),
        "kpt": (kind: KeypointLoss(weight: 1.0), inputs: { "joints2d": "cam.joints2d", "keypoints": "data.keypoints" }),
        "metrics": (kind: Metrics(), inputs: {
            "vertices": "cam.vertices_cam", "joints": "cam.joints_cam", "gt": "data.gt",
        }),
    },
    schedule: Adapt(iterations: 3, learning_rate: 1e-4, pairs_per_batch: 1),
)
"#;

fn run(profile: bool, name: &str) -> std::path::PathBuf {
    let p = Pipeline::parse(PIPELINE, "p.ron").expect("valid pipeline");
    let out =
        std::env::temp_dir().join(format!("mocap-graph-profile-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    run_pipeline(&p, &out, &RunOptions { profile, ..RunOptions::default() }).expect("run");
    out
}

#[test]
fn profiling_times_each_optimisation_step_per_node() {
    let out = run(true, "on");
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).expect("timing"))
            .expect("json");
    let ids: Vec<&str> =
        timing["ids"].as_array().expect("ids").iter().filter_map(|v| v.as_str()).collect();
    let steps = timing["steps"].as_array().expect("steps");
    // 2 sequences x 3 Adapt iterations; the evaluation passes after them are not steps.
    assert_eq!(steps.len(), 6);
    let warmups = steps.iter().filter(|s| s["warmup"] == true).count();
    assert_eq!(warmups, 2, "one warm-up per sequence");
    let net = ids.iter().position(|&i| i == "net").expect("net");
    let data = ids.iter().position(|&i| i == "data").expect("data");
    for s in steps {
        let nodes = s["nodes_ms"].as_array().expect("nodes_ms");
        let at = |i: usize, pass: usize| nodes[i][pass].as_f64().expect("ms");
        // The regressor runs forward and backward (CNN backward + Adam) in every step.
        assert!(at(net, 0) > 0.0 && at(net, 1) > 0.0, "{s}");
        // The source is not a node: its emission counts as the step's "other" time.
        assert_eq!(at(data, 0) + at(data, 1), 0.0);
        let sum: f64 =
            nodes.iter().map(|t| t[0].as_f64().unwrap_or(0.0) + t[1].as_f64().unwrap_or(0.0)).sum();
        assert!(s["step_ms"].as_f64().expect("step") >= sum, "{s}");
    }
    let md = std::fs::read_to_string(out.join("timing.md")).expect("timing.md");
    for stage in [
        "net (Regressor) forward",
        "net (Regressor) backward",
        "body (Smpl) backward",
        "kpt (KeypointLoss) forward",
        "| step |",
    ] {
        assert!(md.contains(stage), "{stage} missing from\n{md}");
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn without_profiling_no_timing_is_written() {
    let out = run(false, "off");
    assert!(out.join("metrics.json").exists());
    assert!(!out.join("timing.json").exists() && !out.join("timing.md").exists());
    let _ = std::fs::remove_dir_all(&out);
}
