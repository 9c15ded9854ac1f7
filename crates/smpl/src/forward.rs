//! The batched forward pass (SPEC.md sections 1-7).

use mocap_types::NUM_JOINTS;
use rayon::prelude::*;

use crate::blend::{self, multiversion};
use crate::body_model::{BodyModel, SparseWeights};
use crate::error::{Result, SmplError};
use crate::model::NUM_POSE_BLEND;
use crate::rodrigues::{mul3, rodrigues};
use crate::workspace::{Sample, Workspace, CHUNK};

/// The axis-angle pose of a batch.
#[derive(Debug, Clone, Copy)]
pub enum Pose<'a> {
    /// `B x 72`: the root (global orientation) then the 23 body joints, per sample.
    Full(&'a [f32]),
    /// `B x 69`: the 23 body joints only; the root orientation is zero (`R_0 = I`). This is the
    /// natural input when a camera rotation stands in for the global orientation.
    Body(&'a [f32]),
}

/// The inputs of one batched forward pass. All slices are row-major per sample.
#[derive(Debug, Clone, Copy)]
pub struct ForwardInput<'a> {
    /// Number of samples `B`.
    pub batch: usize,
    /// Shape coefficients, `B x NB` ([`BodyModel::num_betas`]).
    pub betas: &'a [f32],
    /// Axis-angle pose, radians.
    pub pose: Pose<'a>,
    /// Translation, `B x 3` metres, added last; `None` means zero.
    pub transl: Option<&'a [f32]>,
}

impl<'a> ForwardInput<'a> {
    /// Input with the given shapes and pose and no translation.
    pub fn new(batch: usize, betas: &'a [f32], pose: Pose<'a>) -> Self {
        Self { batch, betas, pose, transl: None }
    }

    /// The same input with a translation (`B x 3`).
    pub fn with_transl(mut self, transl: &'a [f32]) -> Self {
        self.transl = Some(transl);
        self
    }
}

/// The outputs of a forward pass, borrowed from the [`Workspace`].
#[derive(Debug, Clone, Copy)]
pub struct Output<'w> {
    /// Number of samples `B`.
    pub batch: usize,
    /// Vertices per sample `V`.
    pub num_vertices: usize,
    /// Joints per sample `J` (24 plus extra keypoints).
    pub num_joints: usize,
    /// `B x V x 3` vertices, metres.
    pub vertices: &'w [f32],
    /// `B x J x 3` joints (24 skeleton joints, then the extra keypoints), metres.
    pub joints: &'w [f32],
}

/// Checks that `values` holds `batch x per_sample` finite numbers.
pub(crate) fn check_values(
    argument: &'static str,
    values: &[f32],
    per_sample: usize,
    batch: usize,
) -> Result<()> {
    let want = batch * per_sample;
    if values.len() != want {
        return Err(SmplError::BadInput {
            argument,
            message: format!(
                "expected batch {batch} x {per_sample} = {want} values, got {}",
                values.len()
            ),
        });
    }
    // A branch-free scan first (vectorises); locate the culprit only on failure.
    let bad = values.chunks(4096).any(|c| c.iter().fold(false, |acc, x| acc | !x.is_finite()));
    if let Some(i) = values.iter().position(|x| bad && !x.is_finite()) {
        return Err(SmplError::BadInput {
            argument,
            message: format!(
                "value {i} (sample {}, entry {}) is not finite ({})",
                i / per_sample.max(1),
                i % per_sample.max(1),
                values[i]
            ),
        });
    }
    Ok(())
}

impl BodyModel {
    /// Runs the forward pass on a batch, exactly as smplx's `SMPL.forward` (see SPEC.md).
    ///
    /// The outputs (and the state [`BodyModel::vjp`] needs) stay in `ws`; the returned
    /// [`Output`] borrows them.
    ///
    /// # Errors
    /// [`SmplError::BadInput`] naming `betas`, `pose` or `transl` if a slice does not hold
    /// `batch` samples or holds a NaN or infinite value.
    pub fn forward<'w>(
        &self,
        input: &ForwardInput<'_>,
        ws: &'w mut Workspace,
    ) -> Result<Output<'w>> {
        let b = input.batch;
        check_values("betas", input.betas, self.nb, b)?;
        let (pose, per) = match input.pose {
            Pose::Full(p) => (p, 3 * NUM_JOINTS),
            Pose::Body(p) => (p, 3 * (NUM_JOINTS - 1)),
        };
        check_values("pose", pose, per, b)?;
        if let Some(t) = input.transl {
            check_values("transl", t, 3, b)?;
        }

        // One hand-off into rayon's pool per call: the stages below then split and join on
        // pool threads without further wake-ups of the calling thread.
        rayon::scope(|_| self.forward_in_pool(input, pose, per, ws));
        Ok(Output {
            batch: b,
            num_vertices: self.nv,
            num_joints: self.num_output_joints(),
            vertices: &ws.vertices,
            joints: &ws.joints,
        })
    }

    /// The stages of [`BodyModel::forward`] on validated input (`pose` has `per` values per
    /// sample, 72 or 69).
    fn forward_in_pool(
        &self,
        input: &ForwardInput<'_>,
        pose: &[f32],
        per: usize,
        ws: &mut Workspace,
    ) {
        let b = input.batch;
        ws.prepare_forward(self, b);
        let nx = self.nb + NUM_POSE_BLEND;
        let n3 = 3 * self.nv;

        // 1. Per sample: rest joints, Rodrigues, pose feature, kinematic chain.
        ws.samples.par_iter_mut().zip(ws.x.par_chunks_mut(nx)).enumerate().for_each(
            |(i, (s, x))| {
                let betas = &input.betas[i * self.nb..(i + 1) * self.nb];
                let mut full = [0.0f64; 3 * NUM_JOINTS];
                let skip = 3 * NUM_JOINTS - per;
                for (f, &p) in full[skip..].iter_mut().zip(&pose[i * per..(i + 1) * per]) {
                    *f = f64::from(p);
                }
                let transl = match input.transl {
                    Some(t) => [t[3 * i], t[3 * i + 1], t[3 * i + 2]],
                    None => [0.0; 3],
                };
                self.pose_sample(betas, full, transl, s, x);
            },
        );

        // 2. v_posed = template + [betas, pose_feature] * [shapedirs; posedirs] (tile-major).
        blend::forward(b, nx, n3, &ws.x, &self.blend, &self.data().v_template, &mut ws.v_posed);

        // 3. Linear blend skinning, threaded over samples and vertex chunks.
        let skin = &self.skin;
        let v_posed = &ws.v_posed;
        ws.vertices.par_chunks_mut(n3).zip(ws.samples.par_iter()).enumerate().for_each(
            |(i, (verts, s))| {
                verts.par_chunks_mut(3 * CHUNK).enumerate().for_each(|(c, out)| {
                    let vp = blend::tile_row(v_posed, b, n3, c, i);
                    skin_chunk(skin, &s.a, s.transl, c * CHUNK, vp, out);
                });
            },
        );

        // 4. Joints: the 24 posed joints, then the extra keypoints, all with transl.
        let nj = self.num_output_joints();
        for (i, s) in ws.samples.iter().enumerate() {
            let out = &mut ws.joints[i * 3 * nj..(i + 1) * 3 * nj];
            for k in 0..NUM_JOINTS {
                for c in 0..3 {
                    out[3 * k + c] = (s.t_global[k][c] + f64::from(s.transl[c])) as f32;
                }
            }
            let verts = &ws.vertices[i * n3..(i + 1) * n3];
            for (e, &v) in self.extra_ids.iter().enumerate() {
                let v = v as usize;
                out[3 * (NUM_JOINTS + e)..3 * (NUM_JOINTS + e) + 3]
                    .copy_from_slice(&verts[3 * v..3 * v + 3]);
            }
        }

        ws.model_id = self.id;
    }

    /// Rest joints, rotations, pose feature and kinematic chain of one sample.
    fn pose_sample(
        &self,
        betas: &[f32],
        pose: [f64; 3 * NUM_JOINTS],
        transl: [f32; 3],
        s: &mut Sample,
        x: &mut [f32],
    ) {
        s.pose = pose;
        s.transl = transl;
        s.j_rest = self.rest_joints_f64(betas);
        x[..self.nb].copy_from_slice(betas);
        for k in 0..NUM_JOINTS {
            s.rot[k] = rodrigues([pose[3 * k], pose[3 * k + 1], pose[3 * k + 2]]);
        }
        let feature = &mut x[self.nb..];
        for k in 1..NUM_JOINTS {
            for (q, &r) in s.rot[k].iter().enumerate() {
                let delta = if q % 4 == 0 { 1.0 } else { 0.0 };
                feature[(k - 1) * 9 + q] = (r - delta) as f32;
            }
        }
        let j = &s.j_rest;
        s.rot_global[0] = s.rot[0];
        s.t_global[0] = [j[0], j[1], j[2]];
        for k in 1..NUM_JOINTS {
            let p = self.parents[k];
            let rp = s.rot_global[p];
            let t = [j[3 * k] - j[3 * p], j[3 * k + 1] - j[3 * p + 1], j[3 * k + 2] - j[3 * p + 2]];
            s.rot_global[k] = mul3(&rp, &s.rot[k]);
            let tp = s.t_global[p];
            for r in 0..3 {
                s.t_global[k][r] =
                    rp[3 * r] * t[0] + rp[3 * r + 1] * t[1] + rp[3 * r + 2] * t[2] + tp[r];
            }
        }
        for k in 0..NUM_JOINTS {
            let (rg, tg) = (&s.rot_global[k], &s.t_global[k]);
            let jk = [j[3 * k], j[3 * k + 1], j[3 * k + 2]];
            for r in 0..3 {
                let rj = rg[3 * r] * jk[0] + rg[3 * r + 1] * jk[1] + rg[3 * r + 2] * jk[2];
                s.a[k][4 * r] = rg[3 * r] as f32;
                s.a[k][4 * r + 1] = rg[3 * r + 1] as f32;
                s.a[k][4 * r + 2] = rg[3 * r + 2] as f32;
                s.a[k][4 * r + 3] = (tg[r] - rj) as f32;
            }
        }
    }
}

/// The blended skinning transform of vertex `v`: `sum_k w[v, k] A_k` (3 x 4 row-major, padded
/// to 16 lanes).
#[inline(always)]
pub(crate) fn blended_transform(
    skin: &SparseWeights,
    a: &[[f32; 16]; NUM_JOINTS],
    v: usize,
) -> [f32; 16] {
    let (e0, e1) = (skin.offsets[v] as usize, skin.offsets[v + 1] as usize);
    let mut m = [0.0f32; 16];
    for (&k, &w) in skin.joints[e0..e1].iter().zip(&skin.weights[e0..e1]) {
        let ak = &a[k as usize];
        for q in 0..16 {
            m[q] += w * ak[q];
        }
    }
    m
}

multiversion! {
    /// Skins the vertices `v0 .. v0 + vp.len() / 3` and adds the translation.
    fn skin_chunk(
        skin: &SparseWeights,
        a: &[[f32; 16]; NUM_JOINTS],
        transl: [f32; 3],
        v0: usize,
        vp: &[f32],
        out: &mut [f32],
    ) => skin_chunk_generic
}

#[inline(always)]
fn skin_chunk_generic<const FMA: bool>(
    skin: &SparseWeights,
    a: &[[f32; 16]; NUM_JOINTS],
    transl: [f32; 3],
    v0: usize,
    vp: &[f32],
    out: &mut [f32],
) {
    for (i, (o, p)) in out.chunks_exact_mut(3).zip(vp.chunks_exact(3)).enumerate() {
        let m = blended_transform(skin, a, v0 + i);
        for r in 0..3 {
            o[r] = m[4 * r] * p[0]
                + m[4 * r + 1] * p[1]
                + m[4 * r + 2] * p[2]
                + m[4 * r + 3]
                + transl[r];
        }
    }
}
