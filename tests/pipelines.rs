//! End-to-end tests of whole pipelines on tiny sizes (tiny network, 32 px crops, a few frames).

// Helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use mocap::graph::{run_pipeline, Pipeline, RunOptions, RunSummary};
use std::path::{Path, PathBuf};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A pipeline with a predictor, the geometry, the given loss nodes and the sinks.
fn pipeline(predictor: &str, losses: &str, schedule: &str) -> String {
    format!(
        r#"Pipeline(
    name: "e2e",
    seed: 5,
    nodes: {{
        "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 1, frames: 4, crop: 32)),
        {predictor}
        "body": (kind: Smpl(), inputs: {{ "params": "net.params" }}),
        "cam": (kind: Camera(projection: FixedDepth(5.0)), inputs: {{
            "params": "net.params", "crop": "data.crop", "vertices": "body.vertices", "joints": "body.joints",
        }}),
        "vis": (kind: Visibility(), inputs: {{ "vertices_cam": "cam.vertices_cam" }}),
{losses}
        "metrics": (kind: Metrics(), inputs: {{
            "vertices": "cam.vertices_cam", "joints": "cam.joints_cam", "gt": "data.gt",
        }}),
        "params": (kind: ParamWriter(), inputs: {{ "params": "net.params", "crop": "data.crop" }}),
    }},
    schedule: {schedule},
)"#
    )
}

const NET: &str = r#""net": (kind: Regressor(preset: Tiny), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),"#;
const TRUTH: &str = r#""net": (kind: GroundTruth(), inputs: { "gt": "data.gt" }),"#;
const KPT: &str = r#"        "kpt": (kind: KeypointLoss(), inputs: { "joints2d": "cam.joints2d", "keypoints": "data.keypoints" }),"#;
const SEG: &str = r#"        "seg": (kind: SegmentationLoss(), inputs: { "vertices2d": "cam.vertices2d", "mask": "data.mask" }),"#;
const MOTION: &str = r#"        "motion": (kind: MotionLoss(), inputs: { "vertices2d": "cam.vertices2d", "flow": "data.flow", "visible": "vis.visible" }),"#;

fn run(text: &str, dir: &Path, name: &str) -> RunSummary {
    let file = dir.join(format!("{name}.ron"));
    std::fs::write(&file, text).unwrap();
    let p = Pipeline::load(&file).unwrap();
    run_pipeline(&p, &dir.join(name), &RunOptions::default()).unwrap()
}

fn loss_ids(s: &RunSummary) -> Vec<&str> {
    let mut ids: Vec<&str> = s.losses.iter().map(|(k, _)| k.as_str()).collect();
    ids.sort_unstable();
    ids
}

/// Two adaptation steps of the tiny network with all three self-supervised losses on the frames
/// of `source` (a source node kind with its settings).
fn selfsup_on(source: &str) -> String {
    format!(
        r#"Pipeline(
    nodes: {{
        "data": (kind: {source}),
        "net": (kind: Regressor(preset: Tiny), inputs: {{ "image": "data.crop", "heatmaps": "data.heatmaps" }}),
        "body": (kind: Smpl(), inputs: {{ "params": "net.params" }}),
        "cam": (kind: Camera(), inputs: {{
            "params": "net.params", "crop": "data.crop", "vertices": "body.vertices", "joints": "body.joints",
        }}),
        "vis": (kind: Visibility(), inputs: {{ "vertices_cam": "cam.vertices_cam" }}),
{KPT}
{SEG}
{MOTION}
    }},
    schedule: Adapt(iterations: 2, learning_rate: 1e-4, pairs_per_batch: 1),
)"#
    )
}

#[test]
fn ground_truth_pipeline_runs_and_writes_metrics_near_zero() {
    let dir = temp_dir("truth");
    let s = run(&pipeline(TRUTH, &format!("{KPT}\n{SEG}\n{MOTION}"), "Evaluate"), &dir, "truth");
    let out = dir.join("truth");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let entry = &json[0];
    for key in ["method", "surface_mm", "per_joint_mm", "recon_mm", "pa_mpjpe_mm", "frames"] {
        assert!(entry.get(key).is_some(), "metrics.json lacks `{key}`: {json}");
    }
    assert_eq!(entry["frames"], 4);
    let m = s.metrics.unwrap();
    // The ground truth predicts itself: every error vanishes (float rounding only).
    assert!(m.per_joint_mm < 1e-2 && m.surface_mm < 1e-2 && m.pa_mpjpe_mm < 1e-2, "{m:?}");
    // Its re-projection is consistent with the exact evidence: a pixel or so of keypoint error
    // (the fixed depth differs from the true one).
    let kpt = s.losses.iter().find(|(k, _)| k == "kpt").unwrap().1;
    assert!(kpt < 4.0, "keypoint loss of the ground truth: {kpt} px^2");
    assert!(out.join("metrics.md").exists());
    assert!(out.join("params").join("params.json").exists());
    assert!(out.join("params").join("seq_00000.npz").exists());
    assert!(out.join("resolved.json").exists() && out.join("pipeline.ron").exists());
}

#[test]
fn swapping_loss_nodes_changes_which_losses_run() {
    let dir = temp_dir("swap");
    let adapt = "Adapt(iterations: 2, learning_rate: 1e-4, pairs_per_batch: 1)";
    let a = run(&pipeline(NET, KPT, adapt), &dir, "kpt");
    let b = run(&pipeline(NET, &format!("{KPT}\n{SEG}\n{MOTION}"), adapt), &dir, "all");
    assert_eq!(loss_ids(&a), ["kpt"]);
    assert_eq!(loss_ids(&b), ["kpt", "motion", "seg"]);
    let labels: Vec<&str> = b.curves.iter().map(|c| c.label.as_str()).collect();
    assert!(labels.contains(&"seg") && labels.contains(&"motion"), "{labels:?}");
    assert!(b.losses.iter().all(|(_, v)| v.is_finite() && *v > 0.0), "{:?}", b.losses);
}

#[test]
fn adaptation_lowers_the_self_supervised_loss() {
    let dir = temp_dir("adapt");
    let before = run(&pipeline(NET, KPT, "Evaluate"), &dir, "before");
    let after = run(
        &pipeline(
            NET,
            KPT,
            "Adapt(iterations: 40, learning_rate: 1e-3, pairs_per_batch: 2, batchnorm: Frozen)",
        ),
        &dir,
        "after",
    );
    let (l0, l1) = (before.losses[0].1, after.losses[0].1);
    assert!(l1 < 0.5 * l0, "keypoint loss before {l0}, after adaptation {l1}");
}

#[test]
fn direct_optimisation_lowers_the_loss_from_its_initialisation() {
    let dir = temp_dir("optimize");
    let free = r#""net": (kind: FreeParameters(init: GtRotation), inputs: { "crop": "data.crop", "gt": "data.gt" }),"#;
    let s = run(&pipeline(free, KPT, "Optimize(iterations: 60, learning_rate: 0.02)"), &dir, "opt");
    let total = &s.curves[0].points;
    let (first, last) = (total[0].1, total[total.len() - 1].1);
    assert!(last < 0.2 * first, "loss {first} -> {last}");
}

/// Supervised training of the tiny network on one short sequence, under `schedule`.
fn tiny_training(schedule: &str) -> String {
    format!(
        r#"Pipeline(
    seed: 2,
    nodes: {{
        "data": (kind: SyntheticSequences(preset: SurrealTrain, sequences: 1, frames: 4, crop: 32)),
        "net": (kind: Regressor(preset: Tiny), inputs: {{ "image": "data.crop", "heatmaps": "data.heatmaps" }}),
        "sup": (kind: ParameterSupervision(), inputs: {{ "params": "net.params", "gt": "data.gt" }}),
    }},
    schedule: {schedule},
)"#
    )
}

#[test]
fn training_resumes_from_its_checkpoint() {
    let dir = temp_dir("resume");
    let train = |epochs: usize| {
        tiny_training(&format!("Train(epochs: {epochs}, batch: 2, learning_rate: 1e-3)"))
    };
    let a = run(&train(1), &dir, "train");
    let state = dir.join("train").join("checkpoints").join("state.json");
    let read = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap()
    };
    assert_eq!(read()["epochs_done"], 1);
    assert_eq!(a.curves[0].points.len(), 2);
    // Asking for two epochs in the same folder runs only the second one...
    let b = run(&train(2), &dir, "train");
    assert_eq!(read()["epochs_done"], 2);
    // ... exactly as an uninterrupted two-epoch run does (Adam's state is in the checkpoint),
    // and reports the curves of both epochs (they are kept with the checkpoint).
    let whole = run(&train(2), &dir, "whole");
    assert_eq!(b.curves[0].points.len(), 4);
    assert_eq!(b.curves[0].points, whole.curves[0].points);
    assert_eq!(b.losses, whole.losses);
    let weights = |stage: &str| {
        let ck = dir.join(stage).join("checkpoints").join("regressor.safetensors");
        let net = mocap::net::Regressor::load(ck).unwrap();
        let n = net.config().input.sample_len();
        net.infer_raw(&vec![0.5; n]).unwrap()
    };
    assert_eq!(weights("train"), weights("whole"));
    // A weights-only checkpoint (from before resumable ones) has no record of its settings
    // and progress: it is refused, not trained over.
    run(&train(1), &dir, "old");
    let ck = dir.join("old").join("checkpoints").join("regressor.safetensors");
    mocap::net::Regressor::load(&ck).unwrap().save(&ck).unwrap();
    let p = Pipeline::parse(&train(2), dir.join("old.ron")).unwrap();
    let err = run_pipeline(&p, &dir.join("old"), &RunOptions::default()).unwrap_err();
    assert!(err.to_string().contains("holds no training record"), "{err}");
}

#[test]
fn a_cosine_learning_rate_decay_changes_training_and_equal_ends_do_not() {
    let dir = temp_dir("decay");
    let train = tiny_training;
    let constant = run(&train("Train(epochs: 3, batch: 2, learning_rate: 1e-3)"), &dir, "c");
    let same = run(
        &train("Train(epochs: 3, batch: 2, learning_rate: 1e-3, final_learning_rate: 1e-3)"),
        &dir,
        "s",
    );
    let decay = run(
        &train("Train(epochs: 3, batch: 2, learning_rate: 1e-3, final_learning_rate: 1e-6)"),
        &dir,
        "d",
    );
    assert_eq!(constant.curves[0].points, same.curves[0].points);
    // The first step runs at the start rate: the same loss; later steps differ.
    let (c, d) = (&constant.curves[0].points, &decay.curves[0].points);
    assert_eq!(c.len(), d.len());
    assert_eq!(c[0], d[0]);
    assert_ne!(c[c.len() - 1], d[d.len() - 1]);
}

#[test]
fn shipped_pipelines_validate_and_a_broken_edge_is_reported_at_its_position() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut files: Vec<PathBuf> = Vec::new();
    for d in [root.clone(), root.join("demo"), root.join("shift"), root.join("pretrain_stream")] {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "ron") {
                files.push(p);
            }
        }
    }
    assert!(files.len() >= 10, "{files:?}");
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        if mocap::graph::suite::is_suite(&text) {
            mocap::graph::load_suite(f, &text).unwrap_or_else(|e| panic!("{e}"));
        } else {
            Pipeline::parse(&text, f).unwrap_or_else(|e| panic!("{e}"));
        }
    }
    let file = root.join("selfsup_all.ron");
    let text = std::fs::read_to_string(&file).unwrap();
    let broken =
        text.replacen("\"cam.joints2d\", \"keypoints\"", "\"cam.jionts2d\", \"keypoints\"", 1);
    assert_ne!(broken, text);
    let err = Pipeline::parse(&broken, &file).unwrap_err();
    let offset = broken.find("\"cam.jionts2d\"").unwrap();
    let line = broken[..offset].matches('\n').count() + 1;
    let col = offset - broken[..offset].rfind('\n').map_or(0, |i| i + 1) + 1;
    let loc = err.location.unwrap();
    assert_eq!((loc.line, loc.col), (line, col), "{err}");
    assert!(err.to_string().contains("did you mean `joints2d`"), "{err}");
}

#[test]
fn a_run_is_determined_by_its_seed() {
    let dir = temp_dir("seed");
    let text = pipeline(
        NET,
        &format!("{KPT}\n{SEG}"),
        "Adapt(iterations: 3, learning_rate: 1e-3, pairs_per_batch: 1)",
    );
    let a = run(&text, &dir, "a");
    let b = run(&text, &dir, "b");
    assert_eq!(a.losses, b.losses);
    assert_eq!(a.curves[0].points, b.curves[0].points);
    let c = run(&text.replace("seed: 5", "seed: 6"), &dir, "c");
    assert_ne!(a.losses, c.losses);
}

#[test]
fn a_diverging_run_stops_and_names_the_node() {
    let dir = temp_dir("nan");
    let file = dir.join("diverge.ron");
    // A learning rate this large sends the network's weights, and so its outputs, to infinity.
    let adapt = "Adapt(iterations: 5, learning_rate: 1e30, pairs_per_batch: 1)";
    std::fs::write(&file, pipeline(NET, KPT, adapt)).unwrap();
    let p = Pipeline::load(&file).unwrap();
    let err = run_pipeline(&p, &dir.join("diverge"), &RunOptions::default()).unwrap_err();
    // The typed error keeps its causes: the whole chain names the node and the problem.
    let text = mocap::graph::error_chain(&err).join(": ");
    assert!(text.contains("node `") && text.contains("non-finite"), "{text}");
    assert!(!dir.join("diverge").join("metrics.json").exists());
}

#[test]
fn a_video_folder_runs_through_the_self_supervised_losses() {
    use mocap::data::generate::{write_sequence, Generator, GeneratorConfig, Preset};
    let dir = temp_dir("video");
    let mut cfg = GeneratorConfig::preset(Preset::SurrealTest).without_noise();
    cfg.num_frames = 3;
    let gen = Generator::new(mocap::smpl::BodyModel::builtin(), cfg).unwrap();
    let seq = gen.sequence(3, 0).unwrap();
    let folder = dir.join("clip");
    write_sequence(&folder, &seq).unwrap();
    let text = selfsup_on(&format!(r#"VideoFolder(root: "{}")"#, folder.display()));
    let s = run(&text, &dir, "video");
    assert_eq!(loss_ids(&s), ["kpt", "motion", "seg"]);
    assert!(s.losses.iter().all(|(_, v)| v.is_finite() && *v > 0.0), "{:?}", s.losses);
    assert!(s.metrics.is_none(), "a video folder has no ground truth");
}

#[test]
fn surreal_clips_run_through_the_self_supervised_losses() {
    let dir = temp_dir("surreal");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/data/tests/data/surreal");
    let text = selfsup_on(&format!(r#"SurrealClips(root: "{}", max_frames: 3)"#, root.display()));
    let s = run(&text, &dir, "surreal");
    assert_eq!(loss_ids(&s), ["kpt", "motion", "seg"]);
    assert!(s.losses.iter().all(|(_, v)| v.is_finite() && *v > 0.0), "{:?}", s.losses);
}

/// A pipeline on the committed SURREAL fixture with the given predictor, keypoint loss and
/// metrics.
fn surreal_pipeline(predictor: &str, schedule: &str) -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/data/tests/data/surreal");
    format!(
        r#"Pipeline(
    nodes: {{
        "data": (kind: SurrealClips(root: "{}", max_frames: 3)),
        {predictor}
        "body": (kind: Smpl(), inputs: {{ "params": "net.params" }}),
        "cam": (kind: Camera(), inputs: {{
            "params": "net.params", "crop": "data.crop", "vertices": "body.vertices", "joints": "body.joints",
        }}),
{KPT}
        "metrics": (kind: Metrics(), inputs: {{
            "vertices": "cam.vertices_cam", "joints": "cam.joints_cam", "gt": "data.gt",
        }}),
    }},
    schedule: {schedule},
)"#,
        root.display()
    )
}

#[test]
fn surreal_clips_give_ground_truth_to_the_metrics() {
    let dir = temp_dir("surreal-truth");
    // The clip's ground truth predicts itself: zero error. (Its re-projection is checked in
    // mocap-graph's sources tests; the fixture's joints2D come from a hand-made skeleton, not
    // from its pose, so the keypoint loss says nothing here.)
    let truth = run(&surreal_pipeline(TRUTH, "Evaluate"), &dir, "truth");
    let m = truth.metrics.expect("SurrealClips has ground truth");
    assert_eq!(m.frames, 3);
    assert!(m.per_joint_mm < 1e-2 && m.surface_mm < 1e-2 && m.pa_mpjpe_mm < 1e-2, "{m:?}");
    // A network's predictions are measured in millimetres against it.
    let net = run(&surreal_pipeline(NET, "Evaluate"), &dir, "net");
    let m = net.metrics.expect("metrics of the network");
    assert_eq!(m.frames, 3);
    for v in [m.per_joint_mm, m.surface_mm, m.recon_mm, m.pa_mpjpe_mm] {
        assert!(v.is_finite() && v > 1.0 && v < 5000.0, "{m:?}");
    }
}

/// The true focal length of the test pipelines' sequence and the mean depth of its pelvis in
/// the true camera (the generator with the same preset, seed and sizes as their source).
fn true_camera() -> (f32, f64) {
    use mocap::data::generate::{Generator, GeneratorConfig, Preset};
    let mut cfg = GeneratorConfig::preset(Preset::SurrealTest).without_noise();
    cfg.num_frames = 4;
    cfg.crop_size = 32;
    let g = Generator::new(mocap::smpl::BodyModel::builtin(), cfg).unwrap();
    let s = g.sequence(5, 0).unwrap();
    let c = &s.truth.camera;
    let depth =
        s.truth.frames.iter().map(|f| f64::from(c.to_camera(f.joints3d[0])[2])).sum::<f64>()
            / s.truth.frames.len() as f64;
    (c.focal, depth)
}

fn params_json(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("params").join("params.json")).unwrap())
        .unwrap()
}

#[test]
fn a_known_focal_camera_reads_the_focal_output_as_depth_end_to_end() {
    let dir = temp_dir("known-focal");
    let (focal, true_depth) = true_camera();
    let known = |text: String| text.replace("FixedDepth(5.0)", &format!("KnownFocal({focal})"));
    // The ground truth under the camera's true focal length: its focal output becomes a depth
    // (near the true one), and the keypoints still fit to a pixel or so, as under the fixed
    // depth (a wrong depth mapping would put them tens of pixels off).
    let fixed = run(&pipeline(TRUTH, KPT, "Evaluate"), &dir, "fixed");
    let truth = run(&known(pipeline(TRUTH, KPT, "Evaluate")), &dir, "truth");
    let (lf, lk) = (fixed.losses[0].1, truth.losses[0].1);
    assert!(
        lk < 4.0 && lk < 2.0 * lf,
        "keypoint loss of the truth: fixed depth {lf}, known focal {lk}"
    );
    // params.json: the known focal length, and the depth of the body origin near the true
    // depth of the pelvis (the pelvis sits a few centimetres from the origin).
    let json = params_json(&dir.join("truth"));
    for f in json.as_object().unwrap().values().next().unwrap().as_array().unwrap() {
        let (fl, d) = (f["focal_length"].as_f64().unwrap(), f["depth"].as_f64().unwrap());
        assert!((fl - f64::from(focal)).abs() < 1e-3 * fl, "focal {fl} vs {focal}");
        assert!((d - true_depth).abs() < 0.25, "depth {d} vs the pelvis at {true_depth}");
    }
    // A wrong focal length gives a wrong depth (the projection barely tells them apart).
    run(
        &pipeline(TRUTH, KPT, "Evaluate")
            .replace("FixedDepth(5.0)", &format!("KnownFocal({})", 1.5 * focal)),
        &dir,
        "wrong",
    );
    let json = params_json(&dir.join("wrong"));
    let d = json.as_object().unwrap().values().next().unwrap()[0]["depth"].as_f64().unwrap();
    assert!((d - 1.5 * true_depth).abs() < 0.4, "depth {d} with 1.5 x the focal length");
    // Direct optimisation through the known-focal camera lowers the loss, and the written
    // parameters carry the known focal length.
    let free = r#""net": (kind: FreeParameters(init: GtRotation), inputs: { "crop": "data.crop", "gt": "data.gt" }),"#;
    let s = run(
        &known(pipeline(free, KPT, "Optimize(iterations: 60, learning_rate: 0.02)")),
        &dir,
        "opt",
    );
    let total = &s.curves[0].points;
    let (first, last) = (total[0].1, total[total.len() - 1].1);
    assert!(last < 0.2 * first, "loss {first} -> {last}");
    assert!(s.metrics.unwrap().per_joint_mm.is_finite());
    let npz = std::fs::read_dir(dir.join("opt").join("params"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "npz"))
        .unwrap();
    // The archive stores its arrays uncompressed: the 4 frames' focal lengths (f32, little
    // endian) appear as one run of bytes.
    let bytes = std::fs::read(npz).unwrap();
    let run: Vec<u8> = (0..4).flat_map(|_| focal.to_le_bytes()).collect();
    assert!(
        bytes.windows(run.len()).any(|w| w == run.as_slice()),
        "the .npz does not hold focal_length = {focal} for every frame"
    );
}

#[test]
fn masking_the_flow_lowers_the_motion_floor_of_the_ground_truth() {
    // At the silhouette the flow sample mixes the person's motion with the background's: the
    // ground truth's motion loss is lower when those vertices are left out.
    let dir = temp_dir("motion-mask");
    let masked = MOTION
        .replace(r#""visible": "vis.visible""#, r#""visible": "vis.visible", "mask": "data.mask""#);
    let plain = run(&pipeline(TRUTH, MOTION, "Evaluate"), &dir, "plain");
    let inside = run(&pipeline(TRUTH, &masked, "Evaluate"), &dir, "masked");
    let (a, b) = (plain.losses[0].1, inside.losses[0].1);
    assert!(b < 0.8 * a && b > 0.0, "motion loss of the truth: {a} px, flow masked {b} px");
}

#[test]
fn diagnostics_record_each_loss_gradient_and_its_direction() {
    let dir = temp_dir("diagnose");
    let free = r#""net": (kind: FreeParameters(init: GtRotationTranslation), inputs: { "crop": "data.crop", "gt": "data.gt" }),"#;
    let file = dir.join("diag.ron");
    std::fs::write(
        &file,
        pipeline(free, &format!("{KPT}\n{SEG}"), "Optimize(iterations: 5, learning_rate: 0.01)"),
    )
    .unwrap();
    let p = Pipeline::load(&file).unwrap();
    let opts = RunOptions { diagnose: true, ..RunOptions::default() };
    run_pipeline(&p, &dir.join("diag"), &opts).unwrap();
    let d: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("diag/diagnostics.json")).unwrap())
            .unwrap();
    let d = d.as_array().unwrap();
    // First, middle and last iteration, one record per loss.
    assert_eq!(d.len(), 6, "{d:?}");
    assert!(dir.join("diag/diagnostics.md").exists());
    for r in d {
        let norm = &r["grad_norm"][5];
        assert_eq!(norm[0], "all");
        assert!(norm[1].as_f64().unwrap() > 0.0, "{r}");
        // From the zero pose, the keypoints pull the pose towards the truth.
        if r["loss"] == "kpt" && r["iteration"] == 0 {
            let cos = r["cos_to_truth"][0][1].as_f64().unwrap();
            assert!(cos > 0.0, "keypoint descent against the truth: {r}");
        }
    }
}

#[test]
fn an_extending_pipeline_with_overrides_runs_and_saves_its_resolved_text() {
    let dir = temp_dir("extends");
    std::fs::write(dir.join("base.ron"), pipeline(TRUTH, KPT, "Evaluate")).unwrap();
    let base = run(&pipeline(TRUTH, KPT, "Evaluate"), &dir, "plain");
    let ext =
        r#"Pipeline(extends: "base.ron", set: { "kpt.weight": "3.0", "name": "\"tripled\"" })"#;
    let file = dir.join("ext.ron");
    std::fs::write(&file, ext).unwrap();
    // A command-line override comes after the file's own.
    let set = [("seed".to_string(), "5".to_string())];
    let p = Pipeline::load_with(&file, &set).unwrap();
    assert_eq!(p.name, "tripled");
    let s = run_pipeline(&p, &dir.join("ext"), &RunOptions::default()).unwrap();
    let (a, b) = (base.losses[0].1, s.losses[0].1);
    assert!(a > 0.0 && (b - 3.0 * a).abs() < 1e-9 * b, "{a} {b}");
    let saved = std::fs::read_to_string(dir.join("ext").join("pipeline.ron")).unwrap();
    assert!(saved.contains("KeypointLoss(weight: 3.0)") && saved.contains("seed: 5,"), "{saved}");
    // The saved text is a complete pipeline: it validates on its own.
    assert_eq!(Pipeline::parse(&saved, "saved.ron").unwrap().spec, p.spec);
}

#[test]
fn a_sweep_runs_every_grid_point_into_one_table() {
    use mocap::graph::sweep::{parse_axis, run_sweep};
    let dir = temp_dir("sweep");
    let file = dir.join("p.ron");
    std::fs::write(&file, pipeline(TRUTH, KPT, "Evaluate")).unwrap();
    let axes = [parse_axis("kpt.weight=1.0,2.0").unwrap(), parse_axis("seed=5,6").unwrap()];
    let rows = run_sweep(&file, &[], &axes, &dir.join("out"), &RunOptions::default()).unwrap();
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[2].overrides[0].1, "2.0");
    let (a, b) = (rows[0].summary.losses[0].1, rows[2].summary.losses[0].1);
    assert!((b - 2.0 * a).abs() < 1e-9 * b, "{a} {b}");
    let table = std::fs::read_to_string(dir.join("out").join("sweep.md")).unwrap();
    assert_eq!(table.lines().count(), 2 + 4, "{table}");
    assert!(dir.join("out").join("003").join("pipeline.ron").exists());
}
