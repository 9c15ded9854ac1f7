//! Interleaved A/B timing of the facet-ray traversals (packet vs obvhs single ray) on the
//! benchmark body, one frame, on the calling thread; checks that the visible sets agree.
//!
//! `cargo run --release -p mocap-visibility --example traversal_ab -- [ROUNDS]`
//!
//! `QUALITY_AB=1`: build time and packet trace time per build quality instead;
//! `AUTO_PROBE=1`: frame-by-frame update (default policy) + rays through the motion, with the
//! SAH cost and the rebuild count. `MOCAP_VIS_SIMD=0|1` caps the kernels' instruction set.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../benches/body_scene.rs"]
mod body_scene;

use std::time::Instant;

use mocap_visibility::{simd_name, MeshBvh, Traversal, UpdatePolicy, DEFAULT_EPS};

fn main() {
    let rounds: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(15);
    let scene = body_scene::body_scene(16);
    if std::env::var("AUTO_PROBE").is_ok() {
        // Frame by frame with the default policy through the cyclic motion: rebuilds, costs.
        let mut seq = MeshBvh::build(&scene.frames[0], &scene.faces).unwrap();
        let mut vis = vec![false; scene.faces.len()];
        let mut ts = Vec::new();
        for i in 1..=64 {
            let k = i % scene.frames.len();
            let t = Instant::now();
            seq.update(&scene.frames[k], UpdatePolicy::default()).unwrap();
            let t1 = t.elapsed().as_secs_f64() * 1e3;
            seq.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
            ts.push((k, t1, t.elapsed().as_secs_f64() * 1e3, seq.cost()));
        }
        for (k, a, b, c) in &ts[..20] {
            println!("frame {k}: update {a:.3} ms, update + rays {b:.3} ms, cost {c:.2}");
        }
        println!("(rebuilds, refits) = {:?}", seq.counts());
        return;
    }
    if std::env::var("QUALITY_AB").is_ok() {
        quality_ab(&scene, rounds);
        return;
    }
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

/// Build time and packet trace time per build quality, interleaved.
fn quality_ab(scene: &body_scene::Scene, rounds: usize) {
    use mocap_visibility::BuildQuality as Q;
    let qs = [Q::VeryFast, Q::Fast, Q::Medium];
    let faces = &scene.faces;
    let last = scene.frames.len() - 1;
    let mut vis = vec![false; faces.len()];
    let mut tb = vec![Vec::new(); qs.len()];
    let mut tt = vec![Vec::new(); qs.len()];
    let mut tr = vec![Vec::new(); qs.len()];
    for _ in 0..rounds {
        for (k, &q) in qs.iter().enumerate() {
            let t = Instant::now();
            let mut b = MeshBvh::build_with(&scene.frames[0], faces, q).unwrap();
            tb[k].push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            b.facet_visibility_serial(DEFAULT_EPS, &mut vis).unwrap();
            tt[k].push(t.elapsed().as_secs_f64() * 1e3);
            b.update(&scene.frames[last], UpdatePolicy::Refit).unwrap();
            let t = Instant::now();
            b.facet_visibility_serial(DEFAULT_EPS, &mut vis).unwrap();
            tr[k].push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    for (k, q) in qs.iter().enumerate() {
        let m = |v: &mut Vec<f64>| {
            v.sort_by(|x, y| x.total_cmp(y));
            v[v.len() / 2]
        };
        println!(
            "{q:?}: build {:.3} ms, packet rays {:.3} ms fresh, {:.3} ms after refit to frame {last}",
            m(&mut tb[k]),
            m(&mut tt[k]),
            m(&mut tr[k])
        );
    }
}
