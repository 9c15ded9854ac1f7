//! Every kind of invalid pipeline fails before running, with the right file position.

use mocap_graph::{Location, Pipeline, PipelineError};

/// A valid adaptation pipeline; each test breaks one thing in it.
const BASE: &str = r#"// test pipeline
Pipeline(
    seed: 3,
    nodes: {
        "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 1, frames: 4)),
        "net": (kind: Regressor(preset: Light), inputs: { "image": "data.crop", "heatmaps": "data.heatmaps" }),
        "body": (kind: Smpl(), inputs: { "params": "net.params" }),
        "cam": (kind: Camera(projection: FixedDepth(5.0)), inputs: {
            "params": "net.params", "crop": "data.crop",
            "joints": "body.joints",
            "vertices": "body.vertices",
        }),
        "kpt": (kind: KeypointLoss(weight: 1.0), inputs: {
            "joints2d": "cam.joints2d",
            "keypoints": "data.keypoints",
        }),
    },
    schedule: Adapt(iterations: 5, learning_rate: 1e-4, pairs_per_batch: 2),
)
"#;

fn fails(text: &str) -> PipelineError {
    match Pipeline::parse(text, "p.ron") {
        Ok(p) => panic!("expected an error, got a pipeline ordered {:?}", p.order),
        Err(e) => e,
    }
}

fn at(line: usize, col: usize) -> Option<Location> {
    Some(Location { line, col })
}

fn position_of(text: &str, needle: &str) -> Option<Location> {
    let offset = text.find(needle).expect("needle in text");
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = offset - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    at(line, col)
}

#[test]
fn base_pipeline_is_valid_and_ordered() {
    let p = Pipeline::parse(BASE, "p.ron").unwrap();
    assert_eq!(p.order, ["data", "net", "body", "cam", "kpt"]);
    assert_eq!(p.edges.len(), 9);
    assert_eq!(p.name, "p");
    assert_eq!(p.spec.seed, 3);
}

#[test]
fn unknown_kind_is_a_parse_error_at_the_kind() {
    let text = BASE.replace("KeypointLoss(weight", "KeypiontLoss(weight");
    let e = fails(&text);
    assert_eq!(e.location.map(|l| l.line), position_of(&text, "KeypiontLoss").map(|l| l.line));
    assert!(e.message.contains("KeypiontLoss"), "{e}");
    assert!(e.to_string().starts_with("p.ron:13:"), "{e}");
}

#[test]
fn unknown_setting_is_a_parse_error() {
    let text = BASE.replace("KeypointLoss(weight: 1.0)", "KeypointLoss(wieght: 1.0)");
    let e = fails(&text);
    assert_eq!(e.location.map(|l| l.line), Some(13));
    assert!(e.message.contains("wieght"), "{e}");
}

#[test]
fn unknown_input_port_points_at_the_port() {
    let text = BASE.replace("\"joints2d\": \"cam.joints2d\"", "\"jonts2d\": \"cam.joints2d\"");
    let e = fails(&text);
    assert_eq!(e.location, position_of(&text, "\"jonts2d\""));
    assert!(e.message.contains("no input `jonts2d`"), "{e}");
    assert!(e.hint.as_deref().unwrap().contains("did you mean `joints2d`"), "{e}");
}

#[test]
fn unknown_output_port_points_at_the_source() {
    let text = BASE.replace("\"cam.joints2d\"", "\"cam.joint2d\"");
    let e = fails(&text);
    assert_eq!(e.location, position_of(&text, "\"cam.joint2d\""));
    assert!(e.message.contains("no output `joint2d`"), "{e}");
}

#[test]
fn unknown_node_points_at_the_source() {
    let text = BASE.replace("\"net.params\", \"crop\"", "\"nett.params\", \"crop\"");
    let e = fails(&text);
    assert_eq!(e.location, position_of(&text, "\"nett.params\""));
    assert!(e.message.contains("unknown node `nett`"), "{e}");
    assert!(e.hint.as_deref().unwrap().contains("did you mean `net`"), "{e}");
}

#[test]
fn mistyped_edge_names_both_types() {
    let text = BASE.replace("\"keypoints\": \"data.keypoints\"", "\"keypoints\": \"data.mask\"");
    let e = fails(&text);
    assert_eq!(e.location, position_of(&text, "\"data.mask\""));
    assert!(e.message.contains("carries Mask but input `kpt.keypoints` takes Keypoints"), "{e}");
    assert!(e.hint.as_deref().unwrap().contains("\"data.keypoints\""), "{e}");
}

#[test]
fn missing_required_input_points_at_the_node() {
    let text = BASE.replace("            \"keypoints\": \"data.keypoints\",\n", "");
    let e = fails(&text);
    assert_eq!(e.location.map(|l| l.line), position_of(&text, "\"kpt\"").map(|l| l.line));
    assert!(e.message.contains("needs input `keypoints`"), "{e}");
}

#[test]
fn cycle_is_reported_with_its_path() {
    let text = r#"Pipeline(
    nodes: {
        "a": (kind: Smpl(), inputs: { "params": "b.params" }),
        "b": (kind: GroundTruth(), inputs: { "gt": "c.gt" }),
        "c": (kind: SyntheticSequences(preset: Studio, sequences: 1, frames: 2)),
        "d": (kind: Camera(), inputs: { "params": "b.params", "crop": "c.crop", "vertices": "e.vertices_cam" }),
        "e": (kind: Camera(), inputs: { "params": "b.params", "crop": "c.crop", "vertices": "d.vertices_cam" }),
    },
    schedule: Evaluate,
)"#;
    let e = fails(text);
    assert_eq!(e.message, "the graph has a cycle: d -> e -> d");
    assert_eq!(e.location, position_of(text, "\"d\":"));
}

#[test]
fn out_of_range_setting_points_at_the_field() {
    let text = BASE.replace("KeypointLoss(weight: 1.0)", "KeypointLoss(weight: -2.0)");
    let e = fails(&text);
    assert_eq!(e.location, position_of(&text, "weight: -2.0"));
    assert!(e.message.contains("`weight` must be finite and >= 0, got -2"), "{e}");

    let text = BASE.replace("FixedDepth(5.0)", "FixedDepth(0.0)");
    let e = fails(&text);
    assert_eq!(e.location, position_of(&text, "projection:"));
}

#[test]
fn schedule_needs_matching_nodes() {
    let text = BASE.replace(
        "Adapt(iterations: 5, learning_rate: 1e-4, pairs_per_batch: 2)",
        "Optimize(iterations: 5, learning_rate: 1e-2)",
    );
    let e = fails(&text);
    assert_eq!(e.location, position_of(&text, "schedule:"));
    assert!(e.message.contains("needs FreeParameters"), "{e}");

    let text = BASE.replace("learning_rate: 1e-4", "learning_rate: 0.0");
    assert!(fails(&text).message.contains("learning_rate"));
}

#[test]
fn syntax_error_has_a_position() {
    let text = BASE.replace("seed: 3,", "seed: 3,,");
    let e = fails(&text);
    assert_eq!(e.location.map(|l| l.line), Some(3));
}

#[test]
fn missing_file_names_the_file() {
    let e = Pipeline::load("/nonexistent/pipe.ron").unwrap_err();
    assert!(e.to_string().starts_with("/nonexistent/pipe.ron: cannot read the pipeline"), "{e}");
}

#[test]
fn a_non_positive_final_learning_rate_is_reported_at_the_schedule() {
    let train = "Train(epochs: 1, batch: 2, learning_rate: 1e-3, final_learning_rate: 1e-5)";
    let good = BASE.replace("Adapt(iterations: 5, learning_rate: 1e-4, pairs_per_batch: 2)", train);
    assert_ne!(good, BASE);
    Pipeline::parse(&good, "p.ron").unwrap();
    let text = good.replace("final_learning_rate: 1e-5", "final_learning_rate: -1e-5");
    let e = fails(&text);
    assert!(e.message.contains("final_learning_rate"), "{e}");
    assert_eq!(e.location.map(|l| l.line), position_of(&text, "schedule").map(|l| l.line));
}

#[test]
fn a_bad_sgd_momentum_is_reported_at_the_field() {
    let sgd = |m: &str| {
        BASE.replace(
            "pairs_per_batch: 2)",
            &format!("pairs_per_batch: 2,\n        optimizer: Sgd(momentum: {m}))"),
        )
    };
    for good in ["0.0", "0.9"] {
        let p = Pipeline::parse(&sgd(good), "p.ron").unwrap();
        assert!(format!("{:?}", p.spec.schedule).contains("Sgd"), "{:?}", p.spec.schedule);
    }
    for bad in ["-0.5", "1.0", "1.5", "inf", "NaN"] {
        let text = sgd(bad);
        let e = fails(&text);
        assert!(e.message.contains("`momentum`") && e.message.contains("[0, 1)"), "{bad}: {e}");
        assert_eq!(e.location, position_of(&text, "momentum:"), "{bad}: {e}");
    }
    // The rate of an SGD schedule is checked as Adam's is; Optimize takes the setting too.
    let e = fails(&sgd("0.5").replace("learning_rate: 1e-4", "learning_rate: -1.0"));
    assert!(e.message.contains("`learning_rate`"), "{e}");
    let text = BASE.replace(
        "Adapt(iterations: 5, learning_rate: 1e-4, pairs_per_batch: 2)",
        "Optimize(iterations: 5, learning_rate: 1e-2, optimizer: Sgd(momentum: 2.0))",
    );
    let e = fails(&text);
    assert!(e.message.contains("`momentum`"), "{e}");
    // An unknown optimiser or setting is a parse error naming it.
    let e = fails(&BASE.replace("pairs_per_batch: 2)", "pairs_per_batch: 2, optimizer: Lbfgs)"));
    assert!(e.message.contains("Lbfgs"), "{e}");
    let e = fails(&sgd("0.5").replace("momentum: 0.5", "momentum: 0.5, nesterov: true"));
    assert!(e.message.contains("nesterov"), "{e}");
}
