//! The update rules for parameters outside a network (`AdamConfig::step`, `SgdConfig::step`)
//! against the rules written out in f64, and their typed errors.

#![allow(clippy::unwrap_used)]

use mocap_net::{AdamConfig, NetError, SgdConfig};

#[test]
fn adam_step_is_pytorch_adam_with_l2_decay() {
    let cfg = AdamConfig { lr: 0.05, beta1: 0.8, beta2: 0.99, eps: 1e-6, weight_decay: 0.01 };
    // Long enough (> one 8-lane vector and a tail) to cover the SIMD body and its remainder.
    let n = 37;
    let mut p: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
    let (mut m, mut v) = (vec![0.0f32; n], vec![0.0f32; n]);
    let mut want: Vec<f64> = p.iter().map(|&x| f64::from(x)).collect();
    let (mut wm, mut wv) = (vec![0.0f64; n], vec![0.0f64; n]);
    let (b1, b2) = (f64::from(cfg.beta1), f64::from(cfg.beta2));
    for t in 1..=20u64 {
        let g: Vec<f32> = (0..n).map(|i| ((i as f32 + t as f32) * 0.71).cos()).collect();
        cfg.step(&mut p, &g, &mut m, &mut v, t).unwrap();
        for i in 0..n {
            let gi = f64::from(g[i]) + f64::from(cfg.weight_decay) * want[i];
            wm[i] = b1 * wm[i] + (1.0 - b1) * gi;
            wv[i] = b2 * wv[i] + (1.0 - b2) * gi * gi;
            let (mh, vh) = (wm[i] / (1.0 - b1.powi(t as i32)), wv[i] / (1.0 - b2.powi(t as i32)));
            want[i] -= f64::from(cfg.lr) * mh / (vh.sqrt() + f64::from(cfg.eps));
        }
    }
    for i in 0..n {
        assert!((f64::from(p[i]) - want[i]).abs() < 1e-5, "{i}: {} vs {}", p[i], want[i]);
    }
}

#[test]
fn steps_refuse_mismatched_lengths_and_bad_settings() {
    let (mut p, mut m, mut v) = (vec![0.0f32; 4], vec![0.0f32; 4], vec![0.0f32; 3]);
    let adam = AdamConfig::default();
    let e = adam.step(&mut p, &[0.0; 4], &mut m, &mut v, 1).unwrap_err();
    assert!(matches!(e, NetError::GradientLength { got: 3, expected: 4 }), "{e}");
    let mut v4 = vec![0.0f32; 4];
    let e = adam.step(&mut p, &[0.0; 5], &mut m, &mut v4, 1).unwrap_err();
    assert!(matches!(e, NetError::GradientLength { got: 5, expected: 4 }), "{e}");
    let bad = AdamConfig { beta1: 1.0, ..adam };
    assert!(bad.step(&mut p, &[0.0; 4], &mut m, &mut v4, 1).is_err());
    let e = SgdConfig::default().step(&mut p, &[0.0; 2], &mut m).unwrap_err();
    assert!(matches!(e, NetError::GradientLength { got: 2, expected: 4 }), "{e}");
}
