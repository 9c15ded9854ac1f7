//! A small seeded random generator whose output is identical on every platform.
//!
//! The state update is integer-only (xoshiro256++ seeded through SplitMix64), floats are made
//! from the top mantissa bits, and the normal distribution uses Box-Muller with `libm`'s
//! pure-Rust `log`/`sin`/`cos`, so the same seed gives the same numbers, bit for bit, on any
//! target. Independent streams come from [`Rng::fork`], so adding draws to one part of the
//! generator does not shift the numbers another part sees.

/// Seeded xoshiro256++ generator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator seeded from one 64-bit number.
    pub fn new(seed: u64) -> Self {
        let mut x = seed;
        let s = [splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x)];
        Self { s }
    }

    /// An independent generator for sub-stream `stream`, derived from this one's seed state
    /// without advancing it.
    pub fn fork(&self, stream: u64) -> Self {
        let mut x =
            self.s[0] ^ self.s[1].rotate_left(17) ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        let mut s = [0u64; 4];
        for (k, v) in s.iter_mut().enumerate() {
            *v = splitmix64(&mut x) ^ self.s[k].rotate_left(7 * k as u32 + 3);
        }
        if s == [0; 4] {
            s[0] = 1;
        }
        Self { s }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[0].wrapping_add(self.s[3]).rotate_left(23).wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[0, 1)` as f32 (24 random bits).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform in `[lo, hi)` (returns `lo` when `hi <= lo`).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        if hi <= lo {
            return lo;
        }
        lo + (hi - lo) * self.next_f32()
    }

    /// Uniform in a `[lo, hi]` range given as a pair.
    pub fn range(&mut self, r: (f32, f32)) -> f32 {
        self.uniform(r.0, r.1)
    }

    /// Uniform integer in `0..n` (0 when `n == 0`).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        // Lemire's multiply-shift; the tiny bias is irrelevant for data generation.
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f32) -> bool {
        self.next_f32() < p
    }

    /// Standard normal sample (Box-Muller with platform-independent `libm`).
    pub fn normal(&mut self) -> f32 {
        let u1 = 1.0 - self.next_f64(); // (0, 1]
        let u2 = self.next_f64();
        (libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * std::f64::consts::PI * u2)) as f32
    }

    /// Two independent standard normal samples from one Box-Muller draw (half the
    /// transcendental calls of two [`Rng::normal`] calls; used for 2D noise).
    pub fn normal_pair(&mut self) -> [f32; 2] {
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        let r = libm::sqrt(-2.0 * libm::log(u1));
        let a = 2.0 * std::f64::consts::PI * u2;
        [(r * libm::cos(a)) as f32, (r * libm::sin(a)) as f32]
    }

    /// Normal sample with the given mean and standard deviation.
    pub fn gauss(&mut self, mean: f32, std: f32) -> f32 {
        mean + std * self.normal()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_sequence_is_stable() {
        // Pinned values: if these change, every generated dataset changes.
        let mut r = Rng::new(42);
        let a: Vec<u64> = (0..3).map(|_| r.next_u64()).collect();
        assert_eq!(a, [15021278609987233951, 5881210131331364753, 18149643915985481100]);
        let n: Vec<u32> = (0..3).map(|_| r.normal().to_bits()).collect();
        assert_eq!(n, [1054265629, 1064341608, 1052197246]);
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
        let mut r = Rng::new(7);
        let f = r.fork(1);
        let g = r.fork(2);
        assert_ne!(f, g);
        assert_eq!(r.fork(1), f);
        let _ = r.next_u64();
        assert_ne!(r.fork(1), f, "fork depends on the current state");
    }

    #[test]
    fn distributions_have_the_right_moments() {
        let mut r = Rng::new(3);
        let n = 20000;
        let xs: Vec<f32> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
        let var = xs.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
        let pairs: Vec<[f32; 2]> = (0..n / 2).map(|_| r.normal_pair()).collect();
        let cov = pairs.iter().map(|p| (p[0] * p[1]) as f64).sum::<f64>() / (n / 2) as f64;
        let var1 = pairs.iter().map(|p| (p[1] * p[1]) as f64).sum::<f64>() / (n / 2) as f64;
        assert!(cov.abs() < 0.04 && (var1 - 1.0).abs() < 0.06, "cov {cov} var {var1}");
        let us: Vec<f32> = (0..n).map(|_| r.uniform(2.0, 4.0)).collect();
        assert!(us.iter().all(|&u| (2.0..4.0).contains(&u)));
        let m = us.iter().sum::<f32>() / n as f32;
        assert!((m - 3.0).abs() < 0.03);
        let mut counts = [0usize; 5];
        for _ in 0..n {
            counts[r.below(5)] += 1;
        }
        assert!(counts.iter().all(|&c| (3700..4300).contains(&c)), "{counts:?}");
    }
}
