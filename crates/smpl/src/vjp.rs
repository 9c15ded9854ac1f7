//! The exact reverse-mode gradient of the forward pass.

use mocap_types::NUM_JOINTS;
use rayon::prelude::*;

use crate::blend::{self, madd, multiversion};
use crate::body_model::{BodyModel, SparseWeights};
use crate::error::{Result, SmplError};
use crate::forward::{blended_transform, check_values};
use crate::model::NUM_POSE_BLEND;
use crate::rodrigues::{mul3, rodrigues_vjp, transpose3};
use crate::workspace::{fit, Sample, Workspace, CHUNK, PARTIAL};

/// Gradients of a scalar loss with respect to the inputs of the last forward pass, borrowed
/// from the [`Workspace`].
#[derive(Debug, Clone, Copy)]
pub struct Gradients<'w> {
    /// Number of samples `B`.
    pub batch: usize,
    /// d loss / d betas, `B x NB`.
    pub betas: &'w [f32],
    /// d loss / d pose, `B x 72` axis-angle values, root first (also for a [`crate::Pose::Body`]
    /// input, whose root gradient is then the gradient at zero orientation).
    pub pose: &'w [f32],
    /// d loss / d transl, `B x 3`.
    pub transl: &'w [f32],
}

impl BodyModel {
    /// Reverse-mode gradient of the last [`BodyModel::forward`] run with `ws`.
    ///
    /// `grad_vertices` is d loss / d vertices (`B x V x 3`), `grad_joints` d loss / d joints
    /// (`B x J x 3`, the same layout as the forward output, extras included); `None` means
    /// zero. The forward state in `ws` is kept, so several vjps may follow one forward pass.
    ///
    /// # Errors
    /// [`SmplError::BadInput`] naming `workspace` if `ws` holds no forward pass of this model,
    /// or `grad_vertices` / `grad_joints` if a slice has the wrong length or a non-finite
    /// value.
    pub fn vjp<'w>(
        &self,
        ws: &'w mut Workspace,
        grad_vertices: Option<&[f32]>,
        grad_joints: Option<&[f32]>,
    ) -> Result<Gradients<'w>> {
        if ws.model_id != self.id {
            return Err(SmplError::BadInput {
                argument: "workspace",
                message: "holds no forward pass of this model (call forward with it first)".into(),
            });
        }
        let b = ws.batch;
        let nj = self.num_output_joints();
        let n3 = 3 * self.nv;
        if let Some(g) = grad_vertices {
            check_values("grad_vertices", g, n3, b)?;
        }
        if let Some(g) = grad_joints {
            check_values("grad_joints", g, 3 * nj, b)?;
        }

        rayon::scope(|_| self.vjp_in_pool(ws, grad_vertices, grad_joints));
        Ok(Gradients { batch: b, betas: &ws.g_betas, pose: &ws.g_pose, transl: &ws.g_transl })
    }

    /// The stages of [`BodyModel::vjp`] on validated input, run inside rayon's pool.
    fn vjp_in_pool(
        &self,
        ws: &mut Workspace,
        grad_vertices: Option<&[f32]>,
        grad_joints: Option<&[f32]>,
    ) {
        let b = ws.batch;
        let nj = self.num_output_joints();
        let (nb, n3, nx) = (self.nb, 3 * self.nv, self.nb + NUM_POSE_BLEND);
        // The vertex gradient, with the extra keypoints' gradients scattered onto their
        // vertices (extras are copies of vertices, after transl).
        let extras = !self.extra_ids.is_empty() && grad_joints.is_some();
        let g_vertices: &[f32] = match (grad_vertices, extras) {
            (Some(g), false) => g,
            _ => {
                fit(&mut ws.g_vertices, b * n3);
                match grad_vertices {
                    Some(g) => ws.g_vertices.copy_from_slice(g),
                    None => ws.g_vertices.fill(0.0),
                }
                if let (true, Some(gj)) = (extras, grad_joints) {
                    for i in 0..b {
                        for (e, &v) in self.extra_ids.iter().enumerate() {
                            let src = &gj[(i * nj + NUM_JOINTS + e) * 3..][..3];
                            let dst = &mut ws.g_vertices[i * n3 + 3 * v as usize..][..3];
                            for c in 0..3 {
                                dst[c] += src[c];
                            }
                        }
                    }
                }
                &ws.g_vertices
            }
        };

        // 1. Per tile of vertices (threaded): skinning backward gives d v_posed (tile-major)
        //    and partial sums of d A_k and d transl; then, while that block is in cache, its
        //    part of d [betas, pose_feature] = d v_posed * [shapedirs; posedirs]^T.
        let chunks = self.nv.div_ceil(CHUNK);
        fit(&mut ws.g_v_posed, b * blend::padded(n3));
        fit(&mut ws.partial, chunks * b * PARTIAL);
        fit(&mut ws.blend_partial, chunks * b * nx);
        let (skin, packed) = (&self.skin, &self.blend);
        let (v_posed, samples) = (&ws.v_posed, &ws.samples);
        ws.g_v_posed
            .par_chunks_mut(b * blend::TILE)
            .zip(ws.partial.par_chunks_mut(b * PARTIAL))
            .zip(ws.blend_partial.par_chunks_mut(b * nx))
            .enumerate()
            .for_each(|(c, ((block, part), blend_part))| {
                let (wp, w) = (block.len() / b, blend::tile_width(n3, c));
                for (i, (gvp, part)) in
                    block.chunks_exact_mut(wp).zip(part.chunks_exact_mut(PARTIAL)).enumerate()
                {
                    let (gvp, pad) = gvp.split_at_mut(w);
                    pad.fill(0.0);
                    let vp = blend::tile_row(v_posed, b, n3, c, i);
                    let gv = &g_vertices[i * n3 + c * 3 * CHUNK..i * n3 + c * 3 * CHUNK + w];
                    skin_chunk_vjp(skin, &samples[i].a, c * CHUNK, vp, gv, gvp, part);
                }
                blend::backward_tile(b, nx, n3, c, block, packed, blend_part);
            });

        // 2. Sum the tiles' blend products.
        fit(&mut ws.g_x, b * nx);
        blend::sum_tiles(b, nx, &ws.blend_partial, &mut ws.g_x);

        // 3. Per sample: kinematic chain and Rodrigues backward, joint regression.
        fit(&mut ws.g_betas, b * nb);
        fit(&mut ws.g_pose, b * 3 * NUM_JOINTS);
        fit(&mut ws.g_transl, b * 3);
        let (partial, g_x) = (&ws.partial, &ws.g_x);
        ws.samples
            .par_iter()
            .zip(ws.g_betas.par_chunks_mut(nb))
            .zip(ws.g_pose.par_chunks_mut(3 * NUM_JOINTS))
            .zip(ws.g_transl.par_chunks_mut(3))
            .enumerate()
            .for_each(|(i, (((s, gb), gp), gt))| {
                let gj = grad_joints.map(|g| &g[i * 3 * nj..(i * nj + NUM_JOINTS) * 3]);
                let part =
                    partial.chunks_exact(b * PARTIAL).map(|p| &p[i * PARTIAL..(i + 1) * PARTIAL]);
                self.sample_vjp(s, part, &g_x[i * nx..(i + 1) * nx], gj, gb, gp, gt);
            });
    }

    /// Gradient of one sample through the chain, Rodrigues and the joint regression.
    #[allow(clippy::too_many_arguments)]
    fn sample_vjp<'p>(
        &self,
        s: &Sample,
        partial: impl Iterator<Item = &'p [f32]>,
        g_x: &[f32],
        g_joints: Option<&[f32]>,
        g_betas: &mut [f32],
        g_pose: &mut [f32],
        g_transl: &mut [f32],
    ) {
        // Sum the per-chunk partials in f64.
        let mut g_a = [[0.0f64; 12]; NUM_JOINTS];
        let mut gt = [0.0f64; 3];
        for part in partial {
            for k in 0..NUM_JOINTS {
                for q in 0..12 {
                    g_a[k][q] += f64::from(part[12 * k + q]);
                }
            }
            for (t, &p) in gt.iter_mut().zip(&part[12 * NUM_JOINTS..]) {
                *t += f64::from(p);
            }
        }
        let g_jp = |k: usize, c: usize| g_joints.map_or(0.0, |g| f64::from(g[3 * k + c]));
        for k in 0..NUM_JOINTS {
            for (c, t) in gt.iter_mut().enumerate() {
                *t += g_jp(k, c);
            }
        }

        // A_k = [RG_k | tG_k - RG_k J_k]; posed joint k = tG_k.
        let j = &s.j_rest;
        let mut g_rg = [[0.0f64; 9]; NUM_JOINTS];
        let mut g_tg = [[0.0f64; 3]; NUM_JOINTS];
        let mut g_j = [0.0f64; 3 * NUM_JOINTS];
        for k in 0..NUM_JOINTS {
            let ga = &g_a[k];
            let rg = &s.rot_global[k];
            for r in 0..3 {
                let gat = ga[4 * r + 3];
                for c in 0..3 {
                    g_rg[k][3 * r + c] = ga[4 * r + c] - gat * j[3 * k + c];
                    // d J_k from -RG_k J_k: -RG_k^T gat
                    g_j[3 * k + c] -= rg[3 * r + c] * gat;
                }
                g_tg[k][r] = gat + g_jp(k, r);
            }
        }
        // Reverse the chain: RG_k = RG_p R_k, tG_k = RG_p (J_k - J_p) + tG_p.
        let mut g_rot = [[0.0f64; 9]; NUM_JOINTS];
        for k in (1..NUM_JOINTS).rev() {
            let p = self.parents[k];
            let rp = s.rot_global[p];
            let t = [j[3 * k] - j[3 * p], j[3 * k + 1] - j[3 * p + 1], j[3 * k + 2] - j[3 * p + 2]];
            let grk = g_rg[k];
            let gtk = g_tg[k];
            let d_rp = mul3(&grk, &transpose3(&s.rot[k]));
            let rpt = transpose3(&rp);
            g_rot[k] = mul3(&rpt, &grk);
            for r in 0..3 {
                for c in 0..3 {
                    g_rg[p][3 * r + c] += d_rp[3 * r + c] + gtk[r] * t[c];
                }
                g_tg[p][r] += gtk[r];
            }
            for c in 0..3 {
                let gt_c = rpt[3 * c] * gtk[0] + rpt[3 * c + 1] * gtk[1] + rpt[3 * c + 2] * gtk[2];
                g_j[3 * k + c] += gt_c;
                g_j[3 * p + c] -= gt_c;
            }
        }
        g_rot[0] = g_rg[0];
        for c in 0..3 {
            g_j[c] += g_tg[0][c];
        }

        // Pose feature R_k - I (k >= 1) feeds the pose blend shapes.
        let g_feature = &g_x[self.nb..];
        for k in 1..NUM_JOINTS {
            for q in 0..9 {
                g_rot[k][q] += f64::from(g_feature[(k - 1) * 9 + q]);
            }
        }
        for k in 0..NUM_JOINTS {
            let r = [s.pose[3 * k], s.pose[3 * k + 1], s.pose[3 * k + 2]];
            let g = rodrigues_vjp(r, &g_rot[k]);
            for c in 0..3 {
                g_pose[3 * k + c] = g[c] as f32;
            }
        }

        // Betas: through the blend shapes and through the rest joints.
        for (l, gbl) in g_betas.iter_mut().enumerate() {
            let via_joints: f64 =
                (0..3 * NUM_JOINTS).map(|i| self.j_shapedirs[i * self.nb + l] * g_j[i]).sum();
            *gbl = (f64::from(g_x[l]) + via_joints) as f32;
        }
        for c in 0..3 {
            g_transl[c] = gt[c] as f32;
        }
    }
}

multiversion! {
    /// Skinning backward for vertices `v0 ..`: writes d v_posed and the chunk's partial sums
    /// of d A_k (24 x 12) and d transl (3) into `partial`.
    fn skin_chunk_vjp(
        skin: &SparseWeights,
        a: &[[f32; 16]; NUM_JOINTS],
        v0: usize,
        vp: &[f32],
        gv: &[f32],
        gvp: &mut [f32],
        partial: &mut [f32],
    ) => skin_vjp_generic
}

#[inline(always)]
fn skin_vjp_generic<const FMA: bool>(
    skin: &SparseWeights,
    a: &[[f32; 16]; NUM_JOINTS],
    v0: usize,
    vp: &[f32],
    gv: &[f32],
    gvp: &mut [f32],
    partial: &mut [f32],
) {
    let mut g_a = [[0.0f32; 16]; NUM_JOINTS];
    let mut gt = [0.0f32; 3];
    let rows = vp.chunks_exact(3).zip(gv.chunks_exact(3)).zip(gvp.chunks_exact_mut(3));
    for (i, ((p, g), o)) in rows.enumerate() {
        let v = v0 + i;
        let m = blended_transform(skin, a, v);
        for c in 0..3 {
            o[c] = m[c] * g[0] + m[4 + c] * g[1] + m[8 + c] * g[2];
            gt[c] += g[c];
        }
        // d M_v = g [p; 1]^T, shared by every joint of the vertex, weighted.
        let outer = [
            g[0] * p[0],
            g[0] * p[1],
            g[0] * p[2],
            g[0],
            g[1] * p[0],
            g[1] * p[1],
            g[1] * p[2],
            g[1],
            g[2] * p[0],
            g[2] * p[1],
            g[2] * p[2],
            g[2],
            0.0,
            0.0,
            0.0,
            0.0,
        ];
        let (e0, e1) = (skin.offsets[v] as usize, skin.offsets[v + 1] as usize);
        for (&k, &w) in skin.joints[e0..e1].iter().zip(&skin.weights[e0..e1]) {
            let gk = &mut g_a[k as usize];
            for q in 0..16 {
                gk[q] = madd::<FMA>(w, outer[q], gk[q]);
            }
        }
    }
    for k in 0..NUM_JOINTS {
        partial[12 * k..12 * k + 12].copy_from_slice(&g_a[k][..12]);
    }
    partial[12 * NUM_JOINTS..PARTIAL].copy_from_slice(&gt);
}
