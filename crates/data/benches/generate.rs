//! Synthetic generation throughput: frames per second for 128 x 128 crops (rendered directly)
//! and full 320 x 240 frames (with the crop resampled from them), with 1 and 2 worker threads.
//! Each iteration generates `SEQS` sequences of `FRAMES` frames in memory (rendering, shading,
//! exact flow, noise models; no disk writes).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mocap_data::generate::{FrameMode, Generator, GeneratorConfig, Preset};
use mocap_smpl::BodyModel;

const SEQS: usize = 4;
const FRAMES: usize = 8;

fn bench(c: &mut Criterion) {
    let model = BodyModel::builtin();
    let mut group = c.benchmark_group("generate");
    group.sample_size(10);
    group.throughput(Throughput::Elements((SEQS * FRAMES) as u64));
    for (name, mode) in [("crop128", FrameMode::CropOnly), ("full320x240", FrameMode::Full)] {
        let cfg = GeneratorConfig {
            num_frames: FRAMES,
            mode,
            store_vertices: false,
            ..GeneratorConfig::preset(Preset::SurrealTrain)
        };
        let gen = Generator::new(model.clone(), cfg).expect("valid settings");
        for threads in [1usize, 2] {
            group.bench_function(format!("{name}/threads{threads}"), |b| {
                b.iter(|| {
                    gen.generate_parallel(1, SEQS, threads, |i, _| Ok(i)).expect("generation")
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
