//! Noise models that turn ground truth into detector-like evidence.
//!
//! - [`KeypointNoise`]: Gaussian jitter relative to the person's size, drop-outs (confidence 0),
//!   occasional gross outliers, occasional left/right swaps of a limb pair (as pose detectors
//!   make), and confidences that fall with the error.
//! - [`MaskNoise`]: erosion or dilation of the silhouette, holes inside it, false-positive blobs
//!   in the background, and a shadow at the feet, as background subtraction gives.
//! - [`FlowNoise`]: per-pixel Gaussian noise, outlier patches, and over-smoothing (a box blur
//!   that bleeds motion across the silhouette boundary, as flow networks do).
//!
//! Every model has an `off()` setting (the `Default`) that returns its input unchanged, for
//! ground-truth runs, and a `detector_like()` setting.

use crate::rng::Rng;
use mocap_types::{FlowField, Keypoints2d, Mask};
use serde::{Deserialize, Serialize};

/// Keypoint noise settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct KeypointNoise {
    /// Standard deviation of the jitter as a fraction of the person's height in the image.
    pub jitter: f32,
    /// Probability that a keypoint is dropped (confidence 0, position 0, as OpenPose writes).
    pub dropout: f32,
    /// Probability that a keypoint is a gross outlier (moved by up to `outlier_scale` x height).
    pub outlier: f32,
    /// Largest outlier displacement as a fraction of the person's height.
    pub outlier_scale: f32,
    /// Probability per frame that one left/right pair is swapped.
    pub swap: f32,
    /// Confidence of an exact keypoint; it falls linearly to `min_confidence` at an error of
    /// 10 % of the person's height.
    pub max_confidence: f32,
    /// Smallest confidence of a kept keypoint.
    pub min_confidence: f32,
}

impl KeypointNoise {
    /// No noise (confidences stay as given).
    pub fn off() -> Self {
        Self::default()
    }

    /// Noise of the order of a modern 2D pose detector's errors.
    pub fn detector_like() -> Self {
        Self {
            jitter: 0.012,
            dropout: 0.05,
            outlier: 0.01,
            outlier_scale: 0.3,
            swap: 0.03,
            max_confidence: 0.95,
            min_confidence: 0.2,
        }
    }

    /// True when the model changes nothing.
    pub fn is_off(&self) -> bool {
        self.jitter <= 0.0 && self.dropout <= 0.0 && self.outlier <= 0.0 && self.swap <= 0.0
    }

    /// Applies the noise to `truth`. `lr_pairs` lists the left/right keypoint index pairs of
    /// the layout (e.g. [`crate::keypoints::SMPL_LR_PAIRS`]); indices out of range are ignored.
    pub fn apply(
        &self,
        rng: &mut Rng,
        truth: &Keypoints2d,
        lr_pairs: &[(usize, usize)],
    ) -> Keypoints2d {
        if self.is_off() {
            return truth.clone();
        }
        let n = truth.len();
        let mut pts = truth.points().to_vec();
        let mut conf = truth.confidences().to_vec();
        // Person height from the visible keypoints' extent.
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for (p, &c) in pts.iter().zip(&conf) {
            if c > 0.0 {
                lo = lo.min(p[1]);
                hi = hi.max(p[1]);
            }
        }
        let height = if hi > lo { hi - lo } else { 100.0 };
        if rng.chance(self.swap) && !lr_pairs.is_empty() {
            let (a, b) = lr_pairs[rng.below(lr_pairs.len())];
            if a < n && b < n {
                pts.swap(a, b);
                conf.swap(a, b);
            }
        }
        for (p, c) in pts.iter_mut().zip(conf.iter_mut()) {
            if *c <= 0.0 {
                continue;
            }
            let mut err =
                [rng.normal() * self.jitter * height, rng.normal() * self.jitter * height];
            if rng.chance(self.outlier) {
                let r = self.outlier_scale * height;
                err = [rng.uniform(-r, r), rng.uniform(-r, r)];
            }
            if rng.chance(self.dropout) {
                *p = [0.0, 0.0];
                *c = 0.0;
                continue;
            }
            p[0] += err[0];
            p[1] += err[1];
            let e = (err[0] * err[0] + err[1] * err[1]).sqrt() / (0.1 * height);
            let hi_c = if self.max_confidence > 0.0 { self.max_confidence } else { 1.0 };
            *c = (hi_c - (hi_c - self.min_confidence) * e.min(1.0))
                .max(self.min_confidence.max(1e-3));
        }
        // Positions and confidences stay finite, so construction cannot fail; fall back to the
        // truth rather than panic if it ever did.
        Keypoints2d::new(pts, conf).unwrap_or_else(|_| truth.clone())
    }
}

/// Mask noise settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct MaskNoise {
    /// Largest erosion radius in pixels (drawn uniformly in `0..=erode`).
    pub erode: u32,
    /// Largest dilation radius in pixels. Each frame is either eroded or dilated.
    pub dilate: u32,
    /// Largest number of holes punched into the silhouette.
    pub holes: u32,
    /// Largest number of false-positive blobs in the background.
    pub blobs: u32,
    /// Blob and hole radius range as fractions of the silhouette height.
    pub blob_radius: (f32, f32),
    /// Probability of a shadow at the feet.
    pub shadow: f32,
    /// Probability that a boundary pixel flips (ragged edges).
    pub edge_flip: f32,
}

impl MaskNoise {
    /// No noise.
    pub fn off() -> Self {
        Self::default()
    }

    /// Background-subtraction-like errors.
    pub fn detector_like() -> Self {
        Self {
            erode: 2,
            dilate: 3,
            holes: 2,
            blobs: 2,
            blob_radius: (0.03, 0.08),
            shadow: 0.5,
            edge_flip: 0.2,
        }
    }

    /// A noisier variant (the studio preset's).
    pub fn heavy() -> Self {
        Self {
            erode: 3,
            dilate: 5,
            holes: 4,
            blobs: 4,
            blob_radius: (0.03, 0.12),
            shadow: 0.9,
            edge_flip: 0.35,
        }
    }

    /// True when the model changes nothing.
    pub fn is_off(&self) -> bool {
        self.erode == 0
            && self.dilate == 0
            && self.holes == 0
            && self.blobs == 0
            && self.shadow <= 0.0
            && self.edge_flip <= 0.0
    }

    /// Applies the noise to `truth`.
    pub fn apply(&self, rng: &mut Rng, truth: &Mask) -> Mask {
        if self.is_off() {
            return truth.clone();
        }
        let (w, h) = (truth.width(), truth.height());
        let mut m: Vec<bool> = truth.grid().as_slice().to_vec();
        let bbox = bounding_box(&m, w, h);
        let sil_h = bbox.map(|b| (b.3 - b.1 + 1) as f32).unwrap_or(h as f32 * 0.5);
        // Erode or dilate.
        let total = self.erode + self.dilate;
        if total > 0 {
            let pick = rng.below(total as usize + 1) as u32;
            if pick > 0 && pick <= self.erode {
                m = morph(&m, w, h, pick as i64, false);
            } else if pick > self.erode {
                m = morph(&m, w, h, (pick - self.erode) as i64, true);
            }
        }
        if self.edge_flip > 0.0 {
            let orig = m.clone();
            for y in 0..h {
                for x in 0..w {
                    let v = orig[y * w + x];
                    let boundary =
                        [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)].iter().any(|&(dx, dy)| {
                            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                            nx >= 0
                                && ny >= 0
                                && (nx as usize) < w
                                && (ny as usize) < h
                                && orig[ny as usize * w + nx as usize] != v
                        });
                    if boundary && rng.chance(self.edge_flip) {
                        m[y * w + x] = !v;
                    }
                }
            }
        }
        let radius = |rng: &mut Rng| rng.range(self.blob_radius).max(0.0) * sil_h;
        if let Some((x0, y0, x1, y1)) = bbox {
            for _ in 0..rng.below(self.holes as usize + 1) {
                let c = [
                    rng.uniform(x0 as f32, x1 as f32 + 1.0),
                    rng.uniform(y0 as f32, y1 as f32 + 1.0),
                ];
                let r = radius(rng) * 0.6;
                fill_ellipse(&mut m, w, h, c, [r, r], false);
            }
            if rng.chance(self.shadow) {
                let bw = (x1 - x0 + 1) as f32;
                let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
                let c = [
                    0.5 * (x0 + x1) as f32 + side * rng.uniform(0.1, 0.35) * bw,
                    y1 as f32 - 0.01 * sil_h,
                ];
                fill_ellipse(
                    &mut m,
                    w,
                    h,
                    c,
                    [rng.uniform(0.3, 0.6) * bw, rng.uniform(0.02, 0.045) * sil_h],
                    true,
                );
            }
        }
        for _ in 0..rng.below(self.blobs as usize + 1) {
            let c = [rng.uniform(0.0, w as f32), rng.uniform(0.0, h as f32)];
            let r = radius(rng);
            fill_ellipse(&mut m, w, h, c, [r * rng.uniform(0.6, 1.6), r], true);
        }
        Mask::new(w, h, m).unwrap_or_else(|_| truth.clone())
    }
}

/// Bounding box `(x0, y0, x1, y1)` (inclusive) of the true pixels.
fn bounding_box(m: &[bool], w: usize, h: usize) -> Option<(usize, usize, usize, usize)> {
    let mut b: Option<(usize, usize, usize, usize)> = None;
    for y in 0..h {
        for x in 0..w {
            if m[y * w + x] {
                b = Some(match b {
                    None => (x, y, x, y),
                    Some((a, c, d, e)) => (a.min(x), c.min(y), d.max(x), e.max(y)),
                });
            }
        }
    }
    b
}

/// Dilation (`grow`) or erosion by a disc of radius `r`.
fn morph(m: &[bool], w: usize, h: usize, r: i64, grow: bool) -> Vec<bool> {
    let offsets: Vec<(i64, i64)> = (-r..=r)
        .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
        .filter(|(dx, dy)| dx * dx + dy * dy <= r * r)
        .collect();
    let mut out = vec![false; m.len()];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let hit = |&(dx, dy): &(i64, i64)| {
                let (nx, ny) = (x + dx, y + dy);
                // Outside the image counts as background.
                nx >= 0
                    && ny >= 0
                    && nx < w as i64
                    && ny < h as i64
                    && m[(ny * w as i64 + nx) as usize]
            };
            out[(y * w as i64 + x) as usize] =
                if grow { offsets.iter().any(hit) } else { offsets.iter().all(hit) };
        }
    }
    out
}

fn fill_ellipse(m: &mut [bool], w: usize, h: usize, c: [f32; 2], r: [f32; 2], value: bool) {
    let (rx, ry) = (r[0].max(0.5), r[1].max(0.5));
    let x0 = ((c[0] - rx).floor().max(0.0)) as usize;
    let y0 = ((c[1] - ry).floor().max(0.0)) as usize;
    let x1 = ((c[0] + rx).ceil().max(0.0) as usize).min(w.saturating_sub(1));
    let y1 = ((c[1] + ry).ceil().max(0.0) as usize).min(h.saturating_sub(1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let dx = (x as f32 - c[0]) / rx;
            let dy = (y as f32 - c[1]) / ry;
            if dx * dx + dy * dy <= 1.0 && y < h && x < w {
                m[y * w + x] = value;
            }
        }
    }
}

/// Optical-flow noise settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct FlowNoise {
    /// Standard deviation of per-pixel Gaussian noise, pixels.
    pub noise: f32,
    /// Expected number of outlier patches per frame.
    pub outlier_patches: f32,
    /// Outlier patch radius range, pixels.
    pub outlier_radius: (f32, f32),
    /// Largest outlier flow magnitude, pixels.
    pub outlier_magnitude: f32,
    /// Box-blur radius in pixels (0 = none); blurs motion across boundaries.
    pub smooth_radius: u32,
}

impl FlowNoise {
    /// No noise.
    pub fn off() -> Self {
        Self::default()
    }

    /// Errors of the order of a learned flow network's.
    pub fn detector_like() -> Self {
        Self {
            noise: 0.15,
            outlier_patches: 1.0,
            outlier_radius: (2.0, 6.0),
            outlier_magnitude: 4.0,
            smooth_radius: 2,
        }
    }

    /// True when the model changes nothing.
    pub fn is_off(&self) -> bool {
        self.noise <= 0.0 && self.outlier_patches <= 0.0 && self.smooth_radius == 0
    }

    /// Applies the noise to `truth`.
    pub fn apply(&self, rng: &mut Rng, truth: &FlowField) -> FlowField {
        if self.is_off() {
            return truth.clone();
        }
        let (w, h) = (truth.width(), truth.height());
        let mut f = truth.as_slice().to_vec();
        if self.smooth_radius > 0 {
            f = box_blur(&f, w, h, self.smooth_radius as usize);
        }
        if self.noise > 0.0 {
            for v in f.iter_mut() {
                let n = rng.normal_pair();
                v[0] += self.noise * n[0];
                v[1] += self.noise * n[1];
            }
        }
        // Poisson-like count: floor of the expectation plus a Bernoulli for the remainder.
        let expect = self.outlier_patches.max(0.0);
        let count = expect.floor() as usize + usize::from(rng.chance(expect.fract()));
        for _ in 0..count {
            let c = [rng.uniform(0.0, w as f32), rng.uniform(0.0, h as f32)];
            let r = rng.range(self.outlier_radius).max(0.5);
            let m = self.outlier_magnitude;
            let v = [rng.uniform(-m, m), rng.uniform(-m, m)];
            // Only the disc's bounding box (clamped to the image) can change.
            let (x0, x1) =
                ((c[0] - r).floor().max(0.0) as usize, ((c[0] + r).ceil() as usize).min(w));
            let (y0, y1) =
                ((c[1] - r).floor().max(0.0) as usize, ((c[1] + r).ceil() as usize).min(h));
            for y in y0..y1 {
                for x in x0..x1 {
                    let (dx, dy) = (x as f32 - c[0], y as f32 - c[1]);
                    if dx * dx + dy * dy <= r * r {
                        f[y * w + x] = v;
                    }
                }
            }
        }
        FlowField::new(w, h, f).unwrap_or_else(|_| truth.clone())
    }
}

/// Separable box blur with clamped borders.
fn box_blur(f: &[[f32; 2]], w: usize, h: usize, r: usize) -> Vec<[f32; 2]> {
    let pass = |src: &[[f32; 2]], horizontal: bool| -> Vec<[f32; 2]> {
        let mut out = vec![[0.0f32; 2]; src.len()];
        let (n, m) = if horizontal { (h, w) } else { (w, h) };
        for a in 0..n {
            for b in 0..m {
                let mut s = [0.0f32; 2];
                let mut k = 0.0f32;
                for d in b.saturating_sub(r)..=(b + r).min(m - 1) {
                    let i = if horizontal { a * w + d } else { d * w + a };
                    s[0] += src[i][0];
                    s[1] += src[i][1];
                    k += 1.0;
                }
                let i = if horizontal { a * w + b } else { b * w + a };
                out[i] = [s[0] / k, s[1] / k];
            }
        }
        out
    };
    if w == 0 || h == 0 {
        return f.to_vec();
    }
    pass(&pass(f, true), false)
}

/// All three noise models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct NoiseConfig {
    /// Keypoint noise.
    pub keypoints: KeypointNoise,
    /// Mask noise.
    pub mask: MaskNoise,
    /// Flow noise.
    pub flow: FlowNoise,
}

impl NoiseConfig {
    /// Ground truth: everything off.
    pub fn off() -> Self {
        Self::default()
    }

    /// Detector-like noise on every evidence kind.
    pub fn detector_like() -> Self {
        Self {
            keypoints: KeypointNoise::detector_like(),
            mask: MaskNoise::detector_like(),
            flow: FlowNoise::detector_like(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc_mask(w: usize, h: usize, c: [f32; 2], r: f32) -> Mask {
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                (x - c[0]).powi(2) + (y - c[1]).powi(2) <= r * r
            })
            .collect();
        Mask::new(w, h, data).unwrap()
    }

    #[test]
    fn off_models_return_the_truth() {
        let mut rng = Rng::new(1);
        let k = Keypoints2d::all_confident(vec![[1.0, 2.0], [3.0, 4.0]]).unwrap();
        assert_eq!(KeypointNoise::off().apply(&mut rng, &k, &[(0, 1)]), k);
        let m = disc_mask(20, 20, [10.0, 10.0], 5.0);
        assert_eq!(MaskNoise::off().apply(&mut rng, &m), m);
        let f = FlowField::new(3, 2, vec![[1.0, -1.0]; 6]).unwrap();
        assert_eq!(FlowNoise::off().apply(&mut rng, &f), f);
    }

    #[test]
    fn keypoint_noise_jitters_drops_and_lowers_confidence() {
        let truth = Keypoints2d::all_confident(
            (0..24).map(|i| [100.0 + i as f32, 10.0 * i as f32]).collect(),
        )
        .unwrap();
        let noise = KeypointNoise { dropout: 0.2, ..KeypointNoise::detector_like() };
        let mut rng = Rng::new(2);
        let (mut dropped, mut moved, mut total) = (0, 0.0f32, 0);
        for _ in 0..200 {
            let k = noise.apply(&mut rng, &truth, &[]);
            for ((p, &c), q) in k.points().iter().zip(k.confidences()).zip(truth.points()) {
                total += 1;
                if c == 0.0 {
                    dropped += 1;
                } else {
                    assert!(c >= noise.min_confidence && c <= noise.max_confidence);
                    moved += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                }
            }
        }
        let rate = dropped as f32 / total as f32;
        assert!((rate - 0.2).abs() < 0.03, "dropout rate {rate}");
        let mean = moved / (total - dropped) as f32;
        // Height 230 px, jitter 1.2 %: mean radial error about 1.25 * 2.76 = 3.5 px (+ outliers).
        assert!(mean > 2.5 && mean < 8.0, "mean error {mean}");
    }

    #[test]
    fn keypoint_swaps_exchange_pairs() {
        let truth =
            Keypoints2d::all_confident(vec![[0.0, 0.0], [50.0, 0.0], [0.0, 100.0]]).unwrap();
        let noise = KeypointNoise { swap: 1.0, max_confidence: 1.0, ..KeypointNoise::off() };
        let k = noise.apply(&mut Rng::new(3), &truth, &[(0, 1)]);
        assert_eq!(k.points()[0], [50.0, 0.0]);
        assert_eq!(k.points()[1], [0.0, 0.0]);
    }

    #[test]
    fn mask_morphology_grows_and_shrinks() {
        let m = disc_mask(40, 40, [20.0, 20.0], 8.0);
        let n0 = m.count_foreground();
        let grow = morph(m.grid().as_slice(), 40, 40, 2, true).iter().filter(|&&v| v).count();
        let shrink = morph(m.grid().as_slice(), 40, 40, 2, false).iter().filter(|&&v| v).count();
        // Disc areas: pi 10^2 ~ 314, pi 8^2 ~ 201, pi 6^2 ~ 113.
        assert!(grow > n0 + 80 && shrink + 60 < n0, "{shrink} {n0} {grow}");
        let noisy = MaskNoise::heavy().apply(&mut Rng::new(4), &m);
        assert_ne!(noisy, m);
        let iou = {
            let a = m.grid().as_slice();
            let b = noisy.grid().as_slice();
            let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count() as f32;
            let uni = a.iter().zip(b).filter(|(x, y)| **x || **y).count() as f32;
            inter / uni
        };
        assert!(iou > 0.4 && iou < 0.99, "iou {iou}");
    }

    #[test]
    fn flow_noise_blurs_and_perturbs() {
        let (w, h) = (16, 8);
        let data: Vec<[f32; 2]> =
            (0..w * h).map(|i| if i % w < 8 { [4.0, 0.0] } else { [0.0, 0.0] }).collect();
        let f = FlowField::new(w, h, data).unwrap();
        let smooth = FlowNoise { smooth_radius: 2, ..FlowNoise::off() }.apply(&mut Rng::new(5), &f);
        // Across the motion boundary the blur mixes the two sides.
        let v = smooth.get(8, 4).unwrap()[0];
        assert!(v > 0.5 && v < 3.5, "{v}");
        assert_eq!(smooth.get(0, 0).unwrap()[0], 4.0);
        let noisy = FlowNoise { noise: 0.5, ..FlowNoise::off() }.apply(&mut Rng::new(6), &f);
        let err: f32 = noisy
            .as_slice()
            .iter()
            .zip(f.as_slice())
            .map(|(a, b)| (a[0] - b[0]).powi(2))
            .sum::<f32>()
            / (w * h) as f32;
        assert!((err.sqrt() - 0.5).abs() < 0.15, "{err}");
        // Outlier patches: three discs of radius 3 (at most 29 pixels each), constant inside.
        let zeros = FlowField::zeros(40, 30).unwrap();
        let noise = FlowNoise {
            outlier_patches: 3.0,
            outlier_radius: (3.0, 3.0),
            outlier_magnitude: 5.0,
            ..FlowNoise::off()
        };
        let out = noise.apply(&mut Rng::new(8), &zeros);
        let moved = out.as_slice().iter().filter(|v| v[0] != 0.0 || v[1] != 0.0).count();
        assert!(moved > 10 && moved <= 3 * 29, "{moved} outlier pixels");
        assert!(out.as_slice().iter().all(|v| v[0].abs() <= 5.0 && v[1].abs() <= 5.0));
    }
}
