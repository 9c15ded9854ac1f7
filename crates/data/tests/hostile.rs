//! Hostile inputs for every parser of the data crate: mutated real files (SURREAL `.mat`,
//! keypoint JSON of four detectors, PNG and JPEG frames, `.flo`, BVH, DeepMimic) never panic;
//! headers claiming huge sizes are refused before anything is allocated; evidence whose size
//! disagrees with its frame, corrupt masks and flow, out-of-range SURREAL values and absurd
//! keypoint coordinates are typed errors naming the file.
//!
//! The long run behind the figures in BENCHMARKS.md:
//! `MOCAP_FUZZ_CASES=20000 cargo test --release -p mocap-data --test hostile -- --ignored --nocapture`.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use mocap_data::detections::parse_detections;
use mocap_data::format::{decode_image_bytes, openpose_json, parse_openpose, MAX_IMAGE_SIDE};
use mocap_data::mocap::bvh::Bvh;
use mocap_data::mocap::deepmimic;
use mocap_data::surreal::{gtflow_from, mat_f64, parse_mat, segm_from, SurrealClip, SurrealInfo};
use mocap_data::video::VideoFolder;
use mocap_data::DataError;
use mocap_types::mutate::{cases_from_env, fuzz, FuzzReport};
use mocap_types::FlowField;
use std::path::{Path, PathBuf};

fn data(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests").join(rel)
}

fn read(rel: &str) -> Vec<u8> {
    std::fs::read(data(rel)).unwrap()
}

/// A fresh folder per test (tests run in parallel).
fn temp(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-data-hostile-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

type Parser = Box<dyn Fn(&[u8]) -> bool>;

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The keypoint documents of the four supported detector formats, from the vtest fixture's
/// MediaPipe frame.
fn keypoint_documents() -> Vec<Vec<u8>> {
    let mp = read("fixtures/vtest_excerpt/keypoints/000000.json");
    let det = parse_detections(&text(&mp), Path::new("mp.json")).unwrap();
    let kp = &det[0].keypoints;
    // OpenPose BODY_25 (the first 25 points stand in for its joints: only the structure counts).
    let body25 =
        mocap_types::Keypoints2d::new(kp.points()[..25].to_vec(), kp.confidences()[..25].to_vec())
            .unwrap();
    let openpose = serde_json::to_vec(&openpose_json(&body25)).unwrap();
    let flat: Vec<String> = kp
        .points()
        .iter()
        .zip(kp.confidences())
        .take(17)
        .flat_map(|(p, c)| [p[0], p[1], *c].map(|x| format!("{x}")))
        .collect();
    let coco = format!(r#"[{{"image_id": 1, "keypoints": [{}], "score": 0.7}}]"#, flat.join(","));
    let pairs: Vec<String> =
        kp.points().iter().take(17).map(|p| format!("[{}, {}]", p[0], p[1])).collect();
    let scores: Vec<String> = kp.confidences().iter().take(17).map(|c| format!("{c}")).collect();
    let mmpose = format!(
        r#"{{"predictions": [[{{"keypoints": [{}], "keypoint_scores": [{}], "bbox": [[90, 40, 130, 110]]}}]]}}"#,
        pairs.join(", "),
        scores.join(", ")
    );
    vec![mp, openpose, coco.into_bytes(), mmpose.into_bytes()]
}

fn jpeg_of(png: &[u8]) -> Vec<u8> {
    let img = image::load_from_memory(png).unwrap().to_rgb8();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80).encode_image(&img).unwrap();
    out
}

fn flo_seed() -> Vec<u8> {
    let v: Vec<[f32; 2]> = (0..16 * 12).map(|i| [i as f32 * 0.1, -(i as f32) * 0.05]).collect();
    FlowField::new(16, 12, v).unwrap().encode_flo("seed.flo").unwrap()
}

fn bvh_head() -> Vec<u8> {
    // The hierarchy and the first frames (where the structure is), as the mocap tests use.
    let bvh = text(&read("data/motion/01_01_excerpt.bvh"));
    let head = &bvh[..bvh.len().min(12_000)];
    let cut = head.rfind('\n').unwrap();
    let frames = head[..cut].lines().count() - 187;
    head[..cut].replace("Frames: 300", &format!("Frames: {frames}")).into_bytes()
}

/// The fixture's `_info.mat` rewritten without compression (mutations then reach the arrays
/// instead of the zlib stream's checksum).
fn uncompressed_info() -> Vec<u8> {
    let names: Vec<String> = INFO_FIELDS.iter().map(|s| s.to_string()).collect();
    mat_bytes(&mat_arrays(&data("data/surreal/run0_c0001_info.mat"), &names))
}

/// `b` with the CRC of every complete PNG chunk recomputed.
fn repair_png(b: &[u8]) -> Vec<u8> {
    let mut b = b.to_vec();
    let mut at = 8;
    while at + 12 <= b.len() {
        let len = u32::from_be_bytes(b[at..at + 4].try_into().unwrap()) as usize;
        let Some(end) = (at + 8).checked_add(len).filter(|&e| e + 4 <= b.len()) else { break };
        let crc = crc32(&b[at + 4..end]);
        b[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        at = end + 4;
    }
    b
}

/// Every parser of the crate with its seed files.
fn targets() -> Vec<(&'static str, Vec<Vec<u8>>, Parser)> {
    let p = |s: &'static str| Path::new(s);
    vec![
        (
            "SURREAL _info.mat",
            vec![read("data/surreal/run0_c0001_info.mat"), uncompressed_info()],
            Box::new(move |b: &[u8]| {
                parse_mat(b, p("i.mat")).and_then(|m| SurrealInfo::from_mat(&m, p("i.mat"))).is_ok()
            }),
        ),
        (
            "SURREAL _segm.mat",
            vec![read("data/surreal/run0_c0001_segm.mat")],
            Box::new(move |b: &[u8]| {
                parse_mat(b, p("s.mat"))
                    .and_then(|m| (0..3).try_for_each(|t| segm_from(&m, p("s.mat"), t).map(drop)))
                    .is_ok()
            }),
        ),
        (
            "SURREAL _gtflow.mat",
            vec![read("data/surreal/run0_c0001_gtflow.mat")],
            Box::new(move |b: &[u8]| {
                parse_mat(b, p("g.mat"))
                    .and_then(|m| (0..3).try_for_each(|t| gtflow_from(&m, p("g.mat"), t).map(drop)))
                    .is_ok()
            }),
        ),
        (
            "keypoint JSON (MediaPipe, OpenPose, COCO, MMPose)",
            keypoint_documents(),
            Box::new(move |b: &[u8]| parse_detections(&text(b), p("k.json")).is_ok()),
        ),
        (
            "OpenPose JSON (parse_openpose)",
            vec![keypoint_documents().swap_remove(1)],
            Box::new(move |b: &[u8]| parse_openpose(&text(b), p("o.json")).is_ok()),
        ),
        (
            "PNG frames and masks",
            vec![
                read("fixtures/vtest_excerpt/frames/000000.png"),
                read("fixtures/vtest_excerpt/masks/000000.png"),
            ],
            // Checksums repaired after mutation, so the decoder looks past them.
            Box::new(move |b: &[u8]| {
                decode_image_bytes(&repair_png(b), p("f.png"), "RGB frame").is_ok()
            }),
        ),
        (
            "JPEG frames",
            vec![jpeg_of(&read("fixtures/vtest_excerpt/frames/000001.png"))],
            Box::new(move |b: &[u8]| decode_image_bytes(b, p("f.jpg"), "RGB frame").is_ok()),
        ),
        (
            ".flo flow",
            vec![flo_seed()],
            Box::new(move |b: &[u8]| FlowField::decode_flo(b, "f.flo").is_ok()),
        ),
        (
            "BVH",
            vec![bvh_head()],
            Box::new(move |b: &[u8]| Bvh::parse(&text(b), p("f.bvh")).is_ok()),
        ),
        (
            "DeepMimic JSON",
            vec![read("data/motion/humanoid3d_walk.txt"), read("data/motion/humanoid3d_jump.txt")],
            Box::new(move |b: &[u8]| deepmimic::parse(&text(b), p("f.txt"), "f").is_ok()),
        ),
    ]
}

fn run_all(cases: impl Fn(&str) -> usize, seed: u64) -> Vec<FuzzReport> {
    targets()
        .into_iter()
        .map(|(name, seeds, parse)| {
            for s in &seeds {
                assert!(parse(s), "{name}: a seed file must parse");
            }
            fuzz(name, &seeds, cases(name), seed, parse)
        })
        .collect()
}

fn assert_no_panics(reports: &[FuzzReport]) {
    for r in reports {
        println!("{}", r.line());
    }
    for r in reports {
        assert!(r.panics.is_empty(), "{}: first panic {:?}", r.line(), r.panics.first());
        assert!(r.rejected > 0, "{}: no mutant was rejected", r.line());
    }
}

/// Quick run (a few hundred mutants per parser; the slow decoders get fewer).
#[test]
fn mutated_files_never_panic() {
    let cases = |name: &str| if name.contains("PNG") || name.contains("JPEG") { 200 } else { 400 };
    assert_no_panics(&run_all(cases, 17));
}

#[test]
#[ignore = "long fuzz run for BENCHMARKS.md; MOCAP_FUZZ_CASES sets the cases per parser"]
fn mutated_files_never_panic_long() {
    let n = cases_from_env(20_000);
    assert_no_panics(&run_all(|_| n, 0xF0220));
}

// --- Claimed sizes ------------------------------------------------------------------------------

/// CRC-32 (PNG's), bit by bit: enough for a test.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 == 1 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// A real PNG whose header claims `w` x `h` (the IHDR checksum fixed, so only the size is
/// wrong).
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut b = read("fixtures/vtest_excerpt/masks/000000.png");
    assert_eq!(&b[12..16], b"IHDR");
    b[16..20].copy_from_slice(&w.to_be_bytes());
    b[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32(&b[12..29]);
    b[29..33].copy_from_slice(&crc.to_be_bytes());
    b
}

#[test]
fn images_claiming_huge_sizes_are_refused_before_decoding() {
    for (w, h) in
        [(100_000, 100_000), (MAX_IMAGE_SIDE + 1, 8), (u32::MAX, u32::MAX), (16_000, 16_000)]
    {
        let e = decode_image_bytes(&png_claiming(w, h), Path::new("big.png"), "mask").unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("big.png: mask image:"), "{w}x{h}: {msg}");
    }
    // The JPEG frame header (SOF0) claiming 65000 x 65000.
    let mut jpg = jpeg_of(&read("fixtures/vtest_excerpt/frames/000000.png"));
    let sof = jpg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
    jpg[sof + 5..sof + 7].copy_from_slice(&65000u16.to_be_bytes());
    jpg[sof + 7..sof + 9].copy_from_slice(&65000u16.to_be_bytes());
    let e = decode_image_bytes(&jpg, Path::new("big.jpg"), "RGB frame").unwrap_err();
    assert!(e.to_string().starts_with("big.jpg: RGB frame image:"), "{e}");
}

#[test]
fn flo_headers_claiming_huge_sizes_are_refused_without_allocating() {
    let header = |w: i32, h: i32| {
        let mut b = mocap_types::FLO_MAGIC.to_le_bytes().to_vec();
        b.extend(w.to_le_bytes());
        b.extend(h.to_le_bytes());
        b.extend([0u8; 64]);
        b
    };
    // 60000 x 60000 is within the side limit but claims 28.8 GB against a 76-byte file.
    for (w, h) in [(60_000, 60_000), (1 << 30, 1 << 30), (-5, 10), (0, 7), (i32::MAX, 1)] {
        let e = FlowField::decode_flo(&header(w, h), "big.flo").unwrap_err();
        assert!(e.to_string().contains("big.flo"), "{w}x{h}: {e}");
    }
}

// --- A minimal MATLAB v5 writer (uncompressed double arrays), for crafted SURREAL files -------

fn mat_element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    out.extend(ty.to_le_bytes());
    out.extend((data.len() as u32).to_le_bytes());
    out.extend(data);
    out.resize(out.len().next_multiple_of(8), 0);
}

fn write_mat(path: &Path, arrays: &[(String, Vec<usize>, Vec<f64>)]) {
    std::fs::write(path, mat_bytes(arrays)).unwrap();
}

fn mat_bytes(arrays: &[(String, Vec<usize>, Vec<f64>)]) -> Vec<u8> {
    let mut out =
        format!("{:<116}", "MATLAB 5.0 MAT-file, written by the mocap-data tests").into_bytes();
    out.extend([0u8; 8]);
    out.extend(0x0100u16.to_le_bytes());
    out.extend(b"IM");
    for (name, dims, values) in arrays {
        let mut sub = Vec::new();
        mat_element(&mut sub, 6, &[6u32.to_le_bytes(), 0u32.to_le_bytes()].concat()); // double
        let d: Vec<u8> = dims.iter().flat_map(|&x| (x as i32).to_le_bytes()).collect();
        mat_element(&mut sub, 5, &d);
        mat_element(&mut sub, 1, name.as_bytes());
        let v: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
        mat_element(&mut sub, 9, &v);
        out.extend(14u32.to_le_bytes());
        out.extend((sub.len() as u32).to_le_bytes());
        out.extend(sub);
    }
    out
}

/// Every array of a fixture `.mat` file, with dimensions (in file order of the names given).
fn mat_arrays(path: &Path, names: &[String]) -> Vec<(String, Vec<usize>, Vec<f64>)> {
    let mat = parse_mat(&std::fs::read(path).unwrap(), path).unwrap();
    names
        .iter()
        .map(|n| {
            let (dims, v) = mat_f64(&mat, path, n).unwrap();
            (n.clone(), dims, v)
        })
        .collect()
}

const INFO_FIELDS: [&str; 8] =
    ["pose", "shape", "joints2D", "joints3D", "camLoc", "zrot", "camDist", "gender"];

/// The SURREAL fixture clip copied into `dir` (as uncompressed MAT files written by
/// [`write_mat`]), with `edit` applied to the info arrays and `segm_scale` shrinking the
/// segmentation and flow arrays.
fn crafted_clip(
    dir: &Path,
    edit: impl Fn(&mut Vec<(String, Vec<usize>, Vec<f64>)>),
    half_segm: bool,
    half_flow: bool,
) -> PathBuf {
    let src = data("data/surreal");
    let names: Vec<String> = INFO_FIELDS.iter().map(|s| s.to_string()).collect();
    let mut info = mat_arrays(&src.join("run0_c0001_info.mat"), &names);
    edit(&mut info);
    let info_path = dir.join("run0_c0001_info.mat");
    write_mat(&info_path, &info);
    let halve = |a: &mut (String, Vec<usize>, Vec<f64>)| {
        let (h, w) = (a.1[0], a.1[1]);
        let planes = a.2.len() / (h * w);
        let (h2, w2) = (h / 2, w / 2);
        let mut v = Vec::new();
        for p in 0..planes {
            for c in 0..w2 {
                for r in 0..h2 {
                    v.push(a.2[p * h * w + r + h * c]);
                }
            }
        }
        a.1[0] = h2;
        a.1[1] = w2;
        a.2 = v;
    };
    for (suffix, prefix, half) in [("segm", "segm", half_segm), ("gtflow", "gtflow", half_flow)] {
        let names: Vec<String> = (1..=3).map(|t| format!("{prefix}_{t}")).collect();
        let mut arrays = mat_arrays(&src.join(format!("run0_c0001_{suffix}.mat")), &names);
        if half {
            arrays.iter_mut().for_each(halve);
        }
        write_mat(&dir.join(format!("run0_c0001_{suffix}.mat")), &arrays);
    }
    let frames = dir.join("run0_c0001");
    std::fs::create_dir_all(&frames).unwrap();
    for t in 0..3 {
        let f = format!("{t:06}.png");
        std::fs::copy(src.join("run0_c0001").join(&f), frames.join(&f)).unwrap();
    }
    info_path
}

fn field_error(e: &DataError) -> (&Path, &str, &str) {
    match e {
        DataError::Field { path, field, message } => (path, field, message),
        other => panic!("expected a field error, got {other:?}"),
    }
}

#[test]
fn the_crafted_clip_reads_like_the_fixture() {
    let dir = temp("crafted");
    let info = crafted_clip(&dir, |_| {}, false, false);
    let clip = SurrealClip::open(&info).unwrap();
    let fixture = SurrealClip::open(&data("data/surreal/run0_c0001_info.mat")).unwrap();
    assert_eq!(clip.info.pose, fixture.info.pose);
    for t in 0..3 {
        assert_eq!(clip.frame(t).unwrap().flow, fixture.frame(t).unwrap().flow);
    }
}

/// Probe 3: a half-size `_segm.mat` or `_gtflow.mat` beside full-size frames.
#[test]
fn surreal_evidence_of_another_size_than_the_frames_is_an_error() {
    for (half_segm, half_flow, file, field) in [
        (true, false, "run0_c0001_segm.mat", "segm_1"),
        (false, true, "run0_c0001_gtflow.mat", "gtflow_1"),
    ] {
        let dir = temp(&format!("half-{half_segm}"));
        let info = crafted_clip(&dir, |_| {}, half_segm, half_flow);
        let clip = SurrealClip::open(&info).unwrap();
        let e = clip.frame(0).unwrap_err();
        let (path, f, message) = field_error(&e);
        assert_eq!(path, dir.join(file));
        assert_eq!(f, field);
        assert!(message.contains("160x120") && message.contains("320x240"), "{message}");
        assert!(message.contains("000000.png"), "names the frame: {message}");
    }
}

/// Probe 7 and 11: a pose of 1e30 is out of range; bad `camLoc` / `zrot` are reported under
/// their own field, not `pose`.
#[test]
fn surreal_values_out_of_range_are_errors_at_their_field() {
    for (field, value) in [
        ("pose", 1e30),
        ("zrot", 1e30),
        ("camLoc", f64::INFINITY),
        ("shape", -1e20),
        ("joints3D", 1e300),
    ] {
        let dir = temp(&format!("range-{field}"));
        let info = crafted_clip(
            &dir,
            |arrays| {
                let a = arrays.iter_mut().find(|a| a.0 == field).unwrap();
                let last = a.2.len() - 1;
                a.2[last] = value;
            },
            false,
            false,
        );
        let e = SurrealInfo::read(&info).unwrap_err();
        let (path, f, message) = field_error(&e);
        assert_eq!((path, f), (info.as_path(), field), "{e}");
        assert!(message.contains("outside the accepted range"), "{message}");
    }
}

// --- Video folders --------------------------------------------------------------------------------

/// The vtest fixture (4 frames, masks, keypoints) copied into a fresh folder.
fn video_copy(test: &str) -> PathBuf {
    let src = data("fixtures/vtest_excerpt");
    let dir = temp(test);
    for sub in ["frames", "keypoints", "masks"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
        for e in std::fs::read_dir(src.join(sub)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, dir.join(sub).join(p.file_name().unwrap())).unwrap();
        }
    }
    dir
}

/// Probe 2: corrupt `.flo` files (wrong magic, truncated, giant or negative sizes) are typed
/// errors naming the file, not silently dropped flow.
#[test]
fn corrupt_flow_files_are_errors_naming_the_file() {
    let good = FlowField::zeros(192, 144).unwrap().encode_flo("x.flo").unwrap();
    let mut giant = good.clone();
    giant[4..8].copy_from_slice(&(1i32 << 30).to_le_bytes());
    let mut negative = good.clone();
    negative[8..12].copy_from_slice(&(-144i32).to_le_bytes());
    let cases: [(&str, Vec<u8>); 4] = [
        ("magic", b"NOPE".iter().chain(&good[4..]).copied().collect()),
        ("truncated", good[..good.len() / 2].to_vec()),
        ("giant", giant),
        ("negative", negative),
    ];
    for (name, bytes) in cases {
        let dir = video_copy(&format!("flo-{name}"));
        std::fs::create_dir_all(dir.join("flow")).unwrap();
        for t in 0..3 {
            std::fs::write(dir.join("flow").join(format!("{t:06}.flo")), &bytes).unwrap();
        }
        let v = VideoFolder::open(&dir).unwrap();
        assert!(v.flow.is_complete(), "{name}");
        let e = v.flow(0).unwrap_err();
        assert!(e.to_string().contains("000000.flo"), "{name}: {e}");
    }
}

/// Probe 2: a corrupt mask file is an error naming it (silhouettes come from the files when
/// every frame has one).
#[test]
fn corrupt_mask_files_are_errors_naming_the_file() {
    let dir = video_copy("mask-corrupt");
    let m = dir.join("masks/000002.png");
    let bytes = std::fs::read(&m).unwrap();
    std::fs::write(&m, &bytes[..bytes.len() / 3]).unwrap();
    let v = VideoFolder::open(&dir).unwrap();
    let e = v.silhouettes(&Default::default()).unwrap_err();
    assert!(e.to_string().contains("000002.png"), "{e}");
}

/// Probe 3: a half-size mask or `.flo` beside a frame, and frames of different sizes.
#[test]
fn evidence_of_another_size_than_its_frame_is_an_error_naming_both() {
    let dir = video_copy("mask-half");
    let half = image::GrayImage::new(96, 72);
    half.save(dir.join("masks/000001.png")).unwrap();
    let v = VideoFolder::open(&dir).unwrap();
    let e = v.silhouettes(&Default::default()).unwrap_err();
    let (path, field, message) = field_error(&e);
    assert_eq!((path, field), (dir.join("masks/000001.png").as_path(), "size"));
    assert!(message.contains("96x72") && message.contains("192x144"), "{message}");
    assert!(message.contains("frames/000001.png"), "{message}");

    let dir = video_copy("flo-half");
    std::fs::create_dir_all(dir.join("flow")).unwrap();
    for t in 0..3 {
        let (w, h) = if t == 1 { (96, 72) } else { (192, 144) };
        FlowField::zeros(w, h)
            .unwrap()
            .write_flo(dir.join("flow").join(format!("{t:06}.flo")))
            .unwrap();
    }
    let v = VideoFolder::open(&dir).unwrap();
    assert!(v.flow(0).is_ok());
    let e = v.flow(1).unwrap_err();
    let (path, field, message) = field_error(&e);
    assert_eq!((path, field), (dir.join("flow/000001.flo").as_path(), "size"));
    assert!(message.contains("96x72") && message.contains("192x144"), "{message}");

    let dir = video_copy("frame-half");
    image::RgbImage::new(96, 72).save(dir.join("frames/000003.png")).unwrap();
    let e = VideoFolder::open(&dir).unwrap().all_frames().unwrap_err();
    assert!(e.to_string().contains("000003.png") && e.to_string().contains("96x72"), "{e}");
}

/// Probe 11: a keypoint coordinate beyond f32 (or a million pixels) is an error naming the
/// file and the field, not a crop of infinite side later.
#[test]
fn absurd_keypoint_coordinates_are_errors_naming_the_file() {
    let docs = keypoint_documents();
    for (k, doc) in docs.iter().enumerate() {
        let t = text(doc);
        // The first coordinate of the first person in each format.
        let (prefix, bad) = match k {
            0 => ("\"keypoints\": [", "1e39, "),
            1 => ("\"pose_keypoints_2d\":[", "-1e300,"),
            2 => ("\"keypoints\": [", "3e6,"),
            _ => ("\"keypoints\": [[", "1e39, "),
        };
        let at = t.find(prefix).unwrap_or_else(|| panic!("{k}: {t}")) + prefix.len();
        let end = at + t[at..].find(',').unwrap() + 1;
        let broken = format!("{}{}{}", &t[..at], bad.trim_end_matches(' '), &t[end..]);
        let e = parse_detections(&broken, Path::new("frame_7.json")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("frame_7.json: field `"), "{k}: {msg}");
        assert!(msg.contains("outside ±1000000 pixels"), "{k}: {msg}");
        if k == 1 {
            let e = parse_openpose(&broken, Path::new("op.json")).unwrap_err();
            assert!(e.to_string().contains("people[0].pose_keypoints_2d[0]"), "{e}");
        }
    }
}

/// A `.mat` zlib bomb (a few hundred kB inflating to 300 MB of zeros) is refused before the
/// parser inflates it.
#[test]
fn a_compressed_mat_array_expanding_beyond_the_limit_is_refused() {
    use std::io::Write;
    let n_values: usize = 300 << 17; // 300 MiB of doubles
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
    let mut tag = Vec::new();
    tag.extend(14u32.to_le_bytes());
    tag.extend(((8 * n_values + 64) as u32).to_le_bytes());
    z.write_all(&tag).unwrap();
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..(8 * n_values) >> 20 {
        z.write_all(&zeros).unwrap();
    }
    let body = z.finish().unwrap();
    assert!(body.len() < 2 << 20, "{} bytes compressed", body.len());
    let mut file = mat_bytes(&[]);
    file.extend(15u32.to_le_bytes());
    file.extend((body.len() as u32).to_le_bytes());
    file.extend(body);
    let e = parse_mat(&file, Path::new("bomb_info.mat")).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.starts_with("bomb_info.mat: field `file`:") && msg.contains("expands beyond"),
        "{msg}"
    );
}
