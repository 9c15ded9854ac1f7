//! Times per-frame facet visibility and rendering on the SMPL body, and exports the identical
//! mesh and rays for the Embree / Open3D peer (`scripts/embree_peer.py`).
//!
//! `cargo run --release -p mocap-visibility --example visibility_peer -- THREADS OUTDIR`
//!
//! Timing: like the peer, the median of 5 round-medians, each round waiting for an idle machine
//! and warming up first. Prints one JSON object (ms) on the last line.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../benches/body_scene.rs"]
mod body_scene;

use std::io::Write;
use std::time::Instant;

use mocap_visibility::brute::brute_force_facet_visibility;
use mocap_visibility::{
    simd_name, visibility_batch, BatchOptions, Intrinsics, MeshBvh, Traversal, UpdatePolicy,
    DEFAULT_EPS, NO_FACE,
};

fn stat() -> (u64, u64) {
    let s = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let v: Vec<u64> = s
        .lines()
        .next()
        .unwrap_or("")
        .split_whitespace()
        .skip(1)
        .take(8)
        .filter_map(|x| x.parse().ok())
        .collect();
    if v.len() < 8 {
        return (0, 1);
    }
    let total: u64 = v.iter().sum();
    (total - v[3] - v[4], total)
}

/// Blocks until the shared machine is idle (same rule as the peer script).
fn wait_idle() {
    let polls: usize = std::env::var("IDLE_POLLS").ok().and_then(|s| s.parse().ok()).unwrap_or(240);
    for _ in 0..polls {
        let (b0, t0) = stat();
        std::thread::sleep(std::time::Duration::from_millis(250));
        let (b1, t1) = stat();
        if (b1 - b0) as f64 / ((t1 - t0).max(1) as f64) < 0.06 {
            return;
        }
    }
    if polls > 0 {
        eprintln!("[warning: machine never idle]");
    }
}

fn med(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut meds = Vec::new();
    for _ in 0..5 {
        wait_idle();
        for _ in 0..3 {
            f();
        }
        let mut ts: Vec<f64> = (0..(reps / 5).max(3))
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        ts.sort_by(|a, b| a.total_cmp(b));
        meds.push(ts[ts.len() / 2]);
    }
    meds.sort_by(|a, b| a.total_cmp(b));
    meds[meds.len() / 2]
}

fn write_raw<T: Copy>(path: &std::path::Path, data: &[T], to_bytes: impl Fn(T) -> Vec<u8>) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    for &x in data {
        f.write_all(&to_bytes(x)).unwrap();
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let out =
        std::path::PathBuf::from(args.get(2).cloned().unwrap_or_else(|| "/tmp/vis_peer".into()));
    let reps: usize = std::env::var("REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(51);
    std::fs::create_dir_all(&out).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let nframes = 16;
    let scene = body_scene::body_scene(nframes);
    let faces = &scene.faces;
    let v0 = &scene.frames[0];
    let nf = faces.len();
    println!(
        "mesh V={} F={nf}, rust threads={threads}, reps={reps}, packet kernels: {}",
        v0.len(),
        simd_name()
    );
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for v in v0 {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    println!("camera-frame bounding box {lo:?} .. {hi:?}");

    pool.install(|| {
        let bvh = MeshBvh::build(v0, faces).unwrap();
        // ---- export for the peer: mesh, facet rays, obvhs hits
        {
            let mut obj = std::io::BufWriter::new(std::fs::File::create(out.join("body.obj")).unwrap());
            for v in v0 {
                writeln!(obj, "v {} {} {}", v[0], v[1], v[2]).unwrap();
            }
            for f in faces {
                writeln!(obj, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1).unwrap();
            }
        }
        let cents = bvh.centroids();
        let flat: Vec<f32> = cents.iter().flatten().copied().collect();
        write_raw(&out.join("facet_dirs.f32"), &flat, |x: f32| x.to_le_bytes().to_vec());
        let mut ids = vec![0u32; nf];
        let mut ts = vec![0f32; nf];
        bvh.facet_closest_hits(&mut ids, &mut ts).unwrap();
        let ids_i: Vec<i32> = ids.iter().map(|&i| if i == NO_FACE { -1 } else { i as i32 }).collect();
        write_raw(&out.join("facet_bvh2_id.i32"), &ids_i, |x: i32| x.to_le_bytes().to_vec());
        write_raw(&out.join("facet_bvh2_t.f32"), &ts, |x: f32| x.to_le_bytes().to_vec());
        let mut vis = vec![false; nf];
        bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
        write_raw(&out.join("vis_occlusion.u8"), &vis, |x: bool| vec![x as u8]);
        let strict = ids.iter().enumerate().filter(|&(k, &i)| i as usize == k).count();
        println!("rust: strict-visible {strict}, occlusion-visible (eps {DEFAULT_EPS}) {}", vis.iter().filter(|&&v| v).count());
        let mut renders = serde_json::Map::new();
        for n in [128u32, 256] {
            let intr = Intrinsics::new(200.0 * n as f32 / 128.0, [(n as f32 - 1.0) * 0.5; 2], n, n);
            let mut dirs = Vec::with_capacity((n * n * 3) as usize);
            for j in 0..n {
                for i in 0..n {
                    dirs.extend_from_slice(&intr.pixel_dir(i as f32, j as f32));
                }
            }
            write_raw(&out.join(format!("pix{n}_dirs.f32")), &dirs, |x: f32| x.to_le_bytes().to_vec());
            let r = bvh.render(&intr).unwrap();
            let id: Vec<i32> = r.face.iter().map(|&i| if i == NO_FACE { -1 } else { i as i32 }).collect();
            write_raw(&out.join(format!("pix{n}_obvhs_id.i32")), &id, |x: i32| x.to_le_bytes().to_vec());
            // The peer compares ray t; with unnormalised directions (z = 1) t is the depth.
            write_raw(&out.join(format!("pix{n}_obvhs_t.f32")), &r.depth, |x: f32| x.to_le_bytes().to_vec());
            let mut rr = mocap_visibility::Render::default();
            let t = med(reps, || bvh.render_into(&intr, &mut rr).unwrap());
            println!("rust render {n}x{n}: {t:.3} ms");
            renders.insert(format!("render{n}"), t.into());
        }

        // ---- timings
        let t_build = med(reps, || {
            std::hint::black_box(MeshBvh::build(v0, faces).unwrap());
        });
        let mut b2 = bvh.clone();
        let mut k = 0;
        let t_refit = med(reps, || {
            k = (k + 1) % nframes;
            b2.update(&scene.frames[k], UpdatePolicy::Refit).unwrap();
        });
        let t_occ = med(reps, || bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap());
        let t_occ_serial = med(reps, || bvh.facet_visibility_serial(DEFAULT_EPS, &mut vis).unwrap());
        // The previous traversal (obvhs single rays), same rays, for the record.
        let mut vis_single = vis.clone();
        let t_occ_single = med(reps, || {
            bvh.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, true, &mut vis_single).unwrap()
        });
        let single_diff = vis.iter().zip(&vis_single).filter(|(a, b)| a != b).count();
        let mut ids2 = ids.clone();
        let mut ts2 = ts.clone();
        let t_closest = med(reps, || bvh.facet_closest_hits(&mut ids2, &mut ts2).unwrap());
        // Per frame over the motion: refit (or rebuild) + all facet rays, one frame at a time.
        let mut seq = MeshBvh::build(v0, faces).unwrap();
        let mut k = 0;
        let t_refit_frame = med(reps, || {
            k = (k + 1) % nframes;
            seq.update(&scene.frames[k], UpdatePolicy::default()).unwrap();
            seq.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
        });
        let t_build_frame = med(reps, || {
            k = (k + 1) % nframes;
            let b = MeshBvh::build(&scene.frames[k], faces).unwrap();
            b.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
        });
        // Batched: all frames at once, frames in parallel, divided by the frame count.
        let refs: Vec<&[[f32; 3]]> = scene.frames.iter().map(|f| f.as_slice()).collect();
        let opts = BatchOptions::default();
        let t_batch = med(reps.div_ceil(4), || {
            std::hint::black_box(visibility_batch(&refs, faces, &opts).unwrap());
        }) / nframes as f64;
        // Refit-vs-rebuild quality after the motion: trace cost on a tree refitted from frame 0.
        let mut far = MeshBvh::build(v0, faces).unwrap();
        far.update(&scene.frames[nframes - 1], UpdatePolicy::Refit).unwrap();
        let fresh = MeshBvh::build(&scene.frames[nframes - 1], faces).unwrap();
        let t_far_refit = med(reps, || far.facet_visibility(DEFAULT_EPS, &mut vis).unwrap());
        let t_far_fresh = med(reps, || fresh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap());
        println!(
            "rust: build {t_build:.3} | refit {t_refit:.3} | occlusion rays {t_occ:.3} (serial {t_occ_serial:.3}) | closest {t_closest:.3} ms"
        );
        println!(
            "rust occlusion rays: packets {t_occ:.3} ms vs obvhs single rays {t_occ_single:.3} ms ({:.2}x; visible sets differ on {single_diff})",
            t_occ_single / t_occ
        );
        println!(
            "rust per frame: refit(auto)+rays {t_refit_frame:.3} | build+rays {t_build_frame:.3} | batch of {nframes} frames {t_batch:.3} per frame"
        );
        println!(
            "refit quality: frame {} traced on a tree refitted from frame 0 {t_far_refit:.3} vs rebuilt {t_far_fresh:.3} ms (cost {:.2} vs {:.2})",
            nframes - 1,
            far.cost(),
            fresh.cost()
        );
        // Brute force, one frame (f64, all threads of the pool via rayon? no: single call).
        let t0 = Instant::now();
        let bf = brute_force_facet_visibility(v0, faces, DEFAULT_EPS as f64);
        let t_brute = t0.elapsed().as_secs_f64() * 1e3;
        bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
        let diff = bf.iter().zip(&vis).filter(|(a, b)| a != b).count();
        println!("brute force (f64, 1 thread): {t_brute:.1} ms, facet-set diff vs the BVH {diff}");
        let mut j = serde_json::json!({
            "threads": threads, "nf": nf, "build": t_build, "refit": t_refit, "occl": t_occ,
            "occl_serial": t_occ_serial, "occl_single": t_occ_single, "single_diff": single_diff,
            "simd": simd_name(), "closest": t_closest, "frame_refit": t_refit_frame,
            "frame_build": t_build_frame, "frame_batch": t_batch, "far_refit": t_far_refit,
            "far_fresh": t_far_fresh, "brute": t_brute, "brute_diff": diff,
        });
        if let Some(m) = j.as_object_mut() {
            m.extend(renders);
        }
        std::fs::write(out.join(format!("rust_results_{threads}thr.json")), j.to_string()).unwrap();
        println!("{j}");
    });
}
