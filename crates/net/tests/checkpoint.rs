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
