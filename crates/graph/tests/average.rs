//! `graph-run average`: the command writes what `Regressor::average` computes, and a bad input
//! fails with the file named and nothing written.

#![allow(clippy::unwrap_used)]

use mocap_net::{NetConfig, Preset, Regressor};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_graph-run");

#[test]
fn the_command_writes_the_mean_and_names_a_bad_file() {
    let dir = std::env::temp_dir().join(format!("mocap-graph-average-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let paths: Vec<_> = (1..=2u64)
        .map(|seed| {
            let p = dir.join(format!("s{seed}.safetensors"));
            Regressor::new(NetConfig { seed, ..NetConfig::new(Preset::Tiny) })
                .unwrap()
                .save(&p)
                .unwrap();
            p
        })
        .collect();
    let out = dir.join("mean.safetensors");
    let run =
        Command::new(BIN).arg("average").arg("--out").arg(&out).args(&paths).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let written = Regressor::load(&out).unwrap();
    let direct = Regressor::average(&paths).unwrap();
    let size = written.config().input.sample_len();
    let img: Vec<f32> = (0..size).map(|i| (i % 17) as f32 / 17.0).collect();
    assert_eq!(written.infer_raw(&img).unwrap(), direct.infer_raw(&img).unwrap());
    assert_ne!(
        written.infer_raw(&img).unwrap(),
        Regressor::load(&paths[0]).unwrap().infer_raw(&img).unwrap(),
        "the mean of two different networks equals one of them"
    );

    let missing = dir.join("missing.safetensors");
    let bad = dir.join("bad_mean.safetensors");
    let run = Command::new(BIN)
        .arg("average")
        .arg("--out")
        .arg(&bad)
        .arg(&paths[0])
        .arg(&missing)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("missing.safetensors"), "{err}");
    assert!(!bad.exists(), "a failed average wrote its output");
    std::fs::remove_dir_all(&dir).unwrap();
}
