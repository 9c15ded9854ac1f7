//! Benchmarks of the losses on 6890 points (the SMPL vertex count).
//!
//! Segmentation: the fast exact Chamfer (rayon's default threads, and one thread) against the
//! brute-force reference on 64 x 64 and 128 x 128 body-like masks, value and gradient, with the
//! values checked equal before timing. With `MOCAP_BENCH_EXPORT=<dir>` the points, masks and
//! Rust results are written there for the PyTorch peer (`scripts/bench_losses.sh`).

// A benchmark binary: any failure should stop it loudly.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::io::Write;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use mocap_losses::synthetic::{body_mask, body_points, SplitMix64};
use mocap_losses::{
    KeypointLoss, MotionLoss, SegmentationLoss, SegmentationTarget, SegmentationWorkspace,
};
use mocap_types::{FlowField, Keypoints2d};

const NUM_POINTS: usize = 6890;

fn write_f32(path: &Path, values: impl IntoIterator<Item = f32>) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    for v in values {
        f.write_all(&v.to_le_bytes()).unwrap();
    }
}

fn segmentation(c: &mut Criterion) {
    let export = std::env::var_os("MOCAP_BENCH_EXPORT").map(std::path::PathBuf::from);
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let loss = SegmentationLoss::default();
    let mut group = c.benchmark_group("segmentation");
    group.sample_size(20);
    for size in [64usize, 128] {
        let mask = body_mask(size, size).unwrap();
        let points = body_points(NUM_POINTS, size, size, 2017);
        let target = SegmentationTarget::new(&mask, 1).unwrap();
        let mut ws = SegmentationWorkspace::new();
        let (mut g_fast, mut g_brute) = (vec![[0.0; 2]; NUM_POINTS], vec![[0.0; 2]; NUM_POINTS]);
        let fast = loss.value_and_grad(&target, &points, None, &mut g_fast, &mut ws).unwrap();
        let brute =
            loss.value_and_grad_brute_force(&target, &points, None, &mut g_brute, &mut ws).unwrap();
        assert_eq!(fast, brute, "fast and brute-force values differ");
        assert_eq!(g_fast, g_brute, "fast and brute-force gradients differ");
        println!(
            "segmentation {size}x{size}: {} points, {} foreground pixels, value {:.9} (over {:.9}, under {:.9}), fast == brute force",
            fast.num_points, fast.num_foreground, fast.total, fast.over, fast.under
        );
        if let Some(dir) = &export {
            std::fs::create_dir_all(dir).unwrap();
            write_f32(&dir.join(format!("points_{size}.f32")), points.iter().flatten().copied());
            std::fs::write(dir.join(format!("mask_{size}.u8")), mask.to_u8()).unwrap();
            write_f32(&dir.join(format!("grad_{size}.f32")), g_fast.iter().flatten().copied());
            std::fs::write(
                dir.join(format!("rust_{size}.json")),
                format!(
                    "{{\"size\": {size}, \"num_points\": {}, \"num_foreground\": {}, \"total\": {:.17e}, \"over\": {:.17e}, \"under\": {:.17e}, \"over_weight\": {}, \"under_weight\": {}}}\n",
                    fast.num_points, fast.num_foreground, fast.total, fast.over, fast.under, loss.over_weight, loss.under_weight
                ),
            )
            .unwrap();
        }
        group.bench_function(format!("{size}/fast"), |b| {
            b.iter(|| {
                loss.value_and_grad(&target, black_box(&points), None, &mut g_fast, &mut ws)
                    .unwrap()
            })
        });
        group.bench_function(format!("{size}/fast_1thread"), |b| {
            one_thread.install(|| {
                b.iter(|| {
                    loss.value_and_grad(&target, black_box(&points), None, &mut g_fast, &mut ws)
                        .unwrap()
                })
            })
        });
        group.bench_function(format!("{size}/brute_force"), |b| {
            b.iter(|| {
                loss.value_and_grad_brute_force(
                    &target,
                    black_box(&points),
                    None,
                    &mut g_brute,
                    &mut ws,
                )
                .unwrap()
            })
        });
        group.bench_function(format!("{size}/prepare_target"), |b| {
            b.iter(|| SegmentationTarget::new(black_box(&mask), 1).unwrap())
        });
    }
    group.finish();
}

fn keypoint_and_motion(c: &mut Criterion) {
    let export = std::env::var_os("MOCAP_BENCH_EXPORT").map(std::path::PathBuf::from);
    let mut rng = SplitMix64::new(5);
    let size = 128;
    let x_t = body_points(NUM_POINTS, size, size, 1);
    let x_t1: Vec<[f32; 2]> = x_t
        .iter()
        .map(|p| [p[0] + rng.uniform(-2.0, 2.0) as f32, p[1] + rng.uniform(-2.0, 2.0) as f32])
        .collect();
    let conf: Vec<f32> = (0..NUM_POINTS).map(|_| rng.uniform(0.0, 1.0) as f32).collect();
    let keypoints = Keypoints2d::new(x_t1.clone(), conf.clone()).unwrap();
    let mut grad = vec![[0.0; 2]; NUM_POINTS];
    let loss = KeypointLoss::default();
    let kp_value = loss.value_and_grad(&x_t, &keypoints, &mut grad).unwrap();
    if let Some(dir) = &export {
        std::fs::create_dir_all(dir).unwrap();
        write_f32(&dir.join("x_t.f32"), x_t.iter().flatten().copied());
        write_f32(&dir.join("x_t1.f32"), x_t1.iter().flatten().copied());
        write_f32(&dir.join("confidence.f32"), conf.iter().copied());
        write_f32(&dir.join("keypoint_grad.f32"), grad.iter().flatten().copied());
        std::fs::write(dir.join("rust_keypoint.json"), format!("{{\"value\": {kp_value:.17e}}}\n"))
            .unwrap();
    }
    c.bench_function("keypoint/6890", |b| {
        b.iter(|| loss.value_and_grad(black_box(&x_t), &keypoints, &mut grad).unwrap())
    });

    let flow_data: Vec<[f32; 2]> = (0..size * size)
        .map(|k| {
            let (x, y) = ((k % size) as f32, (k / size) as f32);
            [(0.05 * x).sin() + 0.3, (0.04 * y).cos() - 0.2]
        })
        .collect();
    let flow = FlowField::new(size, size, flow_data).unwrap();
    let visible: Vec<bool> = (0..NUM_POINTS).map(|i| i % 2 == 0).collect();
    let mut grad_t1 = vec![[0.0; 2]; NUM_POINTS];
    let mo = MotionLoss
        .value_and_grad(&x_t, &x_t1, Some(&visible), &flow, &mut grad, &mut grad_t1)
        .unwrap();
    if let Some(dir) = &export {
        write_f32(&dir.join("flow.f32"), flow.as_slice().iter().flatten().copied());
        std::fs::write(
            dir.join("visible.u8"),
            visible.iter().map(|&v| u8::from(v)).collect::<Vec<_>>(),
        )
        .unwrap();
        write_f32(&dir.join("motion_grad_t.f32"), grad.iter().flatten().copied());
        write_f32(&dir.join("motion_grad_t1.f32"), grad_t1.iter().flatten().copied());
        std::fs::write(
            dir.join("rust_motion.json"),
            format!(
                "{{\"value\": {:.17e}, \"num_used\": {}, \"size\": {size}}}\n",
                mo.value, mo.num_used
            ),
        )
        .unwrap();
    }
    c.bench_function("motion/6890", |b| {
        b.iter(|| {
            MotionLoss
                .value_and_grad(
                    black_box(&x_t),
                    &x_t1,
                    Some(&visible),
                    &flow,
                    &mut grad,
                    &mut grad_t1,
                )
                .unwrap()
        })
    });
}

criterion_group!(benches, segmentation, keypoint_and_motion);
criterion_main!(benches);
