//! Binary foreground masks.

use crate::{FieldError, ImageGrid};

/// A binary foreground mask (`true` = foreground, e.g. the person), one value per pixel.
///
/// Pixel coordinates follow [`ImageGrid`]: the centre of pixel column `x`, row `y` is the
/// point `(x, y)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    grid: ImageGrid<bool>,
}

impl Mask {
    /// A mask from row-major booleans.
    ///
    /// # Errors
    /// [`FieldError::SizeMismatch`] if `data.len() != width * height`.
    pub fn new(width: usize, height: usize, data: Vec<bool>) -> Result<Self, FieldError> {
        Ok(Self { grid: ImageGrid::from_vec(width, height, data)? })
    }

    /// A mask from row-major 8-bit values (e.g. a grey PNG): foreground where the value is at
    /// least `threshold`.
    ///
    /// # Errors
    /// [`FieldError::SizeMismatch`] if `data.len() != width * height`.
    pub fn from_u8(
        width: usize,
        height: usize,
        data: &[u8],
        threshold: u8,
    ) -> Result<Self, FieldError> {
        Self::new(width, height, data.iter().map(|&v| v >= threshold).collect())
    }

    /// An all-background mask.
    ///
    /// # Errors
    /// [`FieldError::SizeMismatch`] if `width * height` overflows.
    pub fn empty(width: usize, height: usize) -> Result<Self, FieldError> {
        Ok(Self { grid: ImageGrid::filled(width, height, false)? })
    }

    /// A mask wrapping a boolean grid.
    pub fn from_grid(grid: ImageGrid<bool>) -> Self {
        Self { grid }
    }

    /// The underlying boolean grid.
    pub fn grid(&self) -> &ImageGrid<bool> {
        &self.grid
    }

    /// Number of columns.
    pub fn width(&self) -> usize {
        self.grid.width()
    }

    /// Number of rows.
    pub fn height(&self) -> usize {
        self.grid.height()
    }

    /// Whether pixel (`x`, `y`) is foreground; `false` outside the mask.
    pub fn is_foreground(&self, x: usize, y: usize) -> bool {
        self.grid.get(x, y).copied().unwrap_or(false)
    }

    /// Sets pixel (`x`, `y`); does nothing outside the mask.
    pub fn set(&mut self, x: usize, y: usize, foreground: bool) {
        if let Some(v) = self.grid.get_mut(x, y) {
            *v = foreground;
        }
    }

    /// Number of foreground pixels.
    pub fn count_foreground(&self) -> usize {
        self.grid.as_slice().iter().filter(|&&v| v).count()
    }

    /// The foreground pixels as `(x, y)`, in row-major order.
    pub fn foreground_pixels(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let w = self.width().max(1);
        self.grid
            .as_slice()
            .iter()
            .enumerate()
            .filter(|(_, &v)| v)
            .map(move |(i, _)| (i % w, i / w))
    }

    /// The mask as row-major 8-bit values: 255 for foreground, 0 for background.
    pub fn to_u8(&self) -> Vec<u8> {
        self.grid.as_slice().iter().map(|&v| if v { 255 } else { 0 }).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_basics() {
        let m = Mask::from_u8(3, 2, &[0, 200, 127, 128, 0, 255], 128).unwrap();
        assert_eq!(m.foreground_pixels().collect::<Vec<_>>(), vec![(1, 0), (0, 1), (2, 1)]);
        assert_eq!(m.count_foreground(), 3);
        assert!(m.is_foreground(1, 0) && !m.is_foreground(2, 0) && !m.is_foreground(7, 0));
        assert_eq!(m.to_u8(), vec![0, 255, 0, 255, 0, 255]);
        assert!(matches!(
            Mask::new(3, 2, vec![true; 5]),
            Err(FieldError::SizeMismatch { expected: 6, got: 5, .. })
        ));
        let empty = Mask::empty(0, 4).unwrap();
        assert_eq!(empty.count_foreground(), 0);
        assert_eq!(empty.foreground_pixels().count(), 0);
    }
}
