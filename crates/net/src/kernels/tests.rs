//! Kernel tests against naive f64 references, run at every SIMD level this CPU has; the
//! element-wise kernels must give the same bits at every level.

use super::bn::{batch_stats, bn_lrelu_backward, bn_lrelu_forward, bn_lrelu_inplace};
use super::conv::{col2im_add, conv_backward, conv_dw, conv_forward, im2col, DW_SPLIT_MIN_ROWS};
use super::dense::{dense_backward, dense_forward};
use super::gemm::{gemm_f32, gemm_split_k, gemm_split_n};
use super::{adam_update, reference, sgd_update, ConvGeom};
use crate::simd::SimdLevel;

fn levels() -> Vec<SimdLevel> {
    SimdLevel::available()
}

fn val(i: usize, p: usize) -> f32 {
    ((i * p) % 23) as f32 / 11.0 - 1.0
}

/// Pseudo-random values with random signs (a sign pattern of a real layer, not a periodic one).
fn noise(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

fn close(what: &str, got: &[f32], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((*g as f64 - w).abs() <= tol * (1.0 + w.abs()), "{what} [{i}]: {g} vs {w}");
    }
}

/// The packing GEMM on row-major, transposed and strided operands, writing and accumulating,
/// serial and threaded, against a naive f64 product at every level.
#[test]
fn packing_gemm_matches_naive_at_every_level() {
    for l in levels() {
        for (m, n, k) in
            [(1usize, 1usize, 1usize), (7, 5, 3), (33, 17, 65), (70, 90, 80), (3, 200, 9)]
        {
            // lhs stored transposed (column-major) for odd m, to cover both stride orders.
            let lt = m % 2 == 1;
            let a = noise(m * k, (m * 31 + k) as u64);
            let b = noise(k * n, (n * 17 + k) as u64);
            let a_s = if lt { (1, m) } else { (k, 1) };
            let b_s = (n, 1);
            let mut want = vec![0.0f64; m * n];
            for i in 0..m {
                for j in 0..n {
                    want[i * n + j] = (0..k)
                        .map(|kk| a[i * a_s.0 + kk * a_s.1] as f64 * b[kk * n + j] as f64)
                        .sum();
                }
            }
            for (acc, threaded) in [(false, true), (true, false), (true, true)] {
                let prior = noise(m * n, 5);
                let mut d = prior.clone();
                gemm_f32(l, m, n, k, &mut d, (n, 1), acc, &a, a_s, &b, b_s, threaded);
                let w: Vec<f64> = want
                    .iter()
                    .zip(&prior)
                    .map(|(w, p)| if acc { w + *p as f64 } else { *w })
                    .collect();
                close(&format!("{l} {m}x{n}x{k} acc {acc}"), &d, &w, 1e-5 * (k as f64).sqrt());
            }
        }
    }
}

/// The depth-split `a^T b` (conv weight gradient) against a naive f64 product, writing and
/// accumulating, with uneven and empty ranges; and the conv_dw dispatch on a split shape.
#[test]
fn split_weight_gradient_matches_naive_product_at_every_level() {
    for l in levels() {
        for (m, n, k, parts) in
            [(5usize, 7usize, 300usize, 3usize), (4, 9, 2, 3), (3, 3, 1, 2), (6, 4, 97, 2)]
        {
            let a: Vec<f32> = (0..k * m).map(|i| val(i, 7)).collect();
            let b: Vec<f32> = (0..k * n).map(|i| val(i, 13)).collect();
            let prior: Vec<f32> = (0..m * n).map(|i| val(i, 3)).collect();
            let mut want = vec![0.0f64; m * n];
            for kk in 0..k {
                for i in 0..m {
                    for j in 0..n {
                        want[i * n + j] += a[kk * m + i] as f64 * b[kk * n + j] as f64;
                    }
                }
            }
            for acc in [false, true] {
                let mut d = prior.clone();
                gemm_split_k(l, m, n, k, (&mut d, acc), &a, (1, m), &b, (n, 1), parts);
                let w: Vec<f64> = want
                    .iter()
                    .zip(&prior)
                    .map(|(w, p)| if acc { w + *p as f64 } else { *w })
                    .collect();
                close(&format!("{l} {m}x{n}x{k}/{parts} acc {acc}"), &d, &w, 1e-4);
            }
        }
        // conv_dw on a shape above the split threshold equals one unsplit GEMM call.
        let g = ConvGeom { batch: 1, h: 64, w: 64, ci: 2, co: 3, k: 3, s: 1 };
        assert!(g.out_rows() >= DW_SPLIT_MIN_ROWS);
        let col: Vec<f32> = (0..g.out_rows() * g.kkc()).map(|i| val(i, 5)).collect();
        let dy: Vec<f32> = (0..g.out_len()).map(|i| val(i, 17)).collect();
        let (mut d1, mut d2) = (vec![0.0; g.w_len()], vec![0.0; g.w_len()]);
        conv_dw(l, &g, &col, &dy, (&mut d1, false));
        let (r, kkc) = (g.out_rows(), g.kkc());
        gemm_f32(l, g.co, kkc, r, &mut d2, (kkc, 1), false, &dy, (1, g.co), &col, (kkc, 1), true);
        let d2: Vec<f64> = d2.iter().map(|v| *v as f64).collect();
        close(&format!("{l} conv_dw split"), &d1, &d2, 1e-3);
    }
}

/// col2im is the adjoint of im2col: <im2col(x), d> = <x, col2im(d)>, on strided, padded
/// and narrower-than-kernel shapes; both give the same bits at every level.
#[test]
fn col2im_is_the_adjoint_of_im2col_at_every_level() {
    let geoms = [
        ConvGeom { batch: 2, h: 7, w: 6, ci: 3, co: 1, k: 3, s: 1 },
        ConvGeom { batch: 1, h: 9, w: 8, ci: 2, co: 1, k: 5, s: 2 },
        ConvGeom { batch: 3, h: 2, w: 3, ci: 4, co: 1, k: 5, s: 2 },
        ConvGeom { batch: 1, h: 1, w: 1, ci: 1, co: 1, k: 3, s: 1 },
        ConvGeom { batch: 1, h: 12, w: 12, ci: 19, co: 1, k: 5, s: 2 },
    ];
    for g in geoms {
        let x: Vec<f32> = (0..g.in_len()).map(|i| val(i, 7)).collect();
        let d: Vec<f32> = (0..g.out_rows() * g.kkc()).map(|i| val(i, 11)).collect();
        let prior: Vec<f32> = (0..g.in_len()).map(|i| val(i, 3)).collect();
        let mut first: Option<(Vec<f32>, Vec<f32>)> = None;
        for l in levels() {
            let mut col = vec![f32::NAN; d.len()];
            im2col(l, &g, &x, &mut col);
            let mut dx = prior.clone();
            col2im_add(l, &g, &d, &mut dx);
            let lhs: f64 = col.iter().zip(&d).map(|(a, b)| *a as f64 * *b as f64).sum();
            let rhs: f64 = x
                .iter()
                .zip(dx.iter().zip(&prior))
                .map(|(a, (b, p))| *a as f64 * (b - p) as f64)
                .sum();
            assert!((lhs - rhs).abs() <= 1e-4 * (1.0 + lhs.abs()), "{l} {g:?}: {lhs} vs {rhs}");
            match &first {
                None => first = Some((col, dx)),
                Some((c0, d0)) => {
                    assert_eq!(c0, &col, "{l} {g:?}: im2col bits");
                    assert_eq!(d0, &dx, "{l} {g:?}: col2im bits");
                }
            }
        }
    }
}

/// Convolution forward against the direct f64 convolution, and its backward by the adjoint
/// identities <conv(x; w), dy> = <x, dx> = <w, dw>, at every level (every forward product
/// kind: streaming, column-split and plain packing GEMM).
#[test]
fn conv_forward_and_backward_match_reference_at_every_level() {
    let geoms = [
        ConvGeom { batch: 1, h: 8, w: 8, ci: 5, co: 40, k: 5, s: 2 },
        ConvGeom { batch: 2, h: 10, w: 10, ci: 4, co: 6, k: 3, s: 1 },
        ConvGeom { batch: 1, h: 12, w: 12, ci: 3, co: 90, k: 3, s: 1 },
    ];
    for g in geoms {
        let x = noise(g.in_len(), 1);
        let w = noise(g.w_len(), 2);
        let dy = noise(g.out_len(), 3);
        let x64: Vec<f64> = x.iter().map(|v| *v as f64).collect();
        let w64: Vec<f64> = w.iter().map(|v| *v as f64).collect();
        let want = reference::conv(&g, &x64, &w64);
        let dot: f64 = want.iter().zip(&dy).map(|(a, b)| a * *b as f64).sum();
        for l in levels() {
            let mut col = vec![0.0; g.out_rows() * g.kkc()];
            let mut y = vec![0.0; g.out_len()];
            conv_forward(l, &g, &x, &w, &mut col, &mut y);
            close(&format!("{l} {g:?} forward"), &y, &want, 1e-5);
            let (mut dw, mut dx) = (vec![f32::NAN; g.w_len()], vec![0.0; g.in_len()]);
            let mut dcol = vec![0.0; col.len()];
            conv_backward(l, &g, &col, &w, &dy, (&mut dw, false), Some(&mut dx), &mut dcol);
            let via_x: f64 = x.iter().zip(&dx).map(|(a, b)| *a as f64 * *b as f64).sum();
            let via_w: f64 = w.iter().zip(&dw).map(|(a, b)| *a as f64 * *b as f64).sum();
            for (what, v) in [("dx", via_x), ("dw", via_w)] {
                assert!(
                    (v - dot).abs() <= 1e-4 * (1.0 + dot.abs()),
                    "{l} {g:?} {what}: {v} vs {dot}"
                );
            }
        }
    }
}

/// The column-split product (forward of the late convolutions) against a naive f64
/// product, with uneven, single and more-parts-than-columns splits.
#[test]
fn split_columns_product_matches_naive_at_every_level() {
    for l in levels() {
        for (m, n, k, parts) in [(7usize, 10usize, 33usize, 3usize), (5, 4, 8, 1), (3, 2, 5, 4)] {
            // lhs row-major (m x k); rhs given as its transpose (n x k), as the weights are.
            let a: Vec<f32> = (0..m * k).map(|i| val(i, 7)).collect();
            let bt: Vec<f32> = (0..n * k).map(|i| val(i, 11)).collect();
            let mut d = vec![f32::NAN; m * n];
            gemm_split_n(l, m, n, k, &mut d, &a, (k, 1), &bt, (1, k), parts);
            let mut want = vec![0.0f64; m * n];
            for i in 0..m {
                for j in 0..n {
                    want[i * n + j] =
                        (0..k).map(|kk| a[i * k + kk] as f64 * bt[j * k + kk] as f64).sum();
                }
            }
            close(&format!("{l} {m}x{n}x{k}/{parts}"), &d, &want, 1e-4);
        }
    }
}

/// BatchNorm statistics, forward (out of place and in place) and backward (batch and frozen
/// statistics) against f64 references, with the same bits at every level.
#[test]
fn batchnorm_kernels_match_reference_with_the_same_bits_at_every_level() {
    let (rows, c) = (37, 70);
    let x = noise(rows * c, 11);
    let dy = noise(rows * c, 12);
    let stat = |k: usize| -> Vec<f32> { (0..c).map(|j| ((j * k) % 13) as f32 / 7.0).collect() };
    let (gamma, beta) = (stat(5), stat(11));
    let x64: Vec<f64> = x.iter().map(|v| *v as f64).collect();
    let (g64, b64): (Vec<f64>, Vec<f64>) =
        (gamma.iter().map(|v| *v as f64).collect(), beta.iter().map(|v| *v as f64).collect());
    let eps = 1e-5;
    let want_y = reference::bn_lrelu(rows, c, &x64, &g64, &b64, None, eps as f64, 0.05);
    let mut first: Option<Vec<Vec<f32>>> = None;
    for l in levels() {
        let st = batch_stats(l, rows, c, &x, eps);
        let mut y = vec![0.0; rows * c];
        bn_lrelu_forward(l, rows, c, &x, &st.mean, &st.inv_std, &gamma, &beta, 0.05, &mut y);
        close(&format!("{l} bn forward"), &y, &want_y, 1e-5);
        let mut z = x.clone();
        bn_lrelu_inplace(l, rows, c, &mut z, &st.mean, &st.inv_std, &gamma, &beta, 0.05);
        assert_eq!(y, z, "{l}: in place");
        assert!(y.iter().any(|v| *v < 0.0) && y.iter().any(|v| *v > 0.0));
        let mut outs = vec![st.mean.clone(), st.inv_std.clone(), st.batch_var.clone(), y];
        for batch in [true, false] {
            let (mut dg, mut db, mut dx) = (vec![0.0; c], vec![0.0; c], vec![0.0; rows * c]);
            let (m, is) = (&st.mean[..], &st.inv_std[..]);
            let g = (&mut dg[..], &mut db[..]);
            bn_lrelu_backward(
                l,
                rows,
                c,
                &x,
                (m, is),
                (&gamma, &beta),
                0.05,
                batch,
                &dy,
                g,
                &mut dx,
            );
            // Reference: d/dx of sum(y * dy) in f64 by the closed form per channel.
            let (mut rdx, mut rdg, mut rdb) = (vec![0.0f64; rows * c], vec![0.0; c], vec![0.0; c]);
            for j in 0..c {
                let (mj, isj) = (m[j] as f64, is[j] as f64);
                let xh: Vec<f64> = (0..rows).map(|r| (x64[r * c + j] - mj) * isj).collect();
                let dz: Vec<f64> = (0..rows)
                    .map(|r| {
                        let z = g64[j] * xh[r] + b64[j];
                        dy[r * c + j] as f64 * if z > 0.0 { 1.0 } else { 0.05 }
                    })
                    .collect();
                rdb[j] = dz.iter().sum();
                rdg[j] = dz.iter().zip(&xh).map(|(a, b)| a * b).sum();
                let (m1, m2) =
                    if batch { (rdb[j] / rows as f64, rdg[j] / rows as f64) } else { (0.0, 0.0) };
                for r in 0..rows {
                    rdx[r * c + j] = g64[j] * isj * (dz[r] - m1 - xh[r] * m2);
                }
            }
            close(&format!("{l} bn dx batch {batch}"), &dx, &rdx, 1e-4);
            close(&format!("{l} bn dgamma"), &dg, &rdg, 1e-4);
            close(&format!("{l} bn dbeta"), &db, &rdb, 1e-4);
            outs.extend([dx, dg, db]);
        }
        match &first {
            None => first = Some(outs),
            Some(f) => assert_eq!(f, &outs, "{l}: BatchNorm bits differ from the portable level"),
        }
    }
}

/// Dense forward (both product kinds) and backward against f64 references; Adam's update has
/// the same bits at every level.
#[test]
fn dense_and_adam_match_reference_at_every_level() {
    for (b, i, o) in [(3usize, 37usize, 21usize), (crate::kernels::STREAMING_MAX_ROWS + 5, 9, 6)] {
        let x = noise(b * i, 21);
        let w = noise(o * i, 22);
        let bias = noise(o, 23);
        let dy = noise(b * o, 24);
        let f = |v: &[f32]| -> Vec<f64> { v.iter().map(|v| *v as f64).collect() };
        let want = reference::dense(b, i, o, &f(&x), &f(&w), &f(&bias), Some(0.05));
        for l in levels() {
            let mut y = vec![0.0; b * o];
            dense_forward(l, b, i, o, &x, &w, &bias, Some(0.05), &mut y);
            close(&format!("{l} dense forward"), &y, &want, 1e-5);
            let (mut dw, mut db, mut dx) = (vec![0.0; o * i], vec![0.0; o], vec![0.0; b * i]);
            dense_backward(
                l,
                b,
                i,
                o,
                &x,
                &w,
                &y,
                Some(0.05),
                &dy,
                (&mut dw, false),
                &mut db,
                Some(&mut dx),
            );
            let dz: Vec<f64> = dy
                .iter()
                .zip(&want)
                .map(|(g, y)| *g as f64 * if *y > 0.0 { 1.0 } else { 0.05 })
                .collect();
            let mut rdw = vec![0.0f64; o * i];
            let mut rdx = vec![0.0f64; b * i];
            let mut rdb = vec![0.0f64; o];
            for s in 0..b {
                for oo in 0..o {
                    rdb[oo] += dz[s * o + oo];
                    for ii in 0..i {
                        rdw[oo * i + ii] += dz[s * o + oo] * x[s * i + ii] as f64;
                        rdx[s * i + ii] += dz[s * o + oo] * w[oo * i + ii] as f64;
                    }
                }
            }
            close(&format!("{l} dense dw"), &dw, &rdw, 1e-4);
            close(&format!("{l} dense db"), &db, &rdb, 1e-4);
            close(&format!("{l} dense dx"), &dx, &rdx, 1e-4);
        }
    }
    let n = 20_000;
    let (p0, g) = (noise(n, 31), noise(n, 32));
    let mut first: Option<Vec<f32>> = None;
    for l in levels() {
        let (mut p, mut m, mut v) = (p0.clone(), vec![0.0; n], vec![0.0; n]);
        for t in 1..=3 {
            adam_update(l, &mut p, &g, &mut m, &mut v, 1e-2, (0.9, 0.999), 1e-8, 1e-3, t);
        }
        // Step 1 in f64: gi = g + wd p, m = (1 - b1) gi, v = (1 - b2) gi^2,
        // p -= lr / (1 - b1) * m / (sqrt(v) / sqrt(1 - b2) + eps) = lr gi / (|gi| + eps).
        let mut p1 = p0.clone();
        let (mut m1, mut v1) = (vec![0.0; n], vec![0.0; n]);
        adam_update(l, &mut p1, &g, &mut m1, &mut v1, 1e-2, (0.9, 0.999), 1e-8, 1e-3, 1);
        for ((a, b), gg) in p1.iter().zip(&p0).zip(&g) {
            let gi = *gg as f64 + 1e-3 * *b as f64;
            let want = *b as f64 - 1e-2 * gi / (gi.abs() + 1e-8);
            assert!((*a as f64 - want).abs() < 1e-6, "{l}: {a} from {b}, grad {gi}: {want}");
        }
        match &first {
            None => first = Some(p),
            Some(f) => assert_eq!(f, &p, "{l}: Adam bits differ"),
        }
    }
}

#[test]
fn sgd_matches_its_rule_at_every_level_with_the_same_bits() {
    // Three chunks and a remainder, so the parallel split and the vector tails are covered.
    let n = 3 * 8192 + 37;
    let (p0, g1, g2) = (noise(n, 41), noise(n, 42), noise(n, 43));
    let mut first: Option<(Vec<f32>, Vec<f32>)> = None;
    for l in levels() {
        // Momentum 0: p - lr g exactly, the velocity untouched.
        let plain = crate::SgdConfig { lr: 0.3, momentum: 0.0 };
        let (mut p, mut u) = (p0.clone(), vec![7.0f32; n]);
        sgd_update(l, &mut p, &g1, &mut u, &plain);
        for i in 0..n {
            assert_eq!(p[i], p0[i] - 0.3 * g1[i], "{l} [{i}]");
        }
        assert!(u.iter().all(|v| *v == 7.0), "{l}: momentum 0 wrote the velocity");
        // Momentum: u1 = g1, u2 = mu u1 + g2; p2 = p0 - lr u1 - lr u2, each rounded in f32.
        let heavy = crate::SgdConfig { lr: 0.3, momentum: 0.9 };
        let (mut p, mut u) = (p0.clone(), vec![0.0f32; n]);
        sgd_update(l, &mut p, &g1, &mut u, &heavy);
        sgd_update(l, &mut p, &g2, &mut u, &heavy);
        for i in 0..n {
            let u2 = 0.9 * g1[i] + g2[i];
            assert_eq!(u[i], u2, "{l} velocity [{i}]");
            assert_eq!(p[i], (p0[i] - 0.3 * g1[i]) - 0.3 * u2, "{l} [{i}]");
        }
        match &first {
            None => first = Some((p, u)),
            Some(f) => assert_eq!(f, &(p, u), "{l}: SGD bits differ"),
        }
    }
}
