//! Writes a synthetic dataset (FORMAT.md) with a contact sheet.
//!
//! ```text
//! cargo run --release -p mocap-data --example generate_dataset -- \
//!     --out /tmp/synth --preset surreal_train --count 8 --frames 30 --seed 1 --threads 2
//! ```
//! Options: `--mode full|crop`, `--size 320x240`, `--crop 128`, `--no-noise`,
//! `--backgrounds DIR` (an image folder instead of procedural backgrounds), `--mocap DIR`
//! (motion-capture motion from a clip folder, e.g. `data/motion`), `--split train|validation|test`
//! (the clip split it draws from, default train), `--mix F` (with `--mocap`: a fraction `F`
//! of the sequences mocap, the rest procedural), `--recombine-arms P` (with `--mocap`: the
//! probability that a sequence takes its arms from a second draw).

use anyhow::{bail, Context, Result};
use mocap_data::generate::{
    Background, FrameMode, Generator, GeneratorConfig, MotionSource, Preset,
};
use mocap_data::mocap::library::{MocapSettings, Split};
use mocap_smpl::BodyModel;
use std::path::PathBuf;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let (mut out, mut preset, mut count, mut frames, mut seed, mut threads) =
        (PathBuf::from("synthetic"), Preset::SurrealTrain, 4usize, 30usize, 1u64, 2usize);
    let (mut mode, mut size, mut crop, mut noise, mut bg) =
        (FrameMode::Full, None, None, true, None);
    let (mut mocap, mut split, mut mix): (Option<PathBuf>, Split, Option<f32>) =
        (None, Split::Train, None);
    let mut recombine_arms = None;
    while let Some(a) = args.next() {
        let mut val = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--out" => out = PathBuf::from(val()?),
            "--preset" => preset = Preset::parse(&val()?)?,
            "--count" => count = val()?.parse().context("--count")?,
            "--frames" => frames = val()?.parse().context("--frames")?,
            "--seed" => seed = val()?.parse().context("--seed")?,
            "--threads" => threads = val()?.parse().context("--threads")?,
            "--mode" => {
                mode = match val()?.as_str() {
                    "full" => FrameMode::Full,
                    "crop" => FrameMode::CropOnly,
                    m => bail!("--mode {m}: expected full or crop"),
                }
            }
            "--size" => {
                let v = val()?;
                let (w, h) =
                    v.split_once('x').with_context(|| format!("--size {v}: expected WxH"))?;
                size =
                    Some((w.parse().context("--size width")?, h.parse().context("--size height")?));
            }
            "--crop" => crop = Some(val()?.parse().context("--crop")?),
            "--no-noise" => noise = false,
            "--backgrounds" => bg = Some(PathBuf::from(val()?)),
            "--mocap" => mocap = Some(PathBuf::from(val()?)),
            "--mix" => mix = Some(val()?.parse().context("--mix")?),
            "--recombine-arms" => {
                recombine_arms = Some(val()?.parse().context("--recombine-arms")?)
            }
            "--split" => {
                split = match val()?.as_str() {
                    "train" => Split::Train,
                    "validation" => Split::Validation,
                    "test" => Split::Test,
                    s => bail!("--split {s}: expected train, validation or test"),
                }
            }
            other => bail!("unknown option {other}"),
        }
    }
    let mut cfg = GeneratorConfig::preset(preset);
    cfg.num_frames = frames;
    cfg.mode = mode;
    if let Some(s) = size {
        cfg.camera.image_size = s;
    }
    if let Some(c) = crop {
        cfg.crop_size = c;
    }
    if !noise {
        cfg = cfg.without_noise();
    }
    if let Some(d) = bg {
        cfg.background = Background::ImageFolder(d);
    }
    if let Some(dir) = mocap {
        let m = MocapSettings {
            dir,
            split,
            recombine_arms: recombine_arms.unwrap_or(0.0),
            ..Default::default()
        };
        cfg.motion_source = match mix {
            Some(fraction) => MotionSource::Mix { mocap: m, fraction },
            None => MotionSource::Mocap(m),
        };
    } else if mix.is_some() || recombine_arms.is_some() {
        bail!("--mix and --recombine-arms need --mocap DIR");
    }
    let gen = Generator::new(BodyModel::builtin(), cfg)?;
    let t0 = std::time::Instant::now();
    let index = gen.write_dataset(&out, seed, count, threads)?;
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "wrote {} sequences x {frames} frames to {} in {dt:.2} s ({:.1} frames/s incl. writing)",
        index.sequences.len(),
        out.display(),
        (index.sequences.len() * frames) as f64 / dt
    );
    Ok(())
}
