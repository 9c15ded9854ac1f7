//! Times a supervised training step and batch-1 inference, printing lines shaped like the
//! PyTorch peer's (`scripts/torch_cnn.py`). `MOCAP_NET_SIMD` forces a lower SIMD level.
//!
//! usage: `bench_net [paper|light|tiny] [in_channels] [steps] [batch]`

use std::time::Instant;

use mimalloc::MiMalloc;
use mocap_net::{
    AdamConfig, InputSpec, NetConfig, Prediction, Preset, Regressor, SupervisionWeights,
};

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset: Preset = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(Preset::Paper);
    let cin: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let steps: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let batch: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(8);
    let mut cfg = NetConfig::new(preset);
    cfg.input = if cin >= 3 {
        InputSpec { rgb: true, heatmaps: cin - 3, size: 128 }
    } else {
        InputSpec { rgb: false, heatmaps: cin, size: 128 }
    };
    let mut net = Regressor::new(cfg)?;
    let n = cfg.input.sample_len();
    let mut state = 12345u64;
    let mut rnd = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    };
    let images: Vec<f32> = (0..batch * n).map(|_| rnd()).collect();
    let targets: Vec<Prediction> = (0..batch)
        .map(|_| {
            let mut t = Prediction::zeros(500.0);
            t.pose.iter_mut().for_each(|v| *v = 0.3 * rnd());
            t.betas.iter_mut().for_each(|v| *v = rnd());
            t
        })
        .collect();
    println!(
        "mocap-net preset {} threads {} cin {} params {} batch {} simd {}",
        preset,
        rayon::current_num_threads(),
        cin,
        net.num_params(),
        batch,
        mocap_net::SimdLevel::active()
    );
    let adam = AdamConfig::default();
    let w = SupervisionWeights::default();
    // RAW_MSE=1: the peer's loss (mean squared error of the raw outputs against N(0, 1)-like
    // targets) through forward_train + apply_raw_gradients, to compare loss curves.
    let raw_mse = std::env::var("RAW_MSE").is_ok_and(|v| v == "1");
    let nraw = net.num_raw_outputs();
    let raw_targets: Vec<f32> = (0..batch * nraw).map(|_| 1.7 * rnd()).collect();
    let mut times = Vec::new();
    // INFER_ONLY=1: skip the training steps (for profiling inference).
    let train_steps =
        if std::env::var("INFER_ONLY").is_ok_and(|v| v == "1") { 0 } else { steps + 1 };
    for s in 0..train_steps {
        let t0 = Instant::now();
        let loss = if raw_mse {
            let fwd = net.forward_train(&images, mocap_net::BnMode::BatchStats)?;
            let m = raw_targets.len() as f32;
            let (mut l, mut g) = (0.0f64, Vec::with_capacity(raw_targets.len()));
            for (o, t) in fwd.raw().iter().zip(&raw_targets) {
                l += ((o - t) * (o - t)) as f64 / m as f64;
                g.push(2.0 * (o - t) / m);
            }
            net.apply_raw_gradients(fwd, g, adam)?;
            l
        } else {
            net.supervised_step(&images, &targets, &w, &adam)?
        };
        let dt = t0.elapsed().as_secs_f64();
        println!("step {s}: loss {loss:.4} total {dt:.3}s");
        if s > 0 {
            times.push(dt);
        }
    }
    if !times.is_empty() {
        let med = median(&mut times);
        println!(
            "TRAIN batch {batch}: median step {med:.3}s (min {:.3}s)  {:.2} img/s",
            times[0],
            batch as f64 / med
        );
    }
    let x1 = &images[..n];
    let mut it = Vec::new();
    for _ in 0..(2 * steps).max(5) {
        let t0 = Instant::now();
        let p = net.infer(x1)?;
        it.push(t0.elapsed().as_secs_f64());
        assert_eq!(p.len(), 1);
    }
    let med = median(&mut it);
    println!("INFER batch 1: median {:.2} ms (min {:.2} ms)", med * 1e3, it[0] * 1e3);
    // The raw outputs, to compare SIMD levels (`MOCAP_NET_SIMD`) and builds.
    let raw = net.infer_raw(x1)?;
    let sum: f64 = raw.iter().map(|v| *v as f64).sum();
    println!("INFER raw outputs: sum {sum:.9e}, first {:?}", &raw[..4.min(raw.len())]);
    Ok(())
}
