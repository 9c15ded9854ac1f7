//! Segmentation loss (paper Eq. 5): two-way Chamfer distance between projected points and a
//! foreground mask.

mod edt;
mod point_grid;

use mocap_types::{ImageGrid, Mask};
use rayon::prelude::*;

use crate::error::{check_finite, check_len, check_weight};
use crate::{LossError, Reduction};
use point_grid::PointGrid;

const NONE: u32 = u32::MAX;

/// A nearest-neighbour assignment: the squared distance and the index of the nearest element
/// (`u32::MAX` and an infinite distance when there is none).
///
/// Ties are broken by the smallest index, in the fast searches and the brute-force reference
/// alike, so both assign identically.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// Squared distance, in pixels of the (downsampled) mask grid.
    pub d2: f64,
    /// Index of the nearest element.
    pub index: u32,
}

impl Nearest {
    /// No element.
    pub const NONE: Self = Self { d2: f64::INFINITY, index: NONE };

    /// Keeps `(d2, index)` if it is nearer, or as near with a smaller index.
    #[inline]
    fn offer(&mut self, d2: f64, index: u32) {
        if d2 < self.d2 || (d2 == self.d2 && index < self.index) {
            *self = Self { d2, index };
        }
    }
}

/// Squared distance in f64. For f32 inputs at sane positions (within about 2^25 pixels) this is
/// exact, so equal distances compare equal and both searches break ties identically.
#[inline]
fn squared_distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx * dx + dy * dy
}

/// A foreground mask prepared for the segmentation loss: downsampled, with its foreground
/// pixels, per-column nearest-foreground tables and an exact distance transform. Build it once
/// per frame and reuse it over many loss evaluations.
///
/// **Downsampling** by an integer `factor` k (1 = full resolution; the paper uses 2): the grid
/// has `ceil(w / k) x ceil(h / k)` pixels, and pixel `(X, Y)` is foreground when at least half
/// of the original pixels of its k x k block (clipped at the image border) are. A point `(u, v)`
/// in original pixels maps to `((u - c) / k, (v - c) / k)` with `c = (k - 1) / 2`, which puts
/// the centre of each block on the centre of its grid pixel. Distances, and so the loss, are
/// measured in grid pixels; the gradient with respect to the original coordinates is the grid
/// gradient times `1 / k`.
#[derive(Debug, Clone)]
pub struct SegmentationTarget {
    mask: Mask,
    factor: u32,
    foreground: Vec<[u32; 2]>,
    /// Column-major `x * h + y`: the foreground pixels (indices into `foreground`, or NONE) of
    /// column x at the largest row `<= y` and at the smallest row `>= y`.
    columns: Vec<[u32; 2]>,
    /// Per pixel (row-major): index into `foreground` of a nearest foreground pixel, or NONE.
    edt_nearest: Vec<u32>,
    /// Bounding box of the foreground pixels: `[x_min, y_min]`, `[x_max, y_max]`.
    bbox: Option<([i64; 2], [i64; 2])>,
}

impl SegmentationTarget {
    /// Prepares `mask` at `1 / factor` resolution (see the type's documentation).
    ///
    /// # Errors
    /// [`LossError::InvalidSetting`] if `factor` is 0.
    pub fn new(mask: &Mask, factor: u32) -> Result<Self, LossError> {
        if factor == 0 {
            return Err(LossError::InvalidSetting {
                setting: "downsample factor",
                value: factor.to_string(),
                expected: "an integer >= 1 (1 = full resolution, 2 = half)",
            });
        }
        let mask = downsample(mask, factor as usize)?;
        let (w, h) = (mask.width(), mask.height());
        let foreground: Vec<[u32; 2]> =
            mask.foreground_pixels().map(|(x, y)| [x as u32, y as u32]).collect();
        let mut fg_index = vec![NONE; w * h];
        for (k, p) in foreground.iter().enumerate() {
            fg_index[p[1] as usize * w + p[0] as usize] = k as u32;
        }
        let mut columns = vec![[NONE; 2]; w * h];
        for x in 0..w {
            let mut last = NONE;
            for y in 0..h {
                if fg_index[y * w + x] != NONE {
                    last = fg_index[y * w + x];
                }
                columns[x * h + y][0] = last;
            }
            let mut next = NONE;
            for y in (0..h).rev() {
                if fg_index[y * w + x] != NONE {
                    next = fg_index[y * w + x];
                }
                columns[x * h + y][1] = next;
            }
        }
        let bbox = foreground.iter().fold(None, |b: Option<([i64; 2], [i64; 2])>, p| {
            let (x, y) = (i64::from(p[0]), i64::from(p[1]));
            Some(match b {
                None => ([x, y], [x, y]),
                Some((lo, hi)) => ([lo[0].min(x), lo[1].min(y)], [hi[0].max(x), hi[1].max(y)]),
            })
        });
        let mut target = Self { mask, factor, foreground, columns, edt_nearest: Vec::new(), bbox };
        target.edt_nearest = target.distance_transform();
        Ok(target)
    }

    /// The exact EDT's nearest foreground pixel of every pixel centre: the first pass is the
    /// per-column nearest foreground row (from the column tables), the second the lower
    /// envelope of parabolas along each row.
    fn distance_transform(&self) -> Vec<u32> {
        let (w, h) = (self.width(), self.height());
        let mut nearest = vec![NONE; w * h];
        if self.foreground.is_empty() {
            return nearest;
        }
        let (mut f, mut out) = (vec![0.0; w], vec![(0.0, 0); w]);
        let (mut v, mut z) = (Vec::new(), Vec::new());
        let mut column_best = vec![NONE; w];
        for y in 0..h {
            for x in 0..w {
                let k = self.column_nearest(x, y as f64);
                column_best[x] = k;
                f[x] = if k == NONE {
                    f64::INFINITY
                } else {
                    (y as f64 - self.fg_point(k)[1]).powi(2)
                };
            }
            edt::lower_envelope(&f, &mut out, &mut v, &mut z);
            for x in 0..w {
                let s = out[x].1;
                if s != usize::MAX {
                    nearest[y * w + x] = column_best[s];
                }
            }
        }
        nearest
    }

    /// The foreground pixel of column `x` nearest to height `y` (the upper one on a tie), or
    /// NONE.
    fn column_nearest(&self, x: usize, y: f64) -> u32 {
        let mut best = Nearest::NONE;
        for k in self.column_candidates(x, y) {
            best.offer((y - self.fg_point(k)[1]).abs(), k);
        }
        best.index
    }

    /// The foreground pixels of column `x` that can be nearest to height `y`: the last at or
    /// above it and the first below it (indices into `foreground`; NONE where there is none).
    #[inline]
    fn column_candidates(&self, x: usize, y: f64) -> impl Iterator<Item = u32> {
        let h = self.height();
        let base = x * h;
        let (a, b) = if y <= 0.0 {
            (NONE, self.columns[base][1])
        } else if y >= (h - 1) as f64 {
            (self.columns[base + h - 1][0], NONE)
        } else {
            let r = y as u32 as usize; // floor, as 0 < y < h - 1
            (self.columns[base + r][0], self.columns[base + r + 1][1])
        };
        [a, b].into_iter().filter(|&k| k != NONE)
    }

    /// Width of the (downsampled) grid.
    pub fn width(&self) -> usize {
        self.mask.width()
    }

    /// Height of the (downsampled) grid.
    pub fn height(&self) -> usize {
        self.mask.height()
    }

    /// The downsampling factor.
    pub fn factor(&self) -> u32 {
        self.factor
    }

    /// The downsampled mask.
    pub fn mask(&self) -> &Mask {
        &self.mask
    }

    /// The foreground pixels `[x, y]` of the downsampled mask, row-major; assignments index
    /// into this list.
    pub fn foreground(&self) -> &[[u32; 2]] {
        &self.foreground
    }

    /// Maps a point in original pixels to grid coordinates.
    #[inline]
    pub fn to_grid(&self, p: [f32; 2]) -> [f64; 2] {
        if self.factor == 1 {
            return [f64::from(p[0]), f64::from(p[1])];
        }
        let k = f64::from(self.factor);
        let c = (k - 1.0) / 2.0;
        [(f64::from(p[0]) - c) / k, (f64::from(p[1]) - c) / k]
    }

    /// Exact nearest foreground pixel centre to the continuous grid point `p`.
    ///
    /// Squared distance to pixel `(x, y)` is `(px - x)^2 + (py - y)^2`; for each column the
    /// nearest foreground row is one of two table entries, so the minimum is over columns of
    /// `(px - x)^2 + row term`. The scan starts from the EDT's answer at the pixel centre
    /// nearest to `p` (a good candidate; the answer itself when that pixel is foreground and
    /// `p` is inside its square) and visits columns outwards from `px`, stopping once
    /// `(px - x)^2` exceeds the best squared distance found.
    fn nearest_foreground(&self, p: [f64; 2]) -> Nearest {
        let mut best = Nearest::NONE;
        if self.foreground.is_empty() {
            return best;
        }
        let (w, h) = (self.width(), self.height());
        // The pixel centre nearest to p, clamped to the grid (`as` truncates the non-negative
        // values, which is faster than `round`).
        // Clamping first and casting to u32 keeps the conversion to one instruction.
        let qx = (p[0] + 0.5).clamp(0.0, (w - 1) as f64) as u32 as usize;
        let qy = (p[1] + 0.5).clamp(0.0, (h - 1) as f64) as u32 as usize;
        let seed = self.edt_nearest[qy * w + qx];
        let s = self.fg_point(seed);
        best.offer(squared_distance(p, s), seed);
        // Fast path: p lies strictly inside the square of pixel q, which is the Voronoi cell of
        // q among all pixel centres, so a foreground q is the unique nearest foreground pixel
        // (the margin keeps the comparison clear of rounding; on the square's edge a neighbour
        // could tie, and the scan below settles that).
        const INSIDE: f64 = 0.5 - 1e-9;
        if s == [qx as f64, qy as f64]
            && (p[0] - s[0]).abs() < INSIDE
            && (p[1] - s[1]).abs() < INSIDE
        {
            return best;
        }
        // Which column-table entries can hold the nearest row: the last foreground row at or
        // above p (entry 0 at row r) and the first below it (entry 1 at row r + 1).
        let (r, above, below) = if p[1] <= 0.0 {
            (0, false, true)
        } else if p[1] >= (h - 1) as f64 {
            (h - 1, true, false)
        } else {
            (p[1] as u32 as usize, true, true) // `as` is floor here, as 0 < p[1] < h - 1
        };
        let rb = if above { r + 1 } else { r };
        let column = |x: usize, dx2: f64, best: &mut Nearest| {
            let base = x * h;
            if above {
                let k = self.columns[base + r][0];
                if k != NONE {
                    let dy = p[1] - f64::from(self.foreground[k as usize][1]);
                    best.offer(dx2 + dy * dy, k);
                }
            }
            if below && rb < h {
                let k = self.columns[base + rb][1];
                if k != NONE {
                    let dy = p[1] - f64::from(self.foreground[k as usize][1]);
                    best.offer(dx2 + dy * dy, k);
                }
            }
        };
        // `dx2 + dy * dy` is evaluated exactly as `squared_distance`, so the brute force sees
        // the same numbers.
        for x in (0..=qx).rev() {
            let dx = p[0] - x as f64;
            if dx * dx > best.d2 {
                break;
            }
            column(x, dx * dx, &mut best);
        }
        for x in qx + 1..w {
            let dx = p[0] - x as f64;
            if dx * dx > best.d2 {
                break;
            }
            column(x, dx * dx, &mut best);
        }
        best
    }

    #[inline]
    fn fg_point(&self, k: u32) -> [f64; 2] {
        let p = self.foreground[k as usize];
        [f64::from(p[0]), f64::from(p[1])]
    }

    /// The distance-map form of the over-coverage term (paper Eq. 6), for pictures: per pixel
    /// of the grid the squared distance (grid pixels squared) from its centre to the nearest
    /// foreground pixel centre, from the exact distance transform. The over-coverage sum is
    /// this map read at the projected points (exactly, for points at pixel centres). All zeros
    /// for an empty mask.
    ///
    /// # Errors
    /// None in practice (the map has the grid's size); [`LossError::Field`] if it could not be
    /// built.
    pub fn distance_map(&self) -> Result<ImageGrid<f32>, LossError> {
        let w = self.width();
        let data = self
            .edt_nearest
            .iter()
            .enumerate()
            .map(|(i, &k)| {
                if k == NONE {
                    0.0
                } else {
                    squared_distance([(i % w) as f64, (i / w) as f64], self.fg_point(k)) as f32
                }
            })
            .collect();
        Ok(ImageGrid::from_vec(w, self.height(), data)?)
    }

    /// The distance-map form of the under-coverage term (paper Eq. 7), for pictures: per pixel
    /// of the grid the squared distance (grid pixels squared) from its centre to the
    /// nearest selected projected point. The under-coverage sum is this map summed over the
    /// foreground pixels. All zeros when no point is selected.
    ///
    /// # Errors
    /// As [`SegmentationLoss::value_and_grad`] for `points` and `selected`.
    pub fn point_distance_map(
        &self,
        points: &[[f32; 2]],
        selected: Option<&[bool]>,
        ws: &mut SegmentationWorkspace,
    ) -> Result<ImageGrid<f32>, LossError> {
        ws.prepare(self, points, selected)?;
        let (w, h) = (self.width(), self.height());
        let mut data = vec![0.0f32; w * h];
        if !ws.points.is_empty() && w > 0 && h > 0 {
            ws.grid.rebuild(&ws.points, w * h, [0, 0], [w as i64 - 1, h as i64 - 1]);
            let grid = &ws.grid;
            data.par_iter_mut().enumerate().with_min_len(MIN_PER_TASK).for_each(|(i, d)| {
                *d = grid.nearest([(i % w) as f64, (i / w) as f64]).d2 as f32;
            });
        }
        Ok(ImageGrid::from_vec(w, h, data)?)
    }
}

/// Box-downsamples `mask` by `k` (majority vote per block, a tie counting as foreground).
fn downsample(mask: &Mask, k: usize) -> Result<Mask, LossError> {
    if k == 1 {
        return Ok(mask.clone());
    }
    let (w, h) = (mask.width(), mask.height());
    let (dw, dh) = (w.div_ceil(k), h.div_ceil(k));
    let mut data = Vec::with_capacity(dw * dh);
    for by in 0..dh {
        for bx in 0..dw {
            let (xs, ys) = (bx * k..(bx * k + k).min(w), by * k..(by * k + k).min(h));
            let total = xs.len() * ys.len();
            let fg = ys
                .flat_map(|y| xs.clone().map(move |x| (x, y)))
                .filter(|&(x, y)| mask.is_foreground(x, y))
                .count();
            data.push(2 * fg >= total);
        }
    }
    Ok(Mask::new(dw, dh, data)?)
}

/// Settings of the segmentation loss.
///
/// `L = over_weight * R_over(sum_i d(x_i, S)^2) + under_weight * R_under(sum_m d(m, X)^2)`:
/// the over-coverage term sums, over the selected projected points `x_i`, the squared distance
/// to the nearest foreground pixel centre of the mask `S`; the under-coverage term sums, over
/// the foreground pixel centres `m`, the squared distance to the nearest selected projected
/// point. With [`Reduction::Sum`] the sums are used as they are; with [`Reduction::Mean`] the
/// first is divided by the number of selected points and the second by the number of
/// foreground pixels. Distances are in pixels of the [`SegmentationTarget`]'s grid.
///
/// Edge cases: with an empty mask or no selected point both terms are 0 with a zero gradient
/// (there is nothing to attract the points to, or nothing to attract); points anywhere (also
/// outside the image) take part.
///
/// Gradient, with the nearest-neighbour assignments held fixed: a point `x_i` receives
/// `2 w_o (x_i - s_i) / N_o` from its own nearest foreground pixel `s_i`, plus `2 w_u (x_i - m)
/// / N_u` from every foreground pixel `m` whose nearest point it is (N = 1 for a sum), times
/// `1 / factor` to return to original pixels. Unselected points get 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentationLoss {
    /// Weight of the over-coverage term (points outside the mask).
    pub over_weight: f32,
    /// Weight of the under-coverage term (mask not covered by points).
    pub under_weight: f32,
    /// Sum or mean per term.
    pub reduction: Reduction,
}

impl Default for SegmentationLoss {
    /// The authors' blend: `alpha = 0.5` for each term, means.
    fn default() -> Self {
        Self { over_weight: 0.5, under_weight: 0.5, reduction: Reduction::Mean }
    }
}

/// The value of the segmentation loss and its parts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentationValue {
    /// `over_weight * over + under_weight * under`.
    pub total: f64,
    /// The over-coverage term, reduced, before its weight.
    pub over: f64,
    /// The under-coverage term, reduced, before its weight.
    pub under: f64,
    /// Number of selected points.
    pub num_points: usize,
    /// Number of foreground pixels of the grid.
    pub num_foreground: usize,
}

/// Reusable buffers of the segmentation loss (selected points, assignments, the point grid,
/// gradient accumulators). One per thread of callers; reused across calls so no call allocates
/// once the buffers have grown.
#[derive(Debug, Default, Clone)]
pub struct SegmentationWorkspace {
    selected: Vec<u32>,
    points: Vec<[f64; 2]>,
    over: Vec<Nearest>,
    under: Vec<Nearest>,
    grad: Vec<[f64; 2]>,
    grid: PointGrid,
}

impl SegmentationWorkspace {
    /// An empty workspace.
    pub fn new() -> Self {
        Self::default()
    }

    /// Indices of the points selected in the last call.
    pub fn selected(&self) -> &[u32] {
        &self.selected
    }

    /// Per selected point of the last call: its nearest foreground pixel (index into
    /// [`SegmentationTarget::foreground`]).
    pub fn nearest_foreground(&self) -> &[Nearest] {
        &self.over
    }

    /// Per foreground pixel of the last call: its nearest selected point (index into
    /// [`SegmentationWorkspace::selected`]).
    pub fn nearest_point(&self) -> &[Nearest] {
        &self.under
    }

    /// Validates the inputs and fills the selected points in grid coordinates.
    fn prepare(
        &mut self,
        target: &SegmentationTarget,
        points: &[[f32; 2]],
        selected: Option<&[bool]>,
    ) -> Result<(), LossError> {
        if let Some(s) = selected {
            check_len("point selection", points.len(), s.len())?;
        }
        check_finite("projected points", points, selected)?;
        self.selected.clear();
        self.points.clear();
        for (i, &p) in points.iter().enumerate() {
            if selected.is_none_or(|s| s[i]) {
                self.selected.push(i as u32);
                self.points.push(target.to_grid(p));
            }
        }
        Ok(())
    }
}

/// Minimum work items per rayon task.
const MIN_PER_TASK: usize = 256;

impl SegmentationLoss {
    fn check(&self, points: &[[f32; 2]], grad: &[[f32; 2]]) -> Result<(), LossError> {
        check_weight("over_weight", self.over_weight)?;
        check_weight("under_weight", self.under_weight)?;
        check_len("segmentation gradient", points.len(), grad.len())
    }

    /// The loss with the fast exact searches; `grad` receives `dL/d points` in original pixels
    /// (overwritten). `selected` (e.g. visibility) restricts the loss to some points.
    ///
    /// Point to mask: the exact per-column nearest-foreground search of
    /// `SegmentationTarget`, seeded by its Euclidean distance transform. Mask to point: a
    /// bucket grid over the selected points with exact stopping bounds. Both return the same
    /// assignments as [`SegmentationLoss::value_and_grad_brute_force`] (nearest, then smallest
    /// index) and so the same value and gradient; work is split over rayon's threads with a
    /// result independent of their number. Distances are computed in f64, where they are exact
    /// for f32 positions in any sane range; only for a point more than about 2^25 pixels from
    /// the mask could two distances that differ exactly round to equal, and such a rounding
    /// tie might be broken differently (the value still agrees to rounding).
    ///
    /// # Errors
    /// [`LossError::LengthMismatch`] for a `selected` or `grad` of the wrong length,
    /// [`LossError::NonFinite`] for a selected point that is not finite,
    /// [`LossError::InvalidSetting`] for a negative or non-finite weight.
    pub fn value_and_grad(
        &self,
        target: &SegmentationTarget,
        points: &[[f32; 2]],
        selected: Option<&[bool]>,
        grad: &mut [[f32; 2]],
        ws: &mut SegmentationWorkspace,
    ) -> Result<SegmentationValue, LossError> {
        self.search(target, points, selected, grad, ws)?;
        Ok(self.finish(target, ws, grad, f64::INFINITY))
    }

    /// The truncated (robust) Chamfer loss: every squared distance, of a point to the mask and
    /// of a mask pixel to the points, is capped at `truncate^2` (`truncate` in original
    /// pixels), so a term farther than `truncate` adds a constant and no gradient. A limb
    /// missing from a noisy mask, or a blotch of false foreground far from the body, then
    /// stops pulling the body; near the mask the loss and its gradient are
    /// [`SegmentationLoss::value_and_grad`]'s.
    ///
    /// # Errors
    /// As [`SegmentationLoss::value_and_grad`], and [`LossError::InvalidSetting`] for a
    /// `truncate` that is not finite and positive.
    pub fn value_and_grad_truncated(
        &self,
        target: &SegmentationTarget,
        points: &[[f32; 2]],
        selected: Option<&[bool]>,
        truncate: f32,
        grad: &mut [[f32; 2]],
        ws: &mut SegmentationWorkspace,
    ) -> Result<SegmentationValue, LossError> {
        if !(truncate.is_finite() && truncate > 0.0) {
            return Err(LossError::InvalidSetting {
                setting: "truncate",
                value: truncate.to_string(),
                expected: "a finite distance > 0 (pixels)",
            });
        }
        self.search(target, points, selected, grad, ws)?;
        let cap = (f64::from(truncate) / f64::from(target.factor)).powi(2);
        Ok(self.finish(target, ws, grad, cap))
    }

    /// The nearest-neighbour assignments of both directions (fast exact searches) into `ws`.
    fn search(
        &self,
        target: &SegmentationTarget,
        points: &[[f32; 2]],
        selected: Option<&[bool]>,
        grad: &[[f32; 2]],
        ws: &mut SegmentationWorkspace,
    ) -> Result<(), LossError> {
        self.check(points, grad)?;
        ws.prepare(target, points, selected)?;
        let SegmentationWorkspace { points: pts, over, under, grid, .. } = ws;
        over.clear();
        under.clear();
        if !pts.is_empty() {
            if let Some((lo, hi)) = target.bbox {
                over.resize(pts.len(), Nearest::NONE);
                under.resize(target.foreground.len(), Nearest::NONE);
                let pts = &*pts;
                // The two directions are independent: run them side by side.
                rayon::join(
                    || {
                        over.par_iter_mut()
                            .zip(pts.par_iter())
                            .with_min_len(MIN_PER_TASK)
                            .for_each(|(o, &p)| *o = target.nearest_foreground(p))
                    },
                    || {
                        grid.rebuild(pts, target.foreground.len(), lo, hi);
                        let grid = &*grid;
                        under
                            .par_iter_mut()
                            .zip(target.foreground.par_iter())
                            .with_min_len(MIN_PER_TASK)
                            .for_each(|(u, m)| {
                                *u = grid.nearest([f64::from(m[0]), f64::from(m[1])])
                            })
                    },
                );
            }
        }
        Ok(())
    }

    /// The reference: the same loss with brute-force O(n m) nearest-neighbour searches (every
    /// selected point against every foreground pixel, both ways), same tie rule, same
    /// arguments and results as [`SegmentationLoss::value_and_grad`].
    ///
    /// # Errors
    /// As [`SegmentationLoss::value_and_grad`].
    pub fn value_and_grad_brute_force(
        &self,
        target: &SegmentationTarget,
        points: &[[f32; 2]],
        selected: Option<&[bool]>,
        grad: &mut [[f32; 2]],
        ws: &mut SegmentationWorkspace,
    ) -> Result<SegmentationValue, LossError> {
        self.check(points, grad)?;
        ws.prepare(target, points, selected)?;
        ws.over.clear();
        ws.under.clear();
        if !ws.points.is_empty() && !target.foreground.is_empty() {
            let fg: Vec<[f64; 2]> =
                (0..target.foreground.len() as u32).map(|k| target.fg_point(k)).collect();
            for &p in &ws.points {
                let mut best = Nearest::NONE;
                for (k, &m) in fg.iter().enumerate() {
                    best.offer(squared_distance(p, m), k as u32);
                }
                ws.over.push(best);
            }
            for &m in &fg {
                let mut best = Nearest::NONE;
                for (i, &p) in ws.points.iter().enumerate() {
                    best.offer(squared_distance(p, m), i as u32);
                }
                ws.under.push(best);
            }
        }
        Ok(self.finish(target, ws, grad, f64::INFINITY))
    }

    /// Value and gradient from the assignments in `ws` (empty when a term is inactive), every
    /// squared distance capped at `cap` (grid pixels squared; a capped term has no gradient).
    fn finish(
        &self,
        target: &SegmentationTarget,
        ws: &mut SegmentationWorkspace,
        grad: &mut [[f32; 2]],
        cap: f64,
    ) -> SegmentationValue {
        let (n, m) = (ws.points.len(), target.foreground.len());
        let (over_norm, under_norm) = match self.reduction {
            Reduction::Sum => (1.0, 1.0),
            Reduction::Mean => (n.max(1) as f64, m.max(1) as f64),
        };
        let over = ws.over.iter().map(|a| a.d2.min(cap)).sum::<f64>() / over_norm;
        let under = ws.under.iter().map(|a| a.d2.min(cap)).sum::<f64>() / under_norm;
        let (wo, wu) = (f64::from(self.over_weight), f64::from(self.under_weight));
        ws.grad.clear();
        ws.grad.resize(n, [0.0; 2]);
        let co = 2.0 * wo / over_norm;
        for ((g, a), p) in ws.grad.iter_mut().zip(&ws.over).zip(&ws.points) {
            if a.d2 > cap {
                continue;
            }
            let s = target.fg_point(a.index);
            *g = [co * (p[0] - s[0]), co * (p[1] - s[1])];
        }
        let cu = 2.0 * wu / under_norm;
        for (a, k) in ws.under.iter().zip(0u32..) {
            if a.d2 > cap {
                continue;
            }
            let s = target.fg_point(k);
            let i = a.index as usize;
            let p = ws.points[i];
            ws.grad[i][0] += cu * (p[0] - s[0]);
            ws.grad[i][1] += cu * (p[1] - s[1]);
        }
        grad.iter_mut().for_each(|g| *g = [0.0; 2]);
        let inv_k = 1.0 / f64::from(target.factor);
        for (&i, g) in ws.selected.iter().zip(&ws.grad) {
            grad[i as usize] = [(g[0] * inv_k) as f32, (g[1] * inv_k) as f32];
        }
        SegmentationValue {
            total: wo * over + wu * under,
            over,
            under,
            num_points: n,
            num_foreground: m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{body_mask, body_points};
    use crate::test_support::{check_gradient_skipping, random_points, Rng};

    fn random_mask(rng: &mut Rng, w: usize, h: usize, density: f64) -> Mask {
        Mask::new(w, h, (0..w * h).map(|_| rng.uniform(0.0, 1.0) < density).collect()).unwrap()
    }

    /// Random points, a quarter of them snapped to pixel centres or half-pixel positions (ties).
    fn tricky_points(rng: &mut Rng, n: usize, w: usize, h: usize) -> Vec<[f32; 2]> {
        let mut pts = random_points(rng, n, -4.0, (w.max(h) + 4) as f64);
        for (i, p) in pts.iter_mut().enumerate() {
            match i % 8 {
                0 => *p = [p[0].round(), p[1].round()],
                1 => *p = [p[0].round() + 0.5, p[1].round()],
                2 => *p = [p[0].round() + 0.5, p[1].round() + 0.5],
                _ => {}
            }
        }
        // Exact duplicates tie for the mask-to-point direction.
        if n > 4 {
            pts[n - 1] = pts[3];
        }
        pts
    }

    fn assert_fast_equals_brute(
        loss: &SegmentationLoss,
        target: &SegmentationTarget,
        pts: &[[f32; 2]],
        sel: Option<&[bool]>,
    ) {
        let (mut g1, mut g2) = (vec![[0.0; 2]; pts.len()], vec![[0.0; 2]; pts.len()]);
        let (mut w1, mut w2) = (SegmentationWorkspace::new(), SegmentationWorkspace::new());
        let fast = loss.value_and_grad(target, pts, sel, &mut g1, &mut w1).unwrap();
        let brute = loss.value_and_grad_brute_force(target, pts, sel, &mut g2, &mut w2).unwrap();
        assert_eq!(fast, brute);
        assert_eq!(w1.nearest_foreground(), w2.nearest_foreground());
        assert_eq!(w1.nearest_point(), w2.nearest_point());
        assert_eq!(g1, g2);
        assert!(fast.total.is_finite());
    }

    #[test]
    fn fast_equals_brute_force_at_several_sizes_and_densities() {
        let mut rng = Rng::new(42);
        let mut cases = 0;
        for (w, h) in [(1, 1), (8, 8), (33, 17), (64, 64), (128, 96)] {
            for density in [0.005, 0.05, 0.4, 0.95] {
                let mask = random_mask(&mut rng, w, h, density);
                for factor in [1, 2, 3] {
                    let target = SegmentationTarget::new(&mask, factor).unwrap();
                    let n = [1, 10, 300][cases % 3];
                    let pts = tricky_points(&mut rng, n, w, h);
                    let sel: Vec<bool> = (0..n).map(|i| i % 3 != 1).collect();
                    for reduction in [Reduction::Sum, Reduction::Mean] {
                        let loss =
                            SegmentationLoss { over_weight: 0.7, under_weight: 0.3, reduction };
                        assert_fast_equals_brute(&loss, &target, &pts, None);
                        assert_fast_equals_brute(&loss, &target, &pts, Some(&sel));
                    }
                    cases += 1;
                }
            }
        }
        // Body-like: a figure mask with points spread like a projected body.
        for (size, n) in [(64, 6890), (128, 2000)] {
            let mask = body_mask(size, size).unwrap();
            let pts = body_points(n, size, size, 7);
            for factor in [1, 2] {
                let target = SegmentationTarget::new(&mask, factor).unwrap();
                assert_fast_equals_brute(&SegmentationLoss::default(), &target, &pts, None);
            }
        }
    }

    #[test]
    fn result_does_not_depend_on_the_number_of_threads() {
        let mask = body_mask(96, 96).unwrap();
        let pts = body_points(5000, 96, 96, 11);
        let target = SegmentationTarget::new(&mask, 2).unwrap();
        let loss = SegmentationLoss::default();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let mut grad = vec![[0.0; 2]; pts.len()];
            let v = pool.install(|| {
                loss.value_and_grad(
                    &target,
                    &pts,
                    None,
                    &mut grad,
                    &mut SegmentationWorkspace::new(),
                )
            });
            (v.unwrap(), grad)
        };
        let one = run(1);
        assert_eq!(one, run(3));
        assert_eq!(one, run(8));
    }

    #[test]
    fn ties_go_to_the_smallest_index() {
        let mut mask = Mask::empty(7, 5).unwrap();
        mask.set(2, 2, true);
        mask.set(4, 2, true);
        mask.set(3, 0, true);
        let target = SegmentationTarget::new(&mask, 1).unwrap();
        assert_eq!(target.foreground(), &[[3, 0], [2, 2], [4, 2]]);
        // (3, 2) is 1 from (2, 2) and (4, 2) and 2 from (3, 0): pixel 1 wins the tie.
        let pts = [[3.0f32, 2.0], [3.0, 1.0], [3.0, 1.0]];
        let loss = SegmentationLoss { reduction: Reduction::Sum, ..Default::default() };
        let mut grad = [[0.0; 2]; 3];
        let mut ws = SegmentationWorkspace::new();
        loss.value_and_grad(&target, &pts, None, &mut grad, &mut ws).unwrap();
        assert_eq!(ws.nearest_foreground()[0], Nearest { d2: 1.0, index: 1 });
        // (3, 1) is 1 from (3, 0) and 2 from the other two.
        assert_eq!(ws.nearest_foreground()[1], Nearest { d2: 1.0, index: 0 });
        // Pixel (3, 0) is nearest to the duplicates 1 and 2: point 1 wins.
        assert_eq!(ws.nearest_point()[0], Nearest { d2: 1.0, index: 1 });
        assert_fast_equals_brute(&loss, &target, &pts, None);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = Rng::new(9);
        let mask = body_mask(40, 40).unwrap();
        let pts = body_points(60, 40, 40, 3);
        let sel: Vec<bool> = (0..60).map(|i| i % 4 != 0).collect();
        for (factor, reduction) in [(1, Reduction::Sum), (2, Reduction::Mean), (3, Reduction::Sum)]
        {
            let target = SegmentationTarget::new(&mask, factor).unwrap();
            let loss = SegmentationLoss { over_weight: 0.6, under_weight: 0.4, reduction };
            let mut grad = vec![[0.0; 2]; 60];
            let mut ws = SegmentationWorkspace::new();
            loss.value_and_grad(&target, &pts, Some(&sel), &mut grad, &mut ws).unwrap();
            let base = (ws.nearest_foreground().to_vec(), ws.nearest_point().to_vec());
            let mut scratch = vec![[0.0; 2]; 60];
            let mut ws2 = SegmentationWorkspace::new();
            let ws3 = std::cell::RefCell::new(SegmentationWorkspace::new());
            let checked = check_gradient_skipping(
                &pts,
                &grad,
                1.0 / 512.0,
                |p| {
                    loss.value_and_grad(&target, p, Some(&sel), &mut scratch, &mut ws2)
                        .unwrap()
                        .total
                },
                // The gradient holds the assignments fixed: skip perturbations that change them.
                |p, _, _| {
                    let mut ws3 = ws3.borrow_mut();
                    let mut g = vec![[0.0; 2]; 60];
                    loss.value_and_grad(&target, p, Some(&sel), &mut g, &mut ws3).unwrap();
                    let idx = |a: &[Nearest]| a.iter().map(|n| n.index).collect::<Vec<_>>();
                    idx(ws3.nearest_foreground()) != idx(&base.0)
                        || idx(ws3.nearest_point()) != idx(&base.1)
                },
            );
            assert!(checked >= 110, "only {checked} of 120 coordinates checked");
            for i in (0..60).step_by(4) {
                assert_eq!(grad[i], [0.0; 2]);
            }
            let _ = rng.next_u64();
        }
    }

    #[test]
    fn truncated_gradient_matches_finite_differences_and_caps_far_terms() {
        let mask = body_mask(40, 40).unwrap();
        // Points spread over and beyond the body, so some terms are past the cap.
        let mut rng = Rng::new(17);
        let pts = random_points(&mut rng, 60, -10.0, 50.0);
        for factor in [1, 2] {
            let target = SegmentationTarget::new(&mask, factor).unwrap();
            let loss = SegmentationLoss {
                over_weight: 0.6,
                under_weight: 0.4,
                reduction: Reduction::Mean,
            };
            let tau = 6.0f32;
            let mut grad = vec![[0.0; 2]; 60];
            let mut ws = SegmentationWorkspace::new();
            let v = loss
                .value_and_grad_truncated(&target, &pts, None, tau, &mut grad, &mut ws)
                .unwrap();
            let base = (ws.nearest_foreground().to_vec(), ws.nearest_point().to_vec());
            let cap = (f64::from(tau) / f64::from(factor)).powi(2);
            // Some points are beyond the cap (no gradient from their own term), some within.
            let far = base.0.iter().filter(|n| n.d2 > cap).count();
            assert!(far > 5 && far < 55, "{far}");
            let plain = loss
                .value_and_grad(
                    &target,
                    &pts,
                    None,
                    &mut vec![[0.0; 2]; 60],
                    &mut SegmentationWorkspace::new(),
                )
                .unwrap();
            assert!(v.total < plain.total);
            let mut scratch = vec![[0.0; 2]; 60];
            let mut ws2 = SegmentationWorkspace::new();
            let ws3 = std::cell::RefCell::new(SegmentationWorkspace::new());
            let checked = check_gradient_skipping(
                &pts,
                &grad,
                1.0 / 512.0,
                |p| {
                    loss.value_and_grad_truncated(&target, p, None, tau, &mut scratch, &mut ws2)
                        .unwrap()
                        .total
                },
                // Fixed assignments, and no term crossing the cap.
                |p, _, _| {
                    let mut ws3 = ws3.borrow_mut();
                    let mut g = vec![[0.0; 2]; 60];
                    loss.value_and_grad_truncated(&target, p, None, tau, &mut g, &mut ws3).unwrap();
                    let idx = |a: &[Nearest]| a.iter().map(|n| n.index).collect::<Vec<_>>();
                    let capped = |a: &[Nearest]| a.iter().map(|n| n.d2 > cap).collect::<Vec<_>>();
                    idx(ws3.nearest_foreground()) != idx(&base.0)
                        || idx(ws3.nearest_point()) != idx(&base.1)
                        || capped(ws3.nearest_foreground()) != capped(&base.0)
                        || capped(ws3.nearest_point()) != capped(&base.1)
                },
            );
            assert!(checked >= 100, "only {checked} of 120 coordinates checked");
            // A point far beyond the cap whose own term is capped and that is nearest to no
            // mask pixel within the cap gets no gradient.
            for (k, n) in base.0.iter().enumerate() {
                let i = ws.selected()[k] as usize;
                let pulls = base.1.iter().any(|u| u.index as usize == k && u.d2 <= cap);
                if n.d2 > cap && !pulls {
                    assert_eq!(grad[i], [0.0; 2]);
                }
            }
        }
        let target = SegmentationTarget::new(&mask, 1).unwrap();
        let bad = SegmentationLoss::default().value_and_grad_truncated(
            &target,
            &pts,
            None,
            0.0,
            &mut vec![[0.0; 2]; 60],
            &mut SegmentationWorkspace::new(),
        );
        assert!(matches!(bad, Err(LossError::InvalidSetting { .. })));
    }

    #[test]
    fn value_matches_an_independent_f64_reference() {
        let mask = body_mask(24, 20).unwrap();
        let pts = body_points(50, 24, 20, 5);
        let target = SegmentationTarget::new(&mask, 2).unwrap();
        let loss = SegmentationLoss::default();
        let mut grad = vec![[0.0; 2]; 50];
        let v = loss
            .value_and_grad(&target, &pts, None, &mut grad, &mut SegmentationWorkspace::new())
            .unwrap();
        // Downsample by hand and measure in grid pixels.
        let fg: Vec<[f64; 2]> = (0..10)
            .flat_map(|y| (0..12).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let c = (0..2)
                    .flat_map(|dy| (0..2).map(move |dx| (2 * x + dx, 2 * y + dy)))
                    .filter(|&(a, b)| mask.is_foreground(a, b))
                    .count();
                c >= 2
            })
            .map(|(x, y)| [x as f64, y as f64])
            .collect();
        let q: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| [(f64::from(p[0]) - 0.5) / 2.0, (f64::from(p[1]) - 0.5) / 2.0])
            .collect();
        let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
        let over: f64 = q
            .iter()
            .map(|&p| fg.iter().map(|&m| d2(p, m)).fold(f64::INFINITY, f64::min))
            .sum::<f64>()
            / 50.0;
        let under: f64 = fg
            .iter()
            .map(|&m| q.iter().map(|&p| d2(p, m)).fold(f64::INFINITY, f64::min))
            .sum::<f64>()
            / fg.len() as f64;
        assert_eq!(v.num_foreground, fg.len());
        assert!(
            (v.over - over).abs() < 1e-12 && (v.under - under).abs() < 1e-12,
            "{v:?} {over} {under}"
        );
        assert!((v.total - 0.5 * (over + under)).abs() < 1e-12);
    }

    #[test]
    fn edge_cases_are_finite_and_documented() {
        let loss = SegmentationLoss::default();
        let pts = vec![[3.0f32, 4.0], [-50.0, 7.0], [1e6, -1e6]];
        let mut grad = vec![[5.0; 2]; 3];
        let mut ws = SegmentationWorkspace::new();
        // Empty mask: both terms 0.
        let empty = SegmentationTarget::new(&Mask::empty(16, 16).unwrap(), 2).unwrap();
        let v = loss.value_and_grad(&empty, &pts, None, &mut grad, &mut ws).unwrap();
        assert_eq!((v.total, v.num_points, v.num_foreground), (0.0, 3, 0));
        assert_eq!(grad, vec![[0.0; 2]; 3]);
        assert_fast_equals_brute(&loss, &empty, &pts, None);
        // A zero-size mask.
        let none = SegmentationTarget::new(&Mask::empty(0, 0).unwrap(), 1).unwrap();
        assert_eq!(loss.value_and_grad(&none, &pts, None, &mut grad, &mut ws).unwrap().total, 0.0);
        // No selected point.
        let mask = body_mask(16, 16).unwrap();
        let target = SegmentationTarget::new(&mask, 1).unwrap();
        let v = loss.value_and_grad(&target, &pts, Some(&[false; 3]), &mut grad, &mut ws).unwrap();
        assert_eq!((v.total, v.num_points), (0.0, 0));
        assert_eq!(grad, vec![[0.0; 2]; 3]);
        let v = loss.value_and_grad(&target, &[], None, &mut [], &mut ws).unwrap();
        assert_eq!(v.total, 0.0);
        // All points outside the image: finite, equal to brute force, pulled towards the mask.
        let outside = vec![[-5.0f32, 3.0], [30.0, 30.0], [8.0, -9.5], [-1e4, 2e4]];
        let mut g = vec![[0.0; 2]; 4];
        let v = loss.value_and_grad(&target, &outside, None, &mut g, &mut ws).unwrap();
        assert!(v.total.is_finite() && v.total > 0.0);
        assert!(g[0][0] < 0.0 && g[1][0] > 0.0 && g[2][1] < 0.0);
        assert_fast_equals_brute(&loss, &target, &outside, None);
        // Errors.
        let mut bad = pts.clone();
        bad[1][1] = f32::NAN;
        assert!(matches!(
            loss.value_and_grad(&target, &bad, None, &mut grad, &mut ws),
            Err(LossError::NonFinite { index: 1, .. })
        ));
        assert!(loss
            .value_and_grad(&target, &bad, Some(&[true, false, true]), &mut grad, &mut ws)
            .is_ok());
        assert!(matches!(
            loss.value_and_grad(&target, &pts, Some(&[true]), &mut grad, &mut ws),
            Err(LossError::LengthMismatch { .. })
        ));
        assert!(matches!(SegmentationTarget::new(&mask, 0), Err(LossError::InvalidSetting { .. })));
        let neg = SegmentationLoss { under_weight: f32::NAN, ..loss };
        assert!(matches!(
            neg.value_and_grad(&target, &pts, None, &mut grad, &mut ws),
            Err(LossError::InvalidSetting { .. })
        ));
    }

    #[test]
    fn downsampling_follows_its_definition() {
        // 5 x 3 mask, factor 2 -> 3 x 2 grid; blocks are clipped at the border.
        #[rustfmt::skip]
        let m = Mask::new(5, 3, vec![
            true,  false, true,  true,  false,
            false, false, true,  false, false,
            true,  true,  false, false, true,
        ]).unwrap();
        let t = SegmentationTarget::new(&m, 2).unwrap();
        assert_eq!((t.width(), t.height()), (3, 2));
        // Block (0,0): 1 of 4 -> no; (1,0): 3 of 4 -> yes; (2,0): 0 of 2 -> no;
        // (0,1): 2 of 2 -> yes; (1,1): 0 of 2 -> no; (2,1): 1 of 1 -> yes.
        assert_eq!(t.mask().grid().as_slice(), &[false, true, false, true, false, true]);
        // The centre of block (1, 0), original (2.5, 0.5), maps to grid pixel centre (1, 0).
        assert_eq!(t.to_grid([2.5, 0.5]), [1.0, 0.0]);
        let t3 = SegmentationTarget::new(&m, 3).unwrap();
        assert_eq!(t3.to_grid([4.0, 1.0]), [1.0, 0.0]);
    }

    #[test]
    fn distance_maps_match_brute_force() {
        let mut rng = Rng::new(77);
        for (w, h, density) in [(1, 1, 1.0), (13, 9, 0.05), (40, 31, 0.3), (20, 20, 0.0)] {
            let mask = random_mask(&mut rng, w, h, density);
            let target = SegmentationTarget::new(&mask, 1).unwrap();
            let map = target.distance_map().unwrap();
            let fg: Vec<(usize, usize)> = mask.foreground_pixels().collect();
            for y in 0..h {
                for x in 0..w {
                    let best = fg
                        .iter()
                        .map(|&(a, b)| {
                            (x as f64 - a as f64).powi(2) + (y as f64 - b as f64).powi(2)
                        })
                        .fold(f64::INFINITY, f64::min);
                    let expected = if best.is_finite() { best as f32 } else { 0.0 };
                    assert_eq!(*map.get(x, y).unwrap(), expected, "{w}x{h} at ({x}, {y})");
                }
            }
            let pts = tricky_points(&mut rng, 25, w, h);
            let mut ws = SegmentationWorkspace::new();
            let pmap = target.point_distance_map(&pts, None, &mut ws).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let best = pts
                        .iter()
                        .map(|p| {
                            (f64::from(p[0]) - x as f64).powi(2)
                                + (f64::from(p[1]) - y as f64).powi(2)
                        })
                        .fold(f64::INFINITY, f64::min);
                    assert_eq!(*pmap.get(x, y).unwrap(), best as f32);
                }
            }
        }
    }
}
