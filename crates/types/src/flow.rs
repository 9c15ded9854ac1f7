//! Dense optical flow and the Middlebury `.flo` format.

use std::path::Path;

use crate::{FieldError, FloError, ImageGrid};

/// The `.flo` magic number: the little-endian f32 202021.25, whose bytes spell "PIEH".
pub const FLO_MAGIC: f32 = 202021.25;
/// Largest width or height accepted in a `.flo` header.
pub const MAX_FLO_SIDE: usize = 1 << 16;
/// Largest pixel count accepted in a `.flo` header (2^28 pixels, 2 GiB of values).
pub const MAX_FLO_PIXELS: usize = 1 << 28;

const FLO_HEADER_BYTES: u64 = 12;

/// Dense optical flow from frame t to frame t+1: per pixel the motion `[du, dv]` in pixels, so
/// the content at pixel centre `(x, y)` of frame t is at `(x + du, y + dv)` in frame t+1.
///
/// Pixel coordinates follow [`ImageGrid`]. Middlebury marks unknown flow with components above
/// 1e9; such values are kept as they are.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowField {
    grid: ImageGrid<[f32; 2]>,
}

impl FlowField {
    /// A flow field from row-major `[du, dv]` values.
    ///
    /// # Errors
    /// [`FieldError::SizeMismatch`] if `data.len() != width * height`.
    pub fn new(width: usize, height: usize, data: Vec<[f32; 2]>) -> Result<Self, FieldError> {
        Ok(Self { grid: ImageGrid::from_vec(width, height, data)? })
    }

    /// A zero flow field.
    ///
    /// # Errors
    /// [`FieldError::SizeMismatch`] if `width * height` overflows.
    pub fn zeros(width: usize, height: usize) -> Result<Self, FieldError> {
        Ok(Self { grid: ImageGrid::filled(width, height, [0.0; 2])? })
    }

    /// A flow field wrapping a grid of `[du, dv]`.
    pub fn from_grid(grid: ImageGrid<[f32; 2]>) -> Self {
        Self { grid }
    }

    /// The underlying grid.
    pub fn grid(&self) -> &ImageGrid<[f32; 2]> {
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

    /// The flow at pixel (`x`, `y`), or `None` outside the field.
    pub fn get(&self, x: usize, y: usize) -> Option<[f32; 2]> {
        self.grid.get(x, y).copied()
    }

    /// Row-major `[du, dv]` values.
    pub fn as_slice(&self) -> &[[f32; 2]] {
        self.grid.as_slice()
    }

    /// Reads a Middlebury `.flo` file: the f32 magic 202021.25, width and height as i32, then
    /// row-major interleaved `du, dv` f32 values, all little-endian.
    ///
    /// # Errors
    /// [`FloError::Io`] if the file cannot be read, otherwise as [`FlowField::decode_flo`].
    pub fn read_flo(path: impl AsRef<Path>) -> Result<Self, FloError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path)
            .map_err(|source| FloError::Io { path: path.to_path_buf(), source })?;
        Self::decode_flo(&bytes, path)
    }

    /// Decodes the bytes of a `.flo` file; `path` only names the file in errors.
    ///
    /// # Errors
    /// [`FloError::BadMagic`], [`FloError::Truncated`], [`FloError::AbsurdSize`] (a side outside
    /// `1..=MAX_FLO_SIDE` or more than [`MAX_FLO_PIXELS`] pixels) or
    /// [`FloError::TrailingBytes`].
    pub fn decode_flo(bytes: &[u8], path: impl AsRef<Path>) -> Result<Self, FloError> {
        let path = path.as_ref();
        let word = |k: usize| -> Option<[u8; 4]> { bytes.get(4 * k..4 * k + 4)?.try_into().ok() };
        let magic = word(0).map(f32::from_le_bytes);
        if magic != Some(FLO_MAGIC) {
            return Err(FloError::BadMagic {
                path: path.to_path_buf(),
                found: bytes.iter().take(4).copied().collect(),
            });
        }
        let (Some(w), Some(h)) = (word(1), word(2)) else {
            return Err(FloError::Truncated {
                path: path.to_path_buf(),
                width: 0,
                height: 0,
                expected: FLO_HEADER_BYTES,
                got: bytes.len() as u64,
            });
        };
        let (width, height) = (i64::from(i32::from_le_bytes(w)), i64::from(i32::from_le_bytes(h)));
        check_size(width, height, path)?;
        let pixels = (width * height) as u64;
        let expected = FLO_HEADER_BYTES + 8 * pixels;
        let got = bytes.len() as u64;
        if got < expected {
            return Err(FloError::Truncated {
                path: path.to_path_buf(),
                width,
                height,
                expected,
                got,
            });
        }
        if got > expected {
            return Err(FloError::TrailingBytes {
                path: path.to_path_buf(),
                width,
                height,
                extra: got - expected,
            });
        }
        let data = bytes[FLO_HEADER_BYTES as usize..]
            .chunks_exact(8)
            .map(|c| {
                let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
                [f(0), f(4)]
            })
            .collect::<Vec<_>>();
        let grid = ImageGrid::from_vec(width as usize, height as usize, data).map_err(|_| {
            FloError::AbsurdSize {
                path: path.to_path_buf(),
                width,
                height,
                max_side: MAX_FLO_SIDE as i64,
                max_pixels: MAX_FLO_PIXELS as i64,
            }
        })?;
        Ok(Self { grid })
    }

    /// Encodes the field as the bytes of a `.flo` file; `path` only names the file in errors.
    ///
    /// # Errors
    /// [`FloError::AbsurdSize`] if the field is empty or larger than the format's limits above.
    pub fn encode_flo(&self, path: impl AsRef<Path>) -> Result<Vec<u8>, FloError> {
        let (width, height) = (self.width() as i64, self.height() as i64);
        check_size(width, height, path.as_ref())?;
        let mut bytes = Vec::with_capacity(FLO_HEADER_BYTES as usize + 8 * self.grid.len());
        bytes.extend_from_slice(&FLO_MAGIC.to_le_bytes());
        // check_size bounds both sides by MAX_FLO_SIDE, so they fit an i32.
        bytes.extend_from_slice(&(width as i32).to_le_bytes());
        bytes.extend_from_slice(&(height as i32).to_le_bytes());
        for [du, dv] in self.grid.as_slice() {
            bytes.extend_from_slice(&du.to_le_bytes());
            bytes.extend_from_slice(&dv.to_le_bytes());
        }
        Ok(bytes)
    }

    /// Writes the field as a Middlebury `.flo` file (see [`FlowField::read_flo`]).
    ///
    /// # Errors
    /// As [`FlowField::encode_flo`], or [`FloError::Io`] if the file cannot be written.
    pub fn write_flo(&self, path: impl AsRef<Path>) -> Result<(), FloError> {
        let path = path.as_ref();
        let bytes = self.encode_flo(path)?;
        std::fs::write(path, bytes)
            .map_err(|source| FloError::Io { path: path.to_path_buf(), source })
    }
}

fn check_size(width: i64, height: i64, path: &Path) -> Result<(), FloError> {
    let side = 1..=MAX_FLO_SIDE as i64;
    if !side.contains(&width) || !side.contains(&height) || width * height > MAX_FLO_PIXELS as i64 {
        return Err(FloError::AbsurdSize {
            path: path.to_path_buf(),
            width,
            height,
            max_side: MAX_FLO_SIDE as i64,
            max_pixels: MAX_FLO_PIXELS as i64,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> FlowField {
        let data = (0..12).map(|i| [i as f32 * 0.5 - 2.0, -(i as f32) * 1.25]).collect();
        FlowField::new(4, 3, data).unwrap()
    }

    #[test]
    fn flo_round_trip_through_a_file() {
        let dir = std::env::temp_dir().join(format!("mocap-types-flo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.flo");
        let flow = sample();
        flow.write_flo(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..4], b"PIEH");
        assert_eq!(bytes.len(), 12 + 8 * 12);
        // Layout: width then height, then row-major interleaved u, v.
        assert_eq!(i32::from_le_bytes(bytes[4..8].try_into().unwrap()), 4);
        assert_eq!(i32::from_le_bytes(bytes[8..12].try_into().unwrap()), 3);
        let v = |k: usize| f32::from_le_bytes(bytes[12 + 4 * k..16 + 4 * k].try_into().unwrap());
        let p = flow.get(1, 2).unwrap();
        assert_eq!([v(2 * 9), v(2 * 9 + 1)], p);
        assert_eq!(FlowField::read_flo(&path).unwrap(), flow);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_flo_files_give_errors_naming_the_file() {
        let good = sample().encode_flo("x.flo").unwrap();

        let mut bad = good.clone();
        bad[0] = b'X';
        let err = FlowField::decode_flo(&bad, "bad_magic.flo").unwrap_err();
        assert!(matches!(err, FloError::BadMagic { .. }), "{err}");
        assert!(err.to_string().contains("bad_magic.flo"));

        let err = FlowField::decode_flo(&good[..2], "tiny.flo").unwrap_err();
        assert!(matches!(err, FloError::BadMagic { .. }), "{err}");

        let err = FlowField::decode_flo(&good[..9], "header.flo").unwrap_err();
        assert!(matches!(err, FloError::Truncated { .. }), "{err}");

        let err = FlowField::decode_flo(&good[..good.len() - 3], "short.flo").unwrap_err();
        assert!(matches!(err, FloError::Truncated { expected: 108, got: 105, .. }), "{err}");
        assert!(err.to_string().contains("short.flo"));

        let mut long = good.clone();
        long.push(0);
        let err = FlowField::decode_flo(&long, "long.flo").unwrap_err();
        assert!(matches!(err, FloError::TrailingBytes { extra: 1, .. }), "{err}");

        for (w, h) in [(-1i32, 3i32), (0, 3), (4, 0), (1 << 20, 1), (60_000, 60_000)] {
            let mut absurd = good.clone();
            absurd[4..8].copy_from_slice(&w.to_le_bytes());
            absurd[8..12].copy_from_slice(&h.to_le_bytes());
            let err = FlowField::decode_flo(&absurd, "absurd.flo").unwrap_err();
            assert!(matches!(err, FloError::AbsurdSize { .. }), "{w} x {h}: {err}");
            assert!(err.to_string().contains("absurd.flo"));
        }

        let err = FlowField::read_flo("/nonexistent/dir/missing.flo").unwrap_err();
        assert!(matches!(err, FloError::Io { .. }));
        assert!(err.to_string().contains("missing.flo"));

        let empty = FlowField::zeros(0, 5).unwrap();
        assert!(matches!(empty.encode_flo("e.flo"), Err(FloError::AbsurdSize { .. })));
    }
}
