//! The Adapt and Optimize schedules' `optimizer`: leaving it out is Adam exactly, SGD changes
//! the run, and Optimize takes it too.

use mocap_graph::{run_pipeline, Pipeline, RunOptions};

const PIPELINE: &str = r#"Pipeline(
    seed: 5,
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
    schedule: SCHEDULE,
)
"#;

/// metrics.json of a run of [`PIPELINE`] under `schedule` (everything but the timings), as
/// JSON text.
fn run(schedule: &str, name: &str) -> String {
    run_text(&PIPELINE.replace("SCHEDULE", schedule), name)
}

/// metrics.json of a run of the pipeline `text` (everything but the timings), as JSON text.
fn run_text(text: &str, name: &str) -> String {
    let p = Pipeline::parse(text, "p.ron").expect("valid pipeline");
    let out =
        std::env::temp_dir().join(format!("mocap-graph-optimizer-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    run_pipeline(&p, &out, &RunOptions::default()).expect("run");
    let read = |f: &str| std::fs::read_to_string(out.join(f)).expect(f);
    let mut m: serde_json::Value = serde_json::from_str(&read("metrics.json")).expect("json");
    strip_times(&mut m);
    let _ = std::fs::remove_dir_all(&out);
    m.to_string()
}

/// Removes wall-clock entries (keys naming seconds or milliseconds) at every depth.
fn strip_times(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(map) => {
            map.retain(|k, _| !(k.contains("seconds") || k.ends_with("_s") || k.ends_with("_ms")));
            map.values_mut().for_each(strip_times);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_times),
        _ => {}
    }
}

#[test]
fn adam_is_the_default_and_sgd_takes_other_steps() {
    let adapt = "Adapt(iterations: 3, learning_rate: 1e-3, pairs_per_batch: 1";
    let default = run(&format!("{adapt})"), "default");
    let adam = run(&format!("{adapt}, optimizer: Adam)"), "adam");
    assert_eq!(default, adam, "leaving `optimizer` out must be Adam, bit for bit");
    let sgd = run(&format!("{adapt}, optimizer: Sgd(momentum: 0.0))"), "sgd");
    assert_ne!(sgd, adam, "SGD took the same steps as Adam");
    let heavy = run(&format!("{adapt}, optimizer: Sgd(momentum: 0.9))"), "heavy");
    assert_ne!(heavy, sgd, "momentum changed nothing over three steps");
}

#[test]
fn optimize_takes_the_setting_too() {
    let free = r#""net": (kind: FreeParameters(), inputs: { "crop": "data.crop" }),"#;
    let text: Vec<String> = PIPELINE
        .lines()
        .map(|l| if l.contains("kind: Regressor") { format!("        {free}") } else { l.into() })
        .collect();
    let with_free = |schedule: &str, name: &str| {
        run_text(&text.join("\n").replace("SCHEDULE", schedule), &format!("free-{name}"))
    };
    let opt = "Optimize(iterations: 4, learning_rate: 1e-2";
    let default = with_free(&format!("{opt})"), "default");
    assert_eq!(default, with_free(&format!("{opt}, optimizer: Adam)"), "adam"));
    assert_ne!(default, with_free(&format!("{opt}, optimizer: Sgd(momentum: 0.5))"), "sgd"));
}

#[test]
fn a_warm_up_of_zero_is_the_default_and_a_warm_up_changes_the_first_steps() {
    let adapt = "Adapt(iterations: 3, learning_rate: 1e-3, pairs_per_batch: 1";
    let default = run(&format!("{adapt})"), "warm-default");
    assert_eq!(
        default,
        run(&format!("{adapt}, warmup: 0)"), "warm-0"),
        "warmup 0 must be no warm-up"
    );
    assert_ne!(
        default,
        run(&format!("{adapt}, warmup: 3)"), "warm-3"),
        "the warm-up changed nothing"
    );
}
