//! 2D keypoints with detector confidences.

use crate::FieldError;

/// 2D keypoints in pixels (OpenCV convention, see [`crate::ImageGrid`]) with one confidence
/// each.
///
/// A confidence of 0 marks a missing keypoint: its position is then ignored by every consumer
/// and may be anything, NaN included. Confidences are finite and non-negative; they are weights,
/// not required to be at most 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Keypoints2d {
    points: Vec<[f32; 2]>,
    confidences: Vec<f32>,
}

impl Keypoints2d {
    /// Keypoints from positions `[u, v]` and their confidences.
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] if the two lengths differ;
    /// [`FieldError::BadConfidence`] if a confidence is negative or not finite;
    /// [`FieldError::NonFinitePoint`] if a keypoint with a positive confidence has a non-finite
    /// position.
    pub fn new(points: Vec<[f32; 2]>, confidences: Vec<f32>) -> Result<Self, FieldError> {
        if points.len() != confidences.len() {
            return Err(FieldError::LengthMismatch {
                what: "keypoint confidences",
                expected: points.len(),
                got: confidences.len(),
            });
        }
        for (index, (&c, p)) in confidences.iter().zip(&points).enumerate() {
            if !(c.is_finite() && c >= 0.0) {
                return Err(FieldError::BadConfidence { index, confidence: c });
            }
            if c > 0.0 && !(p[0].is_finite() && p[1].is_finite()) {
                return Err(FieldError::NonFinitePoint { index, point: *p });
            }
        }
        Ok(Self { points, confidences })
    }

    /// Keypoints that are all present with confidence 1.
    ///
    /// # Errors
    /// [`FieldError::NonFinitePoint`] if a position is not finite.
    pub fn all_confident(points: Vec<[f32; 2]>) -> Result<Self, FieldError> {
        let confidences = vec![1.0; points.len()];
        Self::new(points, confidences)
    }

    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there is no keypoint.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Positions `[u, v]` in pixels.
    pub fn points(&self) -> &[[f32; 2]] {
        &self.points
    }

    /// Confidences (0 = missing).
    pub fn confidences(&self) -> &[f32] {
        &self.confidences
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation() {
        assert!(matches!(
            Keypoints2d::new(vec![[0.0; 2]; 2], vec![1.0]),
            Err(FieldError::LengthMismatch { expected: 2, got: 1, .. })
        ));
        assert!(matches!(
            Keypoints2d::new(vec![[0.0; 2]], vec![-0.5]),
            Err(FieldError::BadConfidence { index: 0, .. })
        ));
        assert!(matches!(
            Keypoints2d::new(vec![[0.0; 2], [0.0; 2]], vec![1.0, f32::NAN]),
            Err(FieldError::BadConfidence { index: 1, .. })
        ));
        assert!(matches!(
            Keypoints2d::new(vec![[f32::INFINITY, 0.0]], vec![0.3]),
            Err(FieldError::NonFinitePoint { index: 0, .. })
        ));
        // A missing keypoint may have any position.
        assert!(Keypoints2d::new(vec![[f32::NAN, f32::NAN]], vec![0.0]).is_ok());
    }
}
