//! Checks two measured facts about dfdx 0.13's own modules that motivated this crate's ops:
//! its `Linear` at batch 1 and its `BatchNorm2D` + `LeakyReLU` chain in training mode, each
//! timed beside the equivalent `mocap-net` op through the public `Regressor` (here: the same
//! shapes run through dfdx only). Prints medians of 5 runs.
//!
//! usage: `dfdx_facts`

use std::time::Instant;

use dfdx::prelude::*;
use mimalloc::MiMalloc;

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

fn median<F: FnMut()>(mut f: F) -> f64 {
    f();
    let mut t: Vec<f64> = (0..5)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[2]
}

fn main() {
    let dev: Cpu = Default::default();
    // FC1 of the paper preset: 16384 -> 1024, batch 1.
    let lin = dev.build_module::<Linear<16384, 1024>, f32>();
    let x1: Tensor<Rank2<1, 16384>, f32, _> = dev.sample_normal();
    let ms = median(|| {
        let _ = lin.forward(x1.clone());
    });
    println!("dfdx Linear<16384,1024> forward, batch 1: {ms:.2} ms");
    // The same product as x * W^T computed as (W * x^T)^T with dfdx matmul.
    let w = lin.weight.clone();
    let xt: Tensor<Rank2<16384, 1>, f32, _> = dev.sample_normal();
    let ms = median(|| {
        let _ = w.clone().matmul(xt.clone());
    });
    println!("dfdx matmul W (1024x16384) * x^T (16384x1): {ms:.2} ms");

    // BatchNorm2D<64> + LeakyReLU on block 1's output at batch 8, training forward + backward.
    let mut bn = dev.build_module::<BatchNorm2D<64>, f32>();
    let act = LeakyReLU::<f32>::default();
    let x: Tensor<Rank4<8, 64, 64, 64>, f32, _> = dev.sample_normal();
    let ms = median(|| {
        let y = bn.forward_mut(x.clone().leaky_traced());
        let y = act.forward(y);
        let _ = y.sum().backward();
    });
    println!("dfdx BatchNorm2D<64> + LeakyReLU, 8x64x64x64, train fwd+bwd: {ms:.2} ms");
}
