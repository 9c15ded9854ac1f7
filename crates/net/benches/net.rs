//! Criterion benchmarks of the regressor: a supervised training step at batch 8 and batch-1
//! inference per preset. `scripts/bench_net.sh` runs the same work beside PyTorch.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use mimalloc::MiMalloc;
use mocap_net::{
    AdamConfig, InputSpec, NetConfig, Prediction, Preset, Regressor, SupervisionWeights,
};

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

fn setup(preset: Preset, batch: usize) -> (Regressor, Vec<f32>, Vec<Prediction>) {
    let mut cfg = NetConfig::new(preset);
    cfg.input = InputSpec { rgb: true, heatmaps: 0, size: 128 };
    let net = Regressor::new(cfg).expect("valid config");
    let n = cfg.input.sample_len();
    let images: Vec<f32> =
        (0..batch * n).map(|i| ((i * 7919) % 2000) as f32 / 1000.0 - 1.0).collect();
    let targets = vec![Prediction::zeros(500.0); batch];
    (net, images, targets)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("net");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    for preset in [Preset::Light, Preset::Paper] {
        let (mut net, images, targets) = setup(preset, 8);
        let (w, adam) = (SupervisionWeights::default(), AdamConfig::default());
        g.bench_function(format!("{preset}_train_step_b8"), |b| {
            b.iter(|| black_box(net.supervised_step(&images, &targets, &w, &adam).expect("step")))
        });
        let one = &images[..net.config().input.sample_len()];
        g.bench_function(format!("{preset}_infer_b1"), |b| {
            b.iter(|| black_box(net.infer(one).expect("infer")))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
