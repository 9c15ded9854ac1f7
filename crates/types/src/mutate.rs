//! Deterministic mutation of real files, for the workspace's hostile-input tests (feature
//! `mutate`; not part of the default build).
//!
//! Every parser of the workspace (RON pipelines, `.npy` / `.npz`, pickles, MATLAB `.mat`,
//! keypoint JSON, `.flo`, PNG / JPEG, BVH, DeepMimic JSON, safetensors checkpoints) is tested
//! the same way: a committed real file is mutated many times with [`Mutator`] (bit flips,
//! truncations, deleted, repeated and spliced ranges, random bytes, and little-endian integers
//! or decimal numbers that claim huge sizes), and each mutant is handed to the parser through
//! [`fuzz`], which counts how many were accepted, how many were rejected and which ones
//! panicked. A parser passes when nothing panics (an abort or a hang fails the test run
//! itself). Runs are reproducible: the mutants depend only on the seed.
//!
//! ```
//! use mocap_types::mutate::{fuzz, Mutator};
//!
//! let seed_file = b"P3 2 2 255 0 0 0 255 255 255".to_vec();
//! let report = fuzz("toy", &[seed_file], 200, 7, |bytes| {
//!     std::str::from_utf8(bytes).map(|s| s.split_whitespace().count() == 7).unwrap_or(false)
//! });
//! assert_eq!(report.inputs, 200);
//! assert!(report.panics.is_empty());
//! assert!(report.rejected > 0);
//! let mut m = Mutator::new(1);
//! assert_ne!(m.mutate(b"abcdef"), m.mutate(b"abcdef"));
//! ```

use std::panic::{catch_unwind, AssertUnwindSafe};

/// A deterministic generator of mutants (xorshift64*; no dependencies).
#[derive(Debug, Clone)]
pub struct Mutator {
    state: u64,
}

/// Integers that make a length, count or dimension field absurd (or wrap it).
const HUGE: [u64; 10] = [
    0,
    1,
    0x7f,
    0xff,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x7fff_ffff_ffff_ffff,
    u64::MAX,
];

/// Decimal numbers that claim huge sizes in text formats.
const HUGE_TEXT: [&str; 8] = [
    "0",
    "-1",
    "1e30",
    "NaN",
    "4294967296",
    "18446744073709551615",
    "99999999999999999999999999",
    "1e999",
];

impl Mutator {
    /// A generator seeded with `seed` (any value; 0 is remapped).
    pub fn new(seed: u64) -> Self {
        Self { state: seed ^ 0x9E37_79B9_7F4A_7C15 | 1 }
    }

    /// The next pseudo-random 64-bit value.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.state = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// A value in `0..n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// A position biased to the start and the end of a file of `len` bytes, where headers,
    /// directories and length fields live.
    fn position(&mut self, len: usize) -> usize {
        match self.below(3) {
            0 => self.below(len.min(256)),
            1 => len.saturating_sub(1 + self.below(len.min(256))),
            _ => self.below(len),
        }
    }

    /// One to three random mutations of `original` (never empty input returned unchanged:
    /// an empty file is itself a mutant).
    pub fn mutate(&mut self, original: &[u8]) -> Vec<u8> {
        let mut b = original.to_vec();
        for _ in 0..1 + self.below(3) {
            self.mutate_once(&mut b);
        }
        b
    }

    fn mutate_once(&mut self, b: &mut Vec<u8>) {
        let n = b.len();
        if n == 0 {
            b.extend((0..1 + self.below(16)).map(|_| self.next_u64() as u8));
            return;
        }
        match self.below(10) {
            // Bit flips.
            0 | 1 => {
                for _ in 0..1 + self.below(4) {
                    let i = self.position(n);
                    b[i] ^= 1 << self.below(8);
                }
            }
            // A random byte.
            2 => {
                let i = self.position(n);
                b[i] = self.next_u64() as u8;
            }
            // Truncation.
            3 => b.truncate(self.below(n)),
            // Delete a range.
            4 => {
                let i = self.below(n);
                let len = 1 + self.below((n - i).min(64));
                b.drain(i..i + len);
            }
            // Repeat a range in place.
            5 => {
                let i = self.below(n);
                let len = 1 + self.below((n - i).min(64));
                let piece: Vec<u8> = b[i..i + len].to_vec();
                let at = self.below(n + 1);
                b.splice(at..at, piece);
            }
            // Splice: copy a range over another place.
            6 => {
                let (i, j) = (self.below(n), self.position(n));
                let len = 1 + self.below((n - i).min(n - j).min(32));
                let piece: Vec<u8> = b[i..i + len].to_vec();
                b[j..j + len].copy_from_slice(&piece);
            }
            // A huge little-endian integer (a claimed size) of 2, 4 or 8 bytes.
            7 => {
                let w = [2, 4, 8][self.below(3)];
                let v = HUGE[self.below(HUGE.len())].to_le_bytes();
                let i = self.position(n);
                let end = (i + w).min(n);
                b[i..end].copy_from_slice(&v[..end - i]);
            }
            // A decimal number over a run of digits (text formats: counts, shapes, sizes).
            8 => {
                let start = self.position(n);
                match (start..n).chain(0..start).find(|&k| b[k].is_ascii_digit()) {
                    Some(k) => {
                        let end = (k..n).find(|&e| !b[e].is_ascii_digit()).unwrap_or(n);
                        let text = HUGE_TEXT[self.below(HUGE_TEXT.len())].as_bytes().to_vec();
                        b.splice(k..end, text);
                    }
                    None => b.truncate(start),
                }
            }
            // Random bytes inserted.
            _ => {
                let at = self.below(n + 1);
                let extra: Vec<u8> =
                    (0..1 + self.below(16)).map(|_| self.next_u64() as u8).collect();
                b.splice(at..at, extra);
            }
        }
    }
}

/// What a fuzz run of one parser found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FuzzReport {
    /// The parser's name.
    pub target: String,
    /// Mutants tried.
    pub inputs: usize,
    /// Mutants the parser accepted.
    pub accepted: usize,
    /// Mutants the parser rejected with an error.
    pub rejected: usize,
    /// Mutants that panicked: their index and the panic message.
    pub panics: Vec<(usize, String)>,
}

impl FuzzReport {
    /// One line for logs and tables: `target: N inputs, A accepted, R rejected, P panics`.
    pub fn line(&self) -> String {
        format!(
            "{}: {} inputs, {} accepted, {} rejected, {} panics",
            self.target,
            self.inputs,
            self.accepted,
            self.rejected,
            self.panics.len()
        )
    }
}

/// Feeds `cases` mutants of the `seeds` (taken in turn) to `parse`, which returns whether it
/// accepted the input; a panic is caught and recorded with its message. The mutants depend
/// only on `seed`.
pub fn fuzz(
    target: &str,
    seeds: &[Vec<u8>],
    cases: usize,
    seed: u64,
    mut parse: impl FnMut(&[u8]) -> bool,
) -> FuzzReport {
    let mut m = Mutator::new(seed);
    let mut report = FuzzReport { target: target.to_string(), ..FuzzReport::default() };
    if seeds.is_empty() {
        return report;
    }
    for k in 0..cases {
        let input = m.mutate(&seeds[k % seeds.len()]);
        report.record(k, attempt(|| parse(&input)));
    }
    report
}

/// Runs one parse, catching a panic: `Ok(accepted)`, or `Err(panic message)`.
pub fn attempt(parse: impl FnOnce() -> bool) -> Result<bool, String> {
    catch_unwind(AssertUnwindSafe(parse)).map_err(|payload| {
        payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "(non-string panic)".into())
    })
}

impl FuzzReport {
    /// Counts the outcome of input `k` (from [`attempt`]).
    pub fn record(&mut self, k: usize, outcome: Result<bool, String>) {
        self.inputs += 1;
        match outcome {
            Ok(true) => self.accepted += 1,
            Ok(false) => self.rejected += 1,
            Err(msg) => self.panics.push((k, msg)),
        }
    }
}

/// The number of cases for a long run: the environment variable `MOCAP_FUZZ_CASES` when set
/// to a number, else `default`.
pub fn cases_from_env(default: usize) -> usize {
    std::env::var("MOCAP_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutants_are_reproducible_and_varied() {
        let seed: Vec<u8> = (0..200u8).collect();
        let a: Vec<Vec<u8>> = {
            let mut m = Mutator::new(3);
            (0..50).map(|_| m.mutate(&seed)).collect()
        };
        let b: Vec<Vec<u8>> = {
            let mut m = Mutator::new(3);
            (0..50).map(|_| m.mutate(&seed)).collect()
        };
        assert_eq!(a, b);
        assert!(a.iter().all(|x| x != &seed) || a.iter().filter(|x| *x != &seed).count() > 40);
        assert!(a.iter().any(|x| x.len() < seed.len()) && a.iter().any(|x| x.len() > seed.len()));
    }

    #[test]
    fn panics_are_caught_and_counted() {
        let r = fuzz("panicky", &[b"123".to_vec()], 50, 1, |b| {
            assert!(b.len() < 4, "long input");
            true
        });
        assert_eq!(r.inputs, 50);
        assert_eq!(r.accepted + r.panics.len(), 50);
        assert!(!r.panics.is_empty() && r.panics[0].1.contains("long input"));
    }
}
