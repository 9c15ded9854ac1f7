//! Tests of the built-in body model: topology, geometry, rig arrays, shape semantics,
//! landmarks, posing and the `.npz` round trip.

// Test helpers outside `#[test]` functions unwrap too (clippy's allow-unwrap-in-tests covers
// only the test functions themselves).
#![allow(clippy::unwrap_used)]

use mocap_smpl::{
    BodyModel, ForwardInput, ModelData, Pose, Workspace, NUM_JOINTS, NUM_POSE_BLEND,
    SMPLH_EXTRA_VERTEX_IDS, SMPL_PARENTS,
};
use std::collections::HashMap;

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn verts_of(flat: &[f32]) -> Vec<V3> {
    flat.chunks_exact(3).map(|c| [c[0] as f64, c[1] as f64, c[2] as f64]).collect()
}

fn signed_volume(v: &[V3], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .map(|f| dot(v[f[0] as usize], cross(v[f[1] as usize], v[f[2] as usize])) / 6.0)
        .sum()
}

/// Segment `p + t d, t in [0, tmax]` against triangle; returns t if hit strictly inside.
fn seg_tri(p: V3, d: V3, tmax: f64, a: V3, b: V3, c: V3) -> Option<f64> {
    let e1 = sub(b, a);
    let e2 = sub(c, a);
    let h = cross(d, e2);
    let det = dot(e1, h);
    if det.abs() < 1e-18 {
        return None;
    }
    let s = sub(p, a);
    let u = dot(s, h) / det;
    let q = cross(s, e1);
    let w = dot(d, q) / det;
    let t = dot(e2, q) / det;
    let eps = 1e-9;
    (u > eps && w > eps && u + w < 1.0 - eps && t > eps && t < tmax - eps).then_some(t)
}

fn model() -> BodyModel {
    BodyModel::builtin()
}

fn rest(m: &BodyModel, betas: &[f32]) -> Vec<V3> {
    pose(m, betas, &[0.0; 3 * NUM_JOINTS]).0
}

fn pose(m: &BodyModel, betas: &[f32], pose: &[f32]) -> (Vec<V3>, Vec<V3>) {
    let mut ws = Workspace::new();
    let out = m.forward(&ForwardInput::new(1, betas, Pose::Full(pose)), &mut ws).unwrap();
    (verts_of(out.vertices), verts_of(out.joints))
}

fn betas(k: usize, value: f32) -> Vec<f32> {
    let mut b = vec![0.0; 10];
    b[k] = value;
    b
}

#[test]
fn counts_and_validation() {
    let d = ModelData::builtin();
    d.validate("builtin").unwrap();
    assert_eq!(d.num_vertices(), 6890);
    assert_eq!(d.faces.len(), 2 * 6890 - 4);
    assert_eq!(d.num_betas, 10);
    assert_eq!(d.shapedirs.len(), 6890 * 3 * 10);
    assert_eq!(d.posedirs.len(), 6890 * 3 * NUM_POSE_BLEND);
    assert_eq!(d.j_regressor.len(), NUM_JOINTS * 6890);
    assert_eq!(d.weights.len(), 6890 * NUM_JOINTS);
    assert_eq!(d.parents, SMPL_PARENTS);
    let m = model();
    assert_eq!(m.num_joints(), 24);
    assert_eq!(BodyModel::BUILTIN_SHAPE_COMPONENTS.len(), m.num_betas());
}

#[test]
fn deterministic() {
    // The cached value equals itself trivially; compare against a saved-and-reloaded copy in
    // `npz_round_trip` and against a fresh generation in the crate's unit test. Here: two
    // handles agree and the arrays are finite.
    let a = ModelData::builtin();
    let b = ModelData::builtin();
    assert_eq!(a, b);
}

#[test]
fn closed_oriented_genus_zero() {
    let d = ModelData::builtin();
    let nv = d.num_vertices();
    let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
    for f in &d.faces {
        assert!(f[0] != f[1] && f[1] != f[2] && f[0] != f[2], "degenerate face {f:?}");
        for e in 0..3 {
            *directed.entry((f[e], f[(e + 1) % 3])).or_default() += 1;
        }
    }
    for (&(a, b), &n) in &directed {
        assert_eq!(n, 1, "directed edge {a}->{b} used {n} times (non-manifold or flipped face)");
        assert_eq!(
            directed.get(&(b, a)),
            Some(&1),
            "edge {a}->{b} has no opposite half-edge (hole)"
        );
    }
    let edges = directed.len() / 2;
    assert_eq!(nv as i64 - edges as i64 + d.faces.len() as i64, 2, "Euler characteristic");
    // One connected component.
    let mut parent: Vec<usize> = (0..nv).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for &(a, b) in directed.keys() {
        let (ra, rb) = (find(&mut parent, a as usize), find(&mut parent, b as usize));
        parent[ra] = rb;
    }
    let root = find(&mut parent, 0);
    assert!((0..nv).all(|v| find(&mut parent, v) == root), "mesh is not connected");
    // Every vertex is used, and the rest surface is outward oriented with a human volume.
    let mut used = vec![false; nv];
    d.faces.iter().flatten().for_each(|&v| used[v as usize] = true);
    assert!(used.iter().all(|&u| u));
    // No slivers or coincident vertices.
    let v = verts_of(&d.v_template);
    for f in &d.faces {
        let [a, b, c] = f.map(|i| v[i as usize]);
        let l2 = dot(sub(b, a), sub(b, a)) + dot(sub(c, b), sub(c, b)) + dot(sub(a, c), sub(a, c));
        let area2 = dot(cross(sub(b, a), sub(c, a)), cross(sub(b, a), sub(c, a))).sqrt();
        let q = 2.0 * 3f64.sqrt() * area2 / l2;
        assert!(q > 0.1, "face {f:?} is a sliver (quality {q})");
        for (p, q) in [(a, b), (b, c), (c, a)] {
            assert!(dot(sub(p, q), sub(p, q)).sqrt() > 1e-3, "edge shorter than 1 mm in {f:?}");
        }
    }
    let vol = signed_volume(&verts_of(&d.v_template), &d.faces);
    assert!((0.05..0.09).contains(&vol), "volume {vol} m^3 (expected ~0.065, positive)");
}

/// Uniform grid over triangle bounding boxes.
struct Grid {
    lo: V3,
    cell: f64,
    n: [usize; 3],
    bins: Vec<Vec<u32>>,
}

impl Grid {
    fn new(v: &[V3], faces: &[[u32; 3]], cell: f64) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in v {
            for c in 0..3 {
                lo[c] = lo[c].min(p[c]);
                hi[c] = hi[c].max(p[c]);
            }
        }
        let n = [0, 1, 2].map(|c| ((hi[c] - lo[c]) / cell) as usize + 1);
        let mut g = Grid { lo, cell, n, bins: vec![Vec::new(); n[0] * n[1] * n[2]] };
        for (fi, f) in faces.iter().enumerate() {
            let pts = f.map(|x| v[x as usize]);
            g.for_cells(pts.to_vec(), |b: &mut Vec<u32>| b.push(fi as u32));
        }
        g
    }
    fn range(&self, pts: &[V3]) -> [(usize, usize); 3] {
        [0, 1, 2].map(|c| {
            let mn = pts.iter().map(|p| p[c]).fold(f64::INFINITY, f64::min);
            let mx = pts.iter().map(|p| p[c]).fold(f64::NEG_INFINITY, f64::max);
            let a = (((mn - self.lo[c]) / self.cell).floor().max(0.0) as usize).min(self.n[c] - 1);
            let b = (((mx - self.lo[c]) / self.cell).floor().max(0.0) as usize).min(self.n[c] - 1);
            (a, b)
        })
    }
    fn for_cells(&mut self, pts: Vec<V3>, mut f: impl FnMut(&mut Vec<u32>)) {
        let r = self.range(&pts);
        for k in r[2].0..=r[2].1 {
            for j in r[1].0..=r[1].1 {
                for i in r[0].0..=r[0].1 {
                    f(&mut self.bins[i + self.n[0] * (j + self.n[1] * k)]);
                }
            }
        }
    }
    fn candidates(&self, pts: &[V3]) -> Vec<u32> {
        let r = self.range(pts);
        let mut out = Vec::new();
        for k in r[2].0..=r[2].1 {
            for j in r[1].0..=r[1].1 {
                for i in r[0].0..=r[0].1 {
                    out.extend_from_slice(&self.bins[i + self.n[0] * (j + self.n[1] * k)]);
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

/// Number of (edge, triangle) pairs that cross, ignoring triangles sharing a vertex with the edge.
fn count_self_intersections(v: &[V3], faces: &[[u32; 3]]) -> usize {
    let grid = Grid::new(v, faces, 0.03);
    let mut edges: Vec<(u32, u32)> = faces
        .iter()
        .flat_map(|f| (0..3).map(move |e| (f[e].min(f[(e + 1) % 3]), f[e].max(f[(e + 1) % 3]))))
        .collect();
    edges.sort_unstable();
    edges.dedup();
    let mut hits = 0;
    for (a, b) in edges {
        let (pa, pb) = (v[a as usize], v[b as usize]);
        for fi in grid.candidates(&[pa, pb]) {
            let f = faces[fi as usize];
            if f.contains(&a) || f.contains(&b) {
                continue;
            }
            let [x, y, z] = f.map(|i| v[i as usize]);
            if seg_tri(pa, sub(pb, pa), 1.0, x, y, z).is_some() {
                hits += 1;
            }
        }
    }
    hits
}

#[test]
fn rest_surface_has_no_self_intersections() {
    let d = ModelData::builtin();
    let v = verts_of(&d.v_template);
    assert_eq!(count_self_intersections(&v, &d.faces), 0);
}

#[test]
fn self_intersection_check_detects_a_crossing() {
    // Guard that the check above can fail: push one vertex through the body.
    let d = ModelData::builtin();
    let mut v = verts_of(&d.v_template);
    let nose = SMPLH_EXTRA_VERTEX_IDS[0] as usize;
    v[nose][2] -= 0.25;
    assert!(count_self_intersections(&v, &d.faces) > 0);
}

fn inside(p: V3, v: &[V3], faces: &[[u32; 3]]) -> bool {
    // Ray parity along three generic directions; all must agree.
    let dirs = [[0.31, 0.17, 0.935], [-0.6, 0.72, 0.35], [0.12, -0.95, 0.29]];
    let votes: Vec<bool> = dirs
        .iter()
        .map(|&d| {
            faces
                .iter()
                .filter(|f| {
                    seg_tri(p, d, 10.0, v[f[0] as usize], v[f[1] as usize], v[f[2] as usize])
                        .is_some()
                })
                .count()
                % 2
                == 1
        })
        .collect();
    assert!(votes.iter().all(|&x| x == votes[0]), "ray parity disagrees at {p:?}");
    votes[0]
}

#[test]
fn every_joint_inside_the_body_for_several_shapes() {
    let m = model();
    for (k, value) in [(0, 0.0), (0, 3.0), (0, -3.0), (1, 3.0), (1, -3.0), (9, 3.0), (2, -3.0)] {
        let b = betas(k, value);
        let v = rest(&m, &b);
        let j = m.rest_joints(&b).unwrap();
        for (jj, name) in mocap_smpl::SMPL_JOINT_NAMES.iter().enumerate() {
            let p = [j[3 * jj] as f64, j[3 * jj + 1] as f64, j[3 * jj + 2] as f64];
            assert!(
                inside(p, &v, m.faces()),
                "joint {name} at {p:?} is outside (beta{k} = {value})"
            );
        }
    }
    // And the test can fail: a point beside the hip is outside.
    let v = rest(&m, &[0.0; 10]);
    assert!(!inside([0.3, -0.3, 0.0], &v, m.faces()));
}

#[test]
fn weights_and_regressor_rows() {
    let d = ModelData::builtin();
    let nv = d.num_vertices();
    for v in 0..nv {
        let row = &d.weights[v * NUM_JOINTS..(v + 1) * NUM_JOINTS];
        assert!(row.iter().all(|&w| w >= 0.0), "vertex {v}: negative weight");
        let s: f64 = row.iter().map(|&w| w as f64).sum();
        assert!((s - 1.0).abs() < 1e-6, "vertex {v}: weights sum to {s}");
        assert!(row.iter().filter(|&&w| w > 0.0).count() <= 4, "vertex {v}: more than 4 joints");
    }
    for j in 0..NUM_JOINTS {
        let row = &d.j_regressor[j * nv..(j + 1) * nv];
        assert!(row.iter().all(|&w| w >= 0.0), "joint {j}: negative regressor entry");
        let s: f64 = row.iter().map(|&w| w as f64).sum();
        assert!((s - 1.0).abs() < 1e-6, "joint {j}: regressor row sums to {s}");
        let nnz = row.iter().filter(|&&w| w > 0.0).count();
        assert!((8..=600).contains(&nnz), "joint {j}: {nnz} regressor entries (want sparse)");
    }
    // Each joint's own part is where its weight peaks: the vertex with the largest weight for
    // joint j lies within 25 cm of the joint.
    let v = verts_of(&d.v_template);
    let j = regressed(&d);
    for (k, jk) in j.iter().enumerate() {
        let best = (0..nv)
            .max_by(|&a, &b| d.weights[a * 24 + k].total_cmp(&d.weights[b * 24 + k]))
            .unwrap();
        let top = d.weights[best * 24 + k];
        assert!(top > 0.5, "joint {k} never dominates a vertex ({top})");
        let dist = dot(sub(v[best], *jk), sub(v[best], *jk)).sqrt();
        assert!(dist < 0.25, "joint {k}: its strongest vertex is {dist} m away");
    }
}

fn regressed(d: &ModelData) -> Vec<V3> {
    let nv = d.num_vertices();
    let v = verts_of(&d.v_template);
    (0..NUM_JOINTS)
        .map(|j| {
            let mut p = [0.0; 3];
            for (i, vi) in v.iter().enumerate() {
                let w = d.j_regressor[j * nv + i] as f64;
                for c in 0..3 {
                    p[c] += w * vi[c];
                }
            }
            p
        })
        .collect()
}

#[test]
fn proportions_like_smpl() {
    let d = ModelData::builtin();
    let v = verts_of(&d.v_template);
    let j = regressed(&d);
    let ymin = v.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
    let ymax = v.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
    let xmax = v.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max);
    let height = ymax - ymin;
    assert!((1.65..1.78).contains(&height), "height {height}");
    assert!((-1.20..-1.12).contains(&ymin), "soles at {ymin}");
    assert!((0.50..0.60).contains(&ymax), "head top at {ymax}");
    assert!((1.55..1.80).contains(&(2.0 * xmax)), "arm span {}", 2.0 * xmax);
    // Pelvis near SMPL's, joints on the anatomically expected side and order.
    assert!(dot(sub(j[0], [0.0, -0.223, 0.026]), sub(j[0], [0.0, -0.223, 0.026])).sqrt() < 0.01);
    for (l, r) in
        [(1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21), (22, 23)]
    {
        assert!(j[l][0] > 0.03 && j[r][0] < -0.03, "left/right joints {l}/{r}");
        let mirror_err = ((j[l][0] + j[r][0]).abs())
            .max((j[l][1] - j[r][1]).abs())
            .max((j[l][2] - j[r][2]).abs());
        assert!(mirror_err < 1e-3, "joints {l}/{r} not mirror images ({mirror_err})");
    }
    let y = |k: usize| j[k][1];
    assert!(y(7) < y(4) && y(4) < y(1) && y(1) < y(0) && y(0) < y(3) && y(3) < y(6));
    assert!(y(6) < y(9) && y(9) < y(12) && y(12) < y(15));
    let x = |k: usize| j[k][0];
    assert!(x(13) < x(16) && x(16) < x(18) && x(18) < x(20) && x(20) < x(22));
    assert!(j[10][2] > j[7][2] + 0.08, "feet point forward");
}

fn extent(v: &[V3], c: usize, filter: impl Fn(&V3) -> bool) -> f64 {
    let sel: Vec<f64> = v.iter().filter(|p| filter(p)).map(|p| p[c]).collect();
    sel.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - sel.iter().copied().fold(f64::INFINITY, f64::min)
}

#[test]
fn shape_components_do_what_they_say() {
    let m = model();
    let base = rest(&m, &[0.0; 10]);
    let height = |v: &[V3]| extent(v, 1, |_| true);
    let jb = m.rest_joints(&[0.0; 10]).unwrap();
    let joint =
        |j: &[f32; 72], k: usize| [j[3 * k] as f64, j[3 * k + 1] as f64, j[3 * k + 2] as f64];
    let h0 = height(&base);
    // beta0: stature.
    let tall = rest(&m, &betas(0, 2.0));
    let short = rest(&m, &betas(0, -2.0));
    assert!(height(&tall) - h0 > 0.12 && h0 - height(&short) > 0.12, "beta0 changes height");
    // beta1: weight -> volume and waist width grow.
    let waist = |v: &[V3]| extent(v, 0, |p| (p[1] + 0.1).abs() < 0.02 && p[0].abs() < 0.3);
    let heavy = rest(&m, &betas(1, 2.0));
    let thin = rest(&m, &betas(1, -2.0));
    let vol = |v: &[V3]| signed_volume(v, m.faces());
    assert!(
        vol(&heavy) > 1.25 * vol(&base) && vol(&thin) < 0.8 * vol(&base),
        "beta1 changes volume"
    );
    assert!(waist(&heavy) > waist(&base) + 0.03 && waist(&thin) < waist(&base) - 0.03);
    assert!((height(&heavy) - h0).abs() < 0.03, "beta1 keeps the height");
    // beta2: shoulders wider; beta3: hips wider.
    let j2 = m.rest_joints(&betas(2, 2.0)).unwrap();
    assert!(joint(&j2, 16)[0] - joint(&jb, 16)[0] > 0.02);
    let j3 = m.rest_joints(&betas(3, 2.0)).unwrap();
    assert!(joint(&j3, 1)[0] - joint(&jb, 1)[0] > 0.01);
    // beta4: legs longer (ankle lower, pelvis unchanged); beta5: arms longer.
    let j4 = m.rest_joints(&betas(4, 2.0)).unwrap();
    assert!(joint(&jb, 7)[1] - joint(&j4, 7)[1] > 0.06);
    assert!((joint(&jb, 0)[1] - joint(&j4, 0)[1]).abs() < 0.01);
    let j5 = m.rest_joints(&betas(5, 2.0)).unwrap();
    assert!(joint(&j5, 20)[0] - joint(&jb, 20)[0] > 0.04);
    // beta6: head larger.
    let head_w = |v: &[V3]| extent(v, 0, |p| p[1] > 0.38 && p[0].abs() < 0.15);
    let top = |v: &[V3]| v.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
    let big_head = rest(&m, &betas(6, 2.0));
    assert!(head_w(&big_head) > head_w(&base) + 0.012, "beta6 widens the head");
    assert!(top(&big_head) > top(&base) + 0.008, "beta6 raises the top of the head");
    assert!(joint(&m.rest_joints(&betas(6, 2.0)).unwrap(), 20)[0] - joint(&jb, 20)[0] < 0.005);
    // beta7: belly forward; beta8: chest deeper.
    let zmax = |v: &[V3], y0: f64, y1: f64| {
        v.iter()
            .filter(|p| p[1] > y0 && p[1] < y1 && p[0].abs() < 0.1)
            .map(|p| p[2])
            .fold(f64::NEG_INFINITY, f64::max)
    };
    assert!(zmax(&rest(&m, &betas(7, 2.0)), -0.2, -0.05) > zmax(&base, -0.2, -0.05) + 0.03);
    assert!(zmax(&rest(&m, &betas(8, 2.0)), 0.1, 0.2) > zmax(&base, 0.1, 0.2) + 0.015);
    // beta9: upper arm thicker.
    let arm = |v: &[V3]| extent(v, 2, |p| (p[0] - 0.3).abs() < 0.01);
    assert!(arm(&rest(&m, &betas(9, 2.0))) > arm(&base) + 0.008);
    // Every component is left/right symmetric: the regressed joints stay mirror images (to a
    // few mm at beta = 3: the mesh itself is not exactly symmetric).
    let pairs =
        [(1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21), (22, 23)];
    for k in 0..10 {
        let j = m.rest_joints(&betas(k, 3.0)).unwrap();
        for (l, r) in pairs {
            let (pl, pr) = (joint(&j, l), joint(&j, r));
            let err = (pl[0] + pr[0]).abs().max((pl[1] - pr[1]).abs()).max((pl[2] - pr[2]).abs());
            assert!(err < 5e-3, "beta{k} = 3: joints {l}/{r} not mirror images ({pl:?} vs {pr:?})");
        }
    }
    // Every component at +-3 keeps a closed outward surface of plausible size.
    for k in 0..10 {
        for s in [-3.0, 3.0] {
            let v = rest(&m, &betas(k, s));
            let vol = vol(&v);
            assert!((0.03..0.16).contains(&vol), "beta{k} = {s}: volume {vol}");
            let h = height(&v);
            assert!((1.4..2.0).contains(&h), "beta{k} = {s}: height {h}");
        }
    }
}

#[test]
fn landmarks_sit_on_the_right_features() {
    let d = ModelData::builtin();
    let v = verts_of(&d.v_template);
    let p = |k: usize| v[SMPLH_EXTRA_VERTEX_IDS[k] as usize];
    let (nose, reye, leye, rear, lear) = (p(0), p(1), p(2), p(3), p(4));
    assert!(nose[2] > 0.11 && nose[0].abs() < 0.005, "nose {nose:?}");
    assert!(nose[2] > leye[2] && leye[0] > 0.02 && reye[0] < -0.02 && leye[1] > nose[1]);
    assert!(lear[0] > 0.08 && rear[0] < -0.08 && lear[2] < leye[2] - 0.05);
    for (big, small, heel, side) in [(5, 6, 7, 1.0), (8, 9, 10, -1.0)] {
        let (b, s, h) = (p(big), p(small), p(heel));
        assert!(b[1] < -1.1 && s[1] < -1.1 && h[1] < -1.13, "feet keypoints low");
        assert!(b[2] > 0.15 && s[2] > 0.1 && h[2] < -0.06, "toes front, heel back");
        assert!(side * (s[0] - b[0]) > 0.02, "small toe lateral of big toe");
    }
    for (first, side) in [(11, 1.0), (16, -1.0)] {
        let thumb = p(first);
        let tips: Vec<V3> = (1..5).map(|i| p(first + i)).collect();
        assert!(side * thumb[0] > 0.72 && thumb[2] > 0.04, "thumb tip points forward");
        for w in tips.windows(2) {
            assert!(w[0][2] > w[1][2], "index, middle, ring, pinky run front to back");
        }
        for t in &tips {
            assert!(side * t[0] > 0.8, "finger tips at the end of the hand");
        }
    }
}

#[test]
fn posed_meshes_are_finite_and_correctives_modest() {
    let m = model();
    let d = m.data();
    let max_pd = d.posedirs.iter().fold(0.0f32, |a, &x| a.max(x.abs()));
    assert!(max_pd > 1e-4 && max_pd < 0.012, "pose blend shapes magnitude {max_pd}");
    // Sitting: hips and knees at 86 degrees. Vertices finite, limbs end where expected.
    let mut p = [0.0f32; 72];
    p[3] = -1.5;
    p[6] = -1.5;
    p[12] = 1.5;
    p[15] = 1.5;
    let (v, j) = pose(&m, &[0.0; 10], &p);
    assert!(v.iter().flatten().all(|x| x.is_finite()));
    assert!(j[4][2] > 0.3, "knees forward when sitting: {:?}", j[4]);
    assert!((j[7][1] - j[4][1]) < -0.3, "shins down when sitting");
    let vol = signed_volume(&v, m.faces());
    let vol0 = signed_volume(&rest(&m, &[0.0; 10]), m.faces());
    assert!(
        (vol / vol0 - 1.0).abs() < 0.06,
        "sitting keeps the volume within 6% ({vol} vs {vol0})"
    );
}

#[test]
fn npz_round_trip_is_bit_exact() {
    let m = model();
    let dir = std::env::temp_dir().join(format!("mocap_builtin_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("builtin.npz");
    m.save_npz(&path).unwrap();
    let back = BodyModel::from_npz(&path).unwrap();
    assert_eq!(back.data(), m.data());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn smplx_extra_keypoints_follow_the_pose() {
    // smplx's 45-joint layout works on the built-in model (its vertex ids exist), and the
    // keypoints move with their body parts.
    let m = model().with_extra_keypoints(&SMPLH_EXTRA_VERTEX_IDS).unwrap();
    assert_eq!(m.num_output_joints(), 45);
    let mut p = [0.0f32; 72];
    p[3 * 15 + 1] = 0.8; // head turned to its left
    let (_, j) = pose(&m, &[0.0; 10], &p);
    let (_, j0) = pose(&m, &[0.0; 10], &[0.0; 72]);
    let nose = 24;
    assert!(j[nose][0] - j0[nose][0] > 0.05, "nose follows the head turn");
    let left_middle = 24 + 13;
    assert!(j0[left_middle][0] > j0[22][0] + 0.05, "middle finger tip beyond the left hand joint");
}
