//! Whole-network tests: gradients against finite differences of an f64 reference, training,
//! frozen statistics, errors.

use std::collections::HashMap;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::*;
use crate::kernels::{reference, ConvGeom};
use crate::{AngleForm, InputSpec, NetError, Preset};

fn tiny(seed: u64) -> Regressor {
    let mut cfg = NetConfig::new(Preset::Tiny);
    cfg.input = InputSpec { rgb: true, heatmaps: 2, size: 32 };
    cfg.output.angles = AngleForm::SinCos;
    cfg.seed = seed;
    Regressor::new(cfg).unwrap()
}

fn images(net: &Regressor, b: usize, seed: u64) -> Vec<f32> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..b * net.config().input.sample_len()).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
}

/// The whole network in f64 from named parameter values (batch statistics).
fn reference_forward(
    net: &Regressor,
    p: &HashMap<String, Vec<f64>>,
    x: &[f64],
    b: usize,
) -> Vec<f64> {
    let cfg = net.config();
    let (mut h, mut c) = (cfg.input.size, cfg.input.channels());
    let mut x = x.to_vec();
    let mut width = cfg.preset.base_width();
    for blk in 1..=5 {
        for (kind, k, s) in [("down", 5, 2), ("same", 3, 1)] {
            let name = format!("block{blk}.{kind}");
            let g = ConvGeom { batch: b, h, w: h, ci: c, co: width, k, s };
            let y = reference::conv(&g, &x, &p[&format!("{name}.weight")]);
            x = reference::bn_lrelu(
                g.out_rows(),
                width,
                &y,
                &p[&format!("{name}.bn.gamma")],
                &p[&format!("{name}.bn.beta")],
                None,
                cfg.bn_eps as f64,
                cfg.leaky_slope as f64,
            );
            h = g.ho();
            c = width;
        }
        width *= 2;
    }
    let f = cfg.preset.hidden();
    let i = h * h * c;
    let slope = Some(cfg.leaky_slope as f64);
    let x = reference::dense(b, i, f, &x, &p["fc1.weight"], &p["fc1.bias"], slope);
    let x = reference::dense(b, f, f, &x, &p["fc2.weight"], &p["fc2.bias"], slope);
    let o = net.num_raw_outputs();
    reference::dense(b, f, o, &x, &p["out.weight"], &p["out.bias"], None)
}

#[test]
fn whole_network_gradients_match_finite_differences() {
    let mut net = tiny(7);
    let b = 3;
    let imgs = images(&net, b, 8);
    let (_, x) = net.input(&imgs).unwrap();
    let x64: Vec<f64> = x.iter().map(|v| *v as f64).collect();
    let params: HashMap<String, Vec<f64>> = net
        .params()
        .into_iter()
        .map(|(n, p)| (n, p.values().iter().map(|v| *v as f64).collect()))
        .collect();
    let mut rng = StdRng::seed_from_u64(9);
    let n_out = net.num_raw_outputs();
    let g: Vec<f32> = (0..b * n_out).map(|_| rng.gen_range(-1.0f32..1.0)).collect();
    let fwd = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
    // The f32 tape forward agrees with the f64 reference.
    let raw_ref = reference_forward(&net, &params, &x64, b);
    for (a, r) in fwd.raw().iter().zip(&raw_ref) {
        assert!((*a as f64 - r).abs() < 1e-4 * (1.0 + r.abs()), "{a} vs {r}");
    }
    net.raw_gradients(fwd, g.clone()).unwrap();
    let loss = |p: &HashMap<String, Vec<f64>>| -> f64 {
        reference_forward(&net, p, &x64, b).iter().zip(&g).map(|(o, gg)| o * *gg as f64).sum()
    };
    let mut checked = 0;
    for (name, p) in net.params() {
        let analytic = p.grad();
        let len = analytic.len();
        let scale = analytic.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
        for _ in 0..6 {
            let i = rng.gen_range(0..len);
            let h = 1e-5;
            let mut a = params.clone();
            a.get_mut(&name).unwrap()[i] += h;
            let mut m = params.clone();
            m.get_mut(&name).unwrap()[i] -= h;
            let fd = (loss(&a) - loss(&m)) / (2.0 * h);
            let err = (fd - analytic[i] as f64).abs();
            assert!(
                err <= 2e-3 * scale.max(1e-3) + 1e-4 * fd.abs(),
                "{name}[{i}]: analytic {} fd {fd} (tensor max {scale})",
                analytic[i]
            );
            checked += 1;
        }
    }
    assert!(checked >= 6 * 33, "checked {checked}");
}

#[test]
fn supervised_training_loss_falls() {
    let mut net = tiny(1);
    let b = 8;
    let imgs = images(&net, b, 2);
    let mut rng = StdRng::seed_from_u64(3);
    let targets: Vec<Prediction> = (0..b)
        .map(|_| {
            let mut t = Prediction::zeros(rng.gen_range(400.0..600.0));
            t.pose.iter_mut().for_each(|v| *v = rng.gen_range(-0.5..0.5));
            t.betas.iter_mut().for_each(|v| *v = rng.gen_range(-1.0..1.0));
            t.angles = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.1];
            t.trans = [rng.gen_range(-0.2..0.2), rng.gen_range(-0.2..0.2)];
            t
        })
        .collect();
    let adam = AdamConfig { lr: 3e-3, ..AdamConfig::default() };
    let w = SupervisionWeights::default();
    let first = net.supervised_step(&imgs, &targets, &w, &adam).unwrap();
    let mut last = first;
    for _ in 0..60 {
        last = net.supervised_step(&imgs, &targets, &w, &adam).unwrap();
    }
    assert!(last < 0.3 * first, "loss {first} -> {last}");
    assert_eq!(net.adam_step(), 61);
}

#[test]
fn frozen_bn_uses_running_statistics_and_matches_inference() {
    let mut net = tiny(4);
    let imgs = images(&net, 2, 5);
    // Move the running statistics away from their initial values.
    for _ in 0..3 {
        net.forward_train(&imgs, BnMode::BatchStats).unwrap();
    }
    let buffers: Vec<Vec<f32>> = net.buffers().into_iter().map(|(_, b)| b.to_vec()).collect();
    let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
    let after: Vec<Vec<f32>> = net.buffers().into_iter().map(|(_, b)| b.to_vec()).collect();
    assert_eq!(buffers, after, "frozen mode must not update running statistics");
    assert_eq!(fwd.raw(), &net.infer_raw(&imgs).unwrap()[..]);
    // A batch-1 frozen adaptation step works where batch statistics are undefined.
    let one = &imgs[..net.config().input.sample_len()];
    let fwd = net.forward_train(one, BnMode::Frozen).unwrap();
    let g = vec![0.1f32; net.num_raw_outputs()];
    net.apply_raw_gradients(fwd, g, AdamConfig::default()).unwrap();
    match net.forward_train(one, BnMode::BatchStats) {
        Err(NetError::BatchNormSingleValue { layer, batch, .. }) => {
            assert_eq!(batch, 1);
            assert!(layer.starts_with("block5"), "{layer}");
        }
        other => panic!("expected BatchNormSingleValue, got {other:?}"),
    }
}

#[test]
fn external_gradient_step_moves_outputs_downhill() {
    let mut net = tiny(11);
    let imgs = images(&net, 4, 12);
    // Loss = sum of focal lengths: its gradient is 1 on every focal, 0 elsewhere.
    let before: f32 = net.infer(&imgs).unwrap().iter().map(|p| p.focal).sum();
    for _ in 0..5 {
        let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
        let grads: Vec<PredictionGrad> =
            fwd.predictions().iter().map(|_| Prediction::zeros(1.0)).collect();
        net.apply_gradients(fwd, &grads, AdamConfig { lr: 1e-3, ..Default::default() }).unwrap();
    }
    let after: f32 = net.infer(&imgs).unwrap().iter().map(|p| p.focal).sum();
    assert!(after < before, "{before} -> {after}");
}

#[test]
fn regressor_is_send_and_sync_and_config_parses_from_json_with_defaults() {
    fn check<T: Send + Sync>() {}
    check::<Regressor>();
    let cfg: NetConfig =
        serde_json::from_str(r#"{"preset": "light", "input": {"heatmaps": 0}}"#).unwrap();
    assert_eq!(cfg.preset, Preset::Light);
    assert_eq!(cfg.input, InputSpec { rgb: true, heatmaps: 0, size: 128 });
    assert_eq!(cfg.leaky_slope, 0.05);
    assert!(serde_json::from_str::<NetConfig>(r#"{"presett": "light"}"#).is_err());
}

#[test]
fn planar_input_is_transposed_to_nhwc() {
    let net = tiny(0);
    let (c, s) = (net.config().input.channels(), net.config().input.size);
    let mut img = vec![0.0f32; c * s * s];
    // Channel 2, row 5, column 7.
    img[(2 * s + 5) * s + 7] = 1.0;
    let (b, x) = net.input(&img).unwrap();
    assert_eq!(b, 1);
    let hot: Vec<usize> = (0..x.len()).filter(|&i| x[i] != 0.0).collect();
    assert_eq!(hot, vec![(5 * s + 7) * c + 2]);
}

#[test]
fn errors_are_reported() {
    let mut net = tiny(0);
    let other = tiny(0);
    assert!(matches!(net.infer(&[0.0; 5]), Err(NetError::InputLength { got: 5, .. })));
    let mut bad = images(&net, 2, 1);
    bad[3] = f32::NAN;
    assert!(matches!(net.infer(&bad), Err(NetError::NonFinite { .. })));
    let imgs = images(&net, 2, 1);
    let fwd = other.infer_raw(&imgs).map(|_| ()).and(Ok(()));
    assert!(fwd.is_ok());
    let mut other = other;
    let f = other.forward_train(&imgs, BnMode::BatchStats).unwrap();
    let g = vec![0.0; 2 * net.num_raw_outputs()];
    assert!(matches!(
        net.apply_raw_gradients(f, g.clone(), AdamConfig::default()),
        Err(NetError::ForeignForward)
    ));
    let f = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
    assert!(matches!(
        net.apply_raw_gradients(f, vec![0.0; 3], AdamConfig::default()),
        Err(NetError::GradientLength { got: 3, .. })
    ));
    let f = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
    let mut gn = g.clone();
    gn[1] = f32::INFINITY;
    assert!(matches!(
        net.apply_raw_gradients(f, gn, AdamConfig::default()),
        Err(NetError::NonFinite { .. })
    ));
    let f = net.forward_train(&imgs, BnMode::BatchStats).unwrap();
    let bad_adam = AdamConfig { lr: f32::NAN, ..Default::default() };
    assert!(matches!(net.apply_raw_gradients(f, g, bad_adam), Err(NetError::Config { .. })));
    let mut cfg = *net.config();
    cfg.input.size = 100;
    assert!(matches!(Regressor::new(cfg), Err(NetError::Config { field: "input.size", .. })));
    assert!("huge".parse::<Preset>().is_err());
    assert_eq!("light".parse::<Preset>().unwrap(), Preset::Light);
}

/// Upstream gradients for `b` samples of `net` (seeded, both signs).
fn upstream(net: &Regressor, b: usize, seed: u64) -> Vec<f32> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..b * net.num_raw_outputs()).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
}

/// Values and the gradient the net computes for `d_raw` (frozen statistics, so the forward is a
/// function of the weights alone), per parameter.
fn values_and_grads(net: &mut Regressor, imgs: &[f32], d_raw: &[f32]) -> Vec<(Vec<f32>, Vec<f32>)> {
    let fwd = net.forward_train(imgs, BnMode::Frozen).unwrap();
    net.raw_gradients(fwd, d_raw.to_vec()).unwrap();
    net.params().iter().map(|(_, p)| (p.values().to_vec(), p.grad())).collect()
}

fn values(net: &Regressor) -> Vec<Vec<f32>> {
    net.params().iter().map(|(_, p)| p.values().to_vec()).collect()
}

#[test]
fn sgd_without_momentum_moves_every_weight_by_minus_lr_times_its_gradient() {
    let mut net = tiny(21);
    let imgs = images(&net, 2, 22);
    let d_raw = upstream(&net, 2, 23);
    let before = values_and_grads(&mut net, &imgs, &d_raw);
    // A large rate, so that even the early layers' small gradients move their weights by more
    // than a rounding step (the check below is then not met by weights that stay put).
    let sgd = crate::SgdConfig { lr: 0.75, momentum: 0.0 };
    let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
    net.apply_raw_gradients(fwd, d_raw, sgd).unwrap();
    assert_eq!((net.adam_step(), net.optimizer_state()), (1, Some("sgd")));
    let (mut moved, mut total) = (0, 0);
    for (((name, _), (p0, g)), p1) in net.params().iter().zip(&before).zip(values(&net)) {
        assert!(g.iter().any(|v| *v != 0.0), "{name}: no gradient reached it");
        for i in 0..p0.len() {
            assert_eq!(p1[i], p0[i] - 0.75 * g[i], "{name}[{i}]");
            if g[i] != 0.0 {
                moved += usize::from(p1[i] != p0[i]);
                total += 1;
            }
        }
    }
    // (The last blocks' 5x5 kernels see 2 x 2 maps: their outer taps get no gradient.)
    assert!(moved * 20 > total * 19, "only {moved} of {total} weights with a gradient moved");
}

#[test]
fn sgd_momentum_accumulates_the_velocity_and_reset_clears_it() {
    let mut net = tiny(31);
    let imgs = images(&net, 2, 32);
    let heavy = crate::SgdConfig { lr: 0.02, momentum: 0.9 };
    let step = |net: &mut Regressor, seed: u64| {
        let d_raw = upstream(net, 2, seed);
        let before = values_and_grads(net, &imgs, &d_raw);
        let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
        net.apply_raw_gradients(fwd, d_raw, heavy).unwrap();
        before
    };
    // Step 1 from a zero velocity: u1 = g1. Step 2: u2 = 0.9 u1 + g2, p2 = p1 - lr u2.
    let s1 = step(&mut net, 33);
    let s2 = step(&mut net, 34);
    for (((name, _), (_, g1)), ((p1, g2), p2)) in
        net.params().iter().zip(&s1).zip(s2.iter().zip(values(&net)))
    {
        for i in 0..p1.len() {
            let u2 = 0.9 * g1[i] + g2[i];
            assert_eq!(p2[i], p1[i] - 0.02 * u2, "{name}[{i}]");
        }
    }
    // After a reset the velocity is zero again: the next step is -lr g.
    net.reset_optimizer();
    let s3 = step(&mut net, 35);
    for (((name, _), (p0, g)), p1) in net.params().iter().zip(&s3).zip(values(&net)) {
        for i in 0..p0.len() {
            assert_eq!(p1[i], p0[i] - 0.02 * g[i], "{name}[{i}]");
        }
    }
}

#[test]
fn switching_update_rule_needs_a_reset_and_sgd_state_is_not_saved_as_adam() {
    let mut net = tiny(41);
    let imgs = images(&net, 2, 42);
    let g = upstream(&net, 2, 43);
    let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
    net.apply_raw_gradients(fwd, g.clone(), crate::SgdConfig::default()).unwrap();
    let held = values(&net);
    let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
    match net.apply_raw_gradients(fwd, g.clone(), AdamConfig::default()) {
        Err(NetError::Config { field: "optimizer", message }) => {
            assert!(message.contains("reset_optimizer"), "{message}")
        }
        other => panic!("expected an optimizer error, got {other:?}"),
    }
    assert_eq!(values(&net), held, "a refused step changed the weights");
    match net.checkpoint_bytes(true, &[]) {
        Err(NetError::Checkpoint { message, .. }) => assert!(message.contains("SGD"), "{message}"),
        other => panic!("expected a refusal, got {:?}", other.map(|b| b.len())),
    }
    assert!(net.checkpoint_bytes(false, &[]).is_ok());
    net.reset_optimizer();
    assert_eq!(net.optimizer_state(), None);
    let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
    net.apply_raw_gradients(fwd, g, AdamConfig::default()).unwrap();
    assert_eq!(net.optimizer_state(), Some("adam"));
    assert!(net.checkpoint_bytes(true, &[]).is_ok());
}

#[test]
fn sgd_settings_are_checked_by_field() {
    let field = |s: crate::SgdConfig| match s.validate() {
        Err(NetError::Config { field, .. }) => Some(field),
        _ => None,
    };
    for m in [-0.1, 1.0, 1.5, f32::NAN, f32::INFINITY] {
        assert_eq!(field(crate::SgdConfig { lr: 0.1, momentum: m }), Some("sgd.momentum"), "{m}");
    }
    for lr in [-1.0, f32::NAN, f32::INFINITY] {
        assert_eq!(field(crate::SgdConfig { lr, momentum: 0.0 }), Some("sgd.lr"), "{lr}");
    }
    assert_eq!(field(crate::SgdConfig { lr: 0.1, momentum: 0.99 }), None);
    let mut net = tiny(0);
    let imgs = images(&net, 2, 1);
    let fwd = net.forward_train(&imgs, BnMode::Frozen).unwrap();
    let bad = crate::SgdConfig { lr: 0.1, momentum: 1.0 };
    let g = upstream(&net, 2, 2);
    assert!(matches!(
        net.apply_raw_gradients(fwd, g, bad),
        Err(NetError::Config { field: "sgd.momentum", .. })
    ));
    assert_eq!(net.adam_step(), 0);
    let (mut p, mut u) = (vec![0.0f32; 3], vec![0.0f32; 2]);
    assert!(matches!(
        crate::SgdConfig::default().step(&mut p, &[1.0; 3], &mut u),
        Err(NetError::GradientLength { got: 2, expected: 3 })
    ));
}
