//! A Gaussian mixture over body poses, fitted on motion-capture frames: the pose prior of
//! SMPLify (Bogo et al. 2016), which fits eight full-covariance Gaussians to CMU poses and
//! penalises a pose by its best component, `min_k (x - mu_k)^T S_k^-1 (x - mu_k) / 2 - log w_k
//! + log |S_k| / 2`.
//!
//! [`PoseMixture::fit`] runs expectation-maximisation in f64 (deterministic for a seed:
//! farthest-point initialisation, a fixed number of iterations or until the mean
//! log-likelihood stops moving; a small ridge keeps every covariance invertible).
//! [`PoseMixture::energy`] is the max-mixture penalty, shifted so its minimum over poses is 0,
//! with its exact gradient (the gradient of the best component's quadratic).
//!
//! ```
//! use mocap_data::mocap::mixture::PoseMixture;
//!
//! // Two clusters in 2D.
//! let samples: Vec<Vec<f64>> = (0..200)
//!     .map(|i| {
//!         let (c, t) = (if i % 2 == 0 { -3.0 } else { 3.0 }, i as f64 * 0.37);
//!         vec![c + 0.3 * t.sin(), 0.5 * t.cos()]
//!     })
//!     .collect();
//! let gmm = PoseMixture::fit(&samples, 2, 50, 1).unwrap();
//! let mut grad = [0.0f32; 2];
//! let near = gmm.energy(&[3.0, 0.0], &mut grad);
//! let far = gmm.energy(&[0.0, 4.0], &mut grad);
//! assert!(near < far);
//! ```

use crate::rng::Rng;

/// Why a mixture could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MixtureError {
    /// Fewer samples than `2 x components`, or none.
    #[error("{samples} samples cannot fit {components} components (need at least twice as many)")]
    TooFewSamples {
        /// Samples given.
        samples: usize,
        /// Components asked for.
        components: usize,
    },
    /// A component's covariance lost positive definiteness (samples of wildly different
    /// scales).
    #[error(
        "component {component}'s covariance is not positive definite at EM iteration {iteration}"
    )]
    NotPositiveDefinite {
        /// The component.
        component: usize,
        /// The EM iteration (0-based).
        iteration: usize,
    },
    /// The samples do not all have the same, non-zero length, or hold a non-finite value.
    #[error("sample {index}: {problem}")]
    BadSample {
        /// Index of the first bad sample.
        index: usize,
        /// What is wrong with it.
        problem: &'static str,
    },
}

/// Added to every covariance's diagonal (squared radians for poses): keeps each component
/// invertible where the data has no spread (joints a capture does not move).
const RIDGE: f64 = 1e-4;

/// A fitted mixture: per component its weight, mean, precision (inverse covariance) and the
/// energy offset `-log w + log |S| / 2`, less the smallest offset.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseMixture {
    dim: usize,
    weights: Vec<f64>,
    means: Vec<Vec<f64>>,
    precisions: Vec<Vec<f64>>,
    offsets: Vec<f64>,
    log_likelihood: f64,
}

/// Cholesky factor `L` (row-major lower triangle, `L L^T = a`) of a symmetric positive
/// definite `n x n` matrix; `None` when `a` is not positive definite.
fn cholesky(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = a[i * n + j] - (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum::<f64>();
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}

/// `a^-1` from its Cholesky factor `l`.
fn inverse_from_cholesky(l: &[f64], n: usize) -> Vec<f64> {
    // Solve L L^T X = I column by column.
    let mut inv = vec![0.0; n * n];
    let mut y = vec![0.0; n];
    for c in 0..n {
        for i in 0..n {
            let b = if i == c { 1.0 } else { 0.0 };
            y[i] = (b - (0..i).map(|k| l[i * n + k] * y[k]).sum::<f64>()) / l[i * n + i];
        }
        for i in (0..n).rev() {
            let s: f64 = (i + 1..n).map(|k| l[k * n + i] * inv[k * n + c]).sum();
            inv[i * n + c] = (y[i] - s) / l[i * n + i];
        }
    }
    inv
}

/// `(x - mu)^T P (x - mu)`, and `P (x - mu)` into `out` when given.
fn quadratic(p: &[f64], mu: &[f64], x: impl Fn(usize) -> f64, out: Option<&mut [f64]>) -> f64 {
    let n = mu.len();
    let d: Vec<f64> = (0..n).map(|i| x(i) - mu[i]).collect();
    let pd: Vec<f64> = (0..n).map(|i| (0..n).map(|j| p[i * n + j] * d[j]).sum()).collect();
    let q = d.iter().zip(&pd).map(|(a, b)| a * b).sum();
    if let Some(out) = out {
        out.copy_from_slice(&pd);
    }
    q
}

impl PoseMixture {
    /// Fits `components` Gaussians to `samples` (each of the same length) with at most
    /// `iterations` EM iterations; `seed` picks the first initial centre.
    pub fn fit(
        samples: &[Vec<f64>],
        components: usize,
        iterations: usize,
        seed: u64,
    ) -> Result<Self, MixtureError> {
        let n = samples.len();
        if components == 0 || n < 2 * components {
            return Err(MixtureError::TooFewSamples { samples: n, components });
        }
        let dim = samples[0].len();
        for (index, s) in samples.iter().enumerate() {
            if s.len() != dim || dim == 0 {
                return Err(MixtureError::BadSample { index, problem: "length differs" });
            }
            if s.iter().any(|v| !v.is_finite()) {
                return Err(MixtureError::BadSample { index, problem: "non-finite value" });
            }
        }
        // Farthest-point initial centres, then hard assignments as the first responsibilities.
        let mut centres = vec![samples[Rng::new(seed).below(n)].clone()];
        let dist2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
        while centres.len() < components {
            let far = (0..n)
                .map(|i| {
                    let d: f64 =
                        centres.iter().map(|c| dist2(&samples[i], c)).fold(f64::INFINITY, f64::min);
                    (i, d)
                })
                .fold((0, -1.0), |a, b| if b.1 > a.1 { b } else { a });
            centres.push(samples[far.0].clone());
        }
        let mut resp = vec![0.0; n * components];
        for i in 0..n {
            let best = (0..components)
                .min_by(|&a, &b| {
                    dist2(&samples[i], &centres[a]).total_cmp(&dist2(&samples[i], &centres[b]))
                })
                .unwrap_or(0);
            resp[i * components + best] = 1.0;
        }
        let mut gmm = Self {
            dim,
            weights: vec![0.0; components],
            means: vec![vec![0.0; dim]; components],
            precisions: vec![vec![0.0; dim * dim]; components],
            offsets: vec![0.0; components],
            log_likelihood: f64::NEG_INFINITY,
        };
        let mut log_norm = vec![0.0; components];
        for it in 0..iterations.max(1) {
            // M step.
            for k in 0..components {
                let nk: f64 = (0..n).map(|i| resp[i * components + k]).sum::<f64>() + 1e-12;
                let mu: Vec<f64> = (0..dim)
                    .map(|d| {
                        (0..n).map(|i| resp[i * components + k] * samples[i][d]).sum::<f64>() / nk
                    })
                    .collect();
                let mut cov = vec![0.0; dim * dim];
                for i in 0..n {
                    let r = resp[i * components + k];
                    if r < 1e-12 {
                        continue;
                    }
                    let x = &samples[i];
                    for a in 0..dim {
                        let da = r * (x[a] - mu[a]);
                        for b in 0..=a {
                            cov[a * dim + b] += da * (x[b] - mu[b]);
                        }
                    }
                }
                for a in 0..dim {
                    for b in 0..=a {
                        let v = cov[a * dim + b] / nk + if a == b { RIDGE } else { 0.0 };
                        cov[a * dim + b] = v;
                        cov[b * dim + a] = v;
                    }
                }
                // The ridge makes the covariance positive definite unless rounding breaks it.
                let l = cholesky(&cov, dim)
                    .ok_or(MixtureError::NotPositiveDefinite { component: k, iteration: it })?;
                let log_det: f64 = (0..dim).map(|d| 2.0 * l[d * dim + d].ln()).sum();
                gmm.weights[k] = nk / n as f64;
                gmm.precisions[k] = inverse_from_cholesky(&l, dim);
                gmm.means[k] = mu;
                log_norm[k] = gmm.weights[k].ln()
                    - 0.5 * log_det
                    - 0.5 * dim as f64 * (2.0 * std::f64::consts::PI).ln();
            }
            // E step and the mean log-likelihood.
            let mut ll = 0.0;
            for i in 0..n {
                let lp: Vec<f64> = (0..components)
                    .map(|k| {
                        log_norm[k]
                            - 0.5
                                * quadratic(
                                    &gmm.precisions[k],
                                    &gmm.means[k],
                                    |d| samples[i][d],
                                    None,
                                )
                    })
                    .collect();
                let m = lp.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let z = m + lp.iter().map(|v| (v - m).exp()).sum::<f64>().ln();
                ll += z;
                for k in 0..components {
                    resp[i * components + k] = (lp[k] - z).exp();
                }
            }
            ll /= n as f64;
            let done = it > 0 && (ll - gmm.log_likelihood).abs() < 1e-7 * ll.abs().max(1.0);
            gmm.log_likelihood = ll;
            if done {
                break;
            }
        }
        // Energy offsets: -log w + log |S| / 2 = -(log_norm + d log(2 pi) / 2), shifted to min 0.
        let raw: Vec<f64> = log_norm.iter().map(|v| -v).collect();
        let min = raw.iter().copied().fold(f64::INFINITY, f64::min);
        gmm.offsets = raw.iter().map(|v| v - min).collect();
        Ok(gmm)
    }

    /// Number of components.
    pub fn components(&self) -> usize {
        self.weights.len()
    }

    /// Length of a pose vector.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The mixture weights.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// The component means.
    pub fn means(&self) -> &[Vec<f64>] {
        &self.means
    }

    /// Mean log-likelihood of the fitted samples (per sample, natural log).
    pub fn log_likelihood(&self) -> f64 {
        self.log_likelihood
    }

    /// The max-mixture penalty of `x` (length [`PoseMixture::dim`]): `min_k (x - mu_k)^T P_k
    /// (x - mu_k) / 2 + offset_k`, at least 0; writes its gradient `P_k* (x - mu_k*)` (the best
    /// component's) into `grad`.
    ///
    /// # Panics
    /// When `x` or `grad` is not [`PoseMixture::dim`] long (a caller's bug, not a user input).
    pub fn energy(&self, x: &[f32], grad: &mut [f32]) -> f64 {
        assert!(x.len() == self.dim && grad.len() == self.dim, "pose length != mixture dim");
        let mut best = (f64::INFINITY, vec![0.0; self.dim]);
        let mut g = vec![0.0; self.dim];
        for k in 0..self.components() {
            let q =
                quadratic(&self.precisions[k], &self.means[k], |d| f64::from(x[d]), Some(&mut g));
            let e = 0.5 * q + self.offsets[k];
            if e < best.0 {
                best = (e, g.clone());
            }
        }
        for (o, v) in grad.iter_mut().zip(&best.1) {
            *o = *v as f32;
        }
        best.0
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn cholesky_and_inverse_are_exact() {
        let a = [4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0];
        let l = cholesky(&a, 3).unwrap();
        let inv = inverse_from_cholesky(&l, 3);
        for i in 0..3 {
            for j in 0..3 {
                let llt: f64 = (0..3).map(|k| l[i * 3 + k] * l[j * 3 + k]).sum();
                assert!((llt - a[i * 3 + j]).abs() < 1e-12);
                let id: f64 = (0..3).map(|k| a[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!((id - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(cholesky(&[1.0, 2.0, 2.0, 1.0], 2).is_none());
    }

    /// Samples of two Gaussians in 3D: weights 0.3 / 0.7, known means and spreads.
    fn two_clusters() -> Vec<Vec<f64>> {
        let mut rng = Rng::new(11);
        (0..1500)
            .map(|i| {
                let (mu, sd) =
                    if i % 10 < 3 { ([-2.0, 1.0, 0.0], 0.3) } else { ([2.0, 0.0, 1.0], 0.6) };
                (0..3).map(|d| mu[d] + sd * f64::from(rng.normal())).collect()
            })
            .collect()
    }

    #[test]
    fn em_recovers_a_known_mixture() {
        let gmm = PoseMixture::fit(&two_clusters(), 2, 100, 3).unwrap();
        let k = if gmm.means()[0][0] < 0.0 { 0 } else { 1 };
        assert!((gmm.weights()[k] - 0.3).abs() < 0.02, "{:?}", gmm.weights());
        for (got, want) in gmm.means()[k].iter().zip([-2.0, 1.0, 0.0]) {
            assert!((got - want).abs() < 0.05, "{:?}", gmm.means());
        }
        for (got, want) in gmm.means()[1 - k].iter().zip([2.0, 0.0, 1.0]) {
            assert!((got - want).abs() < 0.06, "{:?}", gmm.means());
        }
        // Precision of the tight cluster ~ 1 / 0.3^2 on the diagonal.
        let p = &gmm.precisions[k];
        for d in 0..3 {
            assert!((p[d * 3 + d] * 0.09 - 1.0).abs() < 0.15, "{p:?}");
        }
        // Deterministic for a seed.
        assert_eq!(gmm, PoseMixture::fit(&two_clusters(), 2, 100, 3).unwrap());
    }

    #[test]
    fn energy_is_zero_at_the_best_mean_and_its_gradient_is_exact() {
        let gmm = PoseMixture::fit(&two_clusters(), 2, 100, 3).unwrap();
        let k = (0..2).find(|&k| gmm.offsets[k] == 0.0).unwrap();
        let mean: Vec<f32> = gmm.means()[k].iter().map(|&v| v as f32).collect();
        let mut g = [0.0f32; 3];
        assert!(gmm.energy(&mean, &mut g).abs() < 1e-9);
        assert!(g.iter().all(|v| v.abs() < 1e-4), "{g:?}");
        for x in [[-1.7f32, 0.8, 0.3], [2.5, -0.4, 1.2], [0.9, 0.2, 0.4]] {
            let e = gmm.energy(&x, &mut g);
            assert!(e > 0.0);
            for d in 0..3 {
                let h = 1e-3f32;
                let (mut a, mut b) = (x, x);
                a[d] += h;
                b[d] -= h;
                let fd = (gmm.energy(&a, &mut [0.0; 3]) - gmm.energy(&b, &mut [0.0; 3]))
                    / (2.0 * f64::from(h));
                assert!(
                    (f64::from(g[d]) - fd).abs() < 1e-3 * fd.abs().max(1.0),
                    "{x:?} {d}: {} vs {fd}",
                    g[d]
                );
            }
        }
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let s = vec![vec![0.0, 1.0]; 3];
        assert_eq!(
            PoseMixture::fit(&s, 2, 10, 0),
            Err(MixtureError::TooFewSamples { samples: 3, components: 2 })
        );
        let mut s = vec![vec![0.0, 1.0]; 8];
        s[5] = vec![0.0];
        assert!(matches!(
            PoseMixture::fit(&s, 2, 10, 0),
            Err(MixtureError::BadSample { index: 5, .. })
        ));
        s[5] = vec![f64::NAN, 0.0];
        assert!(matches!(
            PoseMixture::fit(&s, 2, 10, 0),
            Err(MixtureError::BadSample { index: 5, .. })
        ));
    }
}
