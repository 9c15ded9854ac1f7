//! The packet traversal (the default) against the exhaustive f32 scan with the same
//! ray/triangle test (must agree exactly), against obvhs's single-ray traversal, and on the
//! awkward cases: partial packets, a one-leaf tree, axis-parallel rays, rays behind the camera,
//! degenerate triangles, the camera inside the mesh, every instruction-set level.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

#[path = "../benches/body_scene.rs"]
mod body_scene;

use mocap_visibility::brute::{brute_force_closest_hit, exhaustive_facet_visibility_f32};
use mocap_visibility::shapes::{capsule, capsule_body, TriMesh};
use mocap_visibility::{
    simd_name, visibility_batch, BatchOptions, Intrinsics, MeshBvh, Traversal, UpdatePolicy,
    DEFAULT_EPS, NO_FACE,
};

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32) / ((1u64 << 24) as f32)
}

/// Random triangles around `centre` (spread `s`, size `r`).
fn soup(n: usize, seed0: u64, centre: [f32; 3], s: f32, r: f32) -> TriMesh {
    let mut seed = seed0;
    let mut m = TriMesh::default();
    for k in 0..n {
        let c: Vec<f32> = (0..3).map(|a| centre[a] + s * (lcg(&mut seed) * 2.0 - 1.0)).collect();
        for _ in 0..3 {
            m.vertices.push([
                c[0] + r * (lcg(&mut seed) - 0.5),
                c[1] + r * (lcg(&mut seed) - 0.5),
                c[2] + r * (lcg(&mut seed) - 0.5),
            ]);
        }
        let b = 3 * k as u32;
        m.faces.push([b, b + 1, b + 2]);
    }
    m
}

/// Packet (parallel and serial) == exhaustive f32 scan, and == single ray; returns the set.
fn check_all_ways(m: &TriMesh, what: &str) -> Vec<bool> {
    let nf = m.faces.len();
    let exhaustive = exhaustive_facet_visibility_f32(&m.vertices, &m.faces, DEFAULT_EPS).unwrap();
    let mut bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    bvh.keep_single_ray_tree(true);
    let mut out = [vec![false; nf], vec![false; nf], vec![false; nf], vec![false; nf]];
    bvh.facet_visibility(DEFAULT_EPS, &mut out[0]).unwrap();
    bvh.facet_visibility_serial(DEFAULT_EPS, &mut out[1]).unwrap();
    bvh.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, true, &mut out[2]).unwrap();
    bvh.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, false, &mut out[3]).unwrap();
    for (k, o) in out.iter().enumerate() {
        let bad: Vec<usize> = (0..nf).filter(|&f| o[f] != exhaustive[f]).collect();
        assert!(
            bad.is_empty(),
            "{what} ({}): way {k} differs from the exhaustive scan on {bad:?}",
            simd_name()
        );
    }
    exhaustive
}

#[test]
fn packets_match_the_exhaustive_scan_on_random_soups() {
    // Sizes around the packet width and the leaf size, and large soups with many occlusions.
    for (k, &n) in [1usize, 2, 7, 15, 16, 17, 31, 33, 100, 1000, 3000].iter().enumerate() {
        let m = soup(n, 11 + k as u64, [0.0, 0.0, 3.0], 1.0, 0.5);
        let vis = check_all_ways(&m, &format!("soup of {n}"));
        if n >= 100 {
            let seen = vis.iter().filter(|&&v| v).count();
            assert!(seen > n / 20 && seen < n, "soup of {n}: {seen} visible");
        }
    }
    // Around the camera (rays in every direction, also behind it: z < 0), thin slivers.
    check_all_ways(&soup(2000, 5, [0.0, 0.0, 0.0], 3.0, 0.8), "soup around the camera");
    check_all_ways(&soup(1500, 6, [0.5, -0.2, 5.0], 2.0, 0.02), "tiny far triangles");
}

#[test]
fn packets_handle_axis_parallel_rays_and_degenerate_triangles() {
    // Rows of triangles symmetric about x = 0 and y = 0: many centroids with exactly zero x or
    // y, so ray directions have zero components (the slab test's reciprocal guard).
    let mut m = TriMesh::default();
    let push = |m: &mut TriMesh, p: [[f32; 3]; 3]| {
        let b = m.vertices.len() as u32;
        m.vertices.extend_from_slice(&p);
        m.faces.push([b, b + 1, b + 2]);
    };
    for i in 0..40 {
        let z = 2.0 + 0.05 * i as f32;
        let y = -1.0 + 0.05 * i as f32;
        push(&mut m, [[-0.3, y, z], [0.3, y, z], [0.0, y + 0.2, z]]); // centroid x = 0
        push(&mut m, [[y, -0.3, z + 0.01], [y, 0.3, z + 0.01], [y + 0.2, 0.0, z + 0.01]]); // y = 0
        push(&mut m, [[0.0, 0.0, z], [0.0, 0.0, z], [0.1, 0.0, z]]); // degenerate
        push(&mut m, [[-0.1, 0.0, z], [0.1, 0.0, z], [0.0, 0.0, z + 0.2]]); // edge-on, y = 0
    }
    push(&mut m, [[0.0; 3], [0.0; 3], [0.0; 3]]); // at the camera
    let vis = check_all_ways(&m, "axis-parallel rays");
    for f in (2..160).step_by(4) {
        assert!(!vis[f], "degenerate facet {f} visible");
    }
    assert!(!vis[160]);
    let seen = vis.iter().filter(|&&v| v).count();
    assert!(seen > 10, "{seen} visible");
}

#[test]
fn packets_match_inside_a_closed_mesh_and_on_the_capsule_body() {
    let c = capsule([0.0, -0.5, 0.0], [0.0, 0.5, 0.0], 1.0, 16, 4, 2);
    assert!(check_all_ways(&c, "camera inside").iter().all(|&v| v));
    let body = capsule_body(3.0, 1);
    check_all_ways(&body, "capsule body");
    // The forearm in front of the torso.
    let mut m = capsule([0.0, -0.3, 3.0], [0.0, 0.3, 3.0], 0.15, 64, 6, 30);
    m.append(&capsule([-0.25, 0.0, 2.72], [0.25, 0.0, 2.72], 0.05, 32, 4, 20));
    check_all_ways(&m, "forearm and torso");
}

#[test]
fn packets_match_single_rays_on_the_moving_body() {
    // The benchmark body through 16 frames of motion, refitted: packet == single ray on every
    // facet of every frame, and == the exhaustive scan on a sample of facets of the first frame.
    let scene = body_scene::body_scene(16);
    let faces = &scene.faces;
    let nf = faces.len();
    let mut bvh = MeshBvh::build(&scene.frames[0], faces).unwrap();
    bvh.keep_single_ray_tree(true);
    let (mut a, mut b) = (vec![false; nf], vec![false; nf]);
    let mut singles = Vec::new();
    for (k, verts) in scene.frames.iter().enumerate() {
        bvh.update(verts, UpdatePolicy::Refit).unwrap();
        bvh.facet_visibility(DEFAULT_EPS, &mut a).unwrap();
        bvh.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, true, &mut b).unwrap();
        let d: Vec<usize> = (0..nf).filter(|&f| a[f] != b[f]).collect();
        assert!(d.is_empty(), "frame {k}: packet and single ray differ on {d:?}");
        singles.push(b.clone());
    }
    // A batch (frames in parallel, each worker refitting its own tree) gives the same sets.
    let refs: Vec<&[[f32; 3]]> = scene.frames.iter().map(|f| f.as_slice()).collect();
    let batch = visibility_batch(&refs, faces, &BatchOptions::default()).unwrap();
    for (k, (o, s)) in batch.iter().zip(&singles).enumerate() {
        assert_eq!(&o.facets, s, "batch frame {k}");
    }
    // Exhaustive f32 scan on every 9th facet of frame 0 (the scan costs F^2).
    let v = &scene.frames[0];
    let bvh0 = MeshBvh::build(v, faces).unwrap();
    bvh0.facet_visibility(DEFAULT_EPS, &mut a).unwrap();
    let sample: Vec<[u32; 3]> = faces.iter().step_by(9).copied().collect();
    // Facets of the sample against all triangles: append the full mesh behind the sample so
    // the sampled facets are faces 0..S of the combined list; their rays see every triangle.
    let mut all = sample.clone();
    all.extend_from_slice(faces);
    let ex = exhaustive_facet_visibility_f32(v, &all, DEFAULT_EPS).unwrap();
    for (j, f) in (0..nf).step_by(9).enumerate() {
        // Face f appears twice in `all` (its copy occludes nothing: t = 1 > 1 - eps).
        assert_eq!(a[f], ex[j], "facet {f}");
    }
}

#[test]
fn packet_closest_hits_and_segments_match_brute_force() {
    let m = soup(400, 9, [0.0, 0.0, 3.0], 1.0, 0.5);
    let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let mut seed = 3u64;
    let mut hits = 0;
    for _ in 0..300 {
        let d = [lcg(&mut seed) * 0.8 - 0.4, lcg(&mut seed) * 0.8 - 0.4, 1.0];
        let tmin = if lcg(&mut seed) < 0.3 { 2.5 + lcg(&mut seed) } else { 0.0 };
        let dd = d.map(|x| x as f64);
        // Brute force restricted to t >= tmin: the nearest hit beyond tmin.
        let mut best: Option<(u32, f64)> = None;
        for (k, &f) in m.faces.iter().enumerate() {
            let tri = f.map(|i| m.vertices[i as usize].map(|x| x as f64));
            if let Some((t, _)) = mocap_visibility::brute::intersect_f64(tri, dd, tmin as f64, 1e30)
            {
                if best.is_none_or(|b| t < b.1) {
                    best = Some((k as u32, t));
                }
            }
        }
        let got = bvh.closest_hit(d, tmin, f32::INFINITY);
        match (got, best) {
            (Some((f, t, _)), Some((bf, bt))) => {
                hits += 1;
                assert!((t as f64 - bt).abs() < 1e-4, "t {t} vs {bt}");
                if f != bf {
                    // A tie (same depth, e.g. crossing triangles).
                    assert!((t as f64 - bt).abs() < 1e-5);
                }
            }
            (None, None) => {}
            (g, b) => panic!("closest hit {g:?} vs brute force {b:?}"),
        }
        if tmin == 0.0 {
            // The library's brute-force reference gives the same distance.
            let b = brute_force_closest_hit(&m.vertices, &m.faces, dd).map(|h| h.1);
            assert_eq!(b.is_some(), got.is_some());
            if let (Some(bt), Some((_, t, _))) = (b, got) {
                assert!((t as f64 - bt).abs() < 1e-4);
            }
        }
        // The segment up to just before the closest hit is free; up to just after it, not.
        if let Some((_, t, _)) = got {
            assert!(bvh.segment_is_free(d, tmin, t * (1.0 - 1e-4)));
            assert!(!bvh.segment_is_free(d, tmin, t * (1.0 + 1e-4)));
        } else {
            assert!(bvh.segment_is_free(d, tmin, f32::INFINITY));
        }
    }
    assert!(hits > 100, "{hits} hits");
    // Bad ranges: nothing, no panic.
    assert!(bvh.closest_hit([0.0, 0.0, 1.0], 2.0, 1.0).is_none());
    assert!(bvh.closest_hit([f32::NAN, 0.0, 1.0], 0.0, 10.0).is_none());
    let empty = MeshBvh::build(&[], &[]).unwrap();
    assert!(empty.closest_hit([0.0, 0.0, 1.0], 0.0, 10.0).is_none());
    assert!(empty.segment_is_free([0.0, 0.0, 1.0], 0.0, 10.0));
}

#[test]
fn single_ray_traversal_needs_its_tree_after_an_update() {
    let m = capsule_body(3.0, 1);
    let mut bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let mut v = vec![false; m.faces.len()];
    bvh.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, false, &mut v).unwrap();
    bvh.update(&m.vertices, UpdatePolicy::Refit).unwrap();
    let e = bvh.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, false, &mut v);
    assert!(e.unwrap_err().to_string().contains("keep_single_ray_tree"));
    bvh.keep_single_ray_tree(true);
    let mut w = vec![false; m.faces.len()];
    bvh.facet_visibility_with(DEFAULT_EPS, Traversal::SingleRay, false, &mut w).unwrap();
    bvh.facet_visibility(DEFAULT_EPS, &mut v).unwrap();
    assert_eq!(v, w);
}

#[test]
fn render_tiles_match_single_ray_closest_hits() {
    // Odd sizes (partial 4 x 4 tiles on both borders).
    let m = capsule_body(3.0, 1);
    let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let intr = Intrinsics::new(60.0, [16.3, 20.1], 35, 42);
    let r = bvh.render(&intr).unwrap();
    let mut fg = 0;
    for j in 0..42 {
        for i in 0..35 {
            let k = j * 35 + i;
            let h = bvh.closest_hit(intr.pixel_dir(i as f32, j as f32), 0.0, f32::INFINITY);
            assert_eq!(r.face[k], h.map_or(NO_FACE, |h| h.0), "pixel {i}, {j}");
            if let Some((_, t, w)) = h {
                assert_eq!((r.depth[k], r.bary[k]), (t, w));
                fg += 1;
            }
        }
    }
    assert!(fg > 100);
}

/// Re-runs this test binary's exactness tests with the kernels capped at each lower
/// instruction-set level (`MOCAP_VIS_SIMD`, read once per process).
#[test]
fn every_instruction_set_level_agrees() {
    if std::env::var("MOCAP_VIS_SIMD").is_ok() {
        return; // already a child run
    }
    let exe = std::env::current_exe().unwrap();
    for level in ["0", "1"] {
        for test in [
            "packets_match_the_exhaustive_scan_on_random_soups",
            "packets_handle_axis_parallel_rays_and_degenerate_triangles",
            "packets_match_inside_a_closed_mesh_and_on_the_capsule_body",
            "render_tiles_match_single_ray_closest_hits",
            "packet_render_of_the_capsule_body_matches_brute_force",
        ] {
            let out = std::process::Command::new(&exe)
                .args(["--exact", test, "--test-threads", "1"])
                .env("MOCAP_VIS_SIMD", level)
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success() && text.contains("1 passed"),
                "level {level}, {test}:\n{text}\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
}

#[test]
fn packet_render_of_the_capsule_body_matches_brute_force() {
    // Odd size (partial tiles), the forearm over the torso: occlusion edges in the picture.
    let m = capsule_body(3.0, 1);
    let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let intr = Intrinsics { fx: 70.0, fy: 75.0, cx: 20.3, cy: 28.9, width: 41, height: 57 };
    let r = bvh.render(&intr).unwrap();
    let b = mocap_visibility::brute::brute_force_render(&m.vertices, &m.faces, &intr);
    let (mut fg, mut differ) = (0, 0);
    for k in 0..r.face.len() {
        assert_eq!(r.face[k] == NO_FACE, b.face[k] == NO_FACE, "pixel {k}: hit / miss");
        if b.face[k] == NO_FACE {
            continue;
        }
        fg += 1;
        // Same depth; a different face only at a shared edge or vertex (same depth).
        assert!((r.depth[k] - b.depth[k]).abs() < 1e-5 * b.depth[k], "pixel {k} depth");
        if r.face[k] != b.face[k] {
            differ += 1;
        } else {
            for i in 0..3 {
                assert!((r.bary[k][i] - b.bary[k][i]).abs() < 1e-4, "pixel {k} bary");
            }
        }
    }
    assert!(fg > 300, "{fg} foreground pixels");
    assert!(differ <= 3, "{differ} pixels differ");
}
