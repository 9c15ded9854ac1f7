//! Forward and forward+gradient of the full-size model (`tests/data/full_model.npz`, 6890
//! vertices) at batch 1, 8 and 64, with the workloads of smplx's `bench2.py`: random betas,
//! body pose 0.3 N(0,1), global orientation 0.5 N(0,1), translation; the gradient of
//! `sum(W_v * vertices) + sum(W_j * joints24)`.

use std::path::PathBuf;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn normal(rng: &mut StdRng) -> f32 {
    // Box-Muller
    let (u, v): (f32, f32) = (rng.gen_range(1e-7..1.0), rng.gen_range(0.0..1.0));
    (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
}

fn bench(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/full_model.npz");
    let model = BodyModel::from_npz(&path).expect("full_model.npz");
    let nv = model.num_vertices();
    let mut rng = StdRng::seed_from_u64(0);
    let gv1: Vec<f32> = (0..3 * nv).map(|_| normal(&mut rng)).collect();
    let gj1: Vec<f32> = (0..72).map(|_| normal(&mut rng)).collect();

    let mut group = c.benchmark_group("smpl_full");
    group.sample_size(30).warm_up_time(Duration::from_millis(500));
    group.measurement_time(Duration::from_secs(3));
    for batch in [1usize, 8, 64] {
        let betas: Vec<f32> = (0..batch * 10).map(|_| normal(&mut rng)).collect();
        let pose: Vec<f32> = (0..batch * 72)
            .map(|i| if i % 72 < 3 { 0.5 } else { 0.3 } * normal(&mut rng))
            .collect();
        let transl: Vec<f32> = (0..batch * 3).map(|_| normal(&mut rng)).collect();
        let gv: Vec<f32> = (0..batch).flat_map(|_| gv1.iter().copied()).collect();
        let gj: Vec<f32> = (0..batch).flat_map(|_| gj1.iter().copied()).collect();
        let input = ForwardInput::new(batch, &betas, Pose::Full(&pose)).with_transl(&transl);
        let mut ws = Workspace::new();
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_function(BenchmarkId::new("forward", batch), |b| {
            b.iter(|| {
                model.forward(&input, &mut ws).expect("forward");
            })
        });
        group.bench_function(BenchmarkId::new("forward+backward", batch), |b| {
            b.iter(|| {
                model.forward(&input, &mut ws).expect("forward");
                model.vjp(&mut ws, Some(&gv), Some(&gj)).expect("vjp");
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
