//! Criterion benchmarks of the hot paths on the built-in 6890-vertex body (13776 facets):
//! BVH build and refit, all facet occlusion rays, per-frame totals, batches and rendering.
//! The side-by-side comparison with Embree / Open3D is `scripts/bench_visibility.sh`.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod body_scene;

use criterion::{criterion_group, criterion_main, Criterion};
use mocap_visibility::{
    visibility_batch, BatchOptions, Intrinsics, MeshBvh, UpdatePolicy, DEFAULT_EPS,
};

fn bench(c: &mut Criterion) {
    let scene = body_scene::body_scene(16);
    let faces = &scene.faces;
    let v0 = &scene.frames[0];
    let mut g = c.benchmark_group("visibility");
    g.sample_size(20);
    g.bench_function("build", |b| b.iter(|| MeshBvh::build(v0, faces).unwrap()));
    let mut bvh = MeshBvh::build(v0, faces).unwrap();
    let mut k = 0;
    g.bench_function("refit", |b| {
        b.iter(|| {
            k = (k + 1) % scene.frames.len();
            bvh.update(&scene.frames[k], UpdatePolicy::Refit).unwrap()
        })
    });
    let mut vis = vec![false; faces.len()];
    let fixed = MeshBvh::build(v0, faces).unwrap();
    g.bench_function("facet_rays", |b| {
        b.iter(|| fixed.facet_visibility(DEFAULT_EPS, &mut vis).unwrap())
    });
    g.bench_function("frame_refit_and_rays", |b| {
        b.iter(|| {
            k = (k + 1) % scene.frames.len();
            bvh.update(&scene.frames[k], UpdatePolicy::default()).unwrap();
            bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap()
        })
    });
    let refs: Vec<&[[f32; 3]]> = scene.frames.iter().map(|f| f.as_slice()).collect();
    g.bench_function("batch_16_frames", |b| {
        b.iter(|| visibility_batch(&refs, faces, &BatchOptions::default()).unwrap())
    });
    for n in [128u32, 256] {
        let intr = Intrinsics::new(200.0 * n as f32 / 128.0, [(n as f32 - 1.0) * 0.5; 2], n, n);
        let mut r = mocap_visibility::Render::default();
        g.bench_function(format!("render_{n}"), |b| {
            b.iter(|| fixed.render_into(&intr, &mut r).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
