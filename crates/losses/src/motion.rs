//! Motion loss: projected vertex motion against optical flow.

use mocap_types::FlowField;

use crate::error::{check_finite, check_len};
use crate::LossError;

/// Flow components above this magnitude mark unknown flow (the Middlebury convention).
pub const UNKNOWN_FLOW: f32 = 1e9;

/// The value of [`MotionLoss`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLossValue {
    /// The loss (0 when no vertex is used).
    pub value: f64,
    /// Number of vertices used: selected and with a valid flow sample.
    pub num_used: usize,
}

/// L1 loss between the projected motion of each visible vertex, `x(t+1) - x(t)`, and the
/// optical flow `F` from frame t to t+1 sampled bilinearly at `x(t)`:
///
/// `L = (1 / N) sum_i |x_i(t+1) - x_i(t) - F(x_i(t))|_1`, the L1 norm summing both components,
/// over the vertices used, N of them.
///
/// A vertex is used when it is selected (visible in frame t; all when no selection is given)
/// and its sample is valid: `x(t)` lies in the image rectangle `[-0.5, w - 0.5) x [-0.5,
/// h - 0.5)` (pixel centres at integers) and none of the flow values it interpolates is
/// unknown (non-finite or a component above [`UNKNOWN_FLOW`] in magnitude). Other vertices get
/// zero weight and zero gradient. With no vertex used the loss is 0.
///
/// Bilinear sampling interpolates the four pixel centres around `x(t)`; in the outer half pixel
/// of the image the position is clamped to the outermost centres (so the flow there is constant
/// and its derivative along the clamped axis 0). At a position with an integer coordinate the
/// derivative of the sample is the one-sided derivative of the cell that starts there (the last
/// cell's at the last centre).
///
/// Gradients: `dL/dx(t+1) = s / N` and `dL/dx(t) = -(s + J^T s) / N`, with `s` the sign of the
/// residual per component (the subgradient 0 is used where a residual is exactly 0) and `J` the
/// 2x2 Jacobian of the flow sample with respect to its position.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MotionLoss;

/// The penalty of each residual component of [`MotionLoss::value_and_grad_with`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub enum Penalty {
    /// `|r|` (the paper's L1): a gradient of constant size, however small the residual.
    #[default]
    L1,
    /// Huber's penalty with threshold `delta` (pixels): `r^2 / (2 delta)` for `|r| <= delta`,
    /// `|r| - delta / 2` beyond. Equal to L1 (less a constant) for large residuals; its
    /// gradient `r / delta` shrinks to 0 near a perfect fit instead of keeping its size.
    Huber(f32),
}

impl Penalty {
    /// The penalty of a residual and its derivative.
    pub fn value_and_slope(self, r: f64) -> (f64, f64) {
        match self {
            Penalty::L1 => {
                let s = if r > 0.0 {
                    1.0
                } else if r < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                (r.abs(), s)
            }
            Penalty::Huber(delta) => {
                let d = f64::from(delta);
                if r.abs() <= d {
                    (r * r / (2.0 * d), r / d)
                } else {
                    (r.abs() - 0.5 * d, r.signum())
                }
            }
        }
    }
}

impl MotionLoss {
    /// The loss; `grad_t` and `grad_t1` receive `dL/dx(t)` and `dL/dx(t+1)` (overwritten).
    ///
    /// # Errors
    /// [`LossError::LengthMismatch`] if `x_t`, `x_t1`, `selected` and the gradients differ in
    /// length; [`LossError::NonFinite`] if a selected vertex position is not finite.
    pub fn value_and_grad(
        &self,
        x_t: &[[f32; 2]],
        x_t1: &[[f32; 2]],
        selected: Option<&[bool]>,
        flow: &FlowField,
        grad_t: &mut [[f32; 2]],
        grad_t1: &mut [[f32; 2]],
    ) -> Result<MotionLossValue, LossError> {
        self.value_and_grad_with(Penalty::L1, x_t, x_t1, selected, flow, grad_t, grad_t1)
    }

    /// [`MotionLoss::value_and_grad`] with another penalty of each residual component: `L =
    /// (1 / N) sum_i sum_c rho(r_ic)`, gradients as there with the sign replaced by `rho'(r)`.
    ///
    /// # Errors
    /// As [`MotionLoss::value_and_grad`], and [`LossError::InvalidSetting`] for a Huber
    /// threshold that is not finite and positive.
    #[allow(clippy::too_many_arguments)] // the two frames' positions and gradients
    pub fn value_and_grad_with(
        &self,
        penalty: Penalty,
        x_t: &[[f32; 2]],
        x_t1: &[[f32; 2]],
        selected: Option<&[bool]>,
        flow: &FlowField,
        grad_t: &mut [[f32; 2]],
        grad_t1: &mut [[f32; 2]],
    ) -> Result<MotionLossValue, LossError> {
        if let Penalty::Huber(d) = penalty {
            if !(d.is_finite() && d > 0.0) {
                return Err(LossError::InvalidSetting {
                    setting: "huber delta",
                    value: d.to_string(),
                    expected: "a finite threshold > 0 (pixels)",
                });
            }
        }
        let n = x_t.len();
        check_len("positions at t+1", n, x_t1.len())?;
        check_len("gradient at t", n, grad_t.len())?;
        check_len("gradient at t+1", n, grad_t1.len())?;
        if let Some(s) = selected {
            check_len("vertex selection", n, s.len())?;
        }
        check_finite("positions at t", x_t, selected)?;
        check_finite("positions at t+1", x_t1, selected)?;

        // First pass: residual signs and sample Jacobians; the normaliser is known only after it.
        let mut value = 0.0;
        let mut num_used = 0usize;
        for i in 0..n {
            grad_t[i] = [0.0; 2];
            grad_t1[i] = [0.0; 2];
            if !selected.is_none_or(|s| s[i]) {
                continue;
            }
            let Some(sample) = sample_bilinear(flow, x_t[i]) else { continue };
            num_used += 1;
            let mut sign = [0.0f64; 2];
            for c in 0..2 {
                let r = f64::from(x_t1[i][c]) - f64::from(x_t[i][c]) - sample.value[c];
                let (v, slope) = penalty.value_and_slope(r);
                value += v;
                sign[c] = slope;
            }
            for d in 0..2 {
                let jts = sign[0] * sample.jacobian[0][d] + sign[1] * sample.jacobian[1][d];
                grad_t[i][d] = (-(sign[d] + jts)) as f32;
                grad_t1[i][d] = sign[d] as f32;
            }
        }
        if num_used == 0 {
            return Ok(MotionLossValue { value: 0.0, num_used });
        }
        let inv = 1.0 / num_used as f32;
        for g in grad_t.iter_mut().chain(grad_t1.iter_mut()) {
            g[0] *= inv;
            g[1] *= inv;
        }
        Ok(MotionLossValue { value: value / num_used as f64, num_used })
    }
}

/// A bilinear flow sample and its Jacobian `jacobian[c][d] = dF_c / dx_d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowSample {
    /// The interpolated flow `[du, dv]`.
    pub value: [f64; 2],
    /// Derivative of each flow component with respect to the sample position.
    pub jacobian: [[f64; 2]; 2],
}

/// Samples `flow` bilinearly at pixel position `p` as [`MotionLoss`] defines it; `None` when the
/// sample is not valid (outside the image rectangle, an unknown value, or an empty field).
pub fn sample_bilinear(flow: &FlowField, p: [f32; 2]) -> Option<FlowSample> {
    let (w, h) = (flow.width(), flow.height());
    let axis = |x: f32, size: usize| -> Option<(usize, usize, f64, f64)> {
        let x = f64::from(x);
        if size == 0 || !(x >= -0.5 && x < size as f64 - 0.5) {
            return None;
        }
        let last = (size - 1) as f64;
        let (xc, slope) = if x < 0.0 {
            (0.0, 0.0)
        } else if x > last {
            (last, 0.0)
        } else {
            (x, 1.0)
        };
        let x0 = (xc.floor() as usize).min(size.saturating_sub(2));
        let x1 = (x0 + 1).min(size - 1);
        Some((x0, x1, xc - x0 as f64, slope))
    };
    let (x0, x1, fx, sx) = axis(p[0], w)?;
    let (y0, y1, fy, sy) = axis(p[1], h)?;
    let at = |x: usize, y: usize| -> Option<[f64; 2]> {
        let v = flow.get(x, y)?;
        let ok = v.iter().all(|c| c.is_finite() && c.abs() <= UNKNOWN_FLOW);
        ok.then(|| [f64::from(v[0]), f64::from(v[1])])
    };
    let (f00, f10, f01, f11) = (at(x0, y0)?, at(x1, y0)?, at(x0, y1)?, at(x1, y1)?);
    let mut value = [0.0; 2];
    let mut jacobian = [[0.0; 2]; 2];
    for c in 0..2 {
        value[c] = (1.0 - fx) * (1.0 - fy) * f00[c]
            + fx * (1.0 - fy) * f10[c]
            + (1.0 - fx) * fy * f01[c]
            + fx * fy * f11[c];
        jacobian[c][0] = sx * ((1.0 - fy) * (f10[c] - f00[c]) + fy * (f11[c] - f01[c]));
        jacobian[c][1] = sy * ((1.0 - fx) * (f01[c] - f00[c]) + fx * (f11[c] - f10[c]));
    }
    Some(FlowSample { value, jacobian })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{check_gradient_skipping, random_points, Rng};

    fn smooth_flow(w: usize, h: usize) -> FlowField {
        let data = (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as f32, (k / w) as f32);
                [1.5 * (0.21 * x).sin() + 0.3 * y.sqrt(), -0.8 * (0.17 * y + 0.05 * x).cos() + 0.4]
            })
            .collect();
        FlowField::new(w, h, data).unwrap()
    }

    /// Whether a perturbed position crosses a kink: an integer coordinate (bilinear cell change)
    /// or a residual sign change, compared with the unperturbed state.
    fn crosses_kink(
        flow: &FlowField,
        x_t: &[[f32; 2]],
        x_t1: &[[f32; 2]],
        p: &[[f32; 2]],
        i: usize,
        moving_t: bool,
    ) -> bool {
        let (a, b) = if moving_t { (p[i], x_t1[i]) } else { (x_t[i], p[i]) };
        let cell = |q: [f32; 2]| [q[0].floor(), q[1].floor()];
        let sign = |xt: [f32; 2], xt1: [f32; 2]| {
            sample_bilinear(flow, xt)
                .map(|s| [0, 1].map(|c| (f64::from(xt1[c]) - f64::from(xt[c]) - s.value[c]) > 0.0))
        };
        cell(a) != cell(x_t[i]) || sign(a, b) != sign(x_t[i], x_t1[i])
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let flow = smooth_flow(40, 30);
        let mut rng = Rng::new(21);
        // Some points outside the image, some unselected.
        let x_t = random_points(&mut rng, 60, -3.0, 42.0);
        let x_t1: Vec<[f32; 2]> = x_t
            .iter()
            .map(|p| [p[0] + rng.uniform(-3.0, 3.0) as f32, p[1] + rng.uniform(-3.0, 3.0) as f32])
            .collect();
        let selected: Vec<bool> = (0..60).map(|i| i % 7 != 3).collect();
        let loss = MotionLoss;
        let (mut gt, mut gt1) = (vec![[0.0; 2]; 60], vec![[0.0; 2]; 60]);
        let v =
            loss.value_and_grad(&x_t, &x_t1, Some(&selected), &flow, &mut gt, &mut gt1).unwrap();
        assert!(v.num_used > 30 && v.num_used < 60, "{}", v.num_used);
        let (mut s0, mut s1) = (vec![[0.0; 2]; 60], vec![[0.0; 2]; 60]);
        let h = 1.0 / 1024.0;
        let n_t = check_gradient_skipping(
            &x_t,
            &gt,
            h,
            |p| {
                loss.value_and_grad(p, &x_t1, Some(&selected), &flow, &mut s0, &mut s1)
                    .unwrap()
                    .value
            },
            |p, i, _| crosses_kink(&flow, &x_t, &x_t1, p, i, true),
        );
        let n_t1 = check_gradient_skipping(
            &x_t1,
            &gt1,
            h,
            |p| {
                loss.value_and_grad(&x_t, p, Some(&selected), &flow, &mut s0, &mut s1)
                    .unwrap()
                    .value
            },
            |p, i, _| crosses_kink(&flow, &x_t, &x_t1, p, i, false),
        );
        assert!(n_t >= 110 && n_t1 >= 110, "{n_t} {n_t1}");
        for i in 0..60 {
            if !selected[i] {
                assert_eq!((gt[i], gt1[i]), ([0.0; 2], [0.0; 2]));
            }
        }
    }

    #[test]
    fn huber_gradient_matches_finite_differences_and_equals_l1_far_out() {
        let flow = smooth_flow(40, 30);
        let mut rng = Rng::new(5);
        let x_t = random_points(&mut rng, 50, 1.0, 28.0);
        // Residuals on both sides of the threshold (1.5 px), at least 0.3 px away from it.
        let x_t1: Vec<[f32; 2]> = x_t
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let f = sample_bilinear(&flow, *p).unwrap().value;
                let mut r = |k: usize| {
                    let m = [0.4, -0.9, 2.2, -3.5][(i + k) % 4];
                    m + rng.uniform(-0.2, 0.2)
                };
                [(f64::from(p[0]) + f[0] + r(0)) as f32, (f64::from(p[1]) + f[1] + r(1)) as f32]
            })
            .collect();
        let pen = Penalty::Huber(1.5);
        let loss = MotionLoss;
        let (mut gt, mut gt1) = (vec![[0.0; 2]; 50], vec![[0.0; 2]; 50]);
        let v = loss.value_and_grad_with(pen, &x_t, &x_t1, None, &flow, &mut gt, &mut gt1).unwrap();
        assert_eq!(v.num_used, 50);
        let (mut s0, mut s1) = (vec![[0.0; 2]; 50], vec![[0.0; 2]; 50]);
        let h = 1.0 / 1024.0;
        // The Huber penalty is C1: its kinks are bilinear cell changes and (in the second
        // derivative) residuals crossing the threshold; finite differences skip both.
        let regime = |xt: [f32; 2], xt1: [f32; 2]| {
            sample_bilinear(&flow, xt).map(|s| {
                [0, 1].map(|c| (f64::from(xt1[c]) - f64::from(xt[c]) - s.value[c]).abs() <= 1.5)
            })
        };
        let crosses = |a: [f32; 2], b: [f32; 2], i: usize| {
            [a[0].floor(), a[1].floor()] != [x_t[i][0].floor(), x_t[i][1].floor()]
                || regime(a, b) != regime(x_t[i], x_t1[i])
        };
        let mut f_t = |p: &[[f32; 2]]| {
            loss.value_and_grad_with(pen, p, &x_t1, None, &flow, &mut s0, &mut s1).unwrap().value
        };
        let n_t =
            check_gradient_skipping(&x_t, &gt, h, &mut f_t, |p, i, _| crosses(p[i], x_t1[i], i));
        let (mut s2, mut s3) = (vec![[0.0; 2]; 50], vec![[0.0; 2]; 50]);
        let n_t1 = check_gradient_skipping(
            &x_t1,
            &gt1,
            h,
            |p| {
                loss.value_and_grad_with(pen, &x_t, p, None, &flow, &mut s2, &mut s3).unwrap().value
            },
            |p, i, _| crosses(x_t[i], p[i], i),
        );
        assert!(n_t >= 90 && n_t1 >= 95, "{n_t} {n_t1}");
        // Far from the threshold the gradient equals L1's; the value is L1's less delta / 2
        // per component.
        let far: Vec<[f32; 2]> = x_t.iter().map(|p| [p[0] + 20.0, p[1] + 20.0]).collect();
        let (mut a0, mut a1, mut b0, mut b1) =
            (vec![[0.0; 2]; 50], vec![[0.0; 2]; 50], vec![[0.0; 2]; 50], vec![[0.0; 2]; 50]);
        let l1 = loss.value_and_grad(&x_t, &far, None, &flow, &mut a0, &mut a1).unwrap();
        let hu = loss.value_and_grad_with(pen, &x_t, &far, None, &flow, &mut b0, &mut b1).unwrap();
        assert!((l1.value - hu.value - 1.5).abs() < 1e-9, "{} {}", l1.value, hu.value);
        assert_eq!(a1, b1);
        // A Huber threshold of 0 is refused.
        let bad = loss.value_and_grad_with(
            Penalty::Huber(0.0),
            &x_t,
            &far,
            None,
            &flow,
            &mut b0,
            &mut b1,
        );
        assert!(matches!(bad, Err(LossError::InvalidSetting { .. })));
    }

    #[test]
    fn bilinear_sample_is_exact_at_centres_and_jacobian_matches() {
        let flow = smooth_flow(9, 7);
        let s = sample_bilinear(&flow, [3.0, 4.0]).unwrap();
        let f = flow.get(3, 4).unwrap();
        assert_eq!(s.value, [f64::from(f[0]), f64::from(f[1])]);
        let p = [2.3f32, 5.6];
        let s = sample_bilinear(&flow, p).unwrap();
        let h = 1e-3f32;
        for d in 0..2 {
            let (mut a, mut b) = (p, p);
            a[d] += h;
            b[d] -= h;
            let (sa, sb) = (sample_bilinear(&flow, a).unwrap(), sample_bilinear(&flow, b).unwrap());
            for c in 0..2 {
                let fd = (sa.value[c] - sb.value[c]) / (f64::from(a[d]) - f64::from(b[d]));
                assert!((fd - s.jacobian[c][d]).abs() < 1e-6, "{fd} {}", s.jacobian[c][d]);
            }
        }
        // The image rectangle: the outer half pixel is in, beyond it is out.
        assert!(sample_bilinear(&flow, [-0.5, 0.0]).is_some());
        assert!(sample_bilinear(&flow, [8.49, 6.49]).is_some());
        assert!(sample_bilinear(&flow, [8.5, 3.0]).is_none());
        assert!(sample_bilinear(&flow, [-0.51, 3.0]).is_none());
        let edge = sample_bilinear(&flow, [8.3, 3.0]).unwrap();
        assert_eq!(edge.jacobian[0][0], 0.0);
    }

    #[test]
    fn edge_cases_are_finite() {
        let flow = smooth_flow(10, 10);
        let loss = MotionLoss;
        let outside = vec![[-5.0, 3.0], [20.0, 20.0], [3.0, 10.5]];
        let moved = vec![[0.0, 0.0]; 3];
        let (mut gt, mut gt1) = (vec![[1.0; 2]; 3], vec![[1.0; 2]; 3]);
        let v = loss.value_and_grad(&outside, &moved, None, &flow, &mut gt, &mut gt1).unwrap();
        assert_eq!(v, MotionLossValue { value: 0.0, num_used: 0 });
        assert_eq!((gt.clone(), gt1.clone()), (vec![[0.0; 2]; 3], vec![[0.0; 2]; 3]));

        let inside = vec![[1.0, 2.0], [3.5, 4.5], [8.0, 1.0]];
        let v = loss
            .value_and_grad(&inside, &moved, Some(&[false; 3]), &flow, &mut gt, &mut gt1)
            .unwrap();
        assert_eq!(v.num_used, 0);
        assert_eq!(v.value, 0.0);

        // Unknown flow values exclude the samples that touch them.
        let mut data = flow.as_slice().to_vec();
        data[2 * 10 + 1] = [1e10, 0.0];
        let holey = FlowField::new(10, 10, data).unwrap();
        let v = loss.value_and_grad(&inside, &moved, None, &holey, &mut gt, &mut gt1).unwrap();
        assert_eq!(v.num_used, 2);
        assert!(v.value.is_finite());

        // Zero residual: the subgradient 0 is used (constant flow, exact arithmetic).
        let constant = FlowField::new(10, 10, vec![[1.5, -2.0]; 100]).unwrap();
        let (x0, x1) = ([[4.25f32, 4.5]], [[5.75f32, 2.5]]);
        let (mut a, mut b) = ([[7.0; 2]], [[7.0; 2]]);
        let v = loss.value_and_grad(&x0, &x1, None, &constant, &mut a, &mut b).unwrap();
        assert_eq!(v, MotionLossValue { value: 0.0, num_used: 1 });
        assert_eq!((a, b), ([[0.0; 2]], [[0.0; 2]]));
        // One component zero, the other positive: only that one has a gradient.
        let x1 = [[5.75f32, 3.5]];
        let v = loss.value_and_grad(&x0, &x1, None, &constant, &mut a, &mut b).unwrap();
        assert_eq!(v.value, 1.0);
        assert_eq!((a, b), ([[0.0, -1.0]], [[0.0, 1.0]]));

        let empty = FlowField::zeros(0, 0).unwrap();
        let v = loss.value_and_grad(&inside, &moved, None, &empty, &mut gt, &mut gt1).unwrap();
        assert_eq!(v.num_used, 0);

        let mut nan = inside.clone();
        nan[1][1] = f32::NAN;
        assert!(matches!(
            loss.value_and_grad(&nan, &moved, None, &flow, &mut gt, &mut gt1),
            Err(LossError::NonFinite { index: 1, .. })
        ));
        // An unselected NaN is ignored.
        assert!(loss
            .value_and_grad(&nan, &moved, Some(&[true, false, true]), &flow, &mut gt, &mut gt1)
            .is_ok());
        assert!(matches!(
            loss.value_and_grad(&inside, &moved[..2], None, &flow, &mut gt, &mut gt1),
            Err(LossError::LengthMismatch { .. })
        ));
    }
}
