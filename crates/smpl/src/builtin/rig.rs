//! Rigging the built-in mesh: skinning weights, joint regressor, shape blend shapes and
//! pose-corrective blend shapes, all computed from the rest mesh and the part "cores" (one
//! tapered capsule per joint, along the bone that joint moves).

use super::math::{add, dot, lerp, mirror, norm, normalize, scale, segment_t, sub, V3};
use super::mesher::{vertex_neighbours, vertex_normals, Mesh};
use mocap_types::{NUM_JOINTS, SMPL_PARENTS};

/// The body part moved by one joint: a tapered capsule `a -> b` (radii `ra`, `rb`) whose ends
/// follow joints `ja` and `jb` when the skeleton changes with shape.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Core {
    pub(crate) a: V3,
    pub(crate) b: V3,
    pub(crate) ra: f64,
    pub(crate) rb: f64,
    pub(crate) ja: usize,
    pub(crate) jb: usize,
}

impl Core {
    fn radius(&self, t: f64) -> f64 {
        self.ra + (self.rb - self.ra) * t
    }
    fn dir(&self) -> V3 {
        normalize(sub(self.b, self.a))
    }
    /// Distance of `p` outside the core: radial distance from the axis beyond the local
    /// radius, plus (linearly) how far `p` lies past either end along the axis.
    fn distance(&self, p: V3) -> f64 {
        let len = norm(sub(self.b, self.a));
        let dir = self.dir();
        let u = dot(sub(p, self.a), dir);
        let t = (u / len).clamp(0.0, 1.0);
        let axial = sub(p, add(self.a, scale(dir, u)));
        norm(axial) - self.radius(t) + (-u).max(u - len).max(0.0)
    }
}

/// One core per joint, SMPL order.
pub(crate) fn cores(j: &[V3; NUM_JOINTS]) -> [Core; NUM_JOINTS] {
    let c = |a: V3, b: V3, ra: f64, rb: f64, ja: usize, jb: usize| Core { a, b, ra, rb, ja, jb };
    let l_fingertip = [0.842, 0.224, -0.040];
    let l_heel = [0.088, -1.122, -0.045];
    let l_toe = [0.120, -1.150, 0.178];
    // The right-side core: mirrored ends, following the right-side joints.
    let side = |j: usize| right_of(j).unwrap_or(j);
    let m = |k: Core| Core { a: mirror(k.a), b: mirror(k.b), ja: side(k.ja), jb: side(k.jb), ..k };
    let l_hip = c(j[1], j[4], 0.080, 0.052, 1, 4);
    let l_knee = c(j[4], j[7], 0.052, 0.035, 4, 7);
    let l_ankle = c(l_heel, j[10], 0.035, 0.030, 7, 10);
    let l_foot = c(j[10], l_toe, 0.024, 0.016, 10, 10);
    let l_collar = c(j[13], j[16], 0.065, 0.055, 13, 16);
    let l_shoulder = c(j[16], j[18], 0.050, 0.038, 16, 18);
    let l_elbow = c(j[18], j[20], 0.038, 0.027, 18, 20);
    let l_wrist = c(j[20], j[22], 0.024, 0.024, 20, 22);
    let l_hand = c(j[22], l_fingertip, 0.016, 0.012, 22, 22);
    [
        c([-0.06, -0.27, -0.01], [0.06, -0.27, -0.01], 0.11, 0.11, 0, 0),
        l_hip,
        m(l_hip),
        c(j[3], j[6], 0.120, 0.125, 3, 6),
        l_knee,
        m(l_knee),
        c(j[6], j[9], 0.125, 0.130, 6, 9),
        l_ankle,
        m(l_ankle),
        c(j[9], [0.0, 0.25, -0.012], 0.130, 0.100, 9, 12),
        l_foot,
        m(l_foot),
        c([0.0, 0.27, -0.012], j[15], 0.056, 0.054, 12, 15),
        l_collar,
        m(l_collar),
        c([0.0, 0.41, 0.03], [0.0, 0.49, 0.0], 0.085, 0.085, 15, 15),
        l_shoulder,
        m(l_shoulder),
        l_elbow,
        m(l_elbow),
        l_wrist,
        m(l_wrist),
        l_hand,
        m(l_hand),
    ]
}

fn children(k: usize) -> impl Iterator<Item = usize> {
    (0..NUM_JOINTS).filter(move |&c| SMPL_PARENTS[c] == k as i32)
}

/// Skinning weights `V x 24`: a Gaussian of each core's surface distance relative to the
/// nearest core, restricted to that core's joint and its tree neighbours, at most four joints,
/// then smoothed over the mesh.
pub(crate) fn skinning_weights(mesh: &Mesh, cores: &[Core; NUM_JOINTS]) -> Vec<[f64; NUM_JOINTS]> {
    let mut w = vec![[0.0; NUM_JOINTS]; mesh.verts.len()];
    for (v, row) in mesh.verts.iter().zip(w.iter_mut()) {
        let d: [f64; NUM_JOINTS] = std::array::from_fn(|k| cores[k].distance(*v));
        let best = (0..NUM_JOINTS).fold(0, |b, k| if d[k] < d[b] { k } else { b });
        let t = segment_t(*v, cores[best].a, cores[best].b);
        let sigma = (0.6 * cores[best].radius(t)).clamp(0.008, 0.025);
        let mut cand = vec![best];
        if best > 0 {
            cand.push(SMPL_PARENTS[best] as usize);
        }
        cand.extend(children(best));
        for &k in &cand {
            let x = (d[k] - d[best]) / sigma;
            row[k] = (-x * x).exp();
        }
        prune(row);
    }
    let nb = vertex_neighbours(mesh);
    for _ in 0..3 {
        let prev = w.clone();
        for (v, row) in w.iter_mut().enumerate() {
            let mut mean = [0.0; NUM_JOINTS];
            for &n in &nb[v] {
                for k in 0..NUM_JOINTS {
                    mean[k] += prev[n as usize][k];
                }
            }
            for k in 0..NUM_JOINTS {
                row[k] = 0.5 * prev[v][k] + 0.5 * mean[k] / nb[v].len() as f64;
            }
        }
    }
    for row in &mut w {
        prune(row);
    }
    w
}

/// Keeps the four largest weights above 1e-3 of the total, renormalised to sum 1.
fn prune(row: &mut [f64; NUM_JOINTS]) {
    let total: f64 = row.iter().sum();
    let mut order: Vec<usize> = (0..NUM_JOINTS).collect();
    order.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(a.cmp(&b)));
    for (rank, &k) in order.iter().enumerate() {
        if rank >= 4 || row[k] < 1e-3 * total {
            row[k] = 0.0;
        }
    }
    let total: f64 = row.iter().sum();
    for x in row.iter_mut() {
        *x /= total;
    }
}

/// Joint regressor `24 x V` (sparse rows): vertices in a ball around each rest joint, with
/// Gaussian weights exponentially tilted so that their weighted mean is exactly the joint.
pub(crate) fn joint_regressor(mesh: &Mesh, joints: &[V3; NUM_JOINTS]) -> Vec<Vec<(usize, f64)>> {
    joints
        .iter()
        .map(|&jp| {
            let dmin = mesh.verts.iter().map(|&v| norm(sub(v, jp))).fold(f64::INFINITY, f64::min);
            let mut rho = 1.3 * dmin + 0.01;
            let mut cap = 250;
            loop {
                if let Some(row) = tilted_ring(mesh, jp, rho, cap) {
                    return row;
                }
                rho *= 1.25;
                cap += 100;
            }
        })
        .collect()
}

/// At most `cap` vertices within `rho` of the joint (the nearest ones), or `None` if their
/// weighted mean cannot be made the joint.
fn tilted_ring(mesh: &Mesh, jp: V3, rho: f64, cap: usize) -> Option<Vec<(usize, f64)>> {
    let mut near: Vec<(f64, usize)> = mesh
        .verts
        .iter()
        .enumerate()
        .map(|(i, &v)| (norm(sub(v, jp)), i))
        .filter(|&(d, _)| d < rho)
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    near.truncate(cap);
    near.sort_by_key(|&(_, i)| i);
    let sel: Vec<(usize, V3, f64)> = near
        .iter()
        .map(|&(d, i)| (i, sub(mesh.verts[i], jp), (-(2.0 * d / rho).powi(2)).exp()))
        .collect();
    if sel.len() < 8 {
        return None;
    }
    let weights = |lam: V3| -> Vec<f64> {
        let e: Vec<f64> = sel.iter().map(|&(_, x, _)| dot(lam, x)).collect();
        let mx = e.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let w: Vec<f64> =
            sel.iter().zip(&e).map(|(&(_, _, w0), &ei)| w0 * (ei - mx).exp()).collect();
        let s: f64 = w.iter().sum();
        w.into_iter().map(|x| x / s).collect()
    };
    let mut lam = [0.0; 3];
    for _ in 0..100 {
        let w = weights(lam);
        let mut m = [0.0; 3];
        for (&(_, x, _), &wi) in sel.iter().zip(&w) {
            m = add(m, scale(x, wi));
        }
        if norm(m) < 1e-12 {
            let row: Vec<(usize, f64)> =
                sel.iter().zip(&w).map(|(&(i, _, _), &wi)| (i, wi)).collect();
            // Reject degenerate solutions that lean on a handful of vertices.
            let eff = 1.0 / w.iter().map(|x| x * x).sum::<f64>();
            return (eff >= 6.0).then_some(row);
        }
        let mut c = [[0.0; 3]; 3];
        for (&(_, x, _), &wi) in sel.iter().zip(&w) {
            for r in 0..3 {
                for s in 0..3 {
                    c[r][s] += wi * (x[r] - m[r]) * (x[s] - m[s]);
                }
            }
        }
        let step = solve3(c, m)?;
        lam = sub(lam, step);
        if !lam.iter().all(|x| x.is_finite()) || norm(lam) > 1e5 {
            return None;
        }
    }
    None
}

fn solve3(a: [[f64; 3]; 3], b: V3) -> Option<V3> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    if d.abs() < 1e-30 {
        return None;
    }
    let mut x = [0.0; 3];
    for (i, xi) in x.iter_mut().enumerate() {
        let mut m = a;
        for r in 0..3 {
            m[r][i] = b[r];
        }
        *xi = det(m) / d;
    }
    Some(x)
}

/// What one shape component does: joint displacements (the cores' ends follow them, linearly
/// along each core), anisotropic radial growth of each part about its core, and extra fields.
struct Component {
    dj: [V3; NUM_JOINTS],
    girth: [V3; NUM_JOINTS],
    extra: fn(V3, V3, &[f64; NUM_JOINTS]) -> V3,
}

fn no_extra(_: V3, _: V3, _: &[f64; NUM_JOINTS]) -> V3 {
    [0.0; 3]
}

/// Left joint index -> right joint index.
fn right_of(k: usize) -> Option<usize> {
    match k {
        1 | 4 | 7 | 10 | 13 | 16 | 18 | 20 | 22 => Some(k + 1),
        _ => None,
    }
}

impl Component {
    fn new() -> Self {
        Self { dj: [[0.0; 3]; NUM_JOINTS], girth: [[0.0; 3]; NUM_JOINTS], extra: no_extra }
    }
    /// Sets a joint displacement (and its mirror for a left joint).
    fn joint(mut self, k: usize, d: V3) -> Self {
        self.dj[k] = d;
        if let Some(r) = right_of(k) {
            self.dj[r] = mirror(d);
        }
        self
    }
    /// Sets a part's radial growth (and its mirror part's).
    fn girth(mut self, k: usize, g: V3) -> Self {
        self.girth[k] = g;
        if let Some(r) = right_of(k) {
            self.girth[r] = g;
        }
        self
    }
    fn iso(self, k: usize, g: f64) -> Self {
        self.girth(k, [g, g, g])
    }
    fn extra(mut self, f: fn(V3, V3, &[f64; NUM_JOINTS]) -> V3) -> Self {
        self.extra = f;
        self
    }
}

/// Gaussian bump.
fn bump(p: V3, c: V3, s: V3) -> f64 {
    let q = [(p[0] - c[0]) / s[0], (p[1] - c[1]) / s[1], (p[2] - c[2]) / s[2]];
    (-0.5 * dot(q, q)).exp()
}

fn belly(p: V3, n: V3, _: &[f64; NUM_JOINTS]) -> V3 {
    let front = super::math::smoothstep(-0.02, 0.06, p[2]);
    let b = bump(p, [0.0, -0.13, 0.12], [0.10, 0.09, 0.08]) * front;
    scale(normalize(add(n, [0.0, 0.0, 1.0])), 0.022 * b)
}

fn weight_extra(p: V3, n: V3, w: &[f64; NUM_JOINTS]) -> V3 {
    // Belly, and the waist's sides filling in above the hips.
    let flank = bump([p[0].abs(), p[1], p[2]], [0.135, -0.16, 0.0], [0.04, 0.06, 0.09]);
    add(scale(belly(p, n, w), 0.6), scale(n, 0.004 * w[0] + 0.008 * flank))
}

fn chest_extra(p: V3, n: V3, _: &[f64; NUM_JOINTS]) -> V3 {
    let front = super::math::smoothstep(0.0, 0.06, p[2]);
    let b = bump(p, [0.075, 0.15, 0.09], [0.05, 0.045, 0.05])
        + bump(p, [-0.075, 0.15, 0.09], [0.05, 0.045, 0.05]);
    scale(normalize(add(n, [0.0, 0.0, 1.0])), 0.012 * b * front)
}

fn head_extra(p: V3, _: V3, w: &[f64; NUM_JOINTS]) -> V3 {
    let s = w[15] + 0.3 * w[12];
    scale(sub(p, [0.0, 0.44, 0.02]), 0.05 * s)
}

fn stature_extra(p: V3, _: V3, _: &[f64; NUM_JOINTS]) -> V3 {
    scale(sub(p, [0.0, -0.223, 0.026]), 0.044)
}

/// Names of the ten shape components, in order.
pub(crate) const SHAPE_NAMES: [&str; 10] = [
    "stature (uniform size, +4.4% per unit)",
    "weight (girth of trunk and limbs, belly)",
    "shoulder breadth",
    "hip breadth",
    "leg length",
    "arm length",
    "head size",
    "belly",
    "chest depth",
    "muscularity (limbs, neck, shoulders; slimmer waist)",
];

fn components() -> Vec<Component> {
    vec![
        Component::new().extra(stature_extra),
        Component::new()
            .girth(0, [0.095, 0.0, 0.095])
            .girth(1, [0.065, 0.085, 0.09])
            .iso(3, 0.095)
            .iso(4, 0.06)
            .iso(6, 0.09)
            .iso(7, 0.02)
            .iso(9, 0.06)
            .iso(10, 0.01)
            .iso(12, 0.07)
            .iso(13, 0.05)
            .iso(15, 0.015)
            .iso(16, 0.08)
            .iso(18, 0.05)
            .iso(20, 0.02)
            .iso(22, 0.01)
            .joint(1, [0.006, 0.0, 0.0])
            .joint(4, [0.008, 0.0, 0.0])
            .joint(7, [0.006, 0.0, 0.0])
            .joint(10, [0.006, 0.0, 0.0])
            .joint(16, [0.006, 0.0, 0.0])
            .joint(18, [0.006, 0.0, 0.0])
            .joint(20, [0.006, 0.0, 0.0])
            .joint(22, [0.006, 0.0, 0.0])
            .extra(weight_extra),
        Component::new()
            .girth(9, [0.05, 0.0, 0.01])
            .iso(13, 0.03)
            .joint(13, [0.006, 0.0, 0.0])
            .joint(16, [0.016, 0.0, 0.0])
            .joint(18, [0.016, 0.0, 0.0])
            .joint(20, [0.016, 0.0, 0.0])
            .joint(22, [0.016, 0.0, 0.0]),
        Component::new()
            .girth(0, [0.07, 0.0, 0.03])
            .girth(1, [0.02, 0.03, 0.03])
            .joint(1, [0.010, 0.0, 0.0])
            .joint(4, [0.008, 0.0, 0.0])
            .joint(7, [0.006, 0.0, 0.0])
            .joint(10, [0.006, 0.0, 0.0]),
        Component::new()
            .joint(4, [0.0, -0.022, 0.0])
            .joint(7, [0.0, -0.045, 0.0])
            .joint(10, [0.0, -0.045, 0.0]),
        Component::new()
            .joint(18, [0.014, 0.0, 0.0])
            .joint(20, [0.030, 0.0, 0.0])
            .joint(22, [0.035, 0.0, 0.0]),
        Component::new().extra(head_extra),
        Component::new().girth(3, [0.01, 0.0, 0.03]).extra(belly),
        Component::new().girth(6, [0.02, 0.0, 0.06]).girth(9, [0.02, 0.0, 0.05]).extra(chest_extra),
        Component::new()
            .iso(16, 0.08)
            .iso(18, 0.06)
            .girth(1, [0.03, 0.05, 0.05])
            .iso(4, 0.07)
            .iso(13, 0.05)
            .iso(12, 0.06)
            .iso(3, -0.03)
            .girth(9, [0.03, 0.0, 0.02]),
    ]
}

/// Shape blend shapes `V x 3 x 10` (row-major, component fastest).
pub(crate) fn shape_dirs(
    mesh: &Mesh,
    cores: &[Core; NUM_JOINTS],
    weights: &[[f64; NUM_JOINTS]],
) -> Vec<f64> {
    let comps = components();
    let nb = comps.len();
    let normals = vertex_normals(mesh);
    let mut out = vec![0.0; mesh.verts.len() * 3 * nb];
    for (v, (&p, w)) in mesh.verts.iter().zip(weights).enumerate() {
        // Per-part anchor parameter and radial offset: the offset from the core's axis,
        // perpendicular to it (so girth never lengthens a part past its ends). The pelvis
        // grows about the vertical body axis instead of its sideways core.
        let mut anchors = [(0.0, [0.0; 3]); NUM_JOINTS];
        for k in 0..NUM_JOINTS {
            if w[k] > 0.0 {
                let core = &cores[k];
                let t = segment_t(p, core.a, core.b);
                let o = if k == 0 {
                    [p[0], 0.0, p[2] - core.a[2]]
                } else {
                    let dir = core.dir();
                    let o = sub(p, core.a);
                    sub(o, scale(dir, dot(o, dir)))
                };
                anchors[k] = (t, o);
            }
        }
        for (l, comp) in comps.iter().enumerate() {
            let mut d = (comp.extra)(p, normals[v], w);
            for k in 0..NUM_JOINTS {
                if w[k] == 0.0 {
                    continue;
                }
                let (t, o) = anchors[k];
                let moved = lerp(comp.dj[cores[k].ja], comp.dj[cores[k].jb], t);
                let g = comp.girth[k];
                let grow = [g[0] * o[0], g[1] * o[1], g[2] * o[2]];
                d = add(d, scale(add(moved, grow), w[k]));
            }
            for c in 0..3 {
                out[(v * 3 + c) * nb + l] = d[c];
            }
        }
    }
    out
}

/// Pose-corrective blend shapes `V x 3 x 207`: near each joint, a bulge along the normal
/// growing with the bend angle (1 - cos, the trace of R - I) that restores the volume linear
/// blend skinning loses, and a shift that pushes the inner side of the bend in and the outer
/// side out (n . (R - I) b, with b the bone direction).
pub(crate) fn pose_dirs(
    mesh: &Mesh,
    joints: &[V3; NUM_JOINTS],
    cores: &[Core; NUM_JOINTS],
    weights: &[[f64; NUM_JOINTS]],
) -> Vec<f64> {
    let np = 9 * (NUM_JOINTS - 1);
    let normals = vertex_normals(mesh);
    let mut out = vec![0.0; mesh.verts.len() * 3 * np];
    for k in 1..NUM_JOINTS {
        let parent = SMPL_PARENTS[k] as usize;
        let r = cores[k].ra;
        let sigma = 1.3 * r;
        let a_vol = (0.22 * r).min(0.01);
        let c_in = (0.15 * r).min(0.008);
        let b = cores[k].dir();
        for (v, (&p, w)) in mesh.verts.iter().zip(weights).enumerate() {
            let local = (w[k] + w[parent]).min(1.0);
            if local == 0.0 {
                continue;
            }
            let d = sub(p, joints[k]);
            let phi = local * (-dot(d, d) / (2.0 * sigma * sigma)).exp();
            if phi < 1e-6 {
                continue;
            }
            let n = normals[v];
            for (i, &ni) in n.iter().enumerate() {
                for (j, &bj) in b.iter().enumerate() {
                    let mut coef = -c_in * ni * bj;
                    if i == j {
                        coef -= 0.5 * a_vol;
                    }
                    let e = (k - 1) * 9 + 3 * i + j;
                    for (c, &nc) in n.iter().enumerate() {
                        out[(v * 3 + c) * np + e] = phi * coef * nc;
                    }
                }
            }
        }
    }
    out
}
