//! Contact sheets of retargeted motion: the source skeleton beside the SMPL body it drives.

use super::retarget::{JointMap, Retargeter};
use super::Clip;
use crate::error::{DataError, Result};
use crate::generate::draw_line;
use image::{Rgb, RgbImage};
use mocap_smpl::{BodyModel, ForwardInput, Pose, Workspace};
use mocap_visibility::{Intrinsics, MeshBvh, NO_FACE};

/// A pinhole camera 3.2 m in front of the body (turned 30 degrees to show depth), looking at
/// the pelvis: world point to pixel.
struct View {
    centre: [f64; 3],
    yaw: f64,
    focal: f64,
    size: f64,
}

impl View {
    fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1], p[2] - self.centre[2]];
        let (s, c) = (libm::sin(self.yaw), libm::cos(self.yaw));
        // Turn the world about y, then OpenCV axes: x right, y down, z forward (towards -z).
        let (x, z) = (c * d[0] + s * d[2], -s * d[0] + c * d[2]);
        [x, -d[1], 3.2 - z]
    }
    fn project(&self, p: [f64; 3]) -> [f32; 2] {
        let c = self.to_camera(p);
        let z = c[2].max(0.1);
        [
            (self.focal * c[0] / z + 0.5 * self.size) as f32,
            (self.focal * c[1] / z + 0.5 * self.size) as f32,
        ]
    }
}

/// One row per clip, `per_clip` frames spread over the clip, each frame two `panel`-pixel
/// squares: the source skeleton (blue; end sites included) and the retargeted SMPL body of
/// `model` at zero betas, shaded, with the source skeleton drawn over it.
pub fn contact_sheet(
    model: &BodyModel,
    clips: &[(&Clip, &JointMap)],
    per_clip: usize,
    panel: u32,
) -> Result<RgbImage> {
    let per_clip = per_clip.max(1);
    let betas = vec![0.0f32; model.num_betas()];
    let rest = super::retarget::rest_joints(model, &betas)
        .map_err(|e| DataError::Setting { setting: "model".into(), message: e.to_string() })?;
    let mut sheet = RgbImage::from_pixel(
        2 * panel * per_clip as u32,
        panel * clips.len().max(1) as u32,
        Rgb([255, 255, 255]),
    );
    let mut ws = Workspace::new();
    for (row, (clip, map)) in clips.iter().enumerate() {
        let rt = Retargeter::new(map, &clip.skeleton, &rest)?;
        let times: Vec<f64> =
            (0..per_clip).map(|i| clip.duration() * i as f64 / per_clip as f64).collect();
        let r = rt.retarget(clip, &times);
        let poses: Vec<f32> = r.frames.iter().flat_map(|f| f.pose).collect();
        let transl: Vec<f32> = r.frames.iter().flat_map(|f| f.transl).collect();
        let all_betas: Vec<f32> = (0..per_clip).flat_map(|_| betas.iter().copied()).collect();
        let input =
            ForwardInput::new(per_clip, &all_betas, Pose::Full(&poses)).with_transl(&transl);
        let out = model.forward(&input, &mut ws).map_err(|e| DataError::Generate {
            sequence: row,
            message: format!("body model: {e}"),
        })?;
        let nv = out.num_vertices;
        for (col, (joints, src)) in r.joints.iter().zip(&r.source_points).enumerate() {
            let view = View {
                centre: [joints[0][0], joints[0][1] - 0.1, joints[0][2]],
                yaw: 0.5,
                focal: 1.15 * f64::from(panel),
                size: f64::from(panel),
            };
            let mut left = RgbImage::from_pixel(panel, panel, Rgb([250, 250, 250]));
            let mut right = RgbImage::from_pixel(panel, panel, Rgb([235, 235, 240]));
            // SMPL body.
            let verts: Vec<[f32; 3]> = out.vertices[col * nv * 3..(col + 1) * nv * 3]
                .chunks(3)
                .map(|v| view.to_camera([v[0], v[1], v[2]].map(f64::from)).map(|x| x as f32))
                .collect();
            let faces = model.faces();
            let bvh = MeshBvh::build(&verts, faces).map_err(|e| DataError::Generate {
                sequence: row,
                message: format!("render: {e}"),
            })?;
            let intr = Intrinsics::new(view.focal as f32, [0.5 * panel as f32; 2], panel, panel);
            let img = bvh.render(&intr).map_err(|e| DataError::Generate {
                sequence: row,
                message: format!("render: {e}"),
            })?;
            for (i, &f) in img.face.iter().enumerate() {
                if f == NO_FACE {
                    continue;
                }
                let [a, b, c] = faces[f as usize].map(|v| verts[v as usize]);
                let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                let n = [
                    e1[1] * e2[2] - e1[2] * e2[1],
                    e1[2] * e2[0] - e1[0] * e2[2],
                    e1[0] * e2[1] - e1[1] * e2[0],
                ];
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
                let shade = 0.25 + 0.75 * (n[2] / len).abs();
                let g = (200.0 * shade) as u8;
                right.put_pixel(i as u32 % panel, i as u32 / panel, Rgb([g, g / 8 * 7, g / 4 * 3]));
            }
            // Source skeleton: joint to parent, end site to its joint.
            let skel = &clip.skeleton;
            let mut segs: Vec<(usize, usize)> =
                (0..skel.num_joints()).filter_map(|k| skel.parents[k].map(|p| (p, k))).collect();
            segs.extend(
                skel.end_sites.iter().enumerate().map(|(i, e)| (e.1, skel.num_joints() + i)),
            );
            for (a, b) in segs {
                let (pa, pb) = (view.project(src[a]), view.project(src[b]));
                for (img, colour) in
                    [(&mut left, Rgb([20, 60, 200])), (&mut right, Rgb([30, 80, 230]))]
                {
                    draw_line(img, pa, pb, colour);
                    draw_line(img, [pa[0] + 1.0, pa[1]], [pb[0] + 1.0, pb[1]], colour);
                }
            }
            let x0 = 2 * panel * col as u32;
            let y0 = panel * row as u32;
            image::imageops::replace(&mut sheet, &left, i64::from(x0), i64::from(y0));
            image::imageops::replace(&mut sheet, &right, i64::from(x0 + panel), i64::from(y0));
        }
    }
    Ok(sheet)
}
