//! Forward and forward+gradient of the full-size model (`tests/data/full_model.npz`, 6890
//! vertices) at batch 1, 8 and 64, with the workloads of smplx's `bench2.py`: random betas,
//! body pose 0.3 N(0,1), global orientation 0.5 N(0,1), translation; the gradient of
//! `sum(W_v * vertices) + sum(W_j * joints24)`.

use std::path::PathBuf;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};

#[path = "support/workload.rs"]
mod workload;

fn bench(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/full_model.npz");
    let model = BodyModel::from_npz(&path).expect("full_model.npz");
    let mut group = c.benchmark_group("smpl_full");
    group.sample_size(30).warm_up_time(Duration::from_millis(500));
    group.measurement_time(Duration::from_secs(3));
    for w in workload::workloads(model.num_vertices()) {
        let input =
            ForwardInput::new(w.batch, &w.betas, Pose::Full(&w.pose)).with_transl(&w.transl);
        let mut ws = Workspace::new();
        group.throughput(Throughput::Elements(w.batch as u64));
        group.bench_function(BenchmarkId::new("forward", w.batch), |b| {
            b.iter(|| {
                model.forward(&input, &mut ws).expect("forward");
            })
        });
        group.bench_function(BenchmarkId::new("forward+backward", w.batch), |b| {
            b.iter(|| {
                model.forward(&input, &mut ws).expect("forward");
                model.vjp(&mut ws, Some(&w.gv), Some(&w.gj)).expect("vjp");
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
