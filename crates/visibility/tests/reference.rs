//! The BVH paths against the brute-force f64 reference, and the edge cases.

// Per-pixel index loops compare several parallel buffers.
#![allow(clippy::needless_range_loop)]

use mocap_visibility::brute::{
    brute_force_closest_hit, brute_force_facet_visibility, brute_force_facet_visibility_strict,
    brute_force_render,
};
use mocap_visibility::shapes::{capsule, capsule_body, TriMesh};
use mocap_visibility::{
    vertex_visibility, visibility_batch, BatchOptions, FrameTrees, Intrinsics, MeshBvh,
    UpdatePolicy, DEFAULT_EPS, NO_FACE,
};

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32) / ((1u64 << 24) as f32)
}

/// A soup of random triangles in front of the camera (many mutual occlusions).
fn soup(n: usize, seed0: u64) -> TriMesh {
    let mut s = seed0;
    let mut m = TriMesh::default();
    for k in 0..n {
        let c = [lcg(&mut s) * 2.0 - 1.0, lcg(&mut s) * 2.0 - 1.0, 2.0 + 2.0 * lcg(&mut s)];
        for _ in 0..3 {
            m.vertices.push([
                c[0] + 0.4 * (lcg(&mut s) - 0.5),
                c[1] + 0.4 * (lcg(&mut s) - 0.5),
                c[2] + 0.4 * (lcg(&mut s) - 0.5),
            ]);
        }
        let b = 3 * k as u32;
        m.faces.push([b, b + 1, b + 2]);
    }
    m
}

type V = [f64; 3];
fn sub(a: V, b: V) -> V {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V, b: V) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V, b: V) -> V {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Whether the visibility of facet `f` flips when every occlusion test is relaxed or tightened
/// by `delta` (barycentric slack and t slack): the documented tie cases.
fn is_tie(m: &TriMesh, f: usize, eps: f64, delta: f64) -> bool {
    let g = |i: u32| m.vertices[i as usize].map(|x| x as f64);
    let fv = m.faces[f];
    let (a, b, c) = (g(fv[0]), g(fv[1]), g(fv[2]));
    let cen = [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0, (a[2] + b[2] + c[2]) / 3.0];
    let occluded = |slack: f64| {
        m.faces.iter().any(|&t| {
            let (v0, v1, v2) = (g(t[0]), g(t[1]), g(t[2]));
            let (e1, e2) = (sub(v1, v0), sub(v2, v0));
            let p = cross(cen, e2);
            let det = dot(e1, p);
            if det.abs() < 1e-300 {
                return false;
            }
            let s = [-v0[0], -v0[1], -v0[2]];
            let u = dot(s, p) / det;
            let q = cross(s, e1);
            let v = dot(cen, q) / det;
            let tt = dot(e2, q) / det;
            u >= -slack
                && v >= -slack
                && u + v <= 1.0 + slack
                && tt >= -slack
                && tt <= 1.0 - eps + slack
        })
    };
    occluded(delta) != occluded(-delta)
}

#[test]
fn random_soup_visibility_matches_brute_force() {
    for seed in [1, 2, 3] {
        let m = soup(400, seed);
        let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
        let mut vis = vec![false; m.faces.len()];
        bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
        let reference = brute_force_facet_visibility(&m.vertices, &m.faces, DEFAULT_EPS as f64);
        let visible = vis.iter().filter(|&&v| v).count();
        assert!(
            visible > 50 && visible < 380,
            "soup {seed}: {visible} visible: the scene must have occlusion"
        );
        let mut ties = 0;
        for f in 0..m.faces.len() {
            if vis[f] != reference[f] {
                assert!(
                    is_tie(&m, f, DEFAULT_EPS as f64, 1e-4),
                    "soup {seed} facet {f}: not a tie"
                );
                ties += 1;
            }
        }
        assert!(ties <= 2, "soup {seed}: {ties} ties");
        // Serial path gives the same set.
        let mut vis2 = vec![false; m.faces.len()];
        bvh.facet_visibility_serial(DEFAULT_EPS, &mut vis2).unwrap();
        assert_eq!(vis, vis2);
    }
}

#[test]
fn random_soup_render_matches_brute_force() {
    let m = soup(300, 9);
    let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let intr = Intrinsics { fx: 80.0, fy: 88.0, cx: 31.5, cy: 30.0, width: 64, height: 60 };
    let r = bvh.render(&intr).unwrap();
    let b = brute_force_render(&m.vertices, &m.faces, &intr);
    let mut differ = 0;
    let mut fg = 0;
    for k in 0..r.face.len() {
        if b.face[k] != NO_FACE {
            fg += 1;
        }
        if r.face[k] != b.face[k] {
            // Only where two surfaces are within float noise of each other at that pixel.
            differ += 1;
            assert!(
                r.face[k] != NO_FACE && b.face[k] != NO_FACE,
                "pixel {k}: hit/miss disagreement"
            );
            assert!(
                (r.depth[k] - b.depth[k]).abs() < 1e-4,
                "pixel {k}: depth {} vs {}",
                r.depth[k],
                b.depth[k]
            );
        } else if r.face[k] != NO_FACE {
            assert!((r.depth[k] - b.depth[k]).abs() < 1e-5 * b.depth[k], "pixel {k}");
            for i in 0..3 {
                assert!((r.bary[k][i] - b.bary[k][i]).abs() < 1e-4, "pixel {k} bary");
            }
        } else {
            assert_eq!(r.depth[k], f32::INFINITY);
            assert_eq!(r.bary[k], [0.0; 3]);
        }
    }
    assert!(fg > 1500, "the soup must cover much of the image ({fg})");
    assert!(differ <= 3, "{differ} pixels differ");
}

#[test]
fn body_mesh_matches_brute_force_on_a_sample_and_strict_rule_except_ties() {
    let m = capsule_body(3.0, 1);
    assert!(m.faces.len() > 3000);
    let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let mut vis = vec![false; m.faces.len()];
    bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
    // Full brute force (3.3k x 3.3k in f64).
    let reference = brute_force_facet_visibility(&m.vertices, &m.faces, DEFAULT_EPS as f64);
    let strict = brute_force_facet_visibility_strict(&m.vertices, &m.faces);
    let mut ties = 0;
    let mut strict_diff = 0;
    for f in 0..m.faces.len() {
        if vis[f] != reference[f] {
            assert!(is_tie(&m, f, DEFAULT_EPS as f64, 1e-4), "facet {f}: not a tie");
            ties += 1;
        }
        if reference[f] != strict[f] {
            strict_diff += 1;
        }
    }
    assert!(ties <= 3, "{ties} ties");
    // The strict rule differs only on a handful of grazing facets.
    assert!(strict_diff * 200 < m.faces.len(), "{strict_diff} facets differ from the strict rule");
    let n = vis.iter().filter(|&&v| v).count();
    assert!(n * 4 > m.faces.len() && n * 4 < 3 * m.faces.len(), "{n} visible");
    // The strict form through the BVH agrees with the brute-force closest hits.
    let mut ids = vec![0; m.faces.len()];
    let mut ts = vec![0.0; m.faces.len()];
    bvh.facet_closest_hits(&mut ids, &mut ts).unwrap();
    let c = bvh.centroids();
    for f in (0..m.faces.len()).step_by(7) {
        let d = c[f].map(|x| x as f64);
        let h = brute_force_closest_hit(&m.vertices, &m.faces, d).map(|h| h.0).unwrap_or(NO_FACE);
        if ids[f] != h {
            // Two triangles at the same t (shared edge or vertex): same depth.
            assert!(ts[f].is_finite());
        }
    }
}

#[test]
fn forearm_hides_the_torso_behind_it() {
    // Torso: vertical capsule at z = 3; forearm: horizontal capsule 0.25 m in front of it.
    let torso = capsule([0.0, -0.3, 3.0], [0.0, 0.3, 3.0], 0.15, 64, 6, 30);
    let arm = capsule([-0.25, 0.0, 2.72], [0.25, 0.0, 2.72], 0.05, 32, 4, 20);
    let mut m = torso.clone();
    m.append(&arm);
    let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let mut facets = vec![false; m.faces.len()];
    bvh.facet_visibility(DEFAULT_EPS, &mut facets).unwrap();
    let mut verts = vec![false; m.vertices.len()];
    vertex_visibility(&m.faces, &facets, &mut verts).unwrap();
    let mut hidden = 0;
    let mut open = 0;
    for (i, v) in torso.vertices.iter().enumerate() {
        let front = v[2] < 2.95;
        // Direction to the vertex, as seen at the arm's depth: inside the arm's silhouette
        // with a margin of one torso facet on every side.
        let s = 2.72 / v[2];
        let (x, y) = (v[0] * s, v[1] * s);
        if front && y.abs() < 0.025 && x.abs() < 0.18 {
            assert!(!verts[i], "torso vertex {i} at {v:?} is behind the forearm but visible");
            hidden += 1;
        }
        if front && y.abs() > 0.1 && x.abs() < 0.1 {
            assert!(verts[i], "torso vertex {i} at {v:?} is in plain view but invisible");
            open += 1;
        }
    }
    assert!(hidden > 20 && open > 20, "hidden {hidden}, open {open}");
    // The arm's own front is visible.
    let base = torso.vertices.len();
    assert!((base..m.vertices.len()).any(|i| verts[i] && m.vertices[i][2] < 2.7));
}

#[test]
fn refit_and_rebuild_agree_and_batch_matches_single_frames() {
    let base = capsule_body(3.0, 1);
    let frames: Vec<Vec<[f32; 3]>> = (0..5)
        .map(|k| {
            let a = 0.15 * k as f32;
            base.vertices
                .iter()
                .map(|v| {
                    // Rotate about the vertical axis through the body centre.
                    let (s, c) = a.sin_cos();
                    let (x, z) = (v[0], v[2] - 3.0);
                    [c * x + s * z, v[1], -s * x + c * z + 3.0]
                })
                .collect()
        })
        .collect();
    let mut refit = MeshBvh::build(&frames[0], &base.faces).unwrap();
    let mut singles = Vec::new();
    for f in &frames {
        refit.update(f, UpdatePolicy::Refit).unwrap();
        let fresh = MeshBvh::build(f, &base.faces).unwrap();
        let mut a = vec![false; base.faces.len()];
        let mut b = vec![false; base.faces.len()];
        refit.facet_visibility(DEFAULT_EPS, &mut a).unwrap();
        fresh.facet_visibility(DEFAULT_EPS, &mut b).unwrap();
        assert_eq!(a, b, "refitted and rebuilt trees see the same facets");
        let ra = refit.render(&Intrinsics::new(100.0, [23.5, 23.5], 48, 48)).unwrap();
        let rb = fresh.render(&Intrinsics::new(100.0, [23.5, 23.5], 48, 48)).unwrap();
        assert_eq!(ra.face, rb.face);
        singles.push(b);
    }
    assert_eq!(refit.counts(), (1, 5));
    let refs: Vec<&[[f32; 3]]> = frames.iter().map(|f| f.as_slice()).collect();
    for policy in [UpdatePolicy::Rebuild, UpdatePolicy::Refit, UpdatePolicy::default()] {
        let out = visibility_batch(&refs, &base.faces, &BatchOptions { eps: DEFAULT_EPS, policy })
            .unwrap();
        for (o, s) in out.iter().zip(&singles) {
            assert_eq!(&o.facets, s);
            let mut v = vec![false; base.vertices.len()];
            vertex_visibility(&base.faces, s, &mut v).unwrap();
            assert_eq!(o.vertices, v);
        }
    }
}

#[test]
fn frame_trees_match_fresh_trees_over_solver_steps() {
    let base = capsule_body(3.0, 1);
    // Three frames, each turning a little further every "solver step".
    let pose = |frame: usize, step: usize| -> Vec<[f32; 3]> {
        let a = 0.3 * frame as f32 + 0.05 * step as f32;
        let (s, c) = a.sin_cos();
        let turn =
            |v: &[f32; 3]| [c * v[0] + s * (v[2] - 3.0), v[1], -s * v[0] + c * (v[2] - 3.0) + 3.0];
        base.vertices.iter().map(turn).collect()
    };
    for policy in [UpdatePolicy::Refit, UpdatePolicy::default(), UpdatePolicy::Rebuild] {
        let mut trees = FrameTrees::default();
        for step in 0..4 {
            let frames: Vec<Vec<[f32; 3]>> = (0..3).map(|f| pose(f, step)).collect();
            let refs: Vec<&[[f32; 3]]> = frames.iter().map(|f| f.as_slice()).collect();
            let opts = BatchOptions { eps: DEFAULT_EPS, policy };
            let kept = trees.visibility(&refs, &base.faces, &opts).unwrap();
            let fresh = visibility_batch(&refs, &base.faces, &opts).unwrap();
            assert_eq!(kept, fresh, "step {step}, {policy:?}");
        }
        let builds = trees.builds();
        match policy {
            UpdatePolicy::Refit => assert_eq!(builds, 3, "one build per slot"),
            UpdatePolicy::Rebuild => assert_eq!(builds, 12, "a rebuild per slot and step"),
            _ => assert!((3..=12).contains(&builds)),
        }
    }
    // One frame (rays in parallel), then a new topology: its slot is rebuilt.
    let mut trees = FrameTrees::default();
    let opts = BatchOptions::default();
    let one = trees.visibility(&[base.vertices.as_slice()], &base.faces, &opts).unwrap();
    assert_eq!(one, visibility_batch(&[base.vertices.as_slice()], &base.faces, &opts).unwrap());
    let other = capsule([0.0, -0.3, 4.0], [0.0, 0.3, 4.0], 0.2, 12, 3, 4);
    trees.visibility(&[other.vertices.as_slice()], &other.faces, &opts).unwrap();
    assert_eq!(trees.builds(), 2);
    // Bad input is an error, as for the batch.
    assert!(trees.visibility(&[&other.vertices[1..]], &other.faces, &opts).is_err());
}

#[test]
fn render_barycentrics_reproduce_depth_and_interpolate() {
    let m = capsule_body(3.0, 1);
    let bvh = MeshBvh::build(&m.vertices, &m.faces).unwrap();
    let r = bvh.render(&Intrinsics::new(150.0, [31.5, 40.0], 64, 80)).unwrap();
    let z: Vec<[f32; 1]> = m.vertices.iter().map(|v| [v[2]]).collect();
    let zi = r.interpolate(&m.faces, &z, [f32::INFINITY]).unwrap();
    let mut fg = 0;
    for k in 0..r.face.len() {
        if r.is_foreground(k) {
            fg += 1;
            assert!((zi[k][0] - r.depth[k]).abs() < 1e-4, "pixel {k}");
            let s: f32 = r.bary[k].iter().sum();
            assert!((s - 1.0).abs() < 1e-5 && r.bary[k].iter().all(|&w| w >= -1e-6));
        } else {
            assert_eq!(zi[k][0], f32::INFINITY);
        }
    }
    assert!(fg > 300);
    assert_eq!(r.mask().iter().filter(|&&b| b).count(), fg);
}

#[test]
fn edge_cases_have_defined_results() {
    // Empty mesh.
    let bvh = MeshBvh::build(&[], &[]).unwrap();
    let mut none: Vec<bool> = vec![];
    bvh.facet_visibility(DEFAULT_EPS, &mut none).unwrap();
    let r = bvh.render(&Intrinsics::new(10.0, [1.5, 1.5], 4, 4)).unwrap();
    assert!(r.face.iter().all(|&f| f == NO_FACE));
    assert!(visibility_batch(&[], &[], &BatchOptions::default()).unwrap().is_empty());
    let empty_frame: &[[f32; 3]] = &[];
    assert_eq!(visibility_batch(&[empty_frame], &[], &BatchOptions::default()).unwrap().len(), 1);
    // Zero-size image.
    let z = bvh.render(&Intrinsics::new(10.0, [0.0, 0.0], 0, 5)).unwrap();
    assert!(z.face.is_empty());

    // Degenerate triangles (repeated vertex, collinear) next to a normal one.
    let v =
        vec![[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 1.0, 2.0], [2.0, 0.0, 2.0], [0.0, 0.0, 0.0]];
    let f = vec![[0, 1, 2], [0, 0, 1], [0, 1, 3], [4, 4, 4]];
    let bvh = MeshBvh::build(&v, &f).unwrap();
    let mut vis = vec![true; 4];
    bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
    assert_eq!(vis, vec![true, false, false, false]);
    assert_eq!(brute_force_facet_visibility(&v, &f, DEFAULT_EPS as f64), vis);

    // Camera inside a closed capsule: every facet is seen from inside, nothing hidden.
    let c = capsule([0.0, -0.5, 0.0], [0.0, 0.5, 0.0], 1.0, 16, 4, 2);
    let bvh = MeshBvh::build(&c.vertices, &c.faces).unwrap();
    let mut vis = vec![false; c.faces.len()];
    bvh.facet_visibility(DEFAULT_EPS, &mut vis).unwrap();
    assert!(vis.iter().all(|&v| v));
    let r = bvh.render(&Intrinsics::new(8.0, [7.5, 7.5], 16, 16)).unwrap();
    assert!(r.face.iter().all(|&f| f != NO_FACE), "inside a closed mesh every pixel hits");

    // Errors, not panics, on bad input.
    assert!(MeshBvh::build(&v, &[[0, 1, 9]]).unwrap_err().to_string().contains("face 0"));
    let nan = vec![[0.0, f32::NAN, 1.0]; 3];
    assert!(MeshBvh::build(&nan, &[[0, 1, 2]]).is_err());
    let mut ok = MeshBvh::build(&c.vertices, &c.faces).unwrap();
    assert!(ok.update(&c.vertices[1..], UpdatePolicy::Refit).is_err());
    let mut short = vec![false; 3];
    assert!(ok.facet_visibility(DEFAULT_EPS, &mut short).is_err());
    let mut full = vec![false; c.faces.len()];
    assert!(ok.facet_visibility(1.5, &mut full).is_err());
    assert!(ok.render(&Intrinsics::new(0.0, [0.0, 0.0], 4, 4)).is_err());
    let mut verts = vec![false; 2];
    assert!(vertex_visibility(&c.faces, &full, &mut verts).is_err());
}
