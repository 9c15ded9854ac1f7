//! Files a run writes: OBJ meshes, parameters (JSON and smplx-style `.npz`), overlays and
//! plots. Every file is written to a temporary name and renamed, so a crash never leaves a
//! half-written file under the final name.

use crate::error::GraphError;
use crate::nodes::SinkState;
use crate::sample::Params;
use image::RgbImage;
use mocap_camera::rotation::mat_vec;
use mocap_smpl::BodyModel;
use mocap_types::Keypoints2d;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: [`mocap_smpl::write_atomic_with`] (a temporary file
/// in the same folder, synced, then renamed; removed on error), creating the folder first.
/// The fault hook [`crate::faults::kill_point`]`("write")` fires with half the bytes written.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), GraphError> {
    write_atomic_with_kill_point(path, bytes, "write")
}

/// [`write_atomic`] with the fault hook named `event`.
pub(crate) fn write_atomic_with_kill_point(
    path: &Path,
    bytes: &[u8],
    event: &str,
) -> Result<(), GraphError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| GraphError::io("creating", dir, e))?;
    }
    let io = |e| mocap_smpl::SmplError::Io { path: path.to_path_buf(), source: e };
    mocap_smpl::write_atomic_with(path, |f| {
        let (head, tail) = bytes.split_at(bytes.len() / 2);
        f.write_all(head).map_err(io)?;
        if crate::faults::armed() {
            f.flush().map_err(io)?;
            crate::faults::kill_point(event);
        }
        f.write_all(tail).map_err(io)
    })
    .map_err(|e| match e {
        mocap_smpl::SmplError::Io { path, source } => GraphError::io("writing", path, source),
        other => GraphError::from(other),
    })
}

/// Writes `value` as pretty JSON to `path` atomically.
pub fn write_json<T: serde::Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), GraphError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|source| GraphError::Json { what: path.display().to_string(), source })?;
    write_atomic(path, text.as_bytes())
}

/// A Wavefront OBJ of a mesh.
pub fn write_obj(path: &Path, vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Result<(), GraphError> {
    let mut s = String::with_capacity(vertices.len() * 32 + faces.len() * 24);
    for v in vertices {
        s.push_str(&format!("v {:.6} {:.6} {:.6}\n", v[0], v[1], v[2]));
    }
    for f in faces {
        s.push_str(&format!("f {} {} {}\n", f[0] + 1, f[1] + 1, f[2] + 1));
    }
    write_atomic(path, s.as_bytes())
}

fn npy_bytes(shape: &[u64], data: &[f32]) -> std::io::Result<Vec<u8>> {
    use npyz::WriterBuilder;
    let mut bytes = Vec::new();
    {
        let mut w =
            npyz::WriteOptions::new().default_dtype().shape(shape).writer(&mut bytes).begin_nd()?;
        w.extend(data.iter().copied())?;
        w.finish()?;
    }
    Ok(bytes)
}

/// Writes `.npz` arrays (float32).
pub fn write_npz(path: &Path, arrays: &[(&str, Vec<u64>, Vec<f32>)]) -> Result<(), GraphError> {
    let mut buf = std::io::Cursor::new(Vec::new());
    let zip_err = |source| GraphError::Npz { path: path.to_path_buf(), source };
    let io_err = |e| GraphError::io("encoding", path, e);
    {
        let mut zip = zip::ZipWriter::new(&mut buf);
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        for (name, shape, data) in arrays {
            zip.start_file(format!("{name}.npy"), opts).map_err(zip_err)?;
            zip.write_all(&npy_bytes(shape, data).map_err(io_err)?).map_err(io_err)?;
        }
        zip.finish().map_err(zip_err)?;
    }
    write_atomic(path, &buf.into_inner())
}

/// Per-frame parameters: `params.json` (the paper's parameters, per sequence and frame) and,
/// per sequence, `<sequence>.npz` with smplx's keys: `betas` (N x 10), `body_pose` (N x 69),
/// `global_orient` (N x 3, the camera rotation as axis-angle: the body in the camera's
/// orientation) and `transl` (N x 3) chosen so that smplx's output equals `R X + (tx, ty, D)`
/// (smplx rotates about the pelvis: `transl = t + R J0 - J0`), plus `focal_length` (N, in
/// full-image pixels) and `crop` (N x 3: centre x, centre y, side).
pub fn write_params(
    sinks: &SinkState,
    model: &BodyModel,
    depth: f32,
) -> Result<Vec<PathBuf>, GraphError> {
    let mut by_seq: std::collections::BTreeMap<
        usize,
        Vec<&(usize, usize, Params, mocap_types::Crop)>,
    > = Default::default();
    for rec in &sinks.params {
        by_seq.entry(rec.0).or_default().push(rec);
    }
    let dir = sinks.out.join("params");
    let mut written = Vec::new();
    let mut json = serde_json::Map::new();
    for (seq, mut recs) in by_seq {
        recs.sort_by_key(|r| r.1);
        let name =
            sinks.sequence_names.get(&seq).cloned().unwrap_or_else(|| format!("seq_{seq:05}"));
        let n = recs.len() as u64;
        let (mut betas, mut body, mut orient, mut transl, mut focal, mut crop) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut frames = Vec::new();
        for (_, frame, p, c) in recs {
            let mut b = p.betas.clone();
            b.resize(model.num_betas(), 0.0);
            let rest = model
                .rest_joints(&b)
                .map_err(|e| GraphError::from(e).context("rest joints of predicted betas"))?;
            let j0 = [rest[0], rest[1], rest[2]];
            let r = mocap_camera::euler_to_matrix(p.angles);
            let rj0 = mat_vec(&r, j0);
            betas.extend(p.betas.iter().copied().chain(std::iter::repeat(0.0)).take(10));
            body.extend_from_slice(&p.pose);
            orient.extend(mocap_camera::matrix_to_axis_angle(&r));
            // Under KnownFocal the focal output is a log-depth (CameraNode).
            let (f_full, d) = match sinks.known_focal {
                None => (p.focal / c.scale(), depth),
                Some(f) => (f, depth * f * c.scale() / p.focal),
            };
            transl.extend([
                p.trans[0] + rj0[0] - j0[0],
                p.trans[1] + rj0[1] - j0[1],
                d + rj0[2] - j0[2],
            ]);
            focal.push(f_full);
            crop.extend([c.centre[0], c.centre[1], c.side]);
            frames.push(serde_json::json!({
                "frame": frame, "body_pose": p.pose, "betas": p.betas, "angles": p.angles,
                "trans": p.trans, "focal_crop": p.focal, "focal_length": f_full, "depth": d, "crop": {"centre": c.centre, "side": c.side, "size": c.size},
            }));
        }
        let path = dir.join(format!("{name}.npz"));
        write_npz(
            &path,
            &[
                ("betas", vec![n, 10], betas),
                ("body_pose", vec![n, 69], body),
                ("global_orient", vec![n, 3], orient),
                ("transl", vec![n, 3], transl),
                ("focal_length", vec![n], focal),
                ("crop", vec![n, 3], crop),
            ],
        )?;
        written.push(path);
        json.insert(name, serde_json::Value::Array(frames));
    }
    let path = dir.join("params.json");
    write_json(&path, &json)?;
    written.push(path);
    Ok(written)
}

fn blend(img: &mut RgbImage, x: i64, y: i64, c: [f32; 3], a: f32) {
    if x < 0 || y < 0 || x >= i64::from(img.width()) || y >= i64::from(img.height()) {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for (v, ck) in p.0.iter_mut().zip(c) {
        *v = (f32::from(*v) * (1.0 - a) + ck * a).clamp(0.0, 255.0) as u8;
    }
}

fn cross_mark(img: &mut RgbImage, p: [f32; 2], c: [f32; 3]) {
    if !(p[0].is_finite() && p[1].is_finite()) {
        return;
    }
    let (x, y) = (p[0].round() as i64, p[1].round() as i64);
    for d in -3..=3 {
        blend(img, x + d, y, c, 1.0);
        blend(img, x, y + d, c, 1.0);
    }
}

/// The frame with the predicted mesh drawn over it (z-buffered, shaded by the facet normal
/// when camera-frame vertices are given, else vertex dots), detected keypoints as green
/// crosses and projected joints as red crosses.
pub fn overlay(
    rgb: &RgbImage,
    uv: &[[f32; 2]],
    cam: Option<&[[f32; 3]]>,
    faces: &[[u32; 3]],
    keypoints: Option<&Keypoints2d>,
    joints2d: Option<&[[f32; 2]]>,
) -> RgbImage {
    let mut img = rgb.clone();
    let (w, h) = (img.width() as usize, img.height() as usize);
    match cam {
        Some(cam) => {
            let mut zbuf = vec![f32::INFINITY; w * h];
            let mut shade = vec![-1.0f32; w * h];
            for f in faces {
                let [a, b, c] = f.map(|i| i as usize);
                if a >= uv.len() || b >= uv.len() || c >= uv.len() {
                    continue;
                }
                let (pa, pb, pc) = (uv[a], uv[b], uv[c]);
                let (xa, xb, xc) = (cam[a], cam[b], cam[c]);
                let e1 = [xb[0] - xa[0], xb[1] - xa[1], xb[2] - xa[2]];
                let e2 = [xc[0] - xa[0], xc[1] - xa[1], xc[2] - xa[2]];
                let n = [
                    e1[1] * e2[2] - e1[2] * e2[1],
                    e1[2] * e2[0] - e1[0] * e2[2],
                    e1[0] * e2[1] - e1[1] * e2[0],
                ];
                let nl = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
                let cz = (xa[2] + xb[2] + xc[2]) / 3.0;
                let centre = [(xa[0] + xb[0] + xc[0]) / 3.0, (xa[1] + xb[1] + xc[1]) / 3.0, cz];
                let cl = (centre[0].powi(2) + centre[1].powi(2) + cz.powi(2)).sqrt().max(1e-12);
                let lambert =
                    ((n[0] * centre[0] + n[1] * centre[1] + n[2] * centre[2]) / (nl * cl)).abs();
                let minx = pa[0].min(pb[0]).min(pc[0]).floor().max(0.0) as usize;
                let maxx = (pa[0].max(pb[0]).max(pc[0]).ceil() as i64).min(w as i64 - 1);
                let miny = pa[1].min(pb[1]).min(pc[1]).floor().max(0.0) as usize;
                let maxy = (pa[1].max(pb[1]).max(pc[1]).ceil() as i64).min(h as i64 - 1);
                if maxx < 0
                    || maxy < 0
                    || !(pa[0].is_finite() && pb[0].is_finite() && pc[0].is_finite())
                {
                    continue;
                }
                let area = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pb[1] - pa[1]) * (pc[0] - pa[0]);
                if area.abs() < 1e-9 {
                    continue;
                }
                for y in miny..=maxy as usize {
                    for x in minx..=maxx as usize {
                        let (px, py) = (x as f32, y as f32);
                        let w0 = ((pb[0] - px) * (pc[1] - py) - (pb[1] - py) * (pc[0] - px)) / area;
                        let w1 = ((pc[0] - px) * (pa[1] - py) - (pc[1] - py) * (pa[0] - px)) / area;
                        let w2 = 1.0 - w0 - w1;
                        if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                            continue;
                        }
                        let z = w0 * xa[2] + w1 * xb[2] + w2 * xc[2];
                        let k = y * w + x;
                        if z < zbuf[k] {
                            zbuf[k] = z;
                            shade[k] = lambert;
                        }
                    }
                }
            }
            for (k, &s) in shade.iter().enumerate() {
                if s >= 0.0 {
                    let l = 0.25 + 0.75 * s;
                    blend(
                        &mut img,
                        (k % w) as i64,
                        (k / w) as i64,
                        [120.0 * l + 60.0, 170.0 * l + 40.0, 255.0 * l],
                        0.7,
                    );
                }
            }
        }
        None => {
            for p in uv {
                if p[0].is_finite() && p[1].is_finite() {
                    blend(
                        &mut img,
                        p[0].round() as i64,
                        p[1].round() as i64,
                        [90.0, 160.0, 255.0],
                        0.8,
                    );
                }
            }
        }
    }
    if let Some(kp) = keypoints {
        for (p, &c) in kp.points().iter().zip(kp.confidences()) {
            if c > 0.0 {
                cross_mark(&mut img, *p, [40.0, 230.0, 40.0]);
            }
        }
    }
    if let Some(j) = joints2d {
        for p in j {
            cross_mark(&mut img, *p, [240.0, 40.0, 40.0]);
        }
    }
    img
}

/// One named curve.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// `(iteration, value)` points.
    pub points: Vec<(f64, f64)>,
}

/// A line plot (PNG) of curves against iterations.
pub fn plot(path: &Path, title: &str, y_label: &str, curves: &[Curve]) -> Result<(), GraphError> {
    let lines: Vec<BandCurve> = curves
        .iter()
        .map(|c| BandCurve {
            label: c.label.clone(),
            points: c.points.iter().map(|&(x, y)| (x, y, y, y)).collect(),
            reference: false,
        })
        .collect();
    draw_plot(path, title, y_label, &lines, PlotLook { size: (800, 500), caption: 22 })
}

/// A curve with a band: `(iteration, mean, lo, hi)` points.
#[derive(Debug, Clone)]
pub struct BandCurve {
    /// Legend label.
    pub label: String,
    /// `(iteration, mean, lo, hi)`.
    pub points: Vec<(f64, f64, f64, f64)>,
    /// A reference line instead of a measured curve (drawn dashed, no band).
    pub reference: bool,
}

/// A line plot (PNG) of mean curves with shaded interval bands.
pub fn plot_bands(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[BandCurve],
) -> Result<(), GraphError> {
    draw_plot(path, title, y_label, curves, PlotLook { size: (900, 560), caption: 20 })
}

/// Image size (pixels) and caption font size of a plot.
struct PlotLook {
    size: (u32, u32),
    caption: u32,
}

/// Height of one legend row, pixels: the legend is a strip below the chart, one row per curve,
/// so it never covers a curve or a band however many there are.
const LEGEND_ROW: u32 = 20;

/// Draws `curves` (a band where a point's `lo < hi`; a reference curve dashed) above their
/// legend and writes the PNG (`look.size` is the chart's; the legend strip adds one
/// [`LEGEND_ROW`] per curve and a margin); nothing is written when no point is finite.
fn draw_plot(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[BandCurve],
    look: PlotLook,
) -> Result<(), GraphError> {
    let fail = |e: &dyn std::fmt::Display| GraphError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    use plotters::element::DashedPathElement;
    use plotters::prelude::*;
    use plotters::style::text_anchor::{HPos, Pos, VPos};
    let ok = |p: &&(f64, f64, f64, f64)| p.0.is_finite() && p.2.is_finite() && p.3.is_finite();
    let finite: Vec<(f64, f64, f64, f64)> =
        curves.iter().flat_map(|c| c.points.iter().filter(ok).copied()).collect();
    if finite.is_empty() {
        return Ok(());
    }
    let (xmin, xmax) =
        finite.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (ymin, ymax) =
        finite.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.2), b.max(p.3)));
    let pad = ((ymax - ymin) * 0.08).max(1e-6);
    let xmax = if xmax > xmin { xmax } else { xmin + 1.0 };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| GraphError::io("creating", dir, e))?;
    }
    let (w, chart_h) = look.size;
    let h = chart_h + LEGEND_ROW * curves.len() as u32 + 8;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(&e))?;
        let (upper, legend_area) = root.split_vertically(chart_h);
        let mut chart = ChartBuilder::on(&upper)
            .caption(title, ("sans-serif", look.caption))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(xmin..xmax, (ymin - pad)..(ymax + pad))
            .map_err(|e| fail(&e))?;
        chart.configure_mesh().x_desc("iteration").y_desc(y_label).draw().map_err(|e| fail(&e))?;
        let label_style =
            ("sans-serif", 14).into_font().color(&BLACK).pos(Pos::new(HPos::Left, VPos::Center));
        for (i, c) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let pts: Vec<(f64, f64, f64, f64)> = c.points.iter().filter(ok).copied().collect();
            if !c.reference && pts.len() > 1 && pts.iter().any(|p| p.2 < p.3) {
                let mut poly: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.3)).collect();
                poly.extend(pts.iter().rev().map(|p| (p.0, p.2)));
                chart
                    .draw_series(std::iter::once(Polygon::new(poly, color.mix(0.18).filled())))
                    .map_err(|e| fail(&e))?;
            }
            let style = color.stroke_width(if c.reference { 1 } else { 2 });
            let line: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
            // The curve, and its legend row's line sample (dashed for a reference).
            let y = (i as u32 * LEGEND_ROW + LEGEND_ROW / 2) as i32 + 4;
            let (x0, x1) = (72, 102);
            let sample = vec![(x0, y), (x1, y)];
            if c.reference {
                chart
                    .draw_series(DashedLineSeries::new(line, 8, 6, style))
                    .map_err(|e| fail(&e))?;
                legend_area
                    .draw(&DashedPathElement::new(sample, 6, 4, style))
                    .map_err(|e| fail(&e))?;
            } else {
                chart.draw_series(LineSeries::new(line, style)).map_err(|e| fail(&e))?;
                legend_area.draw(&PathElement::new(sample, style)).map_err(|e| fail(&e))?;
            }
            legend_area
                .draw(&Text::new(c.label.clone(), (x1 + 10, y), label_style.clone()))
                .map_err(|e| fail(&e))?;
        }
        root.present().map_err(|e| fail(&e))?;
    }
    let img =
        RgbImage::from_raw(w, h, buf).ok_or_else(|| fail(&"the plot buffer has the wrong size"))?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|source| GraphError::Image { path: path.to_path_buf(), source })?;
    write_atomic(path, &png)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn image(path: &Path) -> RgbImage {
        image::open(path).unwrap().to_rgb8()
    }

    #[test]
    fn plots_have_their_size_skip_empty_input_and_shade_bands() {
        let dir = std::env::temp_dir().join(format!("mocap_plot_{}", std::process::id()));
        let pts = [(0.0, 3.0), (1.0, 2.0), (2.0, 2.5), (3.0, f64::NAN)];
        let line = Curve { label: "a".into(), points: pts.to_vec() };
        plot(&dir.join("line.png"), "t", "mm", std::slice::from_ref(&line)).unwrap();
        // The chart's size plus a legend strip of one row per curve below it.
        assert_eq!(image(&dir.join("line.png")).dimensions(), (800, 500 + LEGEND_ROW + 8));
        // Nothing finite: no file.
        let none = Curve { label: "n".into(), points: vec![(0.0, f64::NAN)] };
        plot(&dir.join("none.png"), "t", "mm", &[none]).unwrap();
        assert!(!dir.join("none.png").exists());
        // A band of zero width draws the line alone; a real band shades pixels besides.
        let band = |w: f64| BandCurve {
            label: "a".into(),
            points: pts.iter().map(|&(x, y)| (x, y, y - w, y + w)).collect(),
            reference: false,
        };
        let thin = dir.join("thin.png");
        let wide = dir.join("wide.png");
        plot_bands(&thin, "t", "mm", &[band(0.0)]).unwrap();
        plot_bands(&wide, "t", "mm", &[band(0.5)]).unwrap();
        let (thin, wide) = (image(&thin), image(&wide));
        assert_eq!(thin.dimensions(), (900, 560 + LEGEND_ROW + 8));
        let white = |img: &RgbImage| img.pixels().filter(|p| p.0 == [255, 255, 255]).count();
        assert!(white(&wide) + 1000 < white(&thin), "{} vs {}", white(&wide), white(&thin));
        // The legend strip holds the curve's sample and label, and nothing else reaches it.
        let ink = |img: &RgbImage, rows: std::ops::Range<u32>| {
            rows.flat_map(|y| (0..img.width()).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0 != [255, 255, 255])
                .count()
        };
        assert!(ink(&wide, 560..560 + LEGEND_ROW + 8) > 20, "no legend below the chart");
        let many: Vec<BandCurve> =
            (0..5).map(|k| BandCurve { label: format!("curve {k}"), ..band(0.5) }).collect();
        let five = dir.join("five.png");
        plot_bands(&five, "t", "mm", &many).unwrap();
        let five = image(&five);
        assert_eq!(five.dimensions(), (900, 560 + 5 * LEGEND_ROW + 8));
        // No legend inside the chart: five copies of the curve ink the chart's pixels exactly
        // where one does (a legend box inside it would ink more).
        assert_eq!(ink(&five, 0..560), ink(&wide, 0..560), "a legend is drawn inside the chart");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
