//! Hostile pipelines and inputs: mutated RON pipelines and suites never panic; the probe's
//! silent no-ops and wrong results (duplicate node ids, `Train(batch: 1)`, stage names outside
//! `--out`, settings no machine can hold, a diverging fit, a preset the checkpoint does not
//! hold, missing files under `--check`, corrupt or misaligned video evidence) are clear errors.
//!
//! The long run behind the figures in BENCHMARKS.md:
//! `MOCAP_FUZZ_CASES=20000 cargo test --release -p mocap-graph --test hostile -- --ignored --nocapture`.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use mocap_graph::nodes::predictors::RegressorNode;
use mocap_graph::nodes::source::{FlowPreset, VideoCrop, VideoFolderSettings};
use mocap_graph::nodes::{NetPreset, RegressorSettings};
use mocap_graph::{load_suite, run_pipeline, MethodMetrics, Pipeline, PipelineError, RunOptions};
use mocap_types::mutate::{cases_from_env, fuzz, FuzzReport};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn temp(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-graph-hostile-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Every `.ron` file under `pipelines/` (pipelines, extensions and suites).
fn pipeline_files() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|e| e == "ron") {
                out.push(p);
            }
        }
    }
    let mut v = Vec::new();
    walk(&repo().join("pipelines"), &mut v);
    v.sort();
    v
}

/// Mutants of every pipeline file, parsed where the original lies (so `extends` and suite
/// stages resolve): validation must answer, never panic.
fn fuzz_pipelines(cases_per_file: usize, seed: u64) -> FuzzReport {
    let files = pipeline_files();
    assert!(files.len() > 20, "{} pipeline files", files.len());
    let mut total = FuzzReport { target: "RON pipelines and suites".into(), ..Default::default() };
    for (k, file) in files.iter().enumerate() {
        let original = std::fs::read(file).unwrap();
        let r = fuzz("ron", &[original], cases_per_file, seed + k as u64, |b| {
            let text = String::from_utf8_lossy(b);
            if mocap_graph::suite::is_suite(&text) {
                load_suite(file, &text).is_ok()
            } else {
                Pipeline::parse(&text, file).is_ok()
            }
        });
        total.inputs += r.inputs;
        total.accepted += r.accepted;
        total.rejected += r.rejected;
        total
            .panics
            .extend(r.panics.into_iter().map(|(i, m)| (i, format!("{}: {m}", file.display()))));
    }
    total
}

fn assert_clean(r: &FuzzReport) {
    println!("{}", r.line());
    assert!(r.panics.is_empty(), "{}: first panic {:?}", r.line(), r.panics.first());
    assert!(r.rejected > r.inputs / 4, "{}", r.line());
}

#[test]
fn mutated_pipelines_never_panic() {
    assert_clean(&fuzz_pipelines(60, 5));
}

#[test]
#[ignore = "long fuzz run for BENCHMARKS.md; MOCAP_FUZZ_CASES sets the cases per file"]
fn mutated_pipelines_never_panic_long() {
    assert_clean(&fuzz_pipelines(cases_from_env(1000), 0xAB));
}

// --- Probe 7, 8, 9: validation ---------------------------------------------------------------------

const BASE: &str = r#"Pipeline(
    seed: 3,
    nodes: {
        "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 1, frames: 4, crop: 32)),
        "net": (kind: Regressor(preset: Tiny), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),
        "body": (kind: Smpl(), inputs: { "params": "net.params" }),
        "cam": (kind: Camera(projection: FixedDepth(5.0)), inputs: {
            "params": "net.params", "crop": "data.crop", "joints": "body.joints", "vertices": "body.vertices",
        }),
        "kpt": (kind: KeypointLoss(weight: 1.0), inputs: { "joints2d": "cam.joints2d", "keypoints": "data.keypoints" }),
    },
    schedule: Adapt(iterations: 5, learning_rate: 1e-4, pairs_per_batch: 2),
)
"#;

fn fails(text: &str) -> PipelineError {
    match Pipeline::parse(text, "p.ron") {
        Ok(_) => panic!("expected an error for\n{text}"),
        Err(e) => e,
    }
}

fn line_of(text: &str, needle: &str) -> usize {
    1 + text[..text.find(needle).unwrap()].matches('\n').count()
}

#[test]
fn the_base_pipeline_is_valid() {
    Pipeline::parse(BASE, "p.ron").unwrap();
}

#[test]
fn a_node_id_written_twice_is_an_error_at_the_second() {
    let text = BASE.replace(
        r#"        "kpt": (kind"#,
        "        \"body\": (kind: Smpl(), inputs: { \"params\": \"net.params\" }),\n        \"kpt\": (kind",
    );
    let e = fails(&text);
    assert!(e.message.contains("`body` is written twice"), "{e}");
    let second = text.rfind("\"body\"").unwrap();
    assert_eq!(e.location.unwrap().line, 1 + text[..second].matches('\n').count(), "{e}");
    // An input port written twice, too.
    let text = BASE.replace(
        r#"{ "params": "net.params" }"#,
        r#"{ "params": "net.params", "params": "data.gt" }"#,
    );
    assert!(fails(&text).message.contains("`params` is written twice"));
}

#[test]
fn train_with_a_batch_of_one_is_refused() {
    let text = BASE
        .replace("Adapt(iterations: 5, learning_rate: 1e-4, pairs_per_batch: 2)", "Train(epochs: 1, batch: 1, learning_rate: 1e-3)")
        .replace(
            r#"        "kpt": (kind: KeypointLoss"#,
            "        \"sup\": (kind: ParameterSupervision(), inputs: { \"params\": \"net.params\", \"gt\": \"data.gt\" }),\n        \"kpt\": (kind: KeypointLoss",
        );
    let e = fails(&text);
    assert!(e.message.contains("`batch` must be at least 2, got 1"), "{e}");
    assert!(e.hint.unwrap().contains("BatchNorm"));
    Pipeline::parse(&text.replace("batch: 1,", "batch: 2,"), "p.ron").unwrap();
}

#[test]
fn a_pipeline_needs_nodes_and_exactly_one_source() {
    let e = fails("Pipeline(nodes: {}, schedule: Evaluate)");
    assert!(e.message.contains("no nodes"), "{e}");
    let two = BASE.replace(
        r#"        "net":"#,
        "        \"more\": (kind: SyntheticSequences(preset: Studio, sequences: 1, frames: 4, crop: 32)),\n        \"net\":",
    );
    let e = fails(&two);
    assert!(e.message.contains("2 source nodes (`data`, `more`)"), "{e}");
    assert_eq!(e.location.unwrap().line, line_of(&two, "\"more\""));
    let none = r#"Pipeline(nodes: { "body": (kind: Smpl(), inputs: { "params": "x.params" }) }, schedule: Evaluate)"#;
    assert!(fails(none).message.contains("no source node"));
}

/// Probe 8: settings that passed `--check` and aborted on memory.
#[test]
fn settings_no_machine_can_hold_are_refused_at_validation() {
    let e = fails(&BASE.replace("frames: 4,", "frames: 1000000000,"));
    assert!(e.message.contains("memory") && e.message.contains("1000000000 frames"), "{e}");
    assert_eq!(e.location.unwrap().line, 4, "at the source's `frames`: {e}");
    let train = BASE.replace("sequences: 1,", "sequences: 18446744073709551615,").replace(
        "Adapt(iterations: 5, learning_rate: 1e-4, pairs_per_batch: 2)",
        "Train(epochs: 1, batch: 8, learning_rate: 1e-3)",
    );
    let e = fails(&train);
    assert!(e.message.contains("Train holds all") && e.message.contains("memory"), "{e}");
    let e = fails(&BASE.replace("pairs_per_batch: 2", "pairs_per_batch: 100000"));
    assert!(e.message.contains("`pairs_per_batch`") && e.message.contains("memory"), "{e}");
    // Large but sane settings stay valid.
    Pipeline::parse(&BASE.replace("frames: 4,", "frames: 300,"), "p.ron").unwrap();
}

#[test]
fn a_mask_scale_that_shrinks_the_mask_away_is_refused() {
    let text = BASE.replace(
        r#"        "kpt": (kind"#,
        "        \"seg\": (kind: SegmentationLoss(scale: 0.001), inputs: { \"vertices2d\": \"cam.vertices2d\", \"mask\": \"data.mask\" }),\n        \"kpt\": (kind",
    );
    let e = fails(&text);
    assert!(e.message.contains("`scale` must be in [0.03125, 1], got 0.001"), "{e}");
}

/// Probe 9: validation is near-linear in the node count (it was quadratic: 32k nodes took
/// 6.6 s). A 30k-node pipeline validates; the timing is printed (BENCHMARKS.md).
#[test]
fn a_pipeline_of_thirty_thousand_nodes_validates() {
    let text = wide_pipeline(30_000);
    let t0 = std::time::Instant::now();
    let p = Pipeline::parse(&text, "wide.ron").unwrap();
    println!("30k nodes validated in {:.3} s", t0.elapsed().as_secs_f64());
    assert_eq!(p.order.len(), 30_002);
    assert_eq!(p.order[0], "data");
}

fn wide_pipeline(n: usize) -> String {
    let mut nodes = String::from(
        "\"data\": (kind: SyntheticSequences(preset: SurrealTest, sequences: 1, frames: 4, crop: 32)),\n\
         \"truth\": (kind: GroundTruth(), inputs: { \"gt\": \"data.gt\" }),\n",
    );
    for i in 0..n {
        nodes +=
            &format!("\"b{i:06}\": (kind: Smpl(), inputs: {{ \"params\": \"truth.params\" }}),\n");
    }
    format!("Pipeline(nodes: {{\n{nodes}}}, schedule: Evaluate)")
}

#[test]
#[ignore = "timing figures for BENCHMARKS.md"]
fn validation_time_against_node_count() {
    for n in [8_000, 32_000, 128_000] {
        let text = wide_pipeline(n);
        let t0 = std::time::Instant::now();
        Pipeline::parse(&text, "wide.ron").unwrap();
        println!("{n} nodes: {:.3} s", t0.elapsed().as_secs_f64());
    }
}

/// Probe 9: `--check` names a missing checkpoint, body model or source folder.
#[test]
fn missing_files_are_named_by_the_file_check() {
    let ck = BASE.replace(
        "Regressor(preset: Tiny)",
        "Regressor(preset: Tiny, checkpoint: \"/no/such/net.safetensors\")",
    );
    let p = Pipeline::parse(&ck, "p.ron").unwrap();
    let e = p.check_files().unwrap_err();
    assert!(e.message.contains("`checkpoint`: /no/such/net.safetensors does not exist"), "{e}");
    assert_eq!(e.location.unwrap().line, line_of(&ck, "checkpoint"));
    let model = BASE.replace("Smpl()", "Smpl(model: \"/no/such/SMPL_NEUTRAL.pkl\")");
    let e = Pipeline::parse(&model, "p.ron").unwrap().check_files().unwrap_err();
    assert!(e.message.contains("`model`: /no/such/SMPL_NEUTRAL.pkl does not exist"), "{e}");
    // A sibling stage's checkpoint is written by the suite: not checked.
    let stage = BASE
        .replace("Regressor(preset: Tiny)", "Regressor(preset: Tiny, checkpoint: \"@pretrain\")");
    Pipeline::parse(&stage, "p.ron").unwrap().check_files().unwrap();
    Pipeline::parse(BASE, "p.ron").unwrap().check_files().unwrap();
}

/// Probe 7: stage names are folder names under `--out`, distinct.
#[test]
fn suite_stage_names_outside_the_output_folder_or_twice_are_refused() {
    let suite = |names: &[&str]| {
        let stages: Vec<String> = names
            .iter()
            .map(|n| format!("(name: {n:?}, pipeline: \"../pipelines/evaluate.ron\")"))
            .collect();
        format!("Suite(stages: [{}])", stages.join(", "))
    };
    let file = repo().join("pipelines/suite.ron");
    for bad in ["../../x", "/tmp/abs", "", ".", "..", "a/b", "a\\b"] {
        let text = suite(&["ok", bad]);
        let e = load_suite(&file, &text).unwrap_err();
        assert!(e.message.contains("is not a plain folder name"), "{bad:?}: {e}");
    }
    let e = load_suite(&file, &suite(&["same", "same"])).unwrap_err();
    assert!(e.message.contains("two stages are named \"same\""), "{e}");
    assert!(load_suite(&file, "Suite(stages: [])").unwrap_err().message.contains("no stages"));
}

/// Probe 7: a Tiny checkpoint under `preset: Paper` is an error naming both presets.
#[test]
fn a_checkpoint_of_another_preset_is_an_error_naming_it() {
    let dir = temp("preset");
    let mut cfg = mocap_net::NetConfig::new(mocap_net::Preset::Tiny);
    cfg.input.size = 32;
    cfg.input.heatmaps = mocap_graph::sample::HEATMAPS;
    let ck = dir.join("tiny.safetensors");
    mocap_net::Regressor::new(cfg).unwrap().save(&ck).unwrap();
    let paper = RegressorSettings {
        preset: NetPreset::Paper,
        checkpoint: Some(ck.clone()),
        rotation: None,
    };
    let Err(e) = RegressorNode::new(&paper, Some(ck.clone()), 32, 1, &dir) else {
        panic!("a Tiny checkpoint ran as Paper")
    };
    let msg = e.to_string();
    assert!(msg.contains("preset Paper") && msg.contains("holds preset Tiny"), "{msg}");
    let tiny =
        RegressorSettings { preset: NetPreset::Tiny, checkpoint: Some(ck.clone()), rotation: None };
    assert!(RegressorNode::new(&tiny, Some(ck.clone()), 32, 1, &dir).is_ok());
    // The crop hint can be followed: it names each source's setting.
    let Err(e) = RegressorNode::new(&tiny, Some(ck), 64, 1, &dir) else { panic!() };
    assert!(e.to_string().contains("`crop: (size: 32)` for VideoFolder"), "{e}");
}

/// Probe 7: a diverging Optimize (learning rate 1e6) fails loudly instead of reporting
/// 141,855,844 mm with exit status 0.
#[test]
fn a_diverging_fit_is_an_error() {
    let m = |mm: f64| MethodMetrics {
        method: "m".into(),
        surface_mm: mm,
        per_joint_mm: mm,
        recon_mm: mm,
        pa_mpjpe_mm: 50.0,
        frames: 3,
    };
    assert!(m(120.0).check_plausible().is_ok());
    for bad in [141_855_844.0, f64::NAN, f64::INFINITY] {
        let e = m(bad).check_plausible().unwrap_err().to_string();
        assert!(e.contains("diverged") && e.contains("learning_rate"), "{e}");
    }
    let text = r#"Pipeline(
        seed: 7,
        nodes: {
            "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 1, frames: 3, crop: 32)),
            "net": (kind: FreeParameters(init: Random), inputs: { "crop": "data.crop", "gt": "data.gt" }),
            "body": (kind: Smpl(), inputs: { "params": "net.params" }),
            "cam": (kind: Camera(projection: FixedDepth(5.0)), inputs: {
                "params": "net.params", "crop": "data.crop", "vertices": "body.vertices", "joints": "body.joints",
            }),
            "kpt": (kind: KeypointLoss(weight: 1.0), inputs: { "joints2d": "cam.joints2d", "keypoints": "data.keypoints" }),
            "metrics": (kind: Metrics(), inputs: { "vertices": "cam.vertices_cam", "joints": "cam.joints_cam", "gt": "data.gt" }),
        },
        schedule: Optimize(iterations: 30, learning_rate: 1000000.0),
    )"#;
    let p = Pipeline::parse(text, "diverge.ron").unwrap();
    let out = temp("diverge");
    let opts = RunOptions::default();
    let e = run_pipeline(&p, &out, &opts).unwrap_err().to_string();
    assert!(e.contains("diverged") || e.contains("non-finite"), "{e}");
    // The sane learning rate of pipelines/optimize.ron converges.
    let p = Pipeline::parse(&text.replace("1000000.0", "0.02"), "ok.ron").unwrap();
    run_pipeline(&p, &temp("converge"), &opts).unwrap();
}

// --- Probe 2, 3, 10: video folders -------------------------------------------------------------

fn vtest_copy(test: &str, flow: Option<&[u8]>) -> PathBuf {
    let src = repo().join("crates/data/tests/fixtures/vtest_excerpt");
    let dir = temp(test);
    for sub in ["frames", "keypoints", "masks"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
        for e in std::fs::read_dir(src.join(sub)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, dir.join(sub).join(p.file_name().unwrap())).unwrap();
        }
    }
    if let Some(bytes) = flow {
        std::fs::create_dir_all(dir.join("flow")).unwrap();
        for t in 0..3 {
            std::fs::write(dir.join("flow").join(format!("{t:06}.flo")), bytes).unwrap();
        }
    }
    dir
}

fn video_settings(root: &Path, size: u32) -> VideoFolderSettings {
    VideoFolderSettings {
        root: root.to_path_buf(),
        crop: VideoCrop { size, ..VideoCrop::default() },
        flow: FlowPreset::Off,
        person: None,
        max_frames: None,
    }
}

/// Probe 2: with every `.flo` corrupt the source stops with the file's name (the log said
/// "flow: all 3" and the motion loss was 0).
#[test]
fn a_video_folder_with_corrupt_flow_is_an_error_naming_the_file() {
    let dir = vtest_copy("corrupt-flow", Some(b"PIEH\x05\x00\x00\x00"));
    let folder = mocap_data::video::VideoFolder::open(&dir).unwrap();
    let e =
        mocap_graph::sources::from_video(&folder, &dir, 64, &video_settings(&dir, 64)).unwrap_err();
    assert!(e.to_string().contains("flow/000000.flo"), "{e}");
}

/// Probe 10: a video folder cut at 64 px feeds a 64 px network.
#[test]
fn a_video_folder_cuts_the_crop_size_it_is_given() {
    let dir = vtest_copy("crop64", None);
    let folder = mocap_data::video::VideoFolder::open(&dir).unwrap();
    let seq =
        mocap_graph::sources::from_video(&folder, &dir, 64, &video_settings(&dir, 64)).unwrap();
    assert!(seq.frames.iter().all(|s| s.crop.size == 64));
    let text = format!(
        "Pipeline(nodes: {{ \"data\": (kind: VideoFolder(root: {:?}, crop: (size: 8))) }}, schedule: Evaluate)",
        dir.display().to_string()
    );
    assert!(fails(&text).message.contains("`crop` must be 32..=1024 pixels, got 8"));
}

/// Probe 10: SurrealClips has a `crop` setting, the network's input size.
#[test]
fn surreal_clips_take_a_crop_setting() {
    let root = repo().join("crates/data/tests/data/surreal");
    let text = format!(
        "Pipeline(nodes: {{ \"data\": (kind: SurrealClips(root: {:?}, crop: 64)) }}, schedule: Evaluate)",
        root.display().to_string()
    );
    let p = Pipeline::parse(&text, "s.ron").unwrap();
    let facts = p.spec.nodes["data"].kind.facts();
    assert_eq!(facts.crop_size, Some(64));
    let e = fails(&text.replace("crop: 64", "crop: 4096"));
    assert!(e.message.contains("`crop` must be 32..=1024"), "{e}");
}

// --- Probe 11 --------------------------------------------------------------------------------------

#[test]
fn an_error_chain_does_not_repeat_a_quoted_cause() {
    // The data crate's I/O error quotes the OS error and also returns it as its source.
    let e: mocap_graph::GraphError =
        mocap_data::format::read_rgb(Path::new("/no/such/frame.png")).unwrap_err().into();
    let chain = mocap_graph::error_chain(&e);
    let all = chain.join("\n");
    assert!(all.contains("/no/such/frame.png"), "{all}");
    assert_eq!(all.matches("No such file or directory").count(), 1, "{all}");
}

/// Probe 3: SURREAL frames of different sizes within one clip (no segmentation or flow to
/// compare with) are an error naming the clip.
#[test]
fn surreal_frames_of_different_sizes_are_an_error() {
    let src = repo().join("crates/data/tests/data/surreal");
    let dir = temp("surreal-sizes");
    std::fs::copy(src.join("run0_c0001_info.mat"), dir.join("run0_c0001_info.mat")).unwrap();
    std::fs::create_dir_all(dir.join("run0_c0001")).unwrap();
    for t in 0..3 {
        let f = format!("{t:06}.png");
        std::fs::copy(src.join("run0_c0001").join(&f), dir.join("run0_c0001").join(&f)).unwrap();
    }
    image::RgbImage::new(160, 120).save(dir.join("run0_c0001/000002.png")).unwrap();
    let info = dir.join("run0_c0001_info.mat");
    let model = mocap_smpl::BodyModel::builtin();
    let e = mocap_graph::sources::from_surreal(&info, 0, None, 64, &model, 5.0).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("run0_c0001_info.mat: frame 2 is 160x120, but frame 0 is 320x240"),
        "{msg}"
    );
}
