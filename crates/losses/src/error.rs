//! The losses' error type.

/// A loss was called with inputs or settings it cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LossError {
    /// An input or output array has the wrong length.
    #[error("{argument}: expected {expected} values, got {got}")]
    LengthMismatch {
        /// Which argument.
        argument: &'static str,
        /// Expected length.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// An input value that takes part in the loss is NaN or infinite.
    #[error("{argument}[{index}] is not finite")]
    NonFinite {
        /// Which argument.
        argument: &'static str,
        /// Index of the offending element.
        index: usize,
    },
    /// A 2D field could not be built.
    #[error(transparent)]
    Field(#[from] mocap_types::FieldError),
    /// A setting is out of its range.
    #[error("setting {setting} = {value}: expected {expected}")]
    InvalidSetting {
        /// Which setting.
        setting: &'static str,
        /// The value given, printed.
        value: String,
        /// What is accepted.
        expected: &'static str,
    },
}

pub(crate) fn check_len(
    argument: &'static str,
    expected: usize,
    got: usize,
) -> Result<(), LossError> {
    if expected == got {
        Ok(())
    } else {
        Err(LossError::LengthMismatch { argument, expected, got })
    }
}

/// Checks that every point (optionally: every selected point) is finite.
pub(crate) fn check_finite<const D: usize>(
    argument: &'static str,
    points: &[[f32; D]],
    selected: Option<&[bool]>,
) -> Result<(), LossError> {
    for (index, p) in points.iter().enumerate() {
        let used = selected.is_none_or(|s| s.get(index).copied().unwrap_or(false));
        if used && !p.iter().all(|v| v.is_finite()) {
            return Err(LossError::NonFinite { argument, index });
        }
    }
    Ok(())
}

/// Checks that every value is finite.
pub(crate) fn check_finite_flat(argument: &'static str, values: &[f32]) -> Result<(), LossError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(LossError::NonFinite { argument, index }),
        None => Ok(()),
    }
}

pub(crate) fn check_weight(setting: &'static str, value: f32) -> Result<(), LossError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(LossError::InvalidSetting {
            setting,
            value: value.to_string(),
            expected: "a finite weight >= 0",
        })
    }
}
