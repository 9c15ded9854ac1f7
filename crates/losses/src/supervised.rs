//! Supervised losses for pretraining on synthetic data with known parameters.

use crate::error::{check_finite, check_finite_flat, check_len, check_weight};
use crate::{LossError, Reduction};

/// How a flat parameter vector (the network's output) is split into groups, in this order:
/// pose, shape, camera angles, translation, focal length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParameterLayout {
    /// Pose values (69: the 23 body joints' axis-angles).
    pub pose: usize,
    /// Shape coefficients (10).
    pub shape: usize,
    /// Camera rotation angles (3: a, b, c of R = Rx(a) Ry(b) Rz(c)).
    pub angles: usize,
    /// Translation values (2: tx, ty at a fixed depth; 3 when depth is predicted).
    pub translation: usize,
    /// Focal-length values (1, or 0 when the focal length is known).
    pub focal: usize,
}

impl ParameterLayout {
    /// The paper's layout: 69 pose, 10 shape, 3 angles, 2 translation, 1 focal (85 values).
    pub const PAPER: Self = Self { pose: 69, shape: 10, angles: 3, translation: 2, focal: 1 };

    /// Total number of values.
    pub fn len(&self) -> usize {
        self.pose + self.shape + self.angles + self.translation + self.focal
    }

    /// Whether the layout has no value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn sizes(&self) -> [usize; 5] {
        [self.pose, self.shape, self.angles, self.translation, self.focal]
    }
}

/// A weight per parameter group.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroupWeights {
    /// Pose weight.
    pub pose: f32,
    /// Shape weight.
    pub shape: f32,
    /// Camera-angle weight.
    pub angles: f32,
    /// Translation weight.
    pub translation: f32,
    /// Focal-length weight.
    pub focal: f32,
}

impl GroupWeights {
    /// The authors' weights: pose + 0.05 shape + angles + 0.1 translation. They name no focal
    /// weight; this preset uses 0.1, the translation's (our choice).
    pub const PAPER: Self =
        Self { pose: 1.0, shape: 0.05, angles: 1.0, translation: 0.1, focal: 0.1 };

    fn as_array(&self) -> [f32; 5] {
        [self.pose, self.shape, self.angles, self.translation, self.focal]
    }
}

/// The value of [`ParameterSupervision`], total and per group (each group's reduced squared
/// error before its weight).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterLossValue {
    /// `sum_g weight_g * group_g`.
    pub total: f64,
    /// Per group, in the layout's order (pose, shape, angles, translation, focal).
    pub groups: [f64; 5],
}

/// Parameter regression: a weighted sum over groups of squared errors,
/// `L = sum_g w_g * R_g(|p_g - t_g|^2)`, where `R_g` is the sum over the group's values
/// ([`Reduction::Sum`]) or their mean ([`Reduction::Mean`]; an empty group counts 0).
///
/// Angles are compared as plain numbers (no wrapping), as the network regresses them directly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterSupervision {
    /// The split of the parameter vector.
    pub layout: ParameterLayout,
    /// The weight per group.
    pub weights: GroupWeights,
    /// Sum or mean within each group.
    pub reduction: Reduction,
}

impl Default for ParameterSupervision {
    fn default() -> Self {
        Self {
            layout: ParameterLayout::PAPER,
            weights: GroupWeights::PAPER,
            reduction: Reduction::Sum,
        }
    }
}

impl ParameterSupervision {
    /// The loss; `grad` receives `dL/d predicted` (overwritten).
    ///
    /// # Errors
    /// [`LossError::LengthMismatch`] if `predicted`, `target` or `grad` is not of the layout's
    /// length; [`LossError::InvalidSetting`] for a negative or non-finite weight;
    /// [`LossError::NonFinite`] for a non-finite prediction or target.
    pub fn value_and_grad(
        &self,
        predicted: &[f32],
        target: &[f32],
        grad: &mut [f32],
    ) -> Result<ParameterLossValue, LossError> {
        let n = self.layout.len();
        check_len("predicted parameters", n, predicted.len())?;
        check_len("target parameters", n, target.len())?;
        check_len("parameter gradient", n, grad.len())?;
        let names = [
            "weights.pose",
            "weights.shape",
            "weights.angles",
            "weights.translation",
            "weights.focal",
        ];
        let weights = self.weights.as_array();
        for (name, &w) in names.iter().zip(&weights) {
            check_weight(name, w)?;
        }
        check_finite_flat("predicted parameters", predicted)?;
        check_finite_flat("target parameters", target)?;
        let mut groups = [0.0; 5];
        let mut total = 0.0;
        let mut start = 0;
        for (g, &size) in self.layout.sizes().iter().enumerate() {
            let range = start..start + size;
            start += size;
            let norm = match self.reduction {
                Reduction::Sum => 1.0,
                Reduction::Mean => size.max(1) as f64,
            };
            let w = f64::from(weights[g]);
            let mut sum = 0.0;
            for ((gr, &p), &t) in
                grad[range.clone()].iter_mut().zip(&predicted[range.clone()]).zip(&target[range])
            {
                let r = f64::from(p) - f64::from(t);
                sum += r * r;
                *gr = (2.0 * w * r / norm) as f32;
            }
            groups[g] = sum / norm;
            total += w * groups[g];
        }
        Ok(ParameterLossValue { total, groups })
    }
}

/// Squared-distance regression of 3D points (joints or vertices, metres) against ground truth:
/// `sum_i |p_i - t_i|^2` ([`Reduction::Sum`]) or its mean over the points ([`Reduction::Mean`];
/// 0 for no point).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointSupervision {
    /// Sum or mean over the points.
    pub reduction: Reduction,
}

impl Default for PointSupervision {
    fn default() -> Self {
        Self { reduction: Reduction::Mean }
    }
}

impl PointSupervision {
    /// The loss; `grad` receives `dL/d predicted` (overwritten).
    ///
    /// # Errors
    /// [`LossError::LengthMismatch`] if the three lengths differ; [`LossError::NonFinite`] for a
    /// non-finite input.
    pub fn value_and_grad(
        &self,
        predicted: &[[f32; 3]],
        target: &[[f32; 3]],
        grad: &mut [[f32; 3]],
    ) -> Result<f64, LossError> {
        check_len("target points", predicted.len(), target.len())?;
        check_len("point gradient", predicted.len(), grad.len())?;
        check_finite("predicted points", predicted, None)?;
        check_finite("target points", target, None)?;
        let norm = match self.reduction {
            Reduction::Sum => 1.0,
            Reduction::Mean => predicted.len().max(1) as f64,
        };
        let mut value = 0.0;
        for ((g, p), t) in grad.iter_mut().zip(predicted).zip(target) {
            for d in 0..3 {
                let r = f64::from(p[d]) - f64::from(t[d]);
                value += r * r;
                g[d] = (2.0 * r / norm) as f32;
            }
        }
        Ok(value / norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{check_gradient, Rng};

    #[test]
    fn parameter_gradient_matches_finite_differences() {
        let mut rng = Rng::new(11);
        let n = ParameterLayout::PAPER.len();
        let pred: Vec<[f32; 1]> = (0..n).map(|_| [rng.uniform(-1.0, 1.0) as f32]).collect();
        let target: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        for reduction in [Reduction::Sum, Reduction::Mean] {
            let loss = ParameterSupervision { reduction, ..Default::default() };
            let flat: Vec<f32> = pred.iter().map(|p| p[0]).collect();
            let mut grad = vec![0.0; n];
            let v = loss.value_and_grad(&flat, &target, &mut grad).unwrap();
            let mut reference = 0.0;
            for (k, (&p, &t)) in flat.iter().zip(&target).enumerate() {
                let (w, size) = match k {
                    0..69 => (1.0, 69.0),
                    69..79 => (0.05, 10.0),
                    79..82 => (1.0, 3.0),
                    82..84 => (0.1, 2.0),
                    _ => (0.1, 1.0),
                };
                let norm = if reduction == Reduction::Sum { 1.0 } else { size };
                reference += w * (f64::from(p) - f64::from(t)).powi(2) / norm;
            }
            assert!((v.total - reference).abs() < 1e-9 * reference, "{} vs {reference}", v.total);
            let grad1: Vec<[f32; 1]> = grad.iter().map(|&g| [g]).collect();
            let mut scratch = vec![0.0; n];
            check_gradient(&pred, &grad1, 1.0 / 256.0, |p| {
                let flat: Vec<f32> = p.iter().map(|v| v[0]).collect();
                loss.value_and_grad(&flat, &target, &mut scratch).unwrap().total
            });
        }
    }

    #[test]
    fn point_gradient_matches_finite_differences() {
        let mut rng = Rng::new(12);
        let pred: Vec<[f32; 3]> =
            (0..30).map(|_| [0; 3].map(|_| rng.uniform(-1.0, 1.0) as f32)).collect();
        let target: Vec<[f32; 3]> =
            (0..30).map(|_| [0; 3].map(|_| rng.uniform(-1.0, 1.0) as f32)).collect();
        for reduction in [Reduction::Sum, Reduction::Mean] {
            let loss = PointSupervision { reduction };
            let mut grad = vec![[0.0; 3]; 30];
            loss.value_and_grad(&pred, &target, &mut grad).unwrap();
            let mut scratch = vec![[0.0; 3]; 30];
            check_gradient(&pred, &grad, 1.0 / 256.0, |p| {
                loss.value_and_grad(p, &target, &mut scratch).unwrap()
            });
        }
        assert_eq!(PointSupervision::default().value_and_grad(&[], &[], &mut []).unwrap(), 0.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let n = ParameterLayout::PAPER.len();
        let loss = ParameterSupervision::default();
        let mut grad = vec![0.0; n];
        assert!(matches!(
            loss.value_and_grad(&vec![0.0; n - 1], &vec![0.0; n], &mut grad),
            Err(LossError::LengthMismatch { .. })
        ));
        let mut bad = vec![0.0; n];
        bad[70] = f32::INFINITY;
        assert!(matches!(
            loss.value_and_grad(&bad, &vec![0.0; n], &mut grad),
            Err(LossError::NonFinite { index: 70, .. })
        ));
        let neg = ParameterSupervision {
            weights: GroupWeights { shape: -1.0, ..GroupWeights::PAPER },
            ..loss
        };
        assert!(matches!(
            neg.value_and_grad(&vec![0.0; n], &vec![0.0; n], &mut grad),
            Err(LossError::InvalidSetting { .. })
        ));
    }
}
