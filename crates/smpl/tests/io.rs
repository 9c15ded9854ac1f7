//! Loading and saving SMPL model files: every supported variant, round trips, and typed errors
//! (never a panic) on bad files. Bad files are generated at run time in a temporary folder.

// Test helpers outside `#[test]` functions unwrap too (clippy's allow-unwrap-in-tests covers
// only the test functions themselves).
#![allow(clippy::unwrap_used)]

use mocap_smpl::{BodyModel, LoadOptions, ModelData, SmplError, SMPL_PARENTS};
use mocap_types::mutate::{self, FuzzReport};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

fn data_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

/// A fresh, unique temporary folder for one test (removed when dropped).
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("mocap-smpl-io-{}-{tag}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn file(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

// ---------- a minimal .npy / .npz writer for building test files ----------

fn npy(descr: &str, fortran: bool, shape: &[usize], payload: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text =
        if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let fo = if fortran { "True" } else { "False" };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': {fo}, 'shape': {shape_text}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(payload);
    out
}

fn write_npz(path: &Path, members: &[(String, Vec<u8>)], deflate: bool) {
    let file = std::fs::File::create(path).unwrap();
    let mut zip = zip::ZipWriter::new(file);
    let method =
        if deflate { zip::CompressionMethod::Deflated } else { zip::CompressionMethod::Stored };
    let options = zip::write::SimpleFileOptions::default().compression_method(method);
    for (name, bytes) in members {
        zip.start_file(name.as_str(), options).unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap();
}

/// The members of an `.npz` as (name, bytes).
fn read_members(path: &Path) -> Vec<(String, Vec<u8>)> {
    let mut zip = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    (0..zip.len())
        .map(|i| {
            let mut e = zip.by_index(i).unwrap();
            let mut buf = Vec::new();
            e.read_to_end(&mut buf).unwrap();
            (e.name().to_string(), buf)
        })
        .collect()
}

/// The arrays of the small model as f64 / i64 values with shapes (decoded by hand: every member
/// of that file has a 128-byte v1 header and 8-byte or 4-byte elements).
struct Arrays(Vec<(String, Vec<usize>, Vec<f64>)>);

fn small_arrays() -> Arrays {
    let m = BodyModel::from_npz(data_path("small_model.npz")).unwrap();
    let d = m.data().clone();
    let v = d.num_vertices();
    let to64 = |x: &[f32]| x.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
    let mut kt = vec![0.0; 48];
    for k in 0..24 {
        kt[k] = if k == 0 { 4294967295.0 } else { f64::from(d.parents[k]) };
        kt[24 + k] = k as f64;
    }
    Arrays(vec![
        ("v_template".into(), vec![v, 3], to64(&d.v_template)),
        ("shapedirs".into(), vec![v, 3, d.num_betas], to64(&d.shapedirs)),
        ("posedirs".into(), vec![v, 3, 207], to64(&d.posedirs)),
        ("J_regressor".into(), vec![24, v], to64(&d.j_regressor)),
        ("weights".into(), vec![v, 24], to64(&d.weights)),
        ("kintree_table".into(), vec![2, 24], kt),
        (
            "f".into(),
            vec![d.faces.len(), 3],
            d.faces.iter().flatten().map(|&i| f64::from(i)).collect(),
        ),
    ])
}

/// Encodes values with a numpy type string (`<f4`, `>f8`, `<i4`, `|u1`, ...).
fn encode(descr: &str, values: &[f64]) -> Vec<u8> {
    let big = descr.starts_with('>');
    let mut out = Vec::new();
    for &x in values {
        let mut b: Vec<u8> = match &descr[1..] {
            "f4" => (x as f32).to_le_bytes().to_vec(),
            "f8" => x.to_le_bytes().to_vec(),
            "i1" => (x as i8).to_le_bytes().to_vec(),
            "i2" => (x as i16).to_le_bytes().to_vec(),
            "i4" => (x as i64 as i32).to_le_bytes().to_vec(),
            "i8" => (x as i64).to_le_bytes().to_vec(),
            "u1" => (x as u8).to_le_bytes().to_vec(),
            "u2" => (x as u16).to_le_bytes().to_vec(),
            "u4" => (x as u32).to_le_bytes().to_vec(),
            "u8" => (x as u64).to_le_bytes().to_vec(),
            other => panic!("test encoder: {other}"),
        };
        if big {
            b.reverse();
        }
        out.extend(b);
    }
    out
}

impl Arrays {
    fn get(&self, key: &str) -> (&[usize], &[f64]) {
        let (_, s, v) = self.0.iter().find(|(k, _, _)| k == key).unwrap();
        (s, v)
    }
    /// Members with a chosen dtype for floats and for the index arrays.
    fn members(&self, float: &str, index: &str) -> Vec<(String, Vec<u8>)> {
        self.0
            .iter()
            .map(|(k, s, v)| {
                let descr = if k == "f" || k == "kintree_table" { index } else { float };
                let mut v = v.clone();
                if k == "kintree_table" && !index.contains('u') && !index.ends_with('8') {
                    v[0] = -1.0; // 4294967295 does not fit a narrow signed type
                }
                if k == "kintree_table" && matches!(index, "<u1" | "<u2" | ">u2") {
                    v[0] = 0.0;
                }
                (format!("{k}.npy"), npy(descr, false, s, &encode(descr, &v)))
            })
            .collect()
    }
}

fn replace(members: &mut [(String, Vec<u8>)], key: &str, bytes: Vec<u8>) {
    let m = members.iter_mut().find(|(n, _)| n == &format!("{key}.npy")).unwrap();
    m.1 = bytes;
}

fn small() -> BodyModel {
    BodyModel::from_npz(data_path("small_model.npz")).unwrap()
}

// ---------- loading the shipped files ----------

#[test]
fn small_npz_loads_with_expected_content() {
    let m = small();
    let d = m.data();
    assert_eq!(m.num_vertices(), 298);
    assert_eq!(m.faces().len(), 592);
    assert_eq!(m.num_betas(), 10);
    assert_eq!(d.parents, SMPL_PARENTS);
    // Values checked against numpy (float64 in the file, float32-representable).
    assert_eq!(d.v_template[0].to_bits(), 3131089263);
    assert_eq!(d.v_template[..3], [-0.001_225_514_2_f32, -0.059_289_8, -0.001_060_795_9]);
    assert_eq!(d.shapedirs[(5 * 3 + 1) * 10 + 7], 0.000_868_610_63);
    assert_eq!(d.posedirs[(297 * 3 + 2) * 207 + 206].to_bits(), 0x8000_0000); // -0.0
    assert_eq!(d.faces[0], [0, 2, 1]);
    assert_eq!(d.faces[591], [297, 296, 289]);
    for row in d.j_regressor.chunks(298) {
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }
}

#[test]
fn full_npz_deflated_loads() {
    let m = BodyModel::load(data_path("full_model.npz")).unwrap();
    assert_eq!(m.num_vertices(), 6890);
    assert_eq!(m.faces().len(), 13776);
    assert_eq!(m.data().parents, SMPL_PARENTS);
}

// ---------- variants: dtypes, byte order, compression, layout ----------

#[test]
fn every_float_and_index_dtype_gives_the_same_model() {
    let want = small();
    let arrays = small_arrays();
    let dir = TempDir::new("dtypes");
    let cases = [
        ("<f4", "<u4", false),
        ("<f8", "<i8", true),
        (">f8", ">i4", false),
        (">f4", ">u8", true),
        ("<f8", "<i2", false),
        ("<f8", "<u2", false),
        ("<f8", "<f4", false), // float-typed index arrays (integral values)
        ("<f4", ">f8", true),
    ];
    for (i, (float, index, deflate)) in cases.into_iter().enumerate() {
        let path = dir.file(&format!("m{i}.npz"));
        write_npz(&path, &arrays.members(float, index), deflate);
        let got = BodyModel::from_npz(&path).unwrap_or_else(|e| panic!("{float} {index}: {e}"));
        assert_eq!(got.data(), want.data(), "{float} {index} deflate={deflate}");
    }
}

#[test]
fn fortran_order_and_extra_keys_are_handled() {
    let want = small();
    let arrays = small_arrays();
    let dir = TempDir::new("fortran");
    let mut members = arrays.members("<f8", "<i8");
    // shapedirs in Fortran order: element (v, c, l) at v + V*c + 3V*l.
    let (shape, values) = arrays.get("shapedirs");
    let (nv, nc, nl) = (shape[0], shape[1], shape[2]);
    let mut f = vec![0.0; values.len()];
    for v in 0..nv {
        for c in 0..nc {
            for l in 0..nl {
                f[v + nv * c + nv * nc * l] = values[(v * nc + c) * nl + l];
            }
        }
    }
    replace(&mut members, "shapedirs", npy("<f8", true, shape, &encode("<f8", &f)));
    members.push(("J.npy".into(), npy("<f8", false, &[24, 3], &encode("<f8", &[0.5; 72]))));
    members.push(("bs_style.npy".into(), npy("<U3", false, &[], b"l\0\0\0b\0\0\0s\0\0\0")));
    let path = dir.file("fortran.npz");
    write_npz(&path, &members, false);
    assert_eq!(BodyModel::from_npz(&path).unwrap().data(), want.data());
}

#[test]
fn num_betas_option_and_default_cap_at_ten() {
    let arrays = small_arrays();
    let dir = TempDir::new("betas");
    let (shape, values) = arrays.get("shapedirs");
    let (nv, nb) = (shape[0], shape[2]);
    // 16 components: the first 10 are the file's, the rest new.
    let mut wide = Vec::new();
    for row in values.chunks(nb) {
        wide.extend_from_slice(row);
        wide.extend((0..6).map(|i| 0.001 * f64::from(i as u8)));
    }
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "shapedirs", npy("<f8", false, &[nv, 3, 16], &encode("<f8", &wide)));
    let path = dir.file("wide.npz");
    write_npz(&path, &members, false);

    let default = BodyModel::from_npz(&path).unwrap();
    assert_eq!(default.num_betas(), 10);
    assert_eq!(default.data(), small().data());

    let all = BodyModel::from_npz_with(&path, &LoadOptions { num_betas: Some(16) }).unwrap();
    assert_eq!(all.num_betas(), 16);
    assert_eq!(all.data().shapedirs[10..16], [0.0, 0.001, 0.002, 0.003, 0.004, 0.005]);

    let four = BodyModel::load_with(&path, &LoadOptions { num_betas: Some(4) }).unwrap();
    assert_eq!(four.num_betas(), 4);
    assert_eq!(four.data().shapedirs[..4], small().data().shapedirs[..4]);
    assert_eq!(four.data().shapedirs[4..8], small().data().shapedirs[10..14]);

    let err = BodyModel::from_npz_with(&path, &LoadOptions { num_betas: Some(17) }).unwrap_err();
    assert!(matches!(&err, SmplError::BadArray { key, .. } if key == "shapedirs"), "{err}");
}

// ---------- saving ----------

#[test]
fn save_npz_round_trips_bit_exactly() {
    let dir = TempDir::new("save");
    for model in [small(), BodyModel::from_npz(data_path("full_model.npz")).unwrap()] {
        let path = dir.file("saved.npz");
        model.save_npz(&path).unwrap();
        let back = BodyModel::from_npz(&path).unwrap();
        let (a, b): (&ModelData, &ModelData) = (model.data(), back.data());
        assert_eq!(a.faces, b.faces);
        assert_eq!(a.parents, b.parents);
        for (x, y) in [
            (&a.v_template, &b.v_template),
            (&a.shapedirs, &b.shapedirs),
            (&a.posedirs, &b.posedirs),
            (&a.j_regressor, &b.j_regressor),
            (&a.weights, &b.weights),
        ] {
            assert!(x.iter().zip(y.iter()).all(|(p, q)| p.to_bits() == q.to_bits()));
            assert_eq!(x.len(), y.len());
        }
        // No temporary file is left behind.
        let names: Vec<_> =
            std::fs::read_dir(&dir.0).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("saved.npz")]);
    }
}

#[test]
fn save_npz_into_missing_folder_is_an_io_error() {
    let dir = TempDir::new("savefail");
    let err = small().save_npz(dir.file("no/such/folder/m.npz")).unwrap_err();
    assert!(matches!(err, SmplError::Io { .. }), "{err}");
}

// ---------- dispatch ----------

#[test]
fn load_dispatches_on_extension() {
    assert_eq!(BodyModel::load(data_path("small_model.npz")).unwrap().data(), small().data());
    let err = BodyModel::load(data_path("vectors.json")).unwrap_err();
    assert!(matches!(&err, SmplError::Format { .. }), "{err}");
    assert!(err.to_string().contains(".npz") && err.to_string().contains("vectors.json"), "{err}");
    let err = BodyModel::load("/definitely/not/here/model.npz").unwrap_err();
    assert!(matches!(err, SmplError::Io { .. }));
}

// ---------- bad files ----------

/// Asserts that `err` is a `BadArray` for `key` whose message contains `needle`.
fn assert_bad(err: &SmplError, key_want: &str, needle: &str, path: &Path) {
    match err {
        SmplError::BadArray { source_name, key, message } => {
            assert_eq!(key, key_want, "{err}");
            assert!(message.contains(needle), "`{needle}` not in: {err}");
            assert!(source_name.contains(&*path.file_name().unwrap().to_string_lossy()), "{err}");
        }
        other => panic!("expected BadArray for {key_want}, got {other:?}"),
    }
}

#[test]
fn missing_key_is_named() {
    let dir = TempDir::new("missing");
    let mut members = small_arrays().members("<f8", "<i8");
    members.retain(|(n, _)| n != "posedirs.npy");
    let path = dir.file("missing.npz");
    write_npz(&path, &members, false);
    let err = BodyModel::from_npz(&path).unwrap_err();
    match &err {
        SmplError::MissingKey { path: p, key } => {
            assert_eq!(key, "posedirs");
            assert_eq!(p, &path);
        }
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains("posedirs"));
}

#[test]
fn wrong_shapes_are_named() {
    let arrays = small_arrays();
    let dir = TempDir::new("shape");
    let path = dir.file("shape.npz");
    // shapedirs for the wrong number of vertices.
    let mut members = arrays.members("<f8", "<i8");
    replace(
        &mut members,
        "shapedirs",
        npy("<f8", false, &[297, 3, 10], &encode("<f8", &vec![0.0; 297 * 30])),
    );
    write_npz(&path, &members, false);
    assert_bad(
        &BodyModel::from_npz(&path).unwrap_err(),
        "shapedirs",
        "(298, 3, NB), got (297, 3, 10)",
        &path,
    );
    // J_regressor transposed.
    let mut members = arrays.members("<f8", "<i8");
    replace(
        &mut members,
        "J_regressor",
        npy("<f8", false, &[298, 24], &encode("<f8", &vec![0.0; 298 * 24])),
    );
    write_npz(&path, &members, false);
    assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "J_regressor", "(24, 298)", &path);
    // faces with 4 columns.
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "f", npy("<u4", false, &[2, 4], &encode("<u4", &[0.0; 8])));
    write_npz(&path, &members, false);
    assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "f", "(F, 3)", &path);
}

#[test]
fn nan_values_are_named() {
    let arrays = small_arrays();
    let dir = TempDir::new("nan");
    let path = dir.file("nan.npz");
    let (shape, values) = arrays.get("weights");
    let mut w = values.to_vec();
    w[100] = f64::NAN;
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "weights", npy("<f8", false, shape, &encode("<f8", &w)));
    write_npz(&path, &members, false);
    assert_bad(
        &BodyModel::from_npz(&path).unwrap_err(),
        "weights",
        "value 100 is not finite",
        &path,
    );
}

#[test]
fn wrong_dtypes_are_named() {
    let arrays = small_arrays();
    let dir = TempDir::new("dtype");
    let path = dir.file("dtype.npz");
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "v_template", npy("<c16", false, &[298, 3], &vec![0u8; 298 * 3 * 16]));
    write_npz(&path, &members, false);
    assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "v_template", "complex", &path);
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "f", npy("<U1", false, &[592, 3], &vec![0u8; 592 * 3 * 4]));
    write_npz(&path, &members, false);
    assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "f", "string", &path);
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "weights", npy("|O", false, &[298, 24], b"\x80\x02N."));
    write_npz(&path, &members, false);
    assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "weights", "found None", &path);
    // An object member whose pickle is garbage.
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "weights", npy("|O", false, &[], b"\x80\x02\xff"));
    write_npz(&path, &members, false);
    assert_bad(
        &BodyModel::from_npz(&path).unwrap_err(),
        "weights",
        "pickled data is invalid",
        &path,
    );
}

#[test]
fn bad_indices_are_named() {
    let arrays = small_arrays();
    let dir = TempDir::new("faces");
    let path = dir.file("faces.npz");
    let (shape, values) = arrays.get("f");
    for bad in [298.0, -1.0, 1e12] {
        let mut f = values.to_vec();
        f[7] = bad;
        let mut members = arrays.members("<f8", "<i8");
        replace(&mut members, "f", npy("<i8", false, shape, &encode("<i8", &f)));
        write_npz(&path, &members, false);
        assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "f", "face 2", &path);
    }
    let mut f = values.to_vec();
    f[7] = 1.5;
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "f", npy("<f8", false, shape, &encode("<f8", &f)));
    write_npz(&path, &members, false);
    assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "f", "not an integer", &path);
    // A parent that does not precede its child.
    let (shape, values) = arrays.get("kintree_table");
    let mut kt = values.to_vec();
    kt[5] = 7.0;
    let mut members = arrays.members("<f8", "<i8");
    replace(&mut members, "kintree_table", npy("<i8", false, shape, &encode("<i8", &kt)));
    write_npz(&path, &members, false);
    assert_bad(
        &BodyModel::from_npz(&path).unwrap_err(),
        "kintree_table",
        "joint 5 has parent 7",
        &path,
    );
}

#[test]
fn truncated_and_non_zip_files_are_format_errors() {
    let dir = TempDir::new("trunc");
    let bytes = std::fs::read(data_path("small_model.npz")).unwrap();
    for cut in [0, 10, 1000, bytes.len() / 2, bytes.len() - 30] {
        let path = dir.file("cut.npz");
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let err = BodyModel::from_npz(&path).unwrap_err();
        assert!(
            matches!(&err, SmplError::Format { path: p, .. } if p == &path),
            "cut {cut}: {err:?}"
        );
    }
    let path = dir.file("text.npz");
    std::fs::write(&path, "this is not a zip archive").unwrap();
    let err = BodyModel::from_npz(&path).unwrap_err();
    assert!(err.to_string().contains("not a valid .npz"), "{err}");
    // A member whose .npy payload is cut short.
    let mut members = read_members(&data_path("small_model.npz"));
    let m = members.iter_mut().find(|(n, _)| n == "weights.npy").unwrap();
    m.1.truncate(m.1.len() - 8);
    let path = dir.file("short.npz");
    write_npz(&path, &members, true);
    assert_bad(&BodyModel::from_npz(&path).unwrap_err(), "weights", "truncated", &path);
}

/// Mutants of `original` (the shared mutator of the workspace's hostile-input tests: bit flips,
/// truncations, splices, huge claimed sizes), loaded through `BodyModel::load`; nothing may
/// panic, and most mutants must be detected (a flip inside a float payload legitimately loads).
fn fuzz(original: &[u8], name: &str, iterations: usize, seed: u64) -> FuzzReport {
    let dir = TempDir::new("fuzz");
    let path = dir.file(name);
    let report = mutate::fuzz(name, &[original.to_vec()], iterations, seed, |bytes| {
        std::fs::write(&path, bytes).unwrap();
        BodyModel::load(&path).is_ok()
    });
    println!("{}", report.line());
    assert!(report.panics.is_empty(), "{}: {:?}", report.line(), report.panics.first());
    assert!(report.rejected > 0, "{}", report.line());
    report
}

#[test]
fn fuzz_npz_quick() {
    fuzz(
        &std::fs::read(data_path("small_model.npz")).unwrap(),
        "f.npz",
        100,
        0x9E37_79B9_7F4A_7C15,
    );
}

#[test]
#[ignore = "long fuzz run; run by hand with --ignored --release"]
fn fuzz_npz_long() {
    let n = mutate::cases_from_env(5000);
    fuzz(&std::fs::read(data_path("small_model.npz")).unwrap(), "f.npz", n, 12345);
}

// ---------- pickles ----------

#[test]
fn small_pkl_equals_small_npz() {
    let pkl = BodyModel::from_pkl(data_path("small_model.pkl")).unwrap();
    assert_eq!(pkl.data(), small().data());
    assert_eq!(BodyModel::load(data_path("small_model.pkl")).unwrap().data(), small().data());
}

fn pickle_path(name: &str) -> PathBuf {
    data_path("pickle").join(name)
}

#[test]
fn every_pickle_flavour_gives_the_npz_model() {
    // Written by scripts/make_pickle_fixtures.py: the same tiny model (4 vertices, 3 betas).
    let want = BodyModel::from_npz(pickle_path("tiny.npz")).unwrap();
    assert_eq!(want.num_betas(), 3);
    for name in
        ["tiny_p0", "tiny_p1", "tiny_p2", "tiny_p3", "tiny_p4", "tiny_p5", "tiny_py2", "tiny_odd"]
    {
        let got = BodyModel::load(pickle_path(&format!("{name}.pkl")))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(got.data(), want.data(), "{name}");
    }
}

#[test]
fn npz_with_a_pickled_sparse_j_regressor_loads() {
    // np.savez of the .pkl dict: J_regressor is a 0-d object array holding a csc_matrix.
    let want = BodyModel::from_npz(pickle_path("tiny.npz")).unwrap();
    let got = BodyModel::from_npz(pickle_path("tiny_sparse_jreg.npz")).unwrap();
    assert_eq!(got.data(), want.data());
}

#[test]
fn chumpy_pickles_give_the_npz_model() {
    // The SMPL 1.0 layout (v_template, shapedirs, weights, J as chumpy.ch.Ch; csc J_regressor),
    // as Python 2 wrote it, as Python 3 + numpy 2 re-save it, and with protocol 1.
    let want = BodyModel::from_npz(pickle_path("tiny.npz")).unwrap();
    for name in ["tiny_chumpy", "tiny_chumpy_py3", "tiny_chumpy_p1"] {
        let got = BodyModel::load(pickle_path(&format!("{name}.pkl")))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(got.data(), want.data(), "{name}");
    }
}

#[test]
fn chumpy_small_model_gives_the_npz_vertices() {
    // The 298-vertex reference model as an SMPL 1.0 chumpy pickle: same data, same vertices
    // (tests/reference.rs checks them against smplx).
    let want = small();
    let got = BodyModel::load(pickle_path("small_chumpy.pkl")).unwrap();
    assert_eq!(got.data(), want.data());
    let mut ws = mocap_smpl::Workspace::new();
    let betas: Vec<f32> = (0..10).map(|i| 0.3 * (i as f32 - 4.5)).collect();
    let pose: Vec<f32> = (0..72).map(|i| 0.2 * ((i as f32) * 0.7).sin()).collect();
    let input = mocap_smpl::ForwardInput::new(1, &betas, mocap_smpl::Pose::Full(&pose));
    let a = want.forward(&input, &mut ws).unwrap().vertices.to_vec();
    let b = got.forward(&input, &mut ws).unwrap().vertices.to_vec();
    assert_eq!(a, b);
}

#[test]
fn chumpy_pickle_converts_to_an_npz() {
    // What `convert_model IN.pkl OUT.npz` does.
    let dir = TempDir::new("chumpyconv");
    let out = dir.file("small.npz");
    let model = BodyModel::load(pickle_path("small_chumpy.pkl")).unwrap();
    model.save_npz(&out).unwrap();
    assert_eq!(BodyModel::load(&out).unwrap().data(), small().data());
}

#[test]
fn derived_chumpy_expression_is_a_typed_error() {
    let path = pickle_path("tiny_chumpy_derived.pkl");
    let err = BodyModel::load(&path).unwrap_err();
    match &err {
        SmplError::ChumpyExpression { source_name, key, class, terms } => {
            assert!(source_name.ends_with("tiny_chumpy_derived.pkl"), "{err}");
            assert_eq!(key, "v_template");
            assert_eq!(class, "chumpy.ch_ops.add");
            assert_eq!(terms, &["a", "b"]);
        }
        other => panic!("expected ChumpyExpression, got {other:?}"),
    }
    let text = err.to_string();
    assert!(text.contains("`v_template`") && text.contains("chumpy.ch_ops.add of a, b"), "{text}");
}

#[test]
fn bad_pickles_are_typed_errors() {
    let dir = TempDir::new("badpkl");
    let bytes = std::fs::read(data_path("small_model.pkl")).unwrap();
    for cut in [0, 1, 2, 100, bytes.len() / 3, bytes.len() - 1] {
        let path = dir.file("cut.pkl");
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let err = BodyModel::from_pkl(&path).unwrap_err();
        assert!(
            matches!(&err, SmplError::Format { path: p, message } if p == &path && message.contains("truncated")),
            "cut {cut}: {err}"
        );
    }
    // Not a pickle at all.
    let path = dir.file("text.pkl");
    std::fs::write(&path, "v_template = [1, 2, 3]\n").unwrap();
    assert!(matches!(BodyModel::from_pkl(&path).unwrap_err(), SmplError::Format { .. }));
    // A pickle of something other than a dict.
    std::fs::write(&path, b"\x80\x02K\x05.").unwrap();
    let err = BodyModel::from_pkl(&path).unwrap_err();
    assert!(err.to_string().contains("not a dict"), "{err}");
    // A dict without the arrays: {'v_template': 1.5}
    std::fs::write(
        &path,
        b"\x80\x02}q\x00X\x0a\x00\x00\x00v_templateq\x01G?\xf8\x00\x00\x00\x00\x00\x00s.",
    )
    .unwrap();
    assert_bad(
        &BodyModel::from_pkl(&path).unwrap_err(),
        "v_template",
        "expected a numpy array, found a float",
        &path,
    );
    // An unknown class where an array should be: opaque, never executed.
    std::fs::write(
        &path,
        b"\x80\x02}X\x0a\x00\x00\x00v_templatecos\nsystem\nX\x02\x00\x00\x00lsq\x00\x85Rs.",
    )
    .unwrap();
    assert_bad(&BodyModel::from_pkl(&path).unwrap_err(), "v_template", "os.system", &path);
    // A dict missing a key.
    std::fs::write(&path, b"\x80\x02}X\x03\x00\x00\x00fooK\x01s.").unwrap();
    assert!(
        matches!(BodyModel::from_pkl(&path).unwrap_err(), SmplError::MissingKey { key, .. } if key == "v_template")
    );
}

#[test]
fn fuzz_pkl_quick() {
    fuzz(
        &std::fs::read(data_path("small_model.pkl")).unwrap(),
        "f.pkl",
        100,
        0xD1B5_4A32_D192_ED03,
    );
    fuzz(&std::fs::read(pickle_path("tiny_p0.pkl")).unwrap(), "f0.pkl", 100, 77);
    fuzz(&std::fs::read(pickle_path("tiny_chumpy.pkl")).unwrap(), "fc.pkl", 200, 0x5EED);
    fuzz(&std::fs::read(pickle_path("tiny_chumpy_derived.pkl")).unwrap(), "fd.pkl", 100, 5);
}

#[test]
#[ignore = "long fuzz run; run by hand with --ignored --release"]
fn fuzz_pkl_long() {
    let n = mutate::cases_from_env(3000);
    fuzz(&std::fs::read(data_path("small_model.pkl")).unwrap(), "f.pkl", n, 4242);
    for name in [
        "tiny_p0",
        "tiny_p1",
        "tiny_p2",
        "tiny_p5",
        "tiny_py2",
        "tiny_odd",
        "tiny_chumpy",
        "tiny_chumpy_py3",
        "tiny_chumpy_p1",
        "tiny_chumpy_derived",
    ] {
        fuzz(
            &std::fs::read(pickle_path(&format!("{name}.pkl"))).unwrap(),
            &format!("{name}.pkl"),
            n / 3,
            99,
        );
    }
}

/// Mutates the `.npy` members themselves (one member per mutant) and re-zips them, so the
/// mutations reach the npy and pickle parsers instead of being caught by the zip checksums.
fn fuzz_members(source: &Path, iterations: usize, seed: u64) -> FuzzReport {
    let dir = TempDir::new("fuzzmem");
    let path = dir.file("m.npz");
    let original = read_members(source);
    let mut pick = mutate::Mutator::new(seed ^ 0x55);
    let mut m = mutate::Mutator::new(seed);
    let mut report = FuzzReport { target: "npz members".into(), ..FuzzReport::default() };
    for i in 0..iterations {
        let mut members = original.clone();
        let k = pick.below(members.len());
        members[k].1 = m.mutate(&members[k].1);
        write_npz(&path, &members, false);
        report.record(i, mutate::attempt(|| BodyModel::from_npz(&path).is_ok()));
    }
    println!("{}", report.line());
    assert!(report.panics.is_empty(), "{}: {:?}", report.line(), report.panics.first());
    assert!(report.rejected > 0, "{}", report.line());
    report
}

#[test]
fn fuzz_npz_members_quick() {
    fuzz_members(&pickle_path("tiny.npz"), 150, 31337);
    fuzz_members(&pickle_path("tiny_sparse_jreg.npz"), 150, 4711);
}

#[test]
#[ignore = "long fuzz run; run by hand with --ignored --release"]
fn fuzz_npz_members_long() {
    let n = mutate::cases_from_env(5000);
    fuzz_members(&pickle_path("tiny.npz"), n, 1);
    fuzz_members(&pickle_path("tiny_sparse_jreg.npz"), n, 2);
}

#[test]
fn concurrent_saves_to_one_path_leave_one_valid_file() {
    let dir = TempDir::new("concurrent");
    let path = dir.file("m.npz");
    let model = small();
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| model.save_npz(&path).unwrap());
        }
    });
    assert_eq!(BodyModel::from_npz(&path).unwrap().data(), model.data());
    assert_eq!(std::fs::read_dir(&dir.0).unwrap().count(), 1);
}
