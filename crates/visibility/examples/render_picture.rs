//! Renders the posed built-in body (face id and depth, side by side, with the visible vertices
//! marked) to a PNG: `cargo run --release -p mocap-visibility --example render_picture -- OUT.png`.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../benches/body_scene.rs"]
mod body_scene;

use mocap_visibility::{vertex_visibility, Intrinsics, MeshBvh, DEFAULT_EPS, NO_FACE};

fn main() {
    let out = std::env::args().nth(1).unwrap_or_else(|| "docs/visibility_render.png".into());
    let scene = body_scene::body_scene(1);
    let (v, faces) = (&scene.frames[0], &scene.faces);
    let bvh = MeshBvh::build(v, faces).unwrap();
    let n = 256u32;
    let intr = Intrinsics::new(400.0, [(n as f32 - 1.0) * 0.5; 2], n, n);
    let r = bvh.render(&intr).unwrap();
    let mut facets = vec![false; faces.len()];
    bvh.facet_visibility(DEFAULT_EPS, &mut facets).unwrap();
    let mut verts = vec![false; v.len()];
    vertex_visibility(faces, &facets, &mut verts).unwrap();
    let (zmin, zmax) = r
        .depth
        .iter()
        .filter(|d| d.is_finite())
        .fold((f32::MAX, f32::MIN), |(a, b), &d| (a.min(d), b.max(d)));
    let mut img = image::RgbImage::new(3 * n, n);
    for j in 0..n {
        for i in 0..n {
            let k = (j * n + i) as usize;
            let f = r.face[k];
            let (id_px, depth_px) = if f == NO_FACE {
                ([20, 20, 30], [20, 20, 30])
            } else {
                let h = f.wrapping_mul(2654435761);
                let id = [(h >> 24) as u8 | 64, (h >> 16) as u8 | 64, (h >> 8) as u8 | 64];
                let g = (255.0 * (1.0 - (r.depth[k] - zmin) / (zmax - zmin).max(1e-6))) as u8;
                (id, [g, g, g])
            };
            img.put_pixel(i, j, image::Rgb(id_px));
            img.put_pixel(n + i, j, image::Rgb(depth_px));
            img.put_pixel(
                2 * n + i,
                j,
                image::Rgb(if f == NO_FACE { [20, 20, 30] } else { [90, 90, 90] }),
            );
        }
    }
    // Third panel: vertices projected, green = visible, red = hidden.
    for (p, &vis) in v.iter().zip(&verts) {
        let u = intr.fx * p[0] / p[2] + intr.cx;
        let w = intr.fy * p[1] / p[2] + intr.cy;
        if u >= 0.0 && w >= 0.0 && (u as u32) < n && (w as u32) < n {
            let c = if vis { [60, 230, 60] } else { [230, 50, 50] };
            img.put_pixel(2 * n + u as u32, w as u32, image::Rgb(c));
        }
    }
    img.save(&out).unwrap();
    println!(
        "wrote {out}: {} of {} facets visible, {} of {} vertices",
        facets.iter().filter(|&&b| b).count(),
        faces.len(),
        verts.iter().filter(|&&b| b).count(),
        v.len()
    );
}
