//! Every node kind driven directly, outside a pipeline: on a small synthetic sequence (3 frames,
//! 32 px crops) its outputs are checked against what they mean, and each differentiable node's
//! backward pass against finite differences of its forward pass.

// Helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]

use mocap_graph::nodes::geometry::{Camera, Smpl, Visibility};
use mocap_graph::nodes::losses::{
    JointSupervision, JointSupervisionSettings, KeypointLoss, MotionLoss, ParameterSupervision,
    RotationLoss, SegmentationLoss,
};
use mocap_graph::nodes::pose_mixture::{PoseMixturePrior, PoseMixtureSettings};
use mocap_graph::nodes::pose_prior::{PosePrior, PosePriorSettings};
use mocap_graph::nodes::predictors::{FreeParameters, GroundTruth, Regressor};
use mocap_graph::nodes::sinks::{MeshWriter, Metrics, OverlayWriter, ParamWriter};
use mocap_graph::nodes::source::{self, SurrealClips, SyntheticSequences, VideoFolder};
use mocap_graph::nodes::*;
use mocap_graph::ports::{Grad, Grads, Inputs, Value};
use mocap_graph::registry::{BuildContext, Built, NodeDef};
use mocap_graph::sample::{Params, SequenceSamples};
use mocap_graph::sources::SourceOptions;
use mocap_graph::GraphError;
use mocap_net::{AdamConfig, Optimizer, SgdConfig};
use mocap_smpl::BodyModel;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const CROP: usize = 32;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-nodes-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ctx(out: &Path) -> BuildContext<'_> {
    BuildContext { id: "n", seed: 3, out, crop: CROP }
}

fn node<D: NodeDef>(s: &D::Settings, out: &Path) -> Box<dyn Node> {
    match D::build(s, &ctx(out)).unwrap() {
        Built::Node(n) => n,
        Built::Source(_) => panic!("{} is a source", D::NAME),
    }
}

fn source_frames<D: NodeDef>(s: &D::Settings) -> SequenceSamples {
    let Built::Source(src) = D::build(s, &ctx(Path::new("."))).unwrap() else {
        panic!("{} is not a source", D::NAME)
    };
    let opts = SourceOptions { seed: 4, depth: 5.0, crop: CROP as u32, model: None, shard: None };
    src.start(opts).unwrap().recv().unwrap().unwrap()
}

/// Three frames of an exact-evidence synthetic sequence.
fn sequence() -> &'static SequenceSamples {
    static SEQ: OnceLock<SequenceSamples> = OnceLock::new();
    SEQ.get_or_init(|| {
        source_frames::<SyntheticSequences>(&SyntheticSettings {
            preset: SyntheticPreset::SurrealTest,
            sequences: 1,
            frames: 3,
            crop: CROP,
            evidence: Evidence::GroundTruth,
            motion: Default::default(),
        })
    })
}

fn model() -> &'static BodyModel {
    static MODEL: OnceLock<BodyModel> = OnceLock::new();
    MODEL.get_or_init(BodyModel::builtin)
}

/// The source's ports for the sequence's frames.
fn data() -> HashMap<&'static str, Value> {
    source::emit(&sequence().frames, true).into_iter().collect()
}

fn frames() -> Vec<FrameId> {
    sequence().frames.iter().map(|s| FrameId { sequence: s.sequence, frame: s.frame }).collect()
}

fn truth() -> Vec<Params> {
    sequence().frames.iter().map(|s| s.truth.as_ref().unwrap().params.clone()).collect()
}

/// Runs `forward` (and `backward` with `grads` when given) in `mode`.
struct Run {
    sinks: SinkState,
    frames: Vec<FrameId>,
    pairs: Vec<(usize, usize)>,
    mode: Mode,
    optimizer: Optimizer,
}

impl Run {
    fn new(mode: Mode, out: &Path) -> Self {
        let frames = frames();
        let pairs = (0..frames.len() - 1).map(|t| (t, t + 1)).collect();
        let sinks = SinkState { out: out.to_path_buf(), ..Default::default() };
        let optimizer = Optimizer::Adam(AdamConfig { lr: 0.01, ..Default::default() });
        Self { sinks, frames, pairs, mode, optimizer }
    }

    fn step(&mut self) -> Step<'_> {
        Step {
            frames: &self.frames,
            pairs: &self.pairs,
            mode: self.mode,
            optimizer: self.optimizer,
            bn: mocap_net::BnMode::Frozen,
            model: model(),
            sinks: &mut self.sinks,
        }
    }

    fn forward(
        &mut self,
        n: &mut dyn Node,
        inputs: &[(&'static str, &Value)],
    ) -> Result<HashMap<&'static str, Value>, GraphError> {
        let inputs = Inputs::new(inputs.iter().copied());
        Ok(n.forward(&mut self.step(), &inputs)?.into_iter().collect())
    }

    fn backward(
        &mut self,
        n: &mut dyn Node,
        inputs: &[(&'static str, &Value)],
        grads: Grads,
    ) -> HashMap<&'static str, Grad> {
        let inputs = Inputs::new(inputs.iter().copied());
        n.backward(&mut self.step(), &inputs, &grads).unwrap().into_iter().collect()
    }
}

/// The gradients `g` at `p` with their rotation-matrix part chained into the angles (what an
/// angle-parameterised predictor sees; finite differences here bump the angles).
fn folded(g: &[Params], p: &[Params]) -> Vec<Params> {
    let mut g = g.to_vec();
    g.iter_mut().zip(p).for_each(|(g, p)| g.fold_rotation_grad(p.angles));
    g
}

fn loss_of(outs: &HashMap<&'static str, Value>) -> f64 {
    match outs.get("loss") {
        Some(Value::Loss(v)) => *v,
        other => panic!("no loss: {other:?}"),
    }
}

/// The loss of a supervision-like node (ports `params` and `gt`) at the parameters `p`.
fn supervision_loss(run: &mut Run, n: &mut dyn Node, p: &[Params], gt: &Value) -> f64 {
    loss_of(&run.forward(n, &[("params", &Value::Params(p.to_vec())), ("gt", gt)]).unwrap())
}

/// Checks `analytic`, a loss's derivative along `set` in frame 1's parameters at `p`, against
/// a central difference (step 1e-3) of `loss`, to 1 % (or 1e-4 absolute).
fn check_frame_one(
    loss: &mut dyn FnMut(&[Params]) -> f64,
    p: &[Params],
    name: &str,
    analytic: f32,
    set: &dyn Fn(&mut Params, f32),
) {
    let h = 1e-3;
    let (mut a, mut b) = (p.to_vec(), p.to_vec());
    set(&mut a[1], h);
    set(&mut b[1], -h);
    let fd = (loss(&a) - loss(&b)) / (2.0 * f64::from(h));
    let an = f64::from(analytic);
    assert!((an - fd).abs() < 1e-2 * fd.abs().max(1e-2), "{name}: {an} vs {fd}");
}

fn points2(v: &Value) -> (usize, Vec<[f32; 2]>) {
    match v {
        Value::Points2 { per, data } => (*per, data.clone()),
        other => panic!("not 2D points: {other:?}"),
    }
}

fn points3(v: &Value) -> (usize, Vec<[f32; 3]>) {
    match v {
        Value::Points3 { per, data } => (*per, data.clone()),
        other => panic!("not 3D points: {other:?}"),
    }
}

/// Body and camera outputs of the true parameters: vertices, joints, their projections and
/// camera-frame points.
fn geometry(params: &[Params]) -> HashMap<&'static str, Value> {
    let out = temp_dir("geometry");
    let mut run = Run::new(Mode::Evaluate, &out);
    let p = Value::Params(params.to_vec());
    let mut smpl = node::<Smpl>(&SmplSettings::default(), &out);
    let body = run.forward(smpl.as_mut(), &[("params", &p)]).unwrap();
    let mut cam = node::<Camera>(&CameraSettings::default(), &out);
    let d = data();
    let mut outs = run
        .forward(
            cam.as_mut(),
            &[
                ("params", &p),
                ("crop", &d["crop"]),
                ("vertices", &body["vertices"]),
                ("joints", &body["joints"]),
            ],
        )
        .unwrap();
    outs.extend(body);
    outs
}

/// Central difference of `f` along a 2D point coordinate.
fn fd2(f: &mut dyn FnMut(&[[f32; 2]]) -> f64, x: &[[f32; 2]], i: usize, k: usize, h: f32) -> f64 {
    let (mut a, mut b) = (x.to_vec(), x.to_vec());
    a[i][k] += h;
    b[i][k] -= h;
    (f(&a) - f(&b)) / (2.0 * f64::from(h))
}

// ---------------------------------------------------------------------------------------------
// Sources

#[test]
fn synthetic_source_emits_every_port_for_every_frame() {
    let d = data();
    let names: Vec<&str> = SyntheticSequences::OUTPUTS.iter().map(|p| p.name).collect();
    assert_eq!(names, ["crop", "heatmaps", "keypoints", "mask", "flow", "gt"]);
    let Value::Crops(crops) = &d["crop"] else { panic!() };
    let Value::Heatmaps(maps) = &d["heatmaps"] else { panic!() };
    let Value::Keypoints(kps) = &d["keypoints"] else { panic!() };
    let Value::Flows(flows) = &d["flow"] else { panic!() };
    assert_eq!((crops.len(), maps.len(), kps.len()), (3, 3, 3));
    assert_eq!(crops[0].rgb.len(), 3 * CROP * CROP);
    assert_eq!(maps[0].len(), mocap_graph::sample::HEATMAPS * CROP * CROP);
    assert!(flows[0].is_some() && flows[1].is_some());
    // Each heat map peaks (at the keypoint's confidence) where its keypoint falls in the crop.
    let (plane, crop) = (CROP * CROP, crops[0].crop);
    let mut checked = 0;
    for (k, (p, &c)) in kps[0].points().iter().zip(kps[0].confidences()).enumerate() {
        let q = crop.full_to_crop(*p);
        if c <= 0.0
            || !(2.0..CROP as f32 - 2.0).contains(&q[0])
            || !(2.0..CROP as f32 - 2.0).contains(&q[1])
        {
            continue;
        }
        let m = &maps[0][k * plane..(k + 1) * plane];
        let (at, peak) =
            m.iter().enumerate().fold((0, 0.0f32), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
        let (x, y) = ((at % CROP) as f32, (at / CROP) as f32);
        assert!(
            (x - q[0]).abs() <= 1.0 && (y - q[1]).abs() <= 1.0,
            "map {k}: peak ({x}, {y}), keypoint {q:?}"
        );
        assert!(peak <= c && peak > 0.5 * c, "{peak} {c}");
        checked += 1;
    }
    assert!(checked > 10, "only {checked} keypoints inside the crop");
}

#[test]
fn surreal_source_delivers_frames_with_ground_truth() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/tests/data/surreal");
    let seq =
        source_frames::<SurrealClips>(&SurrealSettings { root, max_frames: Some(2), crop: 128 });
    assert_eq!(seq.frames.len(), 2);
    assert!(seq.frames.iter().all(|s| s.truth.is_some() && s.mask.is_some()));
    assert!(
        seq.frames[0].flow.is_some() && seq.frames[1].flow.is_none(),
        "no flow past the last frame"
    );
    let missing = SurrealSettings { root: "/nonexistent".into(), max_frames: None, crop: 128 };
    let Built::Source(src) = SurrealClips::build(&missing, &ctx(Path::new("."))).unwrap() else {
        panic!()
    };
    let opts = SourceOptions { seed: 1, depth: 5.0, crop: 32, model: None, shard: None };
    assert!(matches!(src.start(opts), Err(GraphError::Io { .. })));
}

#[test]
fn a_video_folder_has_no_ground_truth_port_and_reads_its_frames() {
    assert!(VideoFolder::OUTPUTS.iter().all(|p| p.name != "gt"));
    use mocap_data::generate::{write_sequence, Generator, GeneratorConfig, Preset};
    let dir = temp_dir("video");
    let mut cfg = GeneratorConfig::preset(Preset::SurrealTest).without_noise();
    cfg.num_frames = 2;
    let seq = Generator::new(BodyModel::builtin(), cfg).unwrap().sequence(3, 0).unwrap();
    write_sequence(&dir.join("clip"), &seq).unwrap();
    let got = source_frames::<VideoFolder>(&VideoFolderSettings {
        root: dir.join("clip"),
        crop: Default::default(),
        flow: Default::default(),
        person: None,
        max_frames: None,
    });
    assert_eq!(got.frames.len(), 2);
    assert!(got.frames.iter().all(|s| s.truth.is_none() && s.rgb.is_some()));
}

// ---------------------------------------------------------------------------------------------
// Predictors

#[test]
fn ground_truth_node_outputs_the_truth_and_names_a_frame_without_one() {
    let out = temp_dir("gt");
    let mut n = node::<GroundTruth>(&Empty {}, &out);
    let mut run = Run::new(Mode::Evaluate, &out);
    let d = data();
    let outs = run.forward(n.as_mut(), &[("gt", &d["gt"])]).unwrap();
    let Value::Params(p) = &outs["params"] else { panic!() };
    assert_eq!(p, &truth());
    let Value::Truth(t) = &d["gt"] else { panic!() };
    let mut partial = t.clone();
    partial[1] = None;
    let e = run.forward(n.as_mut(), &[("gt", &Value::Truth(partial))]).unwrap_err();
    assert!(matches!(e, GraphError::Frame { frame: 1, .. }), "{e}");
}

#[test]
fn the_regressor_predicts_per_crop_and_learns_from_a_gradient() {
    let out = temp_dir("regressor");
    let s = RegressorSettings { preset: NetPreset::Tiny, checkpoint: None, rotation: None };
    let mut n = node::<Regressor>(&s, &out);
    assert!(out.join("checkpoints/initial.safetensors").exists());
    let d = data();
    let inputs = [("image", &d["crop"]), ("heatmaps", &d["heatmaps"])];
    let mut eval = Run::new(Mode::Evaluate, &out);
    let Value::Params(before) = &eval.forward(n.as_mut(), &inputs).unwrap()["params"] else {
        panic!()
    };
    assert_eq!(before.len(), 3);
    // An adaptation step with d loss / d focal = 1 lowers every predicted focal length.
    let mut adapt = Run::new(Mode::Adapt, &out);
    adapt.optimizer = Optimizer::Adam(AdamConfig { lr: 1e-2, ..Default::default() });
    adapt.forward(n.as_mut(), &inputs).unwrap();
    let g: Vec<Params> = (0..3).map(|_| Params { focal: 1.0, ..Params::zeros(0.0) }).collect();
    adapt.backward(n.as_mut(), &inputs, [("params", Grad::Params(g))].into_iter().collect());
    let Value::Params(after) = &eval.forward(n.as_mut(), &inputs).unwrap()["params"] else {
        panic!()
    };
    assert!(before.iter().zip(after).all(|(b, a)| a.focal < b.focal), "{before:?} {after:?}");
    // A new sequence restarts from the initial weights.
    n.begin_sequence(0).unwrap();
    let Value::Params(again) = &eval.forward(n.as_mut(), &inputs).unwrap()["params"] else {
        panic!()
    };
    assert_eq!(again, before);
    // Without heat maps there is no network input.
    let e = eval.forward(n.as_mut(), &inputs[..1]).unwrap_err();
    assert!(matches!(e, GraphError::Input { port: "heatmaps", .. }), "{e}");
}

/// A 6D regressor takes a gradient on the rotation matrix straight to its outputs, also for
/// a side-on target (the Euler gimbal); its checkpoint keeps the form.
#[test]
fn a_six_d_regressor_descends_a_rotation_gradient_and_its_checkpoint_keeps_the_form() {
    let out = temp_dir("regressor_6d");
    let six = Some(RotationOutput::SixD);
    let s = RegressorSettings { preset: NetPreset::Tiny, checkpoint: None, rotation: six };
    let mut n = node::<Regressor>(&s, &out);
    let d = data();
    let inputs = [("image", &d["crop"]), ("heatmaps", &d["heatmaps"])];
    let mut eval = Run::new(Mode::Evaluate, &out);
    // loss = -tr(T^T R): minimal where R = T, a body seen side-on (b = pi / 2).
    let target = mocap_camera::euler_to_matrix([std::f32::consts::PI, 1.5707964, 0.0]);
    let alignment = |p: &[Params]| -> Vec<f32> {
        p.iter()
            .map(|p| {
                let r = mocap_camera::euler_to_matrix(p.angles);
                (0..9).map(|k| r[k / 3][k % 3] * target[k / 3][k % 3]).sum()
            })
            .collect()
    };
    let Value::Params(before) = &eval.forward(n.as_mut(), &inputs).unwrap()["params"] else {
        panic!()
    };
    let mut adapt = Run::new(Mode::Adapt, &out);
    adapt.optimizer = Optimizer::Adam(AdamConfig { lr: 1e-2, ..Default::default() });
    for _ in 0..5 {
        adapt.forward(n.as_mut(), &inputs).unwrap();
        let g = Params { rotation_grad: target.map(|row| row.map(|x| -x)), ..Params::zeros(0.0) };
        let grads = [("params", Grad::Params(vec![g; 3]))].into_iter().collect();
        adapt.backward(n.as_mut(), &inputs, grads);
    }
    let Value::Params(after) = &eval.forward(n.as_mut(), &inputs).unwrap()["params"] else {
        panic!()
    };
    let (b, a) = (alignment(before), alignment(after));
    assert!(b.iter().zip(&a).all(|(b, a)| a > b), "{b:?} -> {a:?}");
    // The checkpoint holds the 6D form: loading it as is works, naming another form does not.
    let ck = Some(out.join("checkpoints/initial.safetensors"));
    let load =
        |rotation| RegressorSettings { preset: NetPreset::Tiny, checkpoint: ck.clone(), rotation };
    let kept = out.join("kept");
    assert!(Regressor::build(&load(None), &ctx(&kept)).is_ok());
    assert!(Regressor::build(&load(six), &ctx(&kept)).is_ok());
    let Err(e) = Regressor::build(&load(Some(RotationOutput::Angles)), &ctx(&kept)) else {
        panic!("a form other than the checkpoint's was accepted")
    };
    assert!(e.to_string().contains("rotation: Angles"), "{e}");
}

#[test]
fn free_parameters_start_as_configured_and_descend_only_when_optimising() {
    let out = temp_dir("free");
    let d = data();
    let inputs = [("crop", &d["crop"]), ("gt", &d["gt"])];
    let params = |n: &mut dyn Node, run: &mut Run| -> Vec<Params> {
        match run.forward(n, &inputs).unwrap().remove("params") {
            Some(Value::Params(p)) => p,
            _ => panic!(),
        }
    };
    let mut random =
        node::<FreeParameters>(&FreeParametersSettings { init: FreeInit::Random }, &out);
    random.begin_sequence(9).unwrap();
    let mut run = Run::new(Mode::Optimize, &out);
    let p0 = params(random.as_mut(), &mut run);
    assert_eq!(p0[0].angles[0], std::f32::consts::PI);
    assert!((p0[0].focal - 5.0 * CROP as f32 / (1.25 * 1.7)).abs() < 1e-3, "{}", p0[0].focal);
    assert_eq!(p0[0].angles[1], p0[2].angles[1], "one yaw per sequence");
    let truth = truth();
    let mut gt_r =
        node::<FreeParameters>(&FreeParametersSettings { init: FreeInit::GtRotation }, &out);
    gt_r.begin_sequence(9).unwrap();
    let p = params(gt_r.as_mut(), &mut run);
    assert!(p.iter().zip(&truth).all(|(p, t)| p.angles == t.angles && p.pose == p0[0].pose));
    // A positive gradient on pose[0] lowers it in Optimize, not in Evaluate.
    let g: Vec<Params> = (0..3)
        .map(|_| {
            let mut g = Params::zeros(0.0);
            g.pose[0] = 1.0;
            g
        })
        .collect();
    let grads = || -> Grads { [("params", Grad::Params(g.clone()))].into_iter().collect() };
    let mut eval = Run::new(Mode::Evaluate, &out);
    eval.backward(random.as_mut(), &inputs, grads());
    assert_eq!(params(random.as_mut(), &mut run), p0);
    run.backward(random.as_mut(), &inputs, grads());
    let p1 = params(random.as_mut(), &mut run);
    assert!(
        p1.iter().zip(&p0).all(|(a, b)| (a.pose[0] - (b.pose[0] - 0.01)).abs() < 1e-5),
        "{}",
        p1[0].pose[0]
    );
    // SGD with momentum: the first step moves pose[0] by -lr g, the second by -lr (m g + g).
    let mut sgd = Run::new(Mode::Optimize, &out);
    sgd.optimizer = Optimizer::Sgd(SgdConfig { lr: 0.05, momentum: 0.5 });
    random.begin_sequence(9).unwrap();
    assert_eq!(params(random.as_mut(), &mut sgd), p0);
    sgd.backward(random.as_mut(), &inputs, grads());
    let s1 = params(random.as_mut(), &mut sgd);
    sgd.backward(random.as_mut(), &inputs, grads());
    let s2 = params(random.as_mut(), &mut sgd);
    for ((a, b), c) in s1.iter().zip(&s2).zip(&p0) {
        assert_eq!(a.pose[0], c.pose[0] - 0.05, "{a:?}");
        assert_eq!(b.pose[0], a.pose[0] - 0.05 * (0.5 * 1.0 + 1.0));
        assert_eq!((&b.pose[1..], b.focal), (&c.pose[1..], c.focal), "no gradient, no move");
    }
    // A ground-truth initialisation needs the gt input.
    let mut blind =
        node::<FreeParameters>(&FreeParametersSettings { init: FreeInit::GroundTruth }, &out);
    blind.begin_sequence(1).unwrap();
    let e = run.forward(blind.as_mut(), &inputs[..1]).unwrap_err();
    assert!(matches!(e, GraphError::Input { port: "gt", .. }), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Geometry

#[test]
fn smpl_backward_matches_finite_differences() {
    let out = temp_dir("smpl");
    let mut n = node::<Smpl>(&SmplSettings::default(), &out);
    let mut run = Run::new(Mode::Adapt, &out);
    let params = truth();
    // loss = sum_j w_j . joint_j of the first frame.
    let w = |i: usize| [(0.3 * i as f64).sin(), (0.7 * i as f64).cos(), 0.5];
    let loss = |run: &mut Run, n: &mut dyn Node, p: &[Params]| -> f64 {
        let o = run.forward(n, &[("params", &Value::Params(p.to_vec()))]).unwrap();
        let (per, j) = points3(&o["joints"]);
        (0..per).map(|i| (0..3).map(|k| w(i)[k] * f64::from(j[i][k])).sum::<f64>()).sum()
    };
    loss(&mut run, n.as_mut(), &params);
    let (per, j) = points3(&geometry(&params)["joints"]);
    let gj: Vec<[f32; 3]> =
        (0..j.len()).map(|i| if i < per { w(i).map(|v| v as f32) } else { [0.0; 3] }).collect();
    let p = Value::Params(params.clone());
    let g = run.backward(
        n.as_mut(),
        &[("params", &p)],
        [("joints", Grad::Points3(gj))].into_iter().collect(),
    );
    let Some(Grad::Params(g)) = g.get("params") else { panic!() };
    for k in [0usize, 5, 40] {
        let h = 1e-2;
        let (mut a, mut b) = (params.clone(), params.clone());
        a[0].pose[k] += h;
        b[0].pose[k] -= h;
        let fd = (loss(&mut run, n.as_mut(), &a) - loss(&mut run, n.as_mut(), &b))
            / (2.0 * f64::from(h));
        let an = f64::from(g[0].pose[k]);
        assert!((an - fd).abs() < 2e-3 * fd.abs().max(1.0), "pose[{k}]: {an} vs {fd}");
    }
}

#[test]
fn the_camera_projects_the_truth_onto_the_exact_keypoints() {
    let geo = geometry(&truth());
    let (per, uv) = points2(&geo["joints2d"]);
    let d = data();
    let Value::Keypoints(kps) = &d["keypoints"] else { panic!() };
    let (mut dist, mut n) = (0.0, 0usize);
    for (f, kp) in kps.iter().enumerate() {
        for (i, (p, &c)) in kp.points().iter().zip(kp.confidences()).enumerate().take(24) {
            if c > 0.0 {
                let q = uv[f * per + i];
                dist += f64::from((q[0] - p[0]).hypot(q[1] - p[1]));
                n += 1;
            }
        }
    }
    assert!(n > 30, "{n} confident keypoints");
    let mean = dist / n as f64;
    // The paper camera at the fixed depth is exact up to the body's own depth (module docs of
    // mocap_camera::ground_truth): a few pixels at most.
    assert!(mean < 3.0, "{mean} px");
    assert_eq!(points3(&geo["vertices_cam"]).0, model().num_vertices());
}

#[test]
fn visibility_hides_the_far_side_of_the_body() {
    let out = temp_dir("vis");
    let geo = geometry(&truth());
    let mut n = node::<Visibility>(&Empty {}, &out);
    let mut run = Run::new(Mode::Evaluate, &out);
    let o = run.forward(n.as_mut(), &[("vertices_cam", &geo["vertices_cam"])]).unwrap();
    let Value::Visible { per, data } = &o["visible"] else { panic!() };
    let seen = data[..*per].iter().filter(|&&v| v).count();
    assert!(seen > per / 5 && seen < 4 * per / 5, "{seen} of {per} visible");
}

// ---------------------------------------------------------------------------------------------
// Losses

/// Checks a 2D-point loss: its backward gradient on `port` against central differences.
fn check_point_gradient(
    n: &mut dyn Node,
    port: &'static str,
    others: &[(&'static str, &Value)],
    x: &Value,
    probes: &[(usize, usize)],
    h: f32,
    tol: f64,
) {
    let out = temp_dir("fd");
    let mut run = Run::new(Mode::Adapt, &out);
    let (per, pts) = points2(x);
    let mut inputs = vec![(port, x)];
    inputs.extend_from_slice(others);
    run.forward(n, &inputs).unwrap();
    let g = run.backward(n, &inputs, Grads::new());
    let Some(Grad::Points2(g)) = g.get(port) else { panic!("no gradient on {port}") };
    let g = g.clone();
    let mut f = |p: &[[f32; 2]]| -> f64 {
        let v = Value::Points2 { per, data: p.to_vec() };
        let mut inputs = vec![(port, &v)];
        inputs.extend_from_slice(others);
        let mut run = Run::new(Mode::Adapt, &out);
        loss_of(&run.forward(n, &inputs).unwrap())
    };
    for &(i, k) in probes {
        let fd = fd2(&mut f, &pts, i, k, h);
        let an = f64::from(g[i][k]);
        assert!((an - fd).abs() < tol * fd.abs().max(1.0), "{port}[{i}][{k}]: {an} vs {fd}");
    }
    // The gradient is a descent direction (a step of 0.01 px at the largest component).
    let gmax = g.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
    let t = 0.01 / gmax.max(1e-12);
    let step: Vec<[f32; 2]> =
        pts.iter().zip(&g).map(|(p, g)| [p[0] - t * g[0], p[1] - t * g[1]]).collect();
    let (before, after) = (f(&pts), f(&step));
    assert!(after < before, "{port}: {after} >= {before}");
}

#[test]
fn keypoint_loss_is_zero_on_the_keypoints_and_its_gradient_is_exact() {
    let out = temp_dir("kpt");
    let mut n = node::<KeypointLoss>(&KeypointLossSettings { weight: 2.0 }, &out);
    let d = data();
    let Value::Keypoints(kps) = &d["keypoints"] else { panic!() };
    let exact: Vec<[f32; 2]> = kps.iter().flat_map(|k| k.points().to_vec()).collect();
    let at = Value::Points2 { per: 24, data: exact.clone() };
    let mut run = Run::new(Mode::Evaluate, &out);
    assert_eq!(
        loss_of(
            &run.forward(n.as_mut(), &[("joints2d", &at), ("keypoints", &d["keypoints"])]).unwrap()
        ),
        0.0
    );
    let off = Value::Points2 {
        per: 24,
        data: exact.iter().enumerate().map(|(i, p)| [p[0] + (i % 5) as f32, p[1] - 2.0]).collect(),
    };
    check_point_gradient(
        n.as_mut(),
        "joints2d",
        &[("keypoints", &d["keypoints"])],
        &off,
        &[(0, 0), (7, 1), (30, 0)],
        1e-2,
        1e-3,
    );
}

#[test]
fn segmentation_loss_gradient_is_exact_away_from_ties() {
    let out = temp_dir("seg");
    let s = SegmentationLossSettings {
        weight: 3.0,
        alpha: 0.5,
        scale: 1.0,
        visible_only: false,
        truncate: None,
    };
    let mut n = node::<SegmentationLoss>(&s, &out);
    let d = data();
    let geo = geometry(&truth());
    // The true silhouette shifted by a few pixels: both Chamfer terms are active.
    let (per, uv) = points2(&geo["vertices2d"]);
    let moved = Value::Points2 { per, data: uv.iter().map(|p| [p[0] + 3.3, p[1] - 2.7]).collect() };
    let mut run = Run::new(Mode::Evaluate, &out);
    let shifted =
        loss_of(&run.forward(n.as_mut(), &[("vertices2d", &moved), ("mask", &d["mask"])]).unwrap());
    let exact = loss_of(
        &run.forward(n.as_mut(), &[("vertices2d", &geo["vertices2d"]), ("mask", &d["mask"])])
            .unwrap(),
    );
    assert!(shifted > 2.0 * exact, "{shifted} vs {exact}");
    check_point_gradient(
        n.as_mut(),
        "vertices2d",
        &[("mask", &d["mask"])],
        &moved,
        &[(11, 0), (3000, 1)],
        1e-3,
        2e-2,
    );
}

#[test]
fn motion_loss_vanishes_on_the_flow_and_its_gradient_is_exact() {
    let out = temp_dir("motion");
    let geo = geometry(&truth());
    let (per, uv) = points2(&geo["vertices2d"]);
    // A constant flow field: the loss is zero when frame t + 1 is frame t moved by it.
    let Value::Masks(masks) = &data()["mask"] else { panic!() };
    let (w, h) = (masks[0].as_ref().unwrap().width(), masks[0].as_ref().unwrap().height());
    let flow =
        std::sync::Arc::new(mocap_types::FlowField::new(w, h, vec![[1.5, -0.5]; w * h]).unwrap());
    let flows = Value::Flows(vec![Some(flow.clone()), Some(flow), None]);
    let mut moved = uv.clone();
    for f in 1..3 {
        for i in 0..per {
            moved[f * per + i] =
                [moved[(f - 1) * per + i][0] + 1.5, moved[(f - 1) * per + i][1] - 0.5];
        }
    }
    let visible = Value::Visible { per, data: vec![true; 3 * per] };
    let on_flow = Value::Points2 { per, data: moved.clone() };
    let s = MotionLossSettings { weight: 10.0, flow_gradient: false, penalty: Default::default() };
    let mut n = node::<MotionLoss>(&s, &out);
    let mut run = Run::new(Mode::Evaluate, &out);
    let zero = loss_of(
        &run.forward(
            n.as_mut(),
            &[("vertices2d", &on_flow), ("flow", &flows), ("visible", &visible)],
        )
        .unwrap(),
    );
    assert!(zero.abs() < 1e-4, "{zero}");
    let off = Value::Points2 {
        per,
        data: moved
            .iter()
            .enumerate()
            .map(|(i, p)| [p[0] + 0.3 * ((i % 7) as f32 - 3.0), p[1] + 0.2])
            .collect(),
    };
    check_point_gradient(
        n.as_mut(),
        "vertices2d",
        &[("flow", &flows), ("visible", &visible)],
        &off,
        &[(5, 0), (per + 9, 1)],
        1e-3,
        1e-2,
    );
}

#[test]
fn parameter_supervision_is_zero_at_the_truth_and_its_gradient_is_exact() {
    let out = temp_dir("sup");
    let s = SupervisionSettings {
        pose: 1.0,
        shape: 0.05,
        angles: 1.0,
        translation: 0.1,
        focal: 0.1,
        rotation: RotationLoss::Angles,
    };
    let mut n = node::<ParameterSupervision>(&s, &out);
    let d = data();
    let truth = truth();
    let mut run = Run::new(Mode::Train, &out);
    let at = |run: &mut Run, n: &mut dyn Node, p: &[Params]| supervision_loss(run, n, p, &d["gt"]);
    assert!(at(&mut run, n.as_mut(), &truth).abs() < 1e-10);
    let mut p = truth.clone();
    p.iter_mut().for_each(|p| {
        p.pose[3] += 0.2;
        p.angles[1] -= 0.3;
        p.focal *= 1.2;
    });
    at(&mut run, n.as_mut(), &p);
    let g = run.backward(n.as_mut(), &[], Grads::new());
    let Some(Grad::Params(g)) = g.get("params") else { panic!() };
    let mut check = |name: &str, an: f32, set: &dyn Fn(&mut Params, f32)| {
        check_frame_one(&mut |q| at(&mut run, n.as_mut(), q), &p, name, an, set)
    };
    check("pose[3]", g[1].pose[3], &|p, h| p.pose[3] += h);
    check("angles[1]", g[1].angles[1], &|p, h| p.angles[1] += h);
    // The focal step is 100 h: compare d loss / d (focal / 100).
    check("focal", 100.0 * g[1].focal, &|p, h| p.focal += 100.0 * h);
}

#[test]
fn matrix_rotation_supervision_sees_rotations_not_angles_and_its_gradient_is_exact() {
    let out = temp_dir("sup_matrix");
    let s = SupervisionSettings {
        pose: 1.0,
        shape: 0.05,
        angles: 2.0,
        translation: 0.1,
        focal: 0.1,
        rotation: RotationLoss::Matrix,
    };
    let mut n = node::<ParameterSupervision>(&s, &out);
    let d = data();
    let truth = truth();
    let mut run = Run::new(Mode::Train, &out);
    let at = |run: &mut Run, n: &mut dyn Node, p: &[Params]| supervision_loss(run, n, p, &d["gt"]);
    assert!(at(&mut run, n.as_mut(), &truth).abs() < 1e-10);
    // The same rotations through the other Euler triple (a + pi, pi - b, c + pi): still zero,
    // where the angle regression sees three large differences.
    let pi = std::f32::consts::PI;
    let mut twin = truth.clone();
    twin.iter_mut().for_each(|p| p.angles = [p.angles[0] + pi, pi - p.angles[1], p.angles[2] + pi]);
    assert!(at(&mut run, n.as_mut(), &twin).abs() < 1e-9, "{}", at(&mut run, n.as_mut(), &twin));
    let mut angles = node::<ParameterSupervision>(
        &SupervisionSettings { rotation: RotationLoss::Angles, ..s.clone() },
        &out,
    );
    assert!(at(&mut run, angles.as_mut(), &twin) > 1.0);
    // Off the truth: the rotation term is 2 |R - R_true|^2 and the gradient is exact.
    let mut p = truth.clone();
    p.iter_mut().for_each(|p| {
        p.pose[3] += 0.2;
        p.angles[0] += 0.5;
        p.angles[1] -= 0.3;
    });
    at(&mut run, n.as_mut(), &p);
    let g = run.backward(n.as_mut(), &[], Grads::new());
    let Some(Grad::Params(g)) = g.get("params") else { panic!() };
    // The rotation term's gradient is with respect to the matrix, and only that.
    assert!(g[1].angles == [0.0; 3] && g[1].rotation_grad != [[0.0; 3]; 3], "{:?}", g[1]);
    let g = folded(g, &p);
    let mut check = |name: &str, an: f32, set: &dyn Fn(&mut Params, f32)| {
        check_frame_one(&mut |q| at(&mut run, n.as_mut(), q), &p, name, an, set)
    };
    for k in 0..3 {
        check(&format!("angles[{k}]"), g[1].angles[k], &|p, h| p.angles[k] += h);
    }
    check("pose[3]", g[1].pose[3], &|p, h| p.pose[3] += h);
}

#[test]
fn joint_supervision_through_the_body_and_camera_has_an_exact_gradient() {
    let out = temp_dir("joint_sup");
    let mut smpl = node::<Smpl>(&SmplSettings::default(), &out);
    let mut cam = node::<Camera>(&CameraSettings::default(), &out);
    let mut sup = node::<JointSupervision>(&JointSupervisionSettings { weight: 3.0 }, &out);
    let mut run = Run::new(Mode::Adapt, &out);
    let d = data();
    // params -> body -> camera -> loss, and its gradient chained back by hand.
    let mut eval = |p: &[Params], grad: bool| -> (f64, Option<Vec<Params>>) {
        let pv = Value::Params(p.to_vec());
        let body = run.forward(smpl.as_mut(), &[("params", &pv)]).unwrap();
        let cam_in = [
            ("params", &pv),
            ("crop", &d["crop"]),
            ("vertices", &body["vertices"]),
            ("joints", &body["joints"]),
        ];
        let c = run.forward(cam.as_mut(), &cam_in).unwrap();
        let sup_in = [("joints", &c["joints_cam"]), ("gt", &d["gt"])];
        let loss = loss_of(&run.forward(sup.as_mut(), &sup_in).unwrap());
        if !grad {
            return (loss, None);
        }
        let g = run.backward(sup.as_mut(), &sup_in, Grads::new());
        let gc = run.backward(
            cam.as_mut(),
            &cam_in,
            [("joints_cam", g["joints"].clone())].into_iter().collect(),
        );
        let Some(Grad::Params(mut gp)) = gc.get("params").cloned() else {
            panic!("no camera gradient")
        };
        let gb = run.backward(
            smpl.as_mut(),
            &[("params", &pv)],
            [("joints", gc["joints"].clone())].into_iter().collect(),
        );
        let Some(Grad::Params(gs)) = gb.get("params") else { panic!("no body gradient") };
        for (a, b) in gp.iter_mut().zip(gs) {
            a.pose.iter_mut().zip(&b.pose).for_each(|(x, y)| *x += y);
            (0..3).for_each(|k| a.angles[k] += b.angles[k]);
        }
        (loss, Some(folded(&gp, p)))
    };
    let truth = truth();
    // The truth's body in its camera is the true skeleton, pelvis aligned.
    assert!(eval(&truth, false).0 < 1e-9, "{}", eval(&truth, false).0);
    let mut p = truth.clone();
    p.iter_mut().enumerate().for_each(|(i, p)| {
        p.pose[5] += 0.3;
        p.pose[40] -= 0.2 + 0.01 * i as f32;
        p.angles[1] += 0.4;
        p.angles[2] -= 0.2;
    });
    let (l, g) = eval(&p, true);
    assert!(l > 1e-3, "{l}");
    let g = g.unwrap();
    for (w, k) in [(0usize, 5usize), (0, 40), (1, 0), (1, 1), (1, 2), (2, 0)] {
        let h = 1e-3f32;
        let bump = |q: &mut Params, h: f32| match w {
            0 => q.pose[k] += h,
            1 => q.angles[k] += h,
            _ => q.trans[k] += h,
        };
        let (mut a, mut b) = (p.clone(), p.clone());
        bump(&mut a[1], h);
        bump(&mut b[1], -h);
        let fd = (eval(&a, false).0 - eval(&b, false).0) / (2.0 * f64::from(h));
        let an = f64::from(match w {
            0 => g[1].pose[k],
            1 => g[1].angles[k],
            _ => g[1].trans[k],
        });
        assert!((an - fd).abs() < 5e-3 * fd.abs().max(1e-2), "group {w}[{k}]: {an} vs {fd}");
    }
    // Pelvis aligned: a translation changes nothing.
    assert!(g.iter().all(|q| q.trans.iter().all(|t| t.abs() < 1e-6)));
    assert!(JointSupervision::validate(&JointSupervisionSettings { weight: f32::NAN }).is_err());
}

#[test]
fn pose_prior_value_and_gradient() {
    let out = temp_dir("prior");
    let mut n = node::<PosePrior>(&PosePriorSettings { weight: 0.5 }, &out);
    let mut p = truth();
    p[0].pose[2] = 0.4;
    let v = Value::Params(p.clone());
    let mut run = Run::new(Mode::Adapt, &out);
    let loss = loss_of(&run.forward(n.as_mut(), &[("params", &v)]).unwrap());
    let sum: f64 = p.iter().flat_map(|p| &p.pose).map(|&x| f64::from(x).powi(2)).sum();
    assert!((loss - 0.5 * sum / 3.0).abs() < 1e-9 * loss.max(1.0));
    let g = run.backward(n.as_mut(), &[("params", &v)], Grads::new());
    let Some(Grad::Params(g)) = g.get("params") else { panic!() };
    assert!((g[0].pose[2] - 2.0 * 0.5 * 0.4 / 3.0).abs() < 1e-6);
    assert!(g[0].betas.iter().all(|&b| b == 0.0) && g[0].focal == 0.0);
    assert!(PosePrior::validate(&PosePriorSettings { weight: -1.0 }).is_err());
}

#[test]
fn mixture_pose_prior_prefers_captured_poses_and_its_gradient_is_exact() {
    let out = temp_dir("mixture_prior");
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/tests/data/motion"));
    let mocap = mocap_data::mocap::library::MocapSettings { dir, ..Default::default() };
    let s = PoseMixtureSettings { weight: 0.5, mocap: mocap.clone(), components: 2, fps: 30.0 };
    let mut n = node::<PoseMixturePrior>(&s, &out);
    let mut run = Run::new(Mode::Adapt, &out);
    let at = |run: &mut Run, n: &mut dyn Node, p: &[Params]| {
        loss_of(&run.forward(n, &[("params", &Value::Params(p.to_vec()))]).unwrap())
    };
    // A bent pose near the rest pose against one no capture holds (every joint at 1.2 rad).
    let mut p = truth();
    p.iter_mut().enumerate().for_each(|(i, p)| {
        p.pose.iter_mut().enumerate().for_each(|(k, v)| *v = 0.05 * ((i + k) as f32 * 0.7).sin())
    });
    let mut strange = p.clone();
    strange.iter_mut().for_each(|p| p.pose.iter_mut().for_each(|v| *v = 1.2));
    let (near, far) = (at(&mut run, n.as_mut(), &p), at(&mut run, n.as_mut(), &strange));
    assert!(near >= 0.0 && far > 10.0 * near.max(1.0), "{near} vs {far}");
    at(&mut run, n.as_mut(), &p);
    let g = run.backward(n.as_mut(), &[], Grads::new());
    let Some(Grad::Params(g)) = g.get("params") else { panic!() };
    assert!(g[1].betas.iter().all(|&b| b == 0.0) && g[1].angles == [0.0; 3]);
    for k in [0, 10, 47, 68] {
        let mut loss = |q: &[Params]| at(&mut run, n.as_mut(), q);
        check_frame_one(&mut loss, &p, &format!("pose[{k}]"), g[1].pose[k], &|p, h| p.pose[k] += h);
    }
    // Settings and fits that cannot work say which.
    let bad = PoseMixtureSettings { components: 0, ..s.clone() };
    assert_eq!(PoseMixturePrior::validate(&bad).unwrap_err().field, "components");
    let huge = PoseMixtureSettings { components: 64, fps: 1.0, ..s };
    let mut n = node::<PoseMixturePrior>(&huge, &out);
    let e = run.forward(n.as_mut(), &[("params", &Value::Params(p.clone()))]).unwrap_err();
    assert!(e.to_string().contains("cannot fit 64 components"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Sinks

#[test]
fn metrics_record_zero_error_for_the_truth() {
    let out = temp_dir("metrics");
    let geo = geometry(&truth());
    let mut n = node::<Metrics>(&Empty {}, &out);
    let mut run = Run::new(Mode::Evaluate, &out);
    let d = data();
    run.forward(
        n.as_mut(),
        &[("vertices", &geo["vertices_cam"]), ("joints", &geo["joints_cam"]), ("gt", &d["gt"])],
    )
    .unwrap();
    assert_eq!(run.sinks.frame_errors.len(), 3);
    for (_, _, e) in &run.sinks.frame_errors {
        assert!(e.per_joint_mm < 1.0 && e.surface_mm < 1.0 && e.pa_mpjpe_mm < 1.0, "{e:?}");
    }
}

#[test]
fn writers_write_every_nth_evaluated_frame_and_nothing_while_optimising() {
    let out = temp_dir("writers");
    let geo = geometry(&truth());
    let d = data();
    let mut mesh = node::<MeshWriter>(&WriterSettings { every: 2 }, &out);
    let mut overlay = node::<OverlayWriter>(&WriterSettings { every: 2 }, &out);
    let mut params = node::<ParamWriter>(&Empty {}, &out);
    let p = Value::Params(truth());
    let mesh_in = [("vertices", &geo["vertices_cam"])];
    let overlay_in =
        [("vertices2d", &geo["vertices2d"]), ("crop", &d["crop"]), ("keypoints", &d["keypoints"])];
    let param_in = [("params", &p), ("crop", &d["crop"])];
    let mut adapt = Run::new(Mode::Adapt, &out);
    adapt.forward(mesh.as_mut(), &mesh_in).unwrap();
    adapt.forward(overlay.as_mut(), &overlay_in).unwrap();
    adapt.forward(params.as_mut(), &param_in).unwrap();
    assert!(adapt.sinks.written.is_empty() && adapt.sinks.params.is_empty());
    let mut eval = Run::new(Mode::Evaluate, &out);
    eval.forward(mesh.as_mut(), &mesh_in).unwrap();
    eval.forward(overlay.as_mut(), &overlay_in).unwrap();
    eval.forward(params.as_mut(), &param_in).unwrap();
    params.finish(&mut eval.sinks, model(), 5.0).unwrap();
    let names: Vec<String> = eval
        .sinks
        .written
        .iter()
        .map(|p| p.strip_prefix(&out).unwrap().display().to_string())
        .collect();
    let seq = eval.sinks.seq_name(0);
    for f in [0, 2] {
        assert!(names.contains(&format!("meshes/{seq}_{f:06}.obj")), "{names:?}");
        assert!(names.contains(&format!("overlays/{seq}_{f:06}.png")), "{names:?}");
    }
    assert!(!names.iter().any(|n| n.contains("000001")), "{names:?}");
    assert!(names.contains(&"params/params.json".to_string()), "{names:?}");
    let npz = std::fs::File::open(out.join(format!("params/{seq}.npz"))).unwrap();
    let zip = zip::ZipArchive::new(npz).unwrap();
    let mut keys: Vec<&str> = zip.file_names().collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "betas.npy",
            "body_pose.npy",
            "crop.npy",
            "focal_length.npy",
            "global_orient.npy",
            "transl.npy"
        ]
    );
    let obj = std::fs::read_to_string(out.join(format!("meshes/{seq}_000000.obj"))).unwrap();
    assert_eq!(obj.lines().filter(|l| l.starts_with("v ")).count(), model().num_vertices());
}

// ---------------------------------------------------------------------------------------------
// Remedies against drift and robust forms of the paper's losses (the protocol's candidates)

/// Central finite differences of a loss node's output over `params` against its backward
/// pass, at `probes` (frame, which: 0 pose[k] / 1 angles[k] / 2 trans[k] / 3 focal, k).
fn check_params_gradient(
    n: &mut dyn Node,
    others: &[(&'static str, &Value)],
    p: &[Params],
    probes: &[(usize, usize, usize)],
) {
    let out = temp_dir("fdp");
    let mut run = Run::new(Mode::Adapt, &out);
    let v = Value::Params(p.to_vec());
    let mut inputs = vec![("params", &v)];
    inputs.extend_from_slice(others);
    run.forward(n, &inputs).unwrap();
    let g = run.backward(n, &inputs, Grads::new());
    let Some(Grad::Params(g)) = g.get("params") else { panic!("no gradient on params") };
    let g = folded(g, p);
    let mut f = |q: &[Params]| {
        let v = Value::Params(q.to_vec());
        let mut inputs = vec![("params", &v)];
        inputs.extend_from_slice(others);
        loss_of(&run.forward(n, &inputs).unwrap())
    };
    let bump = |p: &mut Params, w: usize, k: usize, h: f32| match w {
        0 => p.pose[k] += h,
        1 => p.angles[k] += h,
        2 => p.trans[k] += h,
        _ => p.focal += h,
    };
    for &(i, w, k) in probes {
        let h = if w == 3 { 0.05 } else { 1e-3 };
        let (mut a, mut b) = (p.to_vec(), p.to_vec());
        bump(&mut a[i], w, k, h);
        bump(&mut b[i], w, k, -h);
        let fd = (f(&a) - f(&b)) / (2.0 * f64::from(h));
        let an = f64::from(match w {
            0 => g[i].pose[k],
            1 => g[i].angles[k],
            2 => g[i].trans[k],
            _ => g[i].focal,
        });
        assert!(
            (an - fd).abs() < 2e-3 * fd.abs().max(1e-2),
            "frame {i} group {w}[{k}]: {an} vs {fd}"
        );
    }
}

#[test]
fn the_teacher_predicts_as_the_pretrained_network_and_never_changes() {
    let out = temp_dir("teacher");
    let s = RegressorSettings { preset: NetPreset::Tiny, checkpoint: None, rotation: None };
    let mut student = node::<Regressor>(&s, &out);
    let ck = out.join("checkpoints/initial.safetensors");
    let t = drift::TeacherSettings { preset: NetPreset::Tiny, checkpoint: ck };
    let mut teacher = node::<drift::Teacher>(&t, &out);
    let d = data();
    let inputs = [("image", &d["crop"]), ("heatmaps", &d["heatmaps"])];
    let mut eval = Run::new(Mode::Evaluate, &out);
    let Value::Params(s0) = eval.forward(student.as_mut(), &inputs).unwrap()["params"].clone()
    else {
        panic!()
    };
    let mut adapt = Run::new(Mode::Adapt, &out);
    let Value::Params(t0) = adapt.forward(teacher.as_mut(), &inputs).unwrap()["params"].clone()
    else {
        panic!()
    };
    assert_eq!(s0, t0);
    // The student moves; the teacher's predictions stay (cached per frame, frozen weights).
    adapt.optimizer = Optimizer::Adam(AdamConfig { lr: 1e-2, ..Default::default() });
    adapt.forward(student.as_mut(), &inputs).unwrap();
    let g: Vec<Params> = (0..3).map(|_| Params { focal: 1.0, ..Params::zeros(0.0) }).collect();
    adapt.backward(student.as_mut(), &inputs, [("params", Grad::Params(g))].into_iter().collect());
    let Value::Params(s1) = eval.forward(student.as_mut(), &inputs).unwrap()["params"].clone()
    else {
        panic!()
    };
    assert_ne!(s1, s0);
    teacher.begin_sequence(0).unwrap();
    let Value::Params(t1) = adapt.forward(teacher.as_mut(), &inputs).unwrap()["params"].clone()
    else {
        panic!()
    };
    assert_eq!(t1, t0);
    let bad = drift::TeacherSettings { preset: NetPreset::Tiny, checkpoint: out.join("none") };
    assert!(drift::Teacher::build(&bad, &ctx(&out)).is_err());
}

#[test]
fn the_anchor_is_zero_at_its_target_and_its_gradient_is_exact() {
    let out = temp_dir("anchor");
    let s = drift::AnchorSettings {
        weight: 0.7,
        pose: 1.0,
        shape: 0.05,
        angles: 1.0,
        translation: 0.1,
        focal: 0.1,
        rotation: RotationLoss::Angles,
    };
    let mut n = node::<drift::ParameterAnchor>(&s, &out);
    let target = truth();
    let tv = Value::Params(target.clone());
    let mut run = Run::new(Mode::Adapt, &out);
    let at = loss_of(&run.forward(n.as_mut(), &[("params", &tv), ("target", &tv)]).unwrap());
    assert!(at.abs() < 1e-10, "{at}");
    let mut p = target.clone();
    for (i, q) in p.iter_mut().enumerate() {
        q.pose[4] += 0.1 * (i as f32 + 1.0);
        q.angles[0] += 0.2;
        q.trans[1] -= 0.05;
        q.focal *= 1.1;
    }
    check_params_gradient(
        n.as_mut(),
        &[("target", &tv)],
        &p,
        &[(0, 0, 4), (2, 0, 4), (1, 1, 0), (1, 2, 1), (2, 3, 0)],
    );
    // Half the weight, half the loss.
    let pv = Value::Params(p.clone());
    let full = loss_of(&run.forward(n.as_mut(), &[("params", &pv), ("target", &tv)]).unwrap());
    let mut half =
        node::<drift::ParameterAnchor>(&drift::AnchorSettings { weight: 0.35, ..s }, &out);
    let h = loss_of(&run.forward(half.as_mut(), &[("params", &pv), ("target", &tv)]).unwrap());
    assert!((2.0 * h - full).abs() < 1e-9 * full, "{h} {full}");
    // A target of another length is refused.
    let short = Value::Params(target[..2].to_vec());
    assert!(run.forward(n.as_mut(), &[("params", &pv), ("target", &short)]).is_err());
    // The rotation as a matrix: zero for the same rotation under other angles, exact gradient.
    let mut m = node::<drift::ParameterAnchor>(
        &drift::AnchorSettings { rotation: RotationLoss::Matrix, ..s },
        &out,
    );
    let pi = std::f32::consts::PI;
    let mut twin = target.clone();
    twin.iter_mut().for_each(|p| p.angles = [p.angles[0] + pi, pi - p.angles[1], p.angles[2] + pi]);
    let l = loss_of(
        &run.forward(m.as_mut(), &[("params", &Value::Params(twin)), ("target", &tv)]).unwrap(),
    );
    assert!(l.abs() < 1e-9, "{l}");
    check_params_gradient(
        m.as_mut(),
        &[("target", &tv)],
        &p,
        &[(0, 1, 0), (1, 1, 1), (2, 1, 2), (1, 0, 4)],
    );
}

#[test]
fn temporal_smoothness_penalises_change_between_pairs_with_an_exact_gradient() {
    let out = temp_dir("smooth");
    let s = drift::SmoothnessSettings {
        weight: 2.0,
        pose: 1.0,
        angles: 0.5,
        translation: 0.3,
        rotation: RotationLoss::Angles,
    };
    let mut n = node::<drift::TemporalSmoothness>(&s, &out);
    let mut run = Run::new(Mode::Adapt, &out);
    // The same parameters in every frame: no change, no loss.
    let same = Value::Params(vec![truth()[0].clone(); 3]);
    assert_eq!(loss_of(&run.forward(n.as_mut(), &[("params", &same)]).unwrap()), 0.0);
    // Pairs (0, 1), (1, 2): one pose entry changing by 0.1 per frame gives 2 * 0.01 / 2.
    let mut p = vec![truth()[0].clone(); 3];
    p[1].pose[7] += 0.1;
    p[2].pose[7] += 0.2;
    let v = Value::Params(p.clone());
    let l = loss_of(&run.forward(n.as_mut(), &[("params", &v)]).unwrap());
    assert!((l - 2.0 * 0.01).abs() < 1e-6, "{l}");
    // Angles wrap: pi - 0.05 against -pi + 0.05 is a change of 0.1, not 2 pi - 0.1.
    let mut q = p.clone();
    q[0].angles[1] = std::f32::consts::PI - 0.05;
    q[1].angles[1] = -std::f32::consts::PI + 0.05;
    q[2].angles[1] = -std::f32::consts::PI + 0.05;
    let vq = Value::Params(q.clone());
    let lq = loss_of(&run.forward(n.as_mut(), &[("params", &vq)]).unwrap());
    assert!((lq - l - 0.5 * 0.01).abs() < 1e-5, "{lq} {l}");
    for (i, r) in q.iter_mut().enumerate() {
        r.trans[0] += 0.03 * i as f32 * i as f32;
        r.pose[10] -= 0.05 * i as f32;
    }
    check_params_gradient(
        n.as_mut(),
        &[],
        &q,
        &[(0, 0, 7), (1, 0, 7), (2, 0, 10), (1, 1, 1), (2, 2, 0)],
    );
    // The rotation's change as a matrix: the angles' jump at the Euler decomposition (the same
    // rotation under other angles) is no change; the gradient is exact.
    let mut m = node::<drift::TemporalSmoothness>(
        &drift::SmoothnessSettings { rotation: RotationLoss::Matrix, ..s },
        &out,
    );
    let pi = std::f32::consts::PI;
    let mut twin = vec![truth()[0].clone(); 3];
    let a = twin[0].angles;
    twin[1].angles = [a[0] + pi, pi - a[1], a[2] + pi];
    let lt = loss_of(&run.forward(m.as_mut(), &[("params", &Value::Params(twin))]).unwrap());
    assert!(lt.abs() < 1e-9, "{lt}");
    q[1].angles[0] += 0.3;
    q[2].angles[2] -= 0.2;
    check_params_gradient(
        m.as_mut(),
        &[],
        &q,
        &[(0, 1, 0), (1, 1, 0), (1, 1, 1), (2, 1, 2), (2, 0, 10)],
    );
}

#[test]
fn robust_forms_truncate_the_chamfer_and_huber_the_motion() {
    let out = temp_dir("robust");
    let d = data();
    let geo = geometry(&truth());
    let (per, uv) = points2(&geo["vertices2d"]);
    // Far off the mask: the truncated loss is capped and loses most of its gradient.
    let far = Value::Points2 { per, data: uv.iter().map(|p| [p[0] + 40.0, p[1]]).collect() };
    let plain = SegmentationLossSettings {
        weight: 1.0,
        alpha: 0.5,
        scale: 1.0,
        visible_only: false,
        truncate: None,
    };
    let cut = SegmentationLossSettings { truncate: Some(4.0), ..plain.clone() };
    let mut a = node::<SegmentationLoss>(&plain, &out);
    let mut b = node::<SegmentationLoss>(&cut, &out);
    let mut run = Run::new(Mode::Adapt, &out);
    let la =
        loss_of(&run.forward(a.as_mut(), &[("vertices2d", &far), ("mask", &d["mask"])]).unwrap());
    let lb =
        loss_of(&run.forward(b.as_mut(), &[("vertices2d", &far), ("mask", &d["mask"])]).unwrap());
    assert!(lb <= 16.0 + 1e-9 && la > 4.0 * lb, "{la} {lb}");
    // Near the mask, within the cap, the truncated loss has the plain loss's exact gradient.
    let near = Value::Points2 { per, data: uv.iter().map(|p| [p[0] + 1.3, p[1] - 0.7]).collect() };
    check_point_gradient(
        b.as_mut(),
        "vertices2d",
        &[("mask", &d["mask"])],
        &near,
        &[(11, 0), (3000, 1)],
        1e-3,
        2e-2,
    );
    assert!(SegmentationLoss::validate(&SegmentationLossSettings { truncate: Some(0.0), ..plain })
        .is_err());

    // Huber motion: finite-difference check through the node.
    let Value::Masks(masks) = &d["mask"] else { panic!() };
    let (w, h) = (masks[0].as_ref().unwrap().width(), masks[0].as_ref().unwrap().height());
    let flow =
        std::sync::Arc::new(mocap_types::FlowField::new(w, h, vec![[1.5, -0.5]; w * h]).unwrap());
    let flows = Value::Flows(vec![Some(flow.clone()), Some(flow), None]);
    let visible = Value::Visible { per, data: vec![true; 3 * per] };
    let moved = Value::Points2 {
        per,
        data: uv
            .iter()
            .enumerate()
            .map(|(i, p)| [p[0] + 0.4 * ((i % 9) as f32 - 4.0), p[1] + 0.3])
            .collect(),
    };
    let s = MotionLossSettings {
        weight: 2.0,
        flow_gradient: false,
        penalty: losses::MotionPenalty::Huber(1.0),
    };
    let mut m = node::<MotionLoss>(&s, &out);
    check_point_gradient(
        m.as_mut(),
        "vertices2d",
        &[("flow", &flows), ("visible", &visible)],
        &moved,
        &[(5, 0), (per + 9, 1), (per + 400, 0)],
        1e-3,
        1e-2,
    );
    assert!(MotionLoss::validate(&MotionLossSettings {
        penalty: losses::MotionPenalty::Huber(-1.0),
        ..s
    })
    .is_err());
}
