//! A uniform bucket grid over 2D points for exact nearest-point queries.

use super::Nearest;

/// Points bucketed into square cells of a power-of-two side over a rectangular region. Points
/// outside the region go to the nearest border cell; queries may lie anywhere.
///
/// Cell edges `origin + k * cell` are exact in f64 (origin half a cell before an integer,
/// power-of-two side). A point's cell is found by one rounded division; rounding can put a
/// point lying within a few ulps of an edge on the other side of it, so the lower bound that
/// stops a search is lowered by a margin far larger than that error (1e-9 pixel per pixel of
/// coordinate magnitude). The search therefore returns exactly the nearest point that a scan
/// of every point returns (smallest squared distance, then smallest index), ties included.
#[derive(Debug, Default, Clone)]
pub(crate) struct PointGrid {
    origin: [f64; 2],
    cell: f64,
    cells: [usize; 2],
    /// Safety margin on the stopping bounds, from the grid's coordinate magnitude.
    margin: f64,
    /// Per cell, the start of its points in `sorted` (one extra entry at the end).
    start: Vec<u32>,
    /// The points grouped by cell, with their indices.
    sorted: Vec<([f64; 2], u32)>,
    /// Scratch: each point's cell, then the fill position per cell.
    cell_of: Vec<u32>,
    fill: Vec<u32>,
}

/// Bounds on the aimed-for number of points per cell.
const POINTS_PER_CELL: (f64, f64) = (2.0, 8.0);

impl PointGrid {
    /// Rebuilds the grid over `points` for about `num_queries` queries in the region
    /// `[lo, hi]` (integer corners, `lo <= hi`), reusing the buffers. The cell size balances
    /// the build (per point) against the queries (per point in the cells they visit).
    pub(crate) fn rebuild(
        &mut self,
        points: &[[f64; 2]],
        num_queries: usize,
        lo: [i64; 2],
        hi: [i64; 2],
    ) {
        let n = points.len().max(1) as f64;
        let span = [(hi[0] - lo[0]) as f64, (hi[1] - lo[1]) as f64];
        let area = (span[0] + 1.0) * (span[1] + 1.0);
        let per_cell = (n / num_queries.max(1) as f64).clamp(POINTS_PER_CELL.0, POINTS_PER_CELL.1);
        let target = (area * per_cell / n).sqrt();
        let mut cell = 2f64.powi(target.log2().floor().clamp(-4.0, 30.0) as i32);
        // Keep the cell count in proportion to the points (and the memory bounded).
        let limit = 4.0 * n + 64.0;
        while ((span[0] / cell).floor() + 1.0) * ((span[1] / cell).floor() + 1.0) > limit {
            cell *= 2.0;
        }
        // Centre the cells on integer positions (the queries are pixel centres): a query then
        // sits half a cell from every edge of its own cell, so a near point in that cell ends
        // the search. The edges stay exact (multiples of half a power of two).
        self.origin = [lo[0] as f64 - cell / 2.0, lo[1] as f64 - cell / 2.0];
        self.cell = cell;
        self.cells = [(span[0] / cell + 0.5) as usize + 1, (span[1] / cell + 0.5) as usize + 1];
        let num_cells = self.cells[0] * self.cells[1];
        let extent =
            self.origin[0].abs().max(self.origin[1].abs()) + span[0].max(span[1]) + 2.0 * cell;
        self.margin = 1e-9 * (1.0 + extent);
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

    /// The cell along `axis` that contains `x` (clamped to the grid), up to rounding at an
    /// edge.
    #[inline]
    fn cell_index(&self, axis: usize, x: f64) -> usize {
        let last = self.cells[axis] as u32 - 1;
        let (o, cell) = (self.origin[axis], self.cell);
        // Truncation is floor here (the value is clamped to be >= 0) and avoids a call to
        // `floor`.
        ((x - o) / cell).clamp(0.0, f64::from(last)) as u32 as usize
    }

    /// The nearest of the points the grid was built over to `q`.
    pub(crate) fn nearest(&self, q: [f64; 2]) -> Nearest {
        let mut best = Nearest::NONE;
        if self.sorted.is_empty() {
            return best;
        }
        let qc = [self.cell_index(0, q[0]) as i64, self.cell_index(1, q[1]) as i64];
        let [nx, ny] = [self.cells[0] as i64, self.cells[1] as i64];
        let margin = self.margin + 1e-9 * (q[0].abs() + q[1].abs());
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
            let lb = lb - margin;
            if lb == f64::INFINITY || (lb > 0.0 && lb * lb > best.d2) {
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
                grid.rebuild(
                    &points,
                    [1, 100, 10_000][n % 3],
                    [0, 0],
                    [spread as i64, (spread / 2.0) as i64],
                );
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
        grid.rebuild(&[], 1, [0, 0], [3, 3]);
        assert_eq!(grid.nearest([0.0, 0.0]), Nearest::NONE);
    }
}
