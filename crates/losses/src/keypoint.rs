//! Keypoint loss (paper Eq. 4): projected joints against detected 2D keypoints.

use mocap_types::Keypoints2d;

use crate::error::check_len;
use crate::{LossError, Reduction};

/// Confidence-weighted squared L2 distance between projected joints `x_j` and 2D keypoints
/// `k_j` with confidences `c_j` (0 = missing):
///
/// - [`Reduction::Sum`]: `L = sum_j c_j |x_j - k_j|^2`;
/// - [`Reduction::Mean`]: the same divided by `sum_j c_j` (a confidence-weighted mean squared
///   distance in pixels squared).
///
/// Keypoints with confidence 0 take no part: their position is not read (it may be NaN), their
/// gradient is 0. If every confidence is 0 (or there is no keypoint) the loss is 0 with a zero
/// gradient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeypointLoss {
    /// Sum or confidence-weighted mean.
    pub reduction: Reduction,
}

impl Default for KeypointLoss {
    fn default() -> Self {
        Self { reduction: Reduction::Mean }
    }
}

impl KeypointLoss {
    /// The loss value; `grad` receives `dL/d projected` (overwritten, same length as
    /// `projected`).
    ///
    /// # Errors
    /// [`LossError::LengthMismatch`] if `projected`, `target` and `grad` differ in length;
    /// [`LossError::NonFinite`] if a projected joint with positive confidence is not finite.
    pub fn value_and_grad(
        &self,
        projected: &[[f32; 2]],
        target: &Keypoints2d,
        grad: &mut [[f32; 2]],
    ) -> Result<f64, LossError> {
        check_len("keypoint targets", projected.len(), target.len())?;
        check_len("keypoint gradient", projected.len(), grad.len())?;
        let conf = target.confidences();
        if let Some(index) = projected
            .iter()
            .zip(conf)
            .position(|(x, &c)| c > 0.0 && !(x[0].is_finite() && x[1].is_finite()))
        {
            return Err(LossError::NonFinite { argument: "projected joints", index });
        }
        let inv_norm = match self.reduction {
            Reduction::Sum => 1.0,
            Reduction::Mean => 1.0 / conf.iter().map(|&c| f64::from(c)).sum::<f64>(),
        };
        let mut value = 0.0;
        for ((g, (x, k)), &c) in
            grad.iter_mut().zip(projected.iter().zip(target.points())).zip(conf)
        {
            *g = [0.0; 2];
            if c > 0.0 {
                let w = f64::from(c) * inv_norm;
                for d in 0..2 {
                    let r = f64::from(x[d]) - f64::from(k[d]);
                    value += w * r * r;
                    g[d] = (2.0 * w * r) as f32;
                }
            }
        }
        Ok(value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{check_gradient, random_points, Rng};

    fn setup(seed: u64) -> (Vec<[f32; 2]>, Keypoints2d) {
        let mut rng = Rng::new(seed);
        let x = random_points(&mut rng, 24, 0.0, 128.0);
        let k = random_points(&mut rng, 24, 0.0, 128.0);
        let c: Vec<f32> =
            (0..24).map(|j| if j % 5 == 0 { 0.0 } else { rng.uniform(0.1, 1.0) as f32 }).collect();
        (x, Keypoints2d::new(k, c).unwrap())
    }

    #[test]
    fn gradient_matches_finite_differences() {
        for reduction in [Reduction::Sum, Reduction::Mean] {
            let loss = KeypointLoss { reduction };
            let (x, target) = setup(3);
            let mut grad = vec![[0.0; 2]; x.len()];
            loss.value_and_grad(&x, &target, &mut grad).unwrap();
            let mut scratch = vec![[0.0; 2]; x.len()];
            check_gradient(&x, &grad, 1.0 / 64.0, |p| {
                loss.value_and_grad(p, &target, &mut scratch).unwrap()
            });
            for j in (0..24).step_by(5) {
                assert_eq!(grad[j], [0.0; 2]);
            }
        }
    }

    #[test]
    fn matches_an_f64_reference() {
        let (x, target) = setup(5);
        let mut grad = vec![[0.0; 2]; x.len()];
        let v = KeypointLoss { reduction: Reduction::Mean }
            .value_and_grad(&x, &target, &mut grad)
            .unwrap();
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for ((x, k), &c) in x.iter().zip(target.points()).zip(target.confidences()) {
            let d2 = (f64::from(x[0]) - f64::from(k[0])).powi(2)
                + (f64::from(x[1]) - f64::from(k[1])).powi(2);
            num += f64::from(c) * d2;
            den += f64::from(c);
        }
        assert!((v - num / den).abs() <= 1e-12 * v.abs());
    }

    #[test]
    fn all_confidences_zero_gives_zero_and_no_nan() {
        let x = vec![[1.0, 2.0], [3.0, 4.0]];
        let target = Keypoints2d::new(vec![[f32::NAN; 2], [5.0, 5.0]], vec![0.0, 0.0]).unwrap();
        for reduction in [Reduction::Sum, Reduction::Mean] {
            let mut grad = vec![[9.0; 2]; 2];
            let v = KeypointLoss { reduction }.value_and_grad(&x, &target, &mut grad).unwrap();
            assert_eq!(v, 0.0);
            assert_eq!(grad, vec![[0.0; 2]; 2]);
        }
        let empty = Keypoints2d::new(vec![], vec![]).unwrap();
        assert_eq!(KeypointLoss::default().value_and_grad(&[], &empty, &mut []).unwrap(), 0.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let (x, target) = setup(1);
        let loss = KeypointLoss::default();
        let mut grad = vec![[0.0; 2]; x.len() - 1];
        assert!(matches!(
            loss.value_and_grad(&x, &target, &mut grad),
            Err(LossError::LengthMismatch { .. })
        ));
        let mut bad = x.clone();
        bad[1][0] = f32::NAN;
        let mut grad = vec![[0.0; 2]; x.len()];
        assert_eq!(
            loss.value_and_grad(&bad, &target, &mut grad),
            Err(LossError::NonFinite { argument: "projected joints", index: 1 })
        );
        // A NaN projection of a missing keypoint (confidence 0, index 0) is ignored.
        bad[1][0] = 1.0;
        bad[0][0] = f32::NAN;
        assert!(loss.value_and_grad(&bad, &target, &mut grad).unwrap().is_finite());
    }
}
