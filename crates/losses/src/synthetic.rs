//! Deterministic body-like test inputs for tests, examples and benchmarks.
//!
//! A stick-figure silhouette (head, torso, arms, legs as filled ellipses and capsules) and points
//! spread like a projected body mesh over it (most on the silhouette, a few just outside, as a
//! slightly wrong fit gives). Everything is generated from a seed by a small splitmix64 generator
//! so runs and languages (the benchmark's PyTorch peer reads exported files) see the same data.

use mocap_types::Mask;

use crate::LossError;

/// A small deterministic generator (splitmix64).
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform value in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// Body parts in unit coordinates (x right, y down, the figure spans about [0.2, 0.8] x
/// [0.05, 0.95]): capsules `(x0, y0, x1, y1, radius)`.
const PARTS: [(f64, f64, f64, f64, f64); 10] = [
    (0.50, 0.12, 0.50, 0.12, 0.070), // head
    (0.50, 0.25, 0.50, 0.50, 0.110), // torso
    (0.40, 0.26, 0.28, 0.40, 0.035), // left upper arm
    (0.28, 0.40, 0.22, 0.55, 0.030), // left forearm
    (0.60, 0.26, 0.72, 0.40, 0.035), // right upper arm
    (0.72, 0.40, 0.78, 0.55, 0.030), // right forearm
    (0.45, 0.55, 0.42, 0.73, 0.050), // left thigh
    (0.42, 0.73, 0.40, 0.92, 0.040), // left shin
    (0.55, 0.55, 0.58, 0.73, 0.050), // right thigh
    (0.58, 0.73, 0.60, 0.92, 0.040), // right shin
];

fn capsule_distance(x: f64, y: f64, part: (f64, f64, f64, f64, f64)) -> f64 {
    let (x0, y0, x1, y1, r) = part;
    let (dx, dy) = (x1 - x0, y1 - y0);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((x - x0) * dx + (y - y0) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let (px, py) = (x0 + t * dx - x, y0 + t * dy - y);
    (px * px + py * py).sqrt() - r
}

/// A `width` x `height` mask of a standing figure with spread arms.
///
/// # Errors
/// [`LossError::InvalidSetting`] if a side is 0.
pub fn body_mask(width: usize, height: usize) -> Result<Mask, LossError> {
    if width == 0 || height == 0 {
        return Err(LossError::InvalidSetting {
            setting: "body mask size",
            value: format!("{width} x {height}"),
            expected: "both sides >= 1",
        });
    }
    let mut data = Vec::with_capacity(width * height);
    for y in 0..height {
        for x in 0..width {
            let (u, v) = ((x as f64 + 0.5) / width as f64, (y as f64 + 0.5) / height as f64);
            data.push(PARTS.iter().any(|&p| capsule_distance(u, v, p) <= 0.0));
        }
    }
    Mask::new(width, height, data).map_err(|e| LossError::InvalidSetting {
        setting: "body mask size",
        value: e.to_string(),
        expected: "a size whose pixel count fits in memory",
    })
}

/// `n` points spread over the same figure in a `width` x `height` image, in pixels: each point
/// lies on a random body part, offset by up to 1.15 times the part's radius (so some fall just
/// outside the silhouette), with a little jitter.
pub fn body_points(n: usize, width: usize, height: usize, seed: u64) -> Vec<[f32; 2]> {
    let mut rng = SplitMix64::new(seed);
    let area: Vec<f64> =
        PARTS.iter().map(|&(x0, y0, x1, y1, r)| ((x1 - x0).hypot(y1 - y0) + r) * r).collect();
    let total: f64 = area.iter().sum();
    (0..n)
        .map(|_| {
            let mut pick = rng.uniform(0.0, total);
            let mut k = 0;
            while k + 1 < PARTS.len() && pick >= area[k] {
                pick -= area[k];
                k += 1;
            }
            let (x0, y0, x1, y1, r) = PARTS[k];
            let t = rng.uniform(0.0, 1.0);
            let angle = rng.uniform(0.0, std::f64::consts::TAU);
            let rad = 1.15 * r * rng.uniform(0.0, 1.0).sqrt();
            let u = x0 + t * (x1 - x0) + rad * angle.cos();
            let v = y0 + t * (y1 - y0) + rad * angle.sin();
            [(u * width as f64 - 0.5) as f32, (v * height as f64 - 0.5) as f32]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_and_points_look_like_a_body() {
        let m = body_mask(64, 64).unwrap();
        let fg = m.count_foreground();
        assert!(fg > 300 && fg < 1500, "{fg}");
        let pts = body_points(1000, 64, 64, 1);
        let inside = pts
            .iter()
            .filter(|p| {
                let (x, y) = (p[0].round(), p[1].round());
                x >= 0.0 && y >= 0.0 && m.is_foreground(x as usize, y as usize)
            })
            .count();
        assert!(inside > 700 && inside < 1000, "{inside}");
        assert!(body_mask(0, 3).is_err());
    }
}
