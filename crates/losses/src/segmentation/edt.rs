//! Exact squared Euclidean distance transform with nearest-site tracking (Felzenszwalb and
//! Huttenlocher's lower envelope of parabolas), in one dimension.

/// One row of the second pass: for every integer position `q` in `0..f.len()`, the minimum over
/// sites `s` with finite `f[s]` of `(q - s)^2 + f[s]`, and the minimising site.
///
/// `v` and `z` are scratch buffers (resized here). Positions with no finite site get
/// `(f64::INFINITY, usize::MAX)`.
pub(crate) fn lower_envelope(
    f: &[f64],
    out: &mut [(f64, usize)],
    v: &mut Vec<usize>,
    z: &mut Vec<f64>,
) {
    let n = f.len();
    v.clear();
    z.clear();
    for (q, &fq) in f.iter().enumerate() {
        if !fq.is_finite() {
            continue;
        }
        let qf = q as f64;
        // Drop parabolas that the new one hides from their left boundary on.
        let mut s = f64::NEG_INFINITY;
        while let Some(&last) = v.last() {
            let lf = last as f64;
            s = ((fq + qf * qf) - (f[last] + lf * lf)) / (2.0 * (qf - lf));
            if v.len() > 1 && s <= z[v.len() - 1] {
                v.pop();
                z.pop();
            } else {
                break;
            }
        }
        if v.is_empty() {
            s = f64::NEG_INFINITY;
        }
        v.push(q);
        z.push(s);
    }
    if v.is_empty() {
        out.iter_mut().for_each(|o| *o = (f64::INFINITY, usize::MAX));
        return;
    }
    let mut k = 0;
    for (q, o) in out.iter_mut().enumerate().take(n) {
        let qf = q as f64;
        while k + 1 < v.len() && z[k + 1] < qf {
            k += 1;
        }
        let s = v[k];
        let d = qf - s as f64;
        *o = (d * d + f[s], s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::Rng;

    #[test]
    fn matches_brute_force() {
        let mut rng = Rng::new(5);
        let (mut v, mut z) = (Vec::new(), Vec::new());
        for n in [1, 2, 3, 7, 40] {
            for density in [0.0, 0.1, 0.5, 1.0] {
                let f: Vec<f64> = (0..n)
                    .map(|_| {
                        if rng.uniform(0.0, 1.0) < density {
                            rng.uniform(0.0, 30.0).floor()
                        } else {
                            f64::INFINITY
                        }
                    })
                    .collect();
                let mut out = vec![(0.0, 0); n];
                lower_envelope(&f, &mut out, &mut v, &mut z);
                for (q, &(d, s)) in out.iter().enumerate() {
                    let best = (0..n)
                        .map(|s| (q as f64 - s as f64).powi(2) + f[s])
                        .fold(f64::INFINITY, f64::min);
                    assert_eq!(d, best, "n {n} q {q}");
                    if best.is_finite() {
                        assert_eq!((q as f64 - s as f64).powi(2) + f[s], best);
                    } else {
                        assert_eq!(s, usize::MAX);
                    }
                }
            }
        }
    }
}
