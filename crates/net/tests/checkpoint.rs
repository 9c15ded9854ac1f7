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
