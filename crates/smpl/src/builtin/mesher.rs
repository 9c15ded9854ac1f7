//! Polygonising the implicit body into a closed genus-0 triangle mesh with an exact vertex
//! count: marching tetrahedra on a grid, shortest-edge collapses (with the link condition and a
//! normal-flip check) down to the target count, valence-improving edge flips, and tangential
//! relaxation with re-projection onto the implicit surface.

use super::body::{sizing, BodySdf};
use super::math::{add, dot, lerp, norm, normalize, scale, sub, tri_normal, V3};
use std::cmp::Reverse;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A small multiplicative hasher for integer keys (the maps are only looked up, never
/// iterated, so the hash does not affect the output).
#[derive(Default)]
struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    fn write_u32(&mut self, i: u32) {
        self.write_u64(i as u64);
    }
    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

type FastMap<K, V> = HashMap<K, V, BuildHasherDefault<KeyHasher>>;

/// A triangle mesh (counter-clockwise faces seen from outside).
#[derive(Clone, Debug, Default)]
pub(crate) struct Mesh {
    pub(crate) verts: Vec<V3>,
    pub(crate) faces: Vec<[u32; 3]>,
}

/// Samples `sdf` on a grid of spacing `h` over `lo..hi` and extracts the zero level set with
/// marching tetrahedra (Kuhn subdivision, so the surface is conforming and watertight).
pub(crate) fn marching_tetrahedra(sdf: &BodySdf, lo: V3, hi: V3, h: f64) -> Mesh {
    let n = [
        ((hi[0] - lo[0]) / h).ceil() as usize + 1,
        ((hi[1] - lo[1]) / h).ceil() as usize + 1,
        ((hi[2] - lo[2]) / h).ceil() as usize + 1,
    ];
    // Centre the grid on x = 0 so the sampling is mirror-symmetric.
    let x0 = -((n[0] - 1) as f64) * h * 0.5;
    let origin = [x0, lo[1], lo[2]];
    let point =
        |i: usize, j: usize, k: usize| add(origin, [i as f64 * h, j as f64 * h, k as f64 * h]);
    let idx = |i: usize, j: usize, k: usize| i + n[0] * (j + n[1] * k);
    let values = sample_grid(sdf, origin, n, h);

    let mut mesh = Mesh::default();
    let mut edge_vertex: FastMap<(u32, u32), u32> = FastMap::default();
    // The six tetrahedra of a cube around its main diagonal (corner bits: x=1, y=2, z=4).
    const TETS: [[usize; 4]; 6] =
        [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];
    for k in 0..n[2] - 1 {
        for j in 0..n[1] - 1 {
            for i in 0..n[0] - 1 {
                let mut gid = [0usize; 8];
                let mut f = [0.0f64; 8];
                let mut inside = 0;
                for c in 0..8 {
                    let (di, dj, dk) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
                    gid[c] = idx(i + di, j + dj, k + dk);
                    f[c] = values[gid[c]];
                    if f[c] < 0.0 {
                        inside += 1;
                    }
                }
                if inside == 0 || inside == 8 {
                    continue;
                }
                for tet in TETS {
                    let g: [usize; 4] = tet.map(|c| gid[c]);
                    let fv: [f64; 4] = tet.map(|c| f[c]);
                    let (mut ins, mut outs) = ([0usize; 4], [0usize; 4]);
                    let (mut ni, mut no) = (0, 0);
                    for (a, &x) in fv.iter().enumerate() {
                        if x < 0.0 {
                            ins[ni] = a;
                            ni += 1;
                        } else {
                            outs[no] = a;
                            no += 1;
                        }
                    }
                    if ni == 0 || no == 0 {
                        continue;
                    }
                    let pos = |gi: usize| {
                        let i = gi % n[0];
                        let j = (gi / n[0]) % n[1];
                        let k = gi / (n[0] * n[1]);
                        point(i, j, k)
                    };
                    let mut vert = |a: usize, b: usize, mesh: &mut Mesh| -> u32 {
                        let (ga, gb) = (g[a], g[b]);
                        let key = (ga.min(gb) as u32, ga.max(gb) as u32);
                        *edge_vertex.entry(key).or_insert_with(|| {
                            let t = (fv[a] / (fv[a] - fv[b])).clamp(1e-4, 1.0 - 1e-4);
                            mesh.verts.push(lerp(pos(ga), pos(gb), t));
                            (mesh.verts.len() - 1) as u32
                        })
                    };
                    let cin = ins[..ni].iter().fold([0.0; 3], |s, &a| add(s, pos(g[a])));
                    let cout = outs[..no].iter().fold([0.0; 3], |s, &a| add(s, pos(g[a])));
                    let outward = sub(scale(cout, 1.0 / no as f64), scale(cin, 1.0 / ni as f64));
                    let mut tris = [[0u32; 3]; 2];
                    let ntris = if ni == 1 || no == 1 {
                        let (apex, others) =
                            if ni == 1 { (ins[0], &outs) } else { (outs[0], &ins) };
                        tris[0] = [
                            vert(apex, others[0], &mut mesh),
                            vert(apex, others[1], &mut mesh),
                            vert(apex, others[2], &mut mesh),
                        ];
                        1
                    } else {
                        let (a, b, c, d) = (ins[0], ins[1], outs[0], outs[1]);
                        let ac = vert(a, c, &mut mesh);
                        let ad = vert(a, d, &mut mesh);
                        let bd = vert(b, d, &mut mesh);
                        let bc = vert(b, c, &mut mesh);
                        tris = [[ac, ad, bd], [ac, bd, bc]];
                        2
                    };
                    for mut t in tris.into_iter().take(ntris) {
                        let nrm = tri_normal(
                            mesh.verts[t[0] as usize],
                            mesh.verts[t[1] as usize],
                            mesh.verts[t[2] as usize],
                        );
                        if dot(nrm, outward) < 0.0 {
                            t.swap(1, 2);
                        }
                        mesh.faces.push(t);
                    }
                }
            }
        }
    }
    mesh
}

/// Grid values, computed exactly only near the surface: a coarse pass at `B` times the
/// spacing decides which blocks the surface can cross (the field is close to a distance, so a
/// block whose centre is farther than its half-diagonal, with a safety factor, is uncrossed and
/// takes the centre's value). Slabs of blocks run in parallel; every value is computed
/// independently, so the result does not depend on the thread count.
fn sample_grid(sdf: &BodySdf, origin: V3, n: [usize; 3], h: f64) -> Vec<f64> {
    use rayon::prelude::*;
    const B: usize = 4;
    let nb = [(n[0] - 1) / B + 1, (n[1] - 1) / B + 1, (n[2] - 1) / B + 1];
    // A block owns points 0..B-1 along each axis: centre at (B-1)/2 steps, half-diagonal
    // (B-1)/2 * sqrt(3) steps, plus the longest tetrahedron edge (sqrt(3) steps) so that no
    // surface-crossing edge touches a far point; 1.3 is a safety factor on the field's slope.
    let half = 0.5 * (B - 1) as f64 * h;
    let far = 1.3 * (half + h) * 3f64.sqrt();
    let slabs: Vec<Vec<(usize, f64)>> = (0..nb[2])
        .into_par_iter()
        .map(|bk| {
            let mut out = Vec::new();
            for bj in 0..nb[1] {
                for bi in 0..nb[0] {
                    let c = add(
                        origin,
                        [
                            (bi * B) as f64 * h + half,
                            (bj * B) as f64 * h + half,
                            (bk * B) as f64 * h + half,
                        ],
                    );
                    let dc = sdf.eval(c);
                    let exact = dc.abs() < far;
                    for k in bk * B..((bk + 1) * B).min(n[2]) {
                        for j in bj * B..((bj + 1) * B).min(n[1]) {
                            for i in bi * B..((bi + 1) * B).min(n[0]) {
                                let id = i + n[0] * (j + n[1] * k);
                                let value = if exact {
                                    sdf.eval(add(
                                        origin,
                                        [i as f64 * h, j as f64 * h, k as f64 * h],
                                    ))
                                } else {
                                    dc
                                };
                                out.push((id, value));
                            }
                        }
                    }
                }
            }
            out
        })
        .collect();
    // Each block owns its B^3 points (the blocks tile the grid). A block far from the surface
    // gives all its points its centre's value: they have its sign and no edge crossing the
    // surface touches them, so only their sign is ever used.
    let mut values = vec![f64::NAN; n[0] * n[1] * n[2]];
    for (id, v) in slabs.into_iter().flatten() {
        values[id] = v;
    }
    for v in &mut values {
        if *v == 0.0 {
            *v = 1e-12;
        }
    }
    values
}

/// Keeps only the largest connected component (by face count) and drops unused vertices.
pub(crate) fn largest_component(mesh: &Mesh) -> Mesh {
    let nv = mesh.verts.len();
    let mut parent: Vec<u32> = (0..nv as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    for f in &mesh.faces {
        for e in 0..3 {
            let a = find(&mut parent, f[e]);
            let b = find(&mut parent, f[(e + 1) % 3]);
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut count = vec![0usize; nv];
    for f in &mesh.faces {
        let r = find(&mut parent, f[0]);
        count[r as usize] += 1;
    }
    let best = (0..nv).max_by_key(|&r| (count[r], Reverse(r))).unwrap_or(0) as u32;
    let faces: Vec<[u32; 3]> =
        mesh.faces.iter().copied().filter(|f| find(&mut parent, f[0]) == best).collect();
    compact(&mesh.verts, &faces, None)
}

/// Renumbers the vertices used by `faces` in increasing old index (optionally only those alive).
fn compact(verts: &[V3], faces: &[[u32; 3]], alive: Option<&[bool]>) -> Mesh {
    let mut map = vec![u32::MAX; verts.len()];
    let mut used = vec![false; verts.len()];
    for f in faces {
        for &v in f {
            used[v as usize] = true;
        }
    }
    let mut out = Mesh::default();
    for (i, &u) in used.iter().enumerate() {
        if u && alive.is_none_or(|a| a[i]) {
            map[i] = out.verts.len() as u32;
            out.verts.push(verts[i]);
        }
    }
    out.faces = faces.iter().map(|f| f.map(|v| map[v as usize])).collect();
    out
}

/// Edge-collapse decimation state.
struct Decimator {
    pos: Vec<V3>,
    faces: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    vf: Vec<Vec<u32>>,
    alive: Vec<bool>,
    buf_a: Vec<u32>,
    buf_b: Vec<u32>,
}

impl Decimator {
    fn new(mesh: &Mesh) -> Self {
        let nv = mesh.verts.len();
        let mut vf = vec![Vec::new(); nv];
        for (fi, f) in mesh.faces.iter().enumerate() {
            for &v in f {
                vf[v as usize].push(fi as u32);
            }
        }
        Self {
            pos: mesh.verts.clone(),
            faces: mesh.faces.clone(),
            face_alive: vec![true; mesh.faces.len()],
            vf,
            alive: vec![true; nv],
            buf_a: Vec::new(),
            buf_b: Vec::new(),
        }
    }

    fn priority(&self, a: u32, b: u32) -> u64 {
        let (pa, pb) = (self.pos[a as usize], self.pos[b as usize]);
        let len = norm(sub(pa, pb)) / sizing(lerp(pa, pb, 0.5));
        len.to_bits()
    }

    fn neighbours_into(&self, v: u32, out: &mut Vec<u32>) {
        out.clear();
        for &fi in &self.vf[v as usize] {
            for &w in &self.faces[fi as usize] {
                if w != v {
                    out.push(w);
                }
            }
        }
        out.sort_unstable();
        out.dedup();
    }

    fn try_collapse(&mut self, a: u32, b: u32) -> bool {
        let (au, bu) = (a as usize, b as usize);
        let shared: Vec<u32> = self.vf[au]
            .iter()
            .copied()
            .filter(|&fi| self.faces[fi as usize].contains(&b))
            .collect();
        if shared.len() != 2 {
            return false;
        }
        let opposite: Vec<u32> = shared
            .iter()
            .map(|&fi| {
                self.faces[fi as usize].iter().copied().find(|&v| v != a && v != b).unwrap_or(a)
            })
            .collect();
        // On a closed manifold a vertex's valence is its number of faces.
        if opposite[0] == opposite[1]
            || self.vf[au].len() + self.vf[bu].len() < 8
            || opposite.iter().any(|&o| self.vf[o as usize].len() <= 3)
        {
            return false; // would leave a vertex of valence < 3
        }
        let (mut na, mut nb) = (std::mem::take(&mut self.buf_a), std::mem::take(&mut self.buf_b));
        self.neighbours_into(a, &mut na);
        self.neighbours_into(b, &mut nb);
        let common = na.iter().filter(|v| nb.binary_search(v).is_ok()).count();
        (self.buf_a, self.buf_b) = (na, nb);
        if common != 2 {
            return false; // link condition: the collapse would pinch the surface
        }
        // Midpoint; the relaxation pass re-projects every vertex onto the surface afterwards.
        let m = lerp(self.pos[au], self.pos[bu], 0.5);
        // Faces that survive must not flip or degenerate.
        for &v in &[a, b] {
            for &fi in &self.vf[v as usize] {
                if shared.contains(&fi) {
                    continue;
                }
                let f = self.faces[fi as usize];
                let old = tri_normal(
                    self.pos[f[0] as usize],
                    self.pos[f[1] as usize],
                    self.pos[f[2] as usize],
                );
                let p = f.map(|x| if x == a || x == b { m } else { self.pos[x as usize] });
                let new = tri_normal(p[0], p[1], p[2]);
                let (lo, ln) = (norm(old), norm(new));
                if ln < 1e-12 || dot(old, new) < 0.3 * lo * ln {
                    return false;
                }
                // Reject slivers: quality 4 sqrt3 A / sum l^2.
                let l2 = dot(sub(p[1], p[0]), sub(p[1], p[0]))
                    + dot(sub(p[2], p[1]), sub(p[2], p[1]))
                    + dot(sub(p[0], p[2]), sub(p[0], p[2]));
                if 2.0 * 3f64.sqrt() * ln / l2 < 0.05 {
                    return false;
                }
            }
        }
        for &fi in &shared {
            self.face_alive[fi as usize] = false;
        }
        let bfaces = std::mem::take(&mut self.vf[bu]);
        for fi in bfaces {
            if !self.face_alive[fi as usize] {
                continue;
            }
            for x in self.faces[fi as usize].iter_mut() {
                if *x == b {
                    *x = a;
                }
            }
            self.vf[au].push(fi);
        }
        let fa = &self.face_alive;
        self.vf[au].retain(|&fi| fa[fi as usize]);
        for &o in &opposite {
            self.vf[o as usize].retain(|&fi| fa[fi as usize]);
        }
        self.alive[bu] = false;
        self.pos[au] = m;
        true
    }

    /// Collapses in passes: each pass sorts the live edges by relative length and collapses
    /// the shortest eighth of them in order, skipping edges at a vertex already moved in the
    /// pass (their lengths are stale); passes repeat until `target` vertices remain.
    fn run(&mut self, target: usize) {
        let mut count = self.alive.iter().filter(|&&x| x).count();
        let mut touched = vec![false; self.pos.len()];
        while count > target {
            let mut edges: Vec<(u64, u32, u32)> = Vec::new();
            for (f, &al) in self.faces.iter().zip(&self.face_alive) {
                if al {
                    for e in 0..3 {
                        let (a, b) = (f[e], f[(e + 1) % 3]);
                        if a < b {
                            edges.push((self.priority(a, b), a, b));
                        }
                    }
                }
            }
            edges.sort_unstable();
            let quota = (count - target).min(edges.len() / 8 + 1);
            touched.iter_mut().for_each(|t| *t = false);
            let mut done = 0;
            for &(_, a, b) in &edges {
                if done == quota {
                    break;
                }
                let (au, bu) = (a as usize, b as usize);
                if touched[au] || touched[bu] || !self.alive[au] || !self.alive[bu] {
                    continue;
                }
                // Only the edges at the merged vertex change length: skip those this pass.
                if self.try_collapse(a, b) {
                    done += 1;
                    touched[au] = true;
                }
            }
            if done == 0 {
                break;
            }
            count -= done;
        }
    }

    fn finish(self) -> Mesh {
        let faces: Vec<[u32; 3]> = self
            .faces
            .iter()
            .zip(&self.face_alive)
            .filter(|(_, &al)| al)
            .map(|(f, _)| *f)
            .collect();
        compact(&self.pos, &faces, Some(&self.alive))
    }
}

/// Collapses edges (shortest relative to [`sizing`] first) until exactly `target` vertices remain.
pub(crate) fn decimate(mesh: &Mesh, target: usize) -> Mesh {
    let mut d = Decimator::new(mesh);
    d.run(target);
    d.finish()
}

/// Triangle quality `4 sqrt(3) area / sum of squared edge lengths`: 1 for an equilateral
/// triangle, 0 for a degenerate one.
pub(crate) fn quality(a: V3, b: V3, c: V3) -> f64 {
    let l2 = dot(sub(b, a), sub(b, a)) + dot(sub(c, b), sub(c, b)) + dot(sub(a, c), sub(a, c));
    if l2 <= 0.0 {
        return 0.0;
    }
    2.0 * 3f64.sqrt() * norm(tri_normal(a, b, c)) / l2
}

/// Removes slivers (faces of quality below `min_quality`) by collapsing their shortest edge,
/// then restores the vertex count by splitting the longest edges (relative to [`sizing`]) at
/// their midpoints projected onto the surface. The count, closedness and orientation are kept.
pub(crate) fn fix_slivers(mesh: &Mesh, sdf: &BodySdf, min_quality: f64) -> Mesh {
    let target = mesh.verts.len();
    let mut d = Decimator::new(mesh);
    for _ in 0..4 {
        let mut any = false;
        for fi in 0..d.faces.len() {
            if !d.face_alive[fi] {
                continue;
            }
            let f = d.faces[fi];
            let p = f.map(|v| d.pos[v as usize]);
            if quality(p[0], p[1], p[2]) >= min_quality {
                continue;
            }
            // Shortest edge first, then the others.
            let mut edges: Vec<(f64, u32, u32)> =
                (0..3).map(|e| (norm(sub(p[e], p[(e + 1) % 3])), f[e], f[(e + 1) % 3])).collect();
            edges.sort_by(|x, y| x.0.total_cmp(&y.0));
            for &(_, a, b) in &edges {
                if d.try_collapse(a.min(b), a.max(b)) {
                    any = true;
                    break;
                }
            }
        }
        if !any {
            break;
        }
    }
    let mut out = d.finish();
    while out.verts.len() < target {
        split_longest_edge(&mut out, sdf);
    }
    out
}

/// Splits the longest edge (relative to [`sizing`]) of the mesh at its projected midpoint.
fn split_longest_edge(mesh: &mut Mesh, sdf: &BodySdf) {
    let mut best = (f64::NEG_INFINITY, 0usize, 0usize);
    for (fi, f) in mesh.faces.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (mesh.verts[f[e] as usize], mesh.verts[f[(e + 1) % 3] as usize]);
            let len = norm(sub(a, b)) / sizing(lerp(a, b, 0.5));
            if len > best.0 {
                best = (len, fi, e);
            }
        }
    }
    let (_, f0, e) = best;
    let t = mesh.faces[f0];
    let (a, b, c) = (t[e], t[(e + 1) % 3], t[(e + 2) % 3]);
    let Some(f1) = mesh.faces.iter().position(|g| g.contains(&a) && g.contains(&b) && *g != t)
    else {
        return;
    };
    let g = mesh.faces[f1];
    let Some(dv) = g.iter().copied().find(|&v| v != a && v != b) else { return };
    let m = sdf.project(lerp(mesh.verts[a as usize], mesh.verts[b as usize], 0.5), 3);
    mesh.verts.push(m);
    let mi = (mesh.verts.len() - 1) as u32;
    // (a, b, c) and (b, a, d) become (a, m, c), (m, b, c), (b, m, d), (m, a, d).
    mesh.faces[f0] = [a, mi, c];
    mesh.faces[f1] = [b, mi, dv];
    mesh.faces.push([mi, b, c]);
    mesh.faces.push([mi, a, dv]);
}

/// Sorted neighbour lists of every vertex.
pub(crate) fn vertex_neighbours(mesh: &Mesh) -> Vec<Vec<u32>> {
    let mut nb = vec![Vec::new(); mesh.verts.len()];
    for f in &mesh.faces {
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            nb[a as usize].push(b);
            nb[b as usize].push(a);
        }
    }
    for l in &mut nb {
        l.sort_unstable();
        l.dedup();
    }
    nb
}

/// Area-weighted unit vertex normals.
pub(crate) fn vertex_normals(mesh: &Mesh) -> Vec<V3> {
    let mut n = vec![[0.0; 3]; mesh.verts.len()];
    for f in &mesh.faces {
        let fnrm = tri_normal(
            mesh.verts[f[0] as usize],
            mesh.verts[f[1] as usize],
            mesh.verts[f[2] as usize],
        );
        for &v in f {
            n[v as usize] = add(n[v as usize], fnrm);
        }
    }
    n.into_iter().map(normalize).collect()
}

/// Flips edges where that brings the four vertices' valences closer to 6 without folding the
/// surface. A few passes over the faces in index order (deterministic).
pub(crate) fn flip_for_valence(mesh: &mut Mesh, passes: usize) {
    for _ in 0..passes {
        let mut valence: Vec<i32> =
            vertex_neighbours(mesh).iter().map(|l| l.len() as i32).collect();
        let mut edge_faces: FastMap<(u32, u32), [u32; 2]> = FastMap::default();
        for (fi, f) in mesh.faces.iter().enumerate() {
            for e in 0..3 {
                let (a, b) = (f[e], f[(e + 1) % 3]);
                let key = (a.min(b), a.max(b));
                edge_faces
                    .entry(key)
                    .and_modify(|x| x[1] = fi as u32)
                    .or_insert([fi as u32, u32::MAX]);
            }
        }
        let mut dirty = vec![false; mesh.faces.len()];
        let mut flipped = 0;
        for f0 in 0..mesh.faces.len() {
            for e in 0..3 {
                if dirty[f0] {
                    break;
                }
                let f = mesh.faces[f0];
                let (a, b, c) = (f[e], f[(e + 1) % 3], f[(e + 2) % 3]);
                let key = (a.min(b), a.max(b));
                let Some(&[x, y]) = edge_faces.get(&key) else { continue };
                let f1 = if x as usize == f0 { y } else { x } as usize;
                if f1 == u32::MAX as usize || dirty[f1] {
                    continue;
                }
                let g = mesh.faces[f1];
                let Some(d) = g.iter().copied().find(|&v| v != a && v != b) else { continue };
                if c == d || edge_faces.contains_key(&(c.min(d), c.max(d))) {
                    continue;
                }
                let dev = |v: i32| (v - 6) * (v - 6);
                let (ia, ib, ic, id) = (a as usize, b as usize, c as usize, d as usize);
                let before =
                    dev(valence[ia]) + dev(valence[ib]) + dev(valence[ic]) + dev(valence[id]);
                let after = dev(valence[ia] - 1)
                    + dev(valence[ib] - 1)
                    + dev(valence[ic] + 1)
                    + dev(valence[id] + 1);
                if after >= before || valence[ia] <= 3 || valence[ib] <= 3 {
                    continue;
                }
                let p = |v: u32| mesh.verts[v as usize];
                let n_old = add(tri_normal(p(a), p(b), p(c)), tri_normal(p(b), p(a), p(d)));
                let t1 = [c, a, d];
                let t2 = [d, b, c];
                let n1 = tri_normal(p(t1[0]), p(t1[1]), p(t1[2]));
                let n2 = tri_normal(p(t2[0]), p(t2[1]), p(t2[2]));
                let ok = |nn: V3| norm(nn) > 1e-14 && dot(nn, n_old) > 0.9 * norm(nn) * norm(n_old);
                if !ok(n1) || !ok(n2) || dot(n1, n2) < 0.8 * norm(n1) * norm(n2) {
                    continue;
                }
                let q = |t: [u32; 3]| quality(p(t[0]), p(t[1]), p(t[2]));
                let q_old = q([a, b, c]).min(q([b, a, d]));
                if q(t1).min(q(t2)) < q_old.min(0.3) {
                    continue; // would create a sliver
                }
                mesh.faces[f0] = t1;
                mesh.faces[f1] = t2;
                dirty[f0] = true;
                dirty[f1] = true;
                valence[ia] -= 1;
                valence[ib] -= 1;
                valence[ic] += 1;
                valence[id] += 1;
                edge_faces.remove(&key);
                edge_faces.insert((c.min(d), c.max(d)), [f0 as u32, f1 as u32]);
                flipped += 1;
            }
        }
        if flipped == 0 {
            break;
        }
    }
}

/// Tangential Laplacian relaxation with re-projection onto the implicit surface (one Newton
/// step per iteration, three in the last). The moves are computed from the previous positions
/// (in parallel, so the result does not depend on the thread count), then applied in vertex
/// order, skipping a move that would fold one of the vertex's faces.
pub(crate) fn relax(mesh: &mut Mesh, sdf: &BodySdf, iterations: usize, step: f64) {
    use rayon::prelude::*;
    let nb = vertex_neighbours(mesh);
    let mut vf = vec![Vec::new(); mesh.verts.len()];
    for (fi, f) in mesh.faces.iter().enumerate() {
        for &v in f {
            vf[v as usize].push(fi);
        }
    }
    for it in 0..iterations {
        let newton = if it + 1 == iterations { 3 } else { 1 };
        let normals = vertex_normals(mesh);
        let verts = &mesh.verts;
        let moved: Vec<V3> = (0..verts.len())
            .into_par_iter()
            .map(|v| {
                let p = verts[v];
                let mut c = [0.0; 3];
                let mut wsum = 0.0;
                for &w in &nb[v] {
                    let q = verts[w as usize];
                    let wt = sizing(q).recip();
                    c = add(c, scale(q, wt));
                    wsum += wt;
                }
                let c = scale(c, 1.0 / wsum);
                let n = normals[v];
                let d = sub(c, p);
                let tangential = sub(d, scale(n, dot(d, n)));
                sdf.project(add(p, scale(tangential, step)), newton)
            })
            .collect();
        for (v, np) in moved.into_iter().enumerate() {
            let folds = vf[v].iter().any(|&fi| {
                let f = mesh.faces[fi];
                let pts = f.map(|x| mesh.verts[x as usize]);
                let old = tri_normal(pts[0], pts[1], pts[2]);
                let moved = f.map(|x| if x as usize == v { np } else { mesh.verts[x as usize] });
                let new = tri_normal(moved[0], moved[1], moved[2]);
                dot(old, new) < 0.5 * norm(old) * norm(new) || norm(new) < 1e-12
            });
            if !folds {
                mesh.verts[v] = np;
            }
        }
    }
}
