//! Criterion benchmark of the camera's hot path: projecting a 6890-point mesh and its vjp.

#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use mocap_camera::{Camera, CameraParams, Projection};

fn bench(c: &mut Criterion) {
    let cam = Camera {
        params: CameraParams {
            angles: [0.1, -0.3, 0.05],
            tx: 0.02,
            ty: -0.1,
            depth: 5.0,
            focal: 600.0,
        },
        principal_point: [63.5, 63.5],
        projection: Projection::FixedDepth,
    };
    let pts: Vec<[f32; 3]> = (0..6890)
        .map(|i| {
            let t = i as f32 * 0.001;
            [t.sin() * 0.3, t.cos() * 0.8, (3.0 * t).sin() * 0.2]
        })
        .collect();
    let mut uv = vec![[0.0f32; 2]; pts.len()];
    let g = vec![[0.5f32, -0.25]; pts.len()];
    let mut gx = vec![[0.0f32; 3]; pts.len()];
    let mut group = c.benchmark_group("camera");
    group.bench_function("project_6890", |b| b.iter(|| cam.project_into(&pts, &mut uv).unwrap()));
    group.bench_function("vjp_6890", |b| b.iter(|| cam.vjp(&pts, &g, Some(&mut gx)).unwrap()));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
