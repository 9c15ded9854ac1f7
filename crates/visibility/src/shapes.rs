//! Procedural closed meshes for tests, examples and benchmarks (no body model needed).

/// A mesh: vertices and triangles.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles (vertex indices).
    pub faces: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Appends another mesh (indices shifted).
    pub fn append(&mut self, other: &TriMesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.faces.extend(other.faces.iter().map(|f| [f[0] + base, f[1] + base, f[2] + base]));
    }

    /// The mesh moved by `offset`.
    pub fn translated(mut self, offset: [f32; 3]) -> Self {
        for v in &mut self.vertices {
            for k in 0..3 {
                v[k] += offset[k];
            }
        }
        self
    }
}

fn norm(a: [f32; 3]) -> f32 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// A closed capsule (cylinder with hemispherical caps) of radius `r` around the segment
/// `a`-`b`: `segments` vertices per ring, `cap_rings` rings per cap, `body_rings` extra rings
/// along the cylinder. Vertex count: `2 + (2 cap_rings + body_rings) segments`.
pub fn capsule(
    a: [f32; 3],
    b: [f32; 3],
    r: f32,
    segments: u32,
    cap_rings: u32,
    body_rings: u32,
) -> TriMesh {
    let segments = segments.max(3);
    let cap_rings = cap_rings.max(1);
    let mut d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let len = norm(d);
    if len > 0.0 {
        d = d.map(|x| x / len);
    } else {
        d = [0.0, 1.0, 0.0];
    }
    // An orthonormal basis (e1, e2) perpendicular to d.
    let helper = if d[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let mut e1 = [
        helper[1] * d[2] - helper[2] * d[1],
        helper[2] * d[0] - helper[0] * d[2],
        helper[0] * d[1] - helper[1] * d[0],
    ];
    let n1 = norm(e1);
    e1 = e1.map(|x| x / n1);
    let e2 =
        [d[1] * e1[2] - d[2] * e1[1], d[2] * e1[0] - d[0] * e1[2], d[0] * e1[1] - d[1] * e1[0]];
    // Rings: (centre, latitude).
    let half_pi = std::f32::consts::FRAC_PI_2;
    let mut rings: Vec<([f32; 3], f32)> = Vec::new();
    for k in 1..=cap_rings {
        rings.push((a, -half_pi + k as f32 * half_pi / cap_rings as f32));
    }
    for k in 1..=body_rings {
        let s = k as f32 / (body_rings + 1) as f32;
        rings.push((
            [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2])],
            0.0,
        ));
    }
    for k in 0..cap_rings {
        rings.push((b, k as f32 * half_pi / cap_rings as f32));
    }
    let mut m = TriMesh::default();
    m.vertices.push([a[0] - r * d[0], a[1] - r * d[1], a[2] - r * d[2]]);
    for &(c, phi) in &rings {
        let (sp, cp) = phi.sin_cos();
        for s in 0..segments {
            let th = s as f32 * std::f32::consts::TAU / segments as f32;
            let (st, ct) = th.sin_cos();
            m.vertices.push(std::array::from_fn(|k| {
                c[k] + r * (cp * (ct * e1[k] + st * e2[k]) + sp * d[k])
            }));
        }
    }
    m.vertices.push([b[0] + r * d[0], b[1] + r * d[1], b[2] + r * d[2]]);
    let ring = |i: u32, s: u32| 1 + i * segments + (s % segments);
    let nr = rings.len() as u32;
    for s in 0..segments {
        m.faces.push([0, ring(0, s + 1), ring(0, s)]);
    }
    for i in 0..nr - 1 {
        for s in 0..segments {
            let (p, q, r2, t) = (ring(i, s), ring(i, s + 1), ring(i + 1, s + 1), ring(i + 1, s));
            m.faces.push([p, q, r2]);
            m.faces.push([p, r2, t]);
        }
    }
    let top = m.vertices.len() as u32 - 1;
    for s in 0..segments {
        m.faces.push([top, ring(nr - 1, s), ring(nr - 1, s + 1)]);
    }
    m
}

/// A body-like mesh of seven capsules (torso, head, two arms with the right forearm crossing
/// in front of the torso, two legs), facing the camera at depth `z` (camera frame: y down).
/// `detail` scales the tessellation; `detail = 1` gives about 3 300 triangles, `detail = 2`
/// about 13 000.
pub fn capsule_body(z: f32, detail: u32) -> TriMesh {
    let d = detail.max(1);
    let seg = 24 * d;
    let mut m = TriMesh::default();
    let parts: [([f32; 3], [f32; 3], f32, u32); 7] = [
        ([0.0, -0.25, 0.0], [0.0, 0.30, 0.0], 0.16, 8 * d), // torso
        ([0.0, -0.55, 0.0], [0.0, -0.50, 0.0], 0.11, 0),    // head
        ([-0.20, -0.30, 0.0], [-0.55, 0.05, 0.0], 0.05, 6 * d), // left arm, hanging out
        ([0.20, -0.30, -0.05], [0.12, 0.0, -0.25], 0.05, 3 * d), // right upper arm, forward
        ([0.12, 0.0, -0.25], [-0.15, 0.05, -0.25], 0.045, 4 * d), // right forearm across the torso
        ([-0.09, 0.30, 0.0], [-0.11, 0.85, 0.0], 0.07, 8 * d), // left leg
        ([0.09, 0.30, 0.0], [0.11, 0.85, 0.0], 0.07, 8 * d), // right leg
    ];
    for (a, b, r, body) in parts {
        m.append(&capsule(a, b, r, seg, 3 * d, body));
    }
    m.translated([0.0, 0.0, z])
}
