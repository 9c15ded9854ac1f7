//! Checkpoints: bit-exact round trip, wrong preset / settings, malformed files.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use mocap_net::{
    read_config, AdamConfig, BnMode, InputSpec, NetConfig, NetError, Prediction, Preset, Regressor,
    SupervisionWeights,
};

fn tiny_cfg() -> NetConfig {
    let mut cfg = NetConfig::new(Preset::Tiny);
    cfg.input = InputSpec { rgb: true, heatmaps: 1, size: 32 };
    cfg
}

fn images(cfg: &NetConfig, b: usize) -> Vec<f32> {
    (0..b * cfg.input.sample_len()).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect()
}

/// A fresh directory per test (tests run in parallel).
fn dir(test: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-net-ck-{}-{test}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn save_load_round_trip_is_bit_exact() {
    let cfg = tiny_cfg();
    let mut net = Regressor::new(cfg).unwrap();
    let imgs = images(&cfg, 4);
    // Train a little so weights and running statistics differ from the initialisation.
    let targets = vec![Prediction::zeros(450.0); 4];
    for _ in 0..3 {
        net.supervised_step(
            &imgs,
            &targets,
            &SupervisionWeights::default(),
            &AdamConfig::default(),
        )
        .unwrap();
    }
    let path = dir("round_trip").join("tiny.safetensors");
    net.save(&path).unwrap();
    let leftovers: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary file left behind");
    assert_eq!(read_config(&path).unwrap(), cfg);

    let loaded = Regressor::load(&path).unwrap();
    let a = net.infer_raw(&imgs).unwrap();
    let b = loaded.infer_raw(&imgs).unwrap();
    assert_eq!(
        a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    // The loaded network saves a checkpoint that loads into a fresh network identically.
    let path2 = path.with_file_name("tiny2.safetensors");
    loaded.save(&path2).unwrap();
    let mut fresh = Regressor::new(cfg).unwrap();
    fresh.load_weights(&path2).unwrap();
    assert_eq!(fresh.infer_raw(&imgs).unwrap(), a);
    // Training mode works after loading.
    let fwd = fresh.forward_train(&imgs, BnMode::BatchStats).unwrap();
    assert_eq!(fwd.predictions().len(), 4);
}

/// Raw outputs as bits, for exact comparisons.
fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_resumed_run_continues_exactly_where_it_stopped() {
    let cfg = tiny_cfg();
    let imgs = images(&cfg, 4);
    let mut targets = vec![Prediction::zeros(450.0); 4];
    targets[1].pose.iter_mut().for_each(|v| *v = 0.2);
    let step = |net: &mut Regressor| {
        let (w, adam) = (SupervisionWeights::default(), AdamConfig::default());
        net.supervised_step(&imgs, &targets, &w, &adam).unwrap()
    };
    // Uninterrupted: five steps.
    let mut whole = Regressor::new(cfg).unwrap();
    let losses: Vec<f64> = (0..5).map(|_| step(&mut whole)).collect();
    // Interrupted after two steps, resumed in a fresh network for the other three.
    let mut first = Regressor::new(cfg).unwrap();
    for _ in 0..2 {
        step(&mut first);
    }
    let d = dir("resume");
    let (plain, full) = (d.join("plain.safetensors"), d.join("full.safetensors"));
    first.save(&plain).unwrap();
    first.save_resumable(&full).unwrap();
    let mut resumed = Regressor::new(cfg).unwrap();
    resumed.resume(&full).unwrap();
    assert_eq!(resumed.adam_step(), 2);
    let later: Vec<f64> = (0..3).map(|_| step(&mut resumed)).collect();
    assert_eq!(later, losses[2..], "losses after the resume");
    assert_eq!(bits(&resumed.infer_raw(&imgs).unwrap()), bits(&whole.infer_raw(&imgs).unwrap()));
    // Weights alone (or `load` of a resumable file) restart the optimiser: a different run.
    let mut restarted = Regressor::load(&full).unwrap();
    assert_eq!(restarted.adam_step(), 0);
    assert_eq!(step(&mut restarted), losses[2], "same weights, same loss");
    assert_ne!(step(&mut restarted), losses[3], "a fresh optimiser takes another step");
    // Resuming from a checkpoint without optimiser state is an error that changes nothing.
    let before = bits(&resumed.infer_raw(&imgs).unwrap());
    let err = resumed.resume(&plain).unwrap_err();
    assert!(matches!(err, NetError::NoOptimizerState { .. }), "{err}");
    assert!(err.to_string().contains("no optimiser state"), "{err}");
    assert_eq!(bits(&resumed.infer_raw(&imgs).unwrap()), before);
}

#[test]
fn wrong_preset_or_settings_is_a_clear_error() {
    let cfg = tiny_cfg();
    let net = Regressor::new(cfg).unwrap();
    let path = dir("wrong_preset").join("tiny_for_light.safetensors");
    net.save(&path).unwrap();
    let mut light_cfg = NetConfig::new(Preset::Light);
    light_cfg.input = cfg.input;
    let mut light = Regressor::new(light_cfg).unwrap();
    let err = light.load_weights(&path).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("preset `tiny`") && msg.contains("preset `light`"), "{msg}");

    let mut other_input = cfg;
    other_input.input.heatmaps = 5;
    let mut other = Regressor::new(other_input).unwrap();
    let msg = other.load_weights(&path).unwrap_err().to_string();
    assert!(msg.contains("input/output settings differ"), "{msg}");
}

#[test]
fn malformed_files_are_errors() {
    let d = dir("malformed");
    let junk = d.join("junk.safetensors");
    std::fs::write(&junk, b"definitely not safetensors").unwrap();
    assert!(matches!(Regressor::load(&junk), Err(NetError::Checkpoint { .. })));
    let missing = d.join("missing.safetensors");
    assert!(matches!(Regressor::load(&missing), Err(NetError::Io { .. })));
    // A valid safetensors file without our metadata.
    let bytes =
        safetensors::serialize(Vec::<(String, safetensors::tensor::TensorView)>::new(), None)
            .unwrap();
    let bare = d.join("bare.safetensors");
    std::fs::write(&bare, bytes).unwrap();
    let msg = Regressor::load(&bare).unwrap_err().to_string();
    assert!(msg.contains("metadata"), "{msg}");
    // Truncated checkpoint.
    let net = Regressor::new(tiny_cfg()).unwrap();
    let good = d.join("good.safetensors");
    net.save(&good).unwrap();
    let full = std::fs::read(&good).unwrap();
    let cut = d.join("cut.safetensors");
    std::fs::write(&cut, &full[..full.len() / 2]).unwrap();
    assert!(Regressor::load(&cut).is_err());
}

/// Every tensor of a checkpoint file, by name.
fn tensors(path: &std::path::Path) -> std::collections::BTreeMap<String, Vec<f32>> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, t)| {
            let v = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            (name, v)
        })
        .collect()
}

#[test]
fn averaged_checkpoints_hold_the_mean_of_every_weight_and_running_statistic() {
    let cfg = tiny_cfg();
    let imgs = images(&cfg, 4);
    let d = dir("average");
    let mut paths = Vec::new();
    for (k, seed) in [3u64, 5, 8].into_iter().enumerate() {
        // Different initialisations and a few steps each: weights and BatchNorm statistics differ.
        let mut net = Regressor::new(NetConfig { seed, ..cfg }).unwrap();
        let targets = vec![Prediction::zeros(400.0 + 50.0 * k as f32); 4];
        for _ in 0..2 {
            let adam = AdamConfig::default();
            net.supervised_step(&imgs, &targets, &SupervisionWeights::default(), &adam).unwrap();
        }
        let path = d.join(format!("n{k}.safetensors"));
        net.save(&path).unwrap();
        paths.push(path);
    }
    let mean = Regressor::average(&paths).unwrap();
    assert_eq!(mean.adam_step(), 0, "the average starts a fresh optimiser");
    let out = d.join("mean.safetensors");
    mean.save(&out).unwrap();
    let inputs: Vec<_> = paths.iter().map(|p| tensors(p)).collect();
    let got = tensors(&out);
    assert_eq!(got.len(), inputs[0].len());
    let mut moved = 0;
    for (name, v) in &got {
        for (i, &x) in v.iter().enumerate() {
            let xs: Vec<f64> = inputs.iter().map(|t| t[name][i] as f64).collect();
            let want = (xs.iter().sum::<f64>() / 3.0) as f32;
            assert_eq!(x.to_bits(), want.to_bits(), "{name}[{i}]: {x} vs {want}");
            moved += usize::from(xs[0] != xs[1]);
        }
    }
    assert!(
        moved > 1000,
        "the inputs barely differ ({moved} values): the test would not see a wrong mean"
    );
    assert!(got.keys().any(|k| k.contains("running_var")), "{:?}", got.keys().collect::<Vec<_>>());
    // One file averages to itself, bit for bit.
    let one = Regressor::average(&paths[..1]).unwrap();
    let a = Regressor::load(&paths[0]).unwrap();
    assert_eq!(bits(&one.infer_raw(&imgs).unwrap()), bits(&a.infer_raw(&imgs).unwrap()));
}

#[test]
fn averaging_nothing_or_different_networks_is_a_clear_error() {
    let none: [&std::path::Path; 0] = [];
    let msg = Regressor::average(&none).unwrap_err().to_string();
    assert!(msg.contains("at least one checkpoint"), "{msg}");
    let d = dir("average_wrong");
    let tiny = d.join("tiny.safetensors");
    Regressor::new(tiny_cfg()).unwrap().save(&tiny).unwrap();
    let other = d.join("other_input.safetensors");
    let mut cfg = tiny_cfg();
    cfg.input.heatmaps = 5;
    Regressor::new(cfg).unwrap().save(&other).unwrap();
    let msg = Regressor::average(&[&tiny, &other]).unwrap_err().to_string();
    assert!(msg.contains("other_input.safetensors") && msg.contains("differ"), "{msg}");
}
