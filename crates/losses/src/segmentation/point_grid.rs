//! A uniform bucket grid over 2D points for exact nearest-point queries.

use super::Nearest;

/// Points bucketed into square cells of a power-of-two side over a rectangular region. Points
/// outside the region go to the nearest border cell; queries may lie anywhere.
///
/// Cell boundaries `origin + k * cell` are exact in f64 (integer origin, power-of-two side), and
/// a point is put in the cell whose exact boundaries contain it, so the distance lower bounds
/// used to stop a search are exact and the search returns the same nearest point as a scan of
/// every point (smallest squared distance, then smallest index).
#[derive(Debug, Default, Clone)]
pub(crate) struct PointGrid {
    origin: [f64; 2],
    cell: f64,
    cells: [usize; 2],
    /// Per cell, the start of its points in `sorted` (one extra entry at the end).
    start: Vec<u32>,
    /// The points grouped by cell, with their indices.
    sorted: Vec<([f64; 2], u32)>,
    /// Scratch: each point's cell, then the fill position per cell.
    cell_of: Vec<u32>,
    fill: Vec<u32>,
}

/// Aim for about this many points per cell.
const POINTS_PER_CELL: f64 = 2.0;

impl PointGrid {
    /// Rebuilds the grid over `points` for queries in the region `[lo, hi]` (integer corners,
    /// `lo <= hi`), reusing the buffers.
    pub(crate) fn rebuild(&mut self, points: &[[f64; 2]], lo: [i64; 2], hi: [i64; 2]) {
        let n = points.len().max(1) as f64;
        let span = [(hi[0] - lo[0]) as f64, (hi[1] - lo[1]) as f64];
        let area = (span[0] + 1.0) * (span[1] + 1.0);
        let target = (area * POINTS_PER_CELL / n).sqrt();
        let mut cell = 2f64.powi(target.log2().floor().clamp(-4.0, 30.0) as i32);
        // Keep the cell count in proportion to the points (and the memory bounded).
        let limit = 4.0 * n + 64.0;
        while ((span[0] / cell).floor() + 1.0) * ((span[1] / cell).floor() + 1.0) > limit {
            cell *= 2.0;
        }
        self.origin = [lo[0] as f64, lo[1] as f64];
        self.cell = cell;
        self.cells = [(span[0] / cell) as usize + 1, (span[1] / cell) as usize + 1];
        let num_cells = self.cells[0] * self.cells[1];
        self.start.clear();
        self.start.resize(num_cells + 1, 0);
        self.cell_of.clear();
        for p in points {
            let c = self.cell_index(0, p[0]) + self.cells[0] * self.cell_index(1, p[1]);
            self.cell_of.push(c as u32);
            self.start[c + 1] += 1;
        }
        for c in 0..num_cells {
            self.start[c + 1] += self.start[c];
        }
        self.sorted.clear();
        self.sorted.resize(points.len(), ([0.0; 2], 0));
        self.fill.clear();
        self.fill.extend_from_slice(&self.start[..num_cells]);
        for (i, (&c, &p)) in self.cell_of.iter().zip(points).enumerate() {
            let slot = &mut self.fill[c as usize];
            self.sorted[*slot as usize] = (p, i as u32);
            *slot += 1;
        }
    }

    /// The cell along `axis` whose exact boundaries contain `x` (clamped to the grid).
    fn cell_index(&self, axis: usize, x: f64) -> usize {
        let last = self.cells[axis] - 1;
        let o = self.origin[axis];
        let mut k = ((x - o) / self.cell).floor().clamp(0.0, last as f64) as usize;
        while k > 0 && x < o + k as f64 * self.cell {
            k -= 1;
        }
        while k < last && x >= o + (k + 1) as f64 * self.cell {
            k += 1;
        }
        k
    }

    /// The nearest of the points the grid was built over to `q`.
    pub(crate) fn nearest(&self, q: [f64; 2]) -> Nearest {
        let mut best = Nearest::NONE;
        if self.sorted.is_empty() {
            return best;
        }
        let qc = [self.cell_index(0, q[0]) as i64, self.cell_index(1, q[1]) as i64];
        let [nx, ny] = [self.cells[0] as i64, self.cells[1] as i64];
        let visit = |cx: i64, cy: i64, best: &mut Nearest| {
            let c = (cy * nx + cx) as usize;
            for &(p, i) in &self.sorted[self.start[c] as usize..self.start[c + 1] as usize] {
                best.offer(super::squared_distance(p, q), i);
            }
        };
        let mut r = 0i64;
        loop {
            let (x0, x1) = ((qc[0] - r).max(0), (qc[0] + r).min(nx - 1));
            let (y0, y1) = ((qc[1] - r).max(0), (qc[1] + r).min(ny - 1));
            for cy in y0..=y1 {
                if (cy - qc[1]).abs() == r {
                    for cx in x0..=x1 {
                        visit(cx, cy, &mut best);
                    }
                } else {
                    if qc[0] - r >= 0 {
                        visit(qc[0] - r, cy, &mut best);
                    }
                    if r > 0 && qc[0] + r < nx {
                        visit(qc[0] + r, cy, &mut best);
                    }
                }
            }
            // Exact lower bound on the distance to any point in a cell not yet visited.
            let edge = |axis: usize, k: i64| self.origin[axis] + k as f64 * self.cell;
            let mut lb = f64::INFINITY;
            if x0 > 0 {
                lb = lb.min((q[0] - edge(0, x0)).max(0.0));
            }
            if x1 < nx - 1 {
                lb = lb.min((edge(0, x1 + 1) - q[0]).max(0.0));
            }
            if y0 > 0 {
                lb = lb.min((q[1] - edge(1, y0)).max(0.0));
            }
            if y1 < ny - 1 {
                lb = lb.min((edge(1, y1 + 1) - q[1]).max(0.0));
            }
            if lb == f64::INFINITY || lb * lb > best.d2 {
                return best;
            }
            r += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::Rng;

    /// Points and queries on the integer lattice, so that many distances tie exactly, also with
    /// the stopping bounds (cell edges are integers for cells of side >= 1).
    #[test]
    fn nearest_equals_a_scan_of_every_point_with_exact_ties() {
        let mut rng = Rng::new(3);
        let mut grid = PointGrid::default();
        for n in [1, 2, 5, 30, 200, 2000] {
            for spread in [3.0, 20.0, 60.0] {
                let points: Vec<[f64; 2]> = (0..n)
                    .map(|_| [rng.uniform(-5.0, spread).floor(), rng.uniform(-5.0, spread).floor()])
                    .collect();
                grid.rebuild(&points, [0, 0], [spread as i64, (spread / 2.0) as i64]);
                for qy in -8..(spread as i64 + 8) {
                    for qx in -8..(spread as i64 + 8) {
                        let q = [qx as f64, qy as f64];
                        let mut best = Nearest::NONE;
                        for (i, &p) in points.iter().enumerate() {
                            best.offer(super::super::squared_distance(p, q), i as u32);
                        }
                        assert_eq!(grid.nearest(q), best, "n {n} spread {spread} q {q:?}");
                    }
                }
            }
        }
        grid.rebuild(&[], [0, 0], [3, 3]);
        assert_eq!(grid.nearest([0.0, 0.0]), Nearest::NONE);
    }
}
