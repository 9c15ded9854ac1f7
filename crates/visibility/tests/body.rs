//! On the built-in SMPL-topology body (mocap-smpl, dev-dependency), posed with the right
//! forearm across the torso: visibility agrees with the rendered depth, and the torso behind
//! the forearm is hidden.

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../benches/body_scene.rs"]
mod body_scene;

use mocap_visibility::{vertex_visibility, Intrinsics, MeshBvh, DEFAULT_EPS, NO_FACE};

#[test]
fn body_visibility_agrees_with_the_depth_render() {
    let scene = body_scene::body_scene(1);
    let (v, faces) = (&scene.frames[0], &scene.faces);
    assert_eq!((v.len(), faces.len()), (6890, 13776));
    let bvh = MeshBvh::build(v, faces).unwrap();
    let mut facets = vec![false; faces.len()];
    bvh.facet_visibility(DEFAULT_EPS, &mut facets).unwrap();
    let mut verts = vec![false; v.len()];
    vertex_visibility(faces, &facets, &mut verts).unwrap();
    let n = 512u32;
    let intr = Intrinsics::new(800.0, [(n as f32 - 1.0) * 0.5; 2], n, n);
    let r = bvh.render(&intr).unwrap();
    let (mut hidden, mut shown, mut behind_arm) = (0, 0, 0);
    for (i, p) in v.iter().enumerate() {
        let (u, w) = (intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy);
        let (ui, wi) = (u.round() as i64, w.round() as i64);
        if ui < 6 || wi < 6 || ui >= n as i64 - 6 || wi >= n as i64 - 6 {
            continue;
        }
        // Depths around the vertex's pixel (11 x 11 pixels, about +-2 cm at this scale: wider
        // than the facets around the vertex, whose centroids decide its visibility).
        let mut nearest = f32::INFINITY;
        let mut farthest = 0.0f32;
        for dj in -5..=5 {
            for di in -5..=5 {
                let k = ((wi + dj) * n as i64 + ui + di) as usize;
                nearest = nearest.min(r.depth[k]);
                farthest =
                    farthest.max(if r.face[k] == NO_FACE { f32::INFINITY } else { r.depth[k] });
            }
        }
        if farthest < p[2] - 0.03 {
            // Everything around the vertex's image is at least 3 cm in front of it.
            assert!(
                !verts[i],
                "vertex {i} at {p:?} is hidden by a surface 3 cm nearer but visible"
            );
            hidden += 1;
            // Behind the forearm: in front of the torso's middle, on the right side (-x).
            if p[2] < 3.2
                && p[0] < 0.0
                && p[0] > -0.15
                && p[1] > -0.3
                && p[1] < 0.2
                && farthest < p[2] - 0.08
            {
                behind_arm += 1;
            }
        }
    }
    for (f, &vis) in facets.iter().enumerate() {
        // Facets seen at their centroid's pixel, with nothing nearer around it, are visible.
        let c = faces[f].map(|i| v[i as usize]);
        let cen: Vec<f32> = (0..3).map(|k| (c[0][k] + c[1][k] + c[2][k]) / 3.0).collect();
        let (u, w) = (intr.fx * cen[0] / cen[2] + intr.cx, intr.fy * cen[1] / cen[2] + intr.cy);
        let (ui, wi) = (u.round() as usize, w.round() as usize);
        if ui < 1 || wi < 1 || ui + 1 >= n as usize || wi + 1 >= n as usize {
            continue;
        }
        let k = wi * n as usize + ui;
        // Nothing nearer than the facet anywhere in the 3 x 3 pixels around its centroid.
        let clear = (0..9)
            .all(|q| r.depth[k + q % 3 - 1 + (q / 3) * n as usize - n as usize] > cen[2] - 2e-3);
        if clear && r.face[k] == f as u32 && (r.depth[k] - cen[2]).abs() < 1e-3 {
            assert!(
                vis,
                "facet {f} is what the camera sees at its centroid's pixel, but invisible"
            );
            shown += 1;
        }
    }
    assert!(hidden > 1000 && shown > 1000, "hidden {hidden}, shown {shown}");
    assert!(behind_arm > 10, "{behind_arm} torso vertices checked behind the forearm");
}
