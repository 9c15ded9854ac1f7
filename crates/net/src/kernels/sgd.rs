//! The gradient-descent update (plain or heavy-ball momentum), beside Adam's.

use rayon::prelude::*;

use crate::config::SgdConfig;
use crate::simd::{multiversion, SimdLevel};

/// SGD update of `p` by the gradient `g` ([`SgdConfig`] documents the rule): with momentum 0,
/// `p -= lr * g` and `velocity` is not read or written; otherwise
/// `velocity = momentum * velocity + g; p -= lr * velocity`. No fused multiply-add, so every
/// SIMD level gives the same bits.
pub(crate) fn sgd_update(
    lvl: SimdLevel,
    p: &mut [f32],
    g: &[f32],
    velocity: &mut [f32],
    cfg: &SgdConfig,
) {
    const CH: usize = 8192;
    let (lr, mu) = (cfg.lr, cfg.momentum);
    if mu == 0.0 {
        p.par_chunks_mut(CH).zip(g.par_chunks(CH)).for_each(|(p, g)| sgd_plain(lvl, p, g, lr));
    } else {
        p.par_chunks_mut(CH)
            .zip(g.par_chunks(CH))
            .zip(velocity.par_chunks_mut(CH))
            .for_each(|((p, g), u)| sgd_momentum(lvl, p, g, u, lr, mu));
    }
}

multiversion! {
    /// One chunk of [`sgd_update`] without momentum.
    fn sgd_plain(p: &mut [f32], g: &[f32], lr: f32) {
        for (p, g) in p.iter_mut().zip(g) {
            *p -= lr * *g;
        }
    }
}

multiversion! {
    /// One chunk of [`sgd_update`] with momentum `mu`.
    fn sgd_momentum(p: &mut [f32], g: &[f32], u: &mut [f32], lr: f32, mu: f32) {
        for ((p, g), u) in p.iter_mut().zip(g).zip(u.iter_mut()) {
            *u = mu * *u + *g;
            *p -= lr * *u;
        }
    }
}
