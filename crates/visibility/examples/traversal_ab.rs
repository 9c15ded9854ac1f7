//! Interleaved A/B timing of the facet-ray traversals (packet vs obvhs single ray) on the
//! benchmark body, one frame, on the calling thread; checks that the visible sets agree.
//!
//! `cargo run --release -p mocap-visibility --example traversal_ab -- [ROUNDS]`

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../benches/body_scene.rs"]
mod body_scene;

use std::time::Instant;

use mocap_visibility::{simd_name, MeshBvh, Traversal, UpdatePolicy, DEFAULT_EPS};

fn main() {
    let rounds: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(15);
    let scene = body_scene::body_scene(16);
    let faces = &scene.faces;
    // `reference` keeps obvhs's tree refitted for the single-ray traversal; `bvh` is the default.
    let mut reference = MeshBvh::build(&scene.frames[0], faces).unwrap();
    reference.keep_single_ray_tree(true);
    let mut bvh = MeshBvh::build(&scene.frames[0], faces).unwrap();
    let nf = faces.len();
    let (mut a, mut b) = (vec![false; nf], vec![false; nf]);
    reference.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, false, &mut a).unwrap();
    bvh.facet_visibility_with(DEFAULT_EPS, Traversal::Packet, false, &mut b).unwrap();
    let diff = a.iter().zip(&b).filter(|(x, y)| x != y).count();
    println!(
        "simd {}, visible {} / {nf}, packet vs single-ray differ on {diff}",
        simd_name(),
        b.iter().filter(|&&v| v).count()
    );
    let mut ts = [Vec::new(), Vec::new(), Vec::new()];
    let mut k = 0;
    for _ in 0..rounds {
        for _ in 0..5 {
            let t = Instant::now();
            reference
                .facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, false, &mut a)
                .unwrap();
            ts[0].push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            bvh.facet_visibility_with(DEFAULT_EPS, Traversal::Packet, false, &mut b).unwrap();
            ts[1].push(t.elapsed().as_secs_f64() * 1e3);
            k = (k + 1) % scene.frames.len();
            let t = Instant::now();
            bvh.update(&scene.frames[k], UpdatePolicy::Refit).unwrap();
            ts[2].push(t.elapsed().as_secs_f64() * 1e3);
            reference.update(&scene.frames[k], UpdatePolicy::Refit).unwrap();
            let d = a.iter().zip(&b).filter(|(x, y)| x != y).count();
            assert!(d <= 2, "frame {k}: {d} facets differ");
        }
    }
    for (name, t) in ["single-ray (obvhs)", "packet", "refit"].iter().zip(ts.iter_mut()) {
        t.sort_by(|x, y| x.total_cmp(y));
        println!("{name:>20}: median {:.3} ms, min {:.3}", t[t.len() / 2], t[0]);
    }
}
