//! The workloads of smplx's `bench2.py`, shared by the criterion and the timing bench.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Standard normal sample (Box-Muller).
fn normal(rng: &mut StdRng) -> f32 {
    let (u, v): (f32, f32) = (rng.gen_range(1e-7..1.0), rng.gen_range(0.0..1.0));
    (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
}

/// Inputs and upstream gradients of one batch.
#[derive(Clone)]
pub struct Workload {
    pub batch: usize,
    pub betas: Vec<f32>,
    pub pose: Vec<f32>,
    pub transl: Vec<f32>,
    /// d loss / d vertices: the same random `W_v` for every sample.
    pub gv: Vec<f32>,
    /// d loss / d joints (24 per sample): the same random `W_j` for every sample.
    pub gj: Vec<f32>,
}

/// Batches 1, 8 and 64 for a model of `nv` vertices and 10 betas: betas N(0,1), body pose
/// 0.3 N(0,1), global orientation 0.5 N(0,1), transl N(0,1).
pub fn workloads(nv: usize) -> Vec<Workload> {
    let mut rng = StdRng::seed_from_u64(0);
    let gv1: Vec<f32> = (0..3 * nv).map(|_| normal(&mut rng)).collect();
    let gj1: Vec<f32> = (0..72).map(|_| normal(&mut rng)).collect();
    [1usize, 8, 64]
        .into_iter()
        .map(|batch| Workload {
            batch,
            betas: (0..batch * 10).map(|_| normal(&mut rng)).collect(),
            pose: (0..batch * 72)
                .map(|i| if i % 72 < 3 { 0.5 } else { 0.3 } * normal(&mut rng))
                .collect(),
            transl: (0..batch * 3).map(|_| normal(&mut rng)).collect(),
            gv: (0..batch).flat_map(|_| gv1.iter().copied()).collect(),
            gj: (0..batch).flat_map(|_| gj1.iter().copied()).collect(),
        })
        .collect()
}
