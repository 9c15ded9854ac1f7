//! Hostile checkpoints: mutated safetensors files never panic; headers and metadata claiming
//! huge sizes are refused before anything is allocated; identical networks save identical
//! files (the metadata in a fixed order).
//!
//! The long run behind the figures in BENCHMARKS.md:
//! `MOCAP_FUZZ_CASES=20000 cargo test --release -p mocap-net --test hostile -- --ignored --nocapture`.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use mocap_net::{read_config, InputSpec, NetConfig, Preset, Regressor};
use mocap_types::mutate::{cases_from_env, fuzz, FuzzReport};
use std::path::PathBuf;

fn dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-net-hostile-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tiny() -> Regressor {
    let mut cfg = NetConfig::new(Preset::Tiny);
    cfg.input = InputSpec { rgb: true, heatmaps: 1, size: 32 };
    Regressor::new(cfg).unwrap()
}

/// A plain and a resumable Tiny checkpoint.
fn seeds(d: &std::path::Path) -> Vec<Vec<u8>> {
    let net = tiny();
    let (a, b) = (d.join("a.safetensors"), d.join("b.safetensors"));
    net.save(&a).unwrap();
    net.save_resumable(&b).unwrap();
    vec![std::fs::read(a).unwrap(), std::fs::read(b).unwrap()]
}

fn run(cases: usize, seed: u64) -> FuzzReport {
    let d = dir(&format!("fuzz-{seed}"));
    let seeds = seeds(&d);
    let path = d.join("m.safetensors");
    let mut fresh = tiny();
    let r = fuzz("safetensors checkpoints", &seeds, cases, seed, |b| {
        std::fs::write(&path, b).unwrap();
        let loaded = Regressor::load(&path).is_ok();
        let resumed = fresh.resume(&path).is_ok();
        let _ = read_config(&path);
        loaded || resumed
    });
    println!("{}", r.line());
    assert!(r.panics.is_empty(), "{}: {:?}", r.line(), r.panics.first());
    assert!(r.rejected > cases / 2, "{}", r.line());
    r
}

#[test]
fn mutated_checkpoints_never_panic() {
    run(400, 3);
}

#[test]
#[ignore = "long fuzz run for BENCHMARKS.md; MOCAP_FUZZ_CASES sets the cases"]
fn mutated_checkpoints_never_panic_long() {
    run(cases_from_env(20_000), 0x5AFE);
}

#[test]
fn headers_and_metadata_claiming_huge_sizes_are_refused() {
    let d = dir("huge");
    let good = seeds(&d).swap_remove(0);
    let path = d.join("h.safetensors");
    // The header length (first 8 bytes) claims more than the file, or absurdly much.
    for n in [u64::MAX, 1 << 40, good.len() as u64] {
        let mut b = good.clone();
        b[..8].copy_from_slice(&n.to_le_bytes());
        std::fs::write(&path, &b).unwrap();
        let e = Regressor::load(&path).unwrap_err().to_string();
        assert!(e.contains("h.safetensors"), "{n}: {e}");
    }
    // The configuration in the metadata claims a 2^30 px input or 2^40 heat maps: refused
    // before the layers are allocated.
    let text = String::from_utf8_lossy(&good).into_owned();
    for (from, to) in [
        ("\\\"size\\\":32", "\\\"size\\\":1073741824"),
        ("\\\"heatmaps\\\":1", "\\\"heatmaps\\\":1099511627776"),
    ] {
        assert!(text.contains(from), "{from} in the metadata");
        // Keep the header length: pad the replaced number's growth out of the header's spaces
        // is not possible in general, so rewrite the header with its new length.
        let n = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
        let header = String::from_utf8(good[8..8 + n].to_vec()).unwrap().replace(from, to);
        let mut header = header.trim_end().to_string();
        while (header.len()) % 8 != 0 {
            header.push(' ');
        }
        let mut b = (header.len() as u64).to_le_bytes().to_vec();
        b.extend(header.as_bytes());
        b.extend(&good[8 + n..]);
        std::fs::write(&path, &b).unwrap();
        let e = Regressor::load(&path).unwrap_err().to_string();
        assert!(e.contains("more than"), "{to}: {e}");
    }
}

/// Probe 11: two saves of one network are byte-identical (safetensors writes its metadata
/// from a hash map, in an order that varied between runs).
#[test]
fn identical_networks_save_identical_files() {
    let d = dir("identical");
    let net = tiny();
    let first = {
        net.save_resumable(d.join("0.safetensors")).unwrap();
        std::fs::read(d.join("0.safetensors")).unwrap()
    };
    for k in 1..12 {
        let p = d.join(format!("{k}.safetensors"));
        // A fresh network each time: its own metadata map.
        tiny().save_resumable(&p).unwrap();
        assert!(std::fs::read(&p).unwrap() == first, "save {k} differs");
    }
    let n = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8_lossy(&first[8..8 + n]);
    let keys = ["\"adam_step\"", "\"config\"", "\"format\"", "\"optimizer\"", "\"preset\""];
    let at: Vec<usize> = keys.iter().map(|k| header.find(k).unwrap()).collect();
    assert!(at.windows(2).all(|w| w[0] < w[1]), "metadata keys in order: {header}");
}
