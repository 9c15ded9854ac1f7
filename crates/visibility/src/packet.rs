//! The fast traversal: a flat BVH2 layout converted from obvhs's tree, refitted by this crate,
//! traced by packets of [`W`] rays from the camera centre with SIMD box and triangle tests.
//!
//! - **Layout.** A node holds the boxes of its two children (SoA, 64 bytes: one cache line) and
//!   their references (an inner node's index, or a leaf's range of BVH slots). Nodes are stored
//!   parents before children, so a refit is one reverse pass.
//! - **Origin-free slab tests.** Every ray starts at the origin, so a box's slab distances are
//!   `lo * (1 / d)` and `hi * (1 / d)`: one multiply per plane, the reciprocal computed once per
//!   ray.
//! - **Packets.** [`W`] = 16 rays with neighbouring directions (facet rays sorted by the Morton
//!   code of their direction; pixel rays in 4 x 4 tiles) walk the tree together: a child is
//!   entered when its box is hit by at least one live ray, and the box and triangle tests run
//!   over the 16 lanes at once (16 f32 lanes = one AVX-512 register, two AVX2 registers). An
//!   occlusion ray retires when it finds any hit (its `tmax` becomes `-inf`, so no box admits
//!   it any more), and the packet stops when all its rays are retired.
//! - **Exactness.** The triangle test is [`crate::mesh::Tri`]'s edge-function test evaluated in
//!   the same order of operations (no fused multiply-add), so every (ray, triangle) decision is
//!   bit-identical to the single-ray path; leaf boxes are padded by a relative `2^-20`, so the
//!   box tests' rounding never culls a triangle the triangle test would accept. The answer of
//!   an occlusion query is then "does any triangle pass the triangle test", whatever the tree
//!   or the order (the one exception would be a grazing ray whose computed `t = det / den` is
//!   off by more than the padding across the end of the segment); tests check it against an
//!   exhaustive scan and found no difference.
//!
//! The kernels are plain loops over `[f32; W]` arrays, compiled three times (AVX-512, AVX2 and
//! the baseline target) and chosen at run time; the compiler vectorises them, and the lane
//! masks are taken with compare-to-mask intrinsics ([`le_mask`]).

// The kernels index several per-lane arrays in step.
#![allow(clippy::needless_range_loop)]

use glam::Vec3A;

use crate::mesh::Tri;

/// Rays per packet.
pub(crate) const W: usize = 16;

/// One value per lane.
pub(crate) type Lanes = [f32; W];

/// A BVH2 node: its two children's boxes (`lo[axis][child]`, `hi[axis][child]`) and references.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub(crate) struct Node {
    lo: [[f32; 2]; 3],
    hi: [[f32; 2]; 3],
    /// Child `c`: the node index when `count[c] == 0`, else the first BVH slot of the leaf.
    child: [u32; 2],
    /// Child `c`: 0 for an inner node, else the number of triangles of the leaf.
    count: [u16; 2],
    /// Traversal order: bits 0-1 the axis along which the children's centres differ most,
    /// bit 2 set when child 1's centre is the lower one on that axis.
    order: u32,
}

impl Node {
    /// Which child to visit first for rays whose direction has the given signs (`neg[axis]`).
    #[inline(always)]
    fn near(&self, neg: [bool; 3]) -> usize {
        let axis = (self.order & 3) as usize;
        let lower = ((self.order >> 2) & 1) as usize;
        if neg[axis.min(2)] {
            1 - lower
        } else {
            lower
        }
    }
}

/// The flat tree (empty for an empty mesh).
#[derive(Clone, Debug, Default)]
pub(crate) struct Flat {
    pub nodes: Vec<Node>,
}

/// Relative padding of leaf boxes (see the module documentation).
const PAD: f32 = 1.0 / (1u32 << 20) as f32;

impl Flat {
    /// The layout of an obvhs BVH2 (boxes are filled by [`Flat::refit`]).
    pub fn from_bvh2(b: &obvhs::bvh2::Bvh2) -> Self {
        let src = &b.nodes;
        let Some(root) = src.first() else { return Self::default() };
        if root.is_leaf() {
            // A single leaf: a root whose two children are that leaf (tested twice; harmless
            // for both query kinds).
            let n = Node {
                child: [root.first_index; 2],
                count: [root.prim_count as u16; 2],
                ..Node::default()
            };
            return Self { nodes: vec![n] };
        }
        // Depth-first preorder (a node, then its first child's subtree, then the second's):
        // the first child sits next to its parent in memory.
        let mut nodes: Vec<Node> = Vec::new();
        // (obvhs node, parent in `nodes`, which child of the parent)
        let mut stack = vec![(0usize, usize::MAX, 0usize)];
        while let Some((s, parent, which)) = stack.pop() {
            let me = nodes.len();
            nodes.push(Node::default());
            if parent != usize::MAX {
                nodes[parent].child[which] = me as u32;
            }
            let first = src[s].first_index as usize;
            for c in (0..2).rev() {
                let cs = &src[first + c];
                if cs.is_leaf() {
                    nodes[me].child[c] = cs.first_index;
                    nodes[me].count[c] = cs.prim_count as u16;
                } else {
                    stack.push((first + c, me, c));
                }
            }
        }
        Self { nodes }
    }

    /// Recomputes every box, bottom-up; `leaf(first, count)` returns the box of the triangles
    /// in BVH slots `first..first + count` (and may update them); leaf boxes are padded.
    pub fn refit(&mut self, mut leaf: impl FnMut(usize, usize) -> (Vec3A, Vec3A)) {
        for i in (0..self.nodes.len()).rev() {
            let mut lo = [Vec3A::ZERO; 2];
            let mut hi = [Vec3A::ZERO; 2];
            for c in 0..2 {
                let n = &self.nodes[i];
                (lo[c], hi[c]) = if n.count[c] > 0 {
                    let (l, h) = leaf(n.child[c] as usize, n.count[c] as usize);
                    let m = l.abs().max(h.abs()) * PAD + Vec3A::splat(f32::MIN_POSITIVE);
                    (l - m, h + m)
                } else {
                    let ch = &self.nodes[n.child[c] as usize];
                    let l0 = Vec3A::new(ch.lo[0][0], ch.lo[1][0], ch.lo[2][0]);
                    let l1 = Vec3A::new(ch.lo[0][1], ch.lo[1][1], ch.lo[2][1]);
                    let h0 = Vec3A::new(ch.hi[0][0], ch.hi[1][0], ch.hi[2][0]);
                    let h1 = Vec3A::new(ch.hi[0][1], ch.hi[1][1], ch.hi[2][1]);
                    (l0.min(l1), h0.max(h1))
                };
            }
            let n = &mut self.nodes[i];
            let (l0, l1, h0, h1) =
                (lo[0].to_array(), lo[1].to_array(), hi[0].to_array(), hi[1].to_array());
            for k in 0..3 {
                n.lo[k] = [l0[k], l1[k]];
                n.hi[k] = [h0[k], h1[k]];
            }
            // Twice the centre difference of the children; order along its largest axis.
            let dc = ((lo[1] + hi[1]) - (lo[0] + hi[0])).to_array();
            let axis = if dc[0].abs() >= dc[1].abs() && dc[0].abs() >= dc[2].abs() {
                0
            } else if dc[1].abs() >= dc[2].abs() {
                1
            } else {
                2
            };
            n.order = axis as u32 | (((dc[axis] < 0.0) as u32) << 2);
        }
    }

    /// `(first slot, lo, hi)` of every leaf (padded boxes).
    pub fn leaf_boxes(&self) -> impl Iterator<Item = (usize, Vec3A, Vec3A)> + '_ {
        self.nodes.iter().flat_map(|n| {
            (0..2).filter(move |&c| n.count[c] > 0).map(move |c| {
                let lo = Vec3A::new(n.lo[0][c], n.lo[1][c], n.lo[2][c]);
                (n.child[c] as usize, lo, Vec3A::new(n.hi[0][c], n.hi[1][c], n.hi[2][c]))
            })
        })
    }

    /// The root box (`None` for an empty tree).
    pub fn root_box(&self) -> Option<([f32; 3], [f32; 3])> {
        let n = self.nodes.first()?;
        let mut l = [0.0f32; 3];
        let mut h = [0.0f32; 3];
        for k in 0..3 {
            l[k] = n.lo[k][0].min(n.lo[k][1]);
            h[k] = n.hi[k][0].max(n.hi[k][1]);
        }
        Some((l, h))
    }

    /// Sum of the half areas of the inner nodes' boxes (the root's included) over the root's
    /// (0 for an empty tree).
    pub fn sah_cost(&self) -> f32 {
        let half_area = |l: [f32; 3], h: [f32; 3]| {
            let e = [h[0] - l[0], h[1] - l[1], h[2] - l[2]];
            e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
        };
        let Some((l, h)) = self.root_box() else { return 0.0 };
        let root = half_area(l, h).max(f32::MIN_POSITIVE);
        let mut inner = root;
        for n in &self.nodes {
            for c in 0..2 {
                if n.count[c] == 0 {
                    let l = [n.lo[0][c], n.lo[1][c], n.lo[2][c]];
                    inner += half_area(l, [n.hi[0][c], n.hi[1][c], n.hi[2][c]]);
                }
            }
        }
        inner / root
    }
}

#[inline(always)]
fn mn(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

#[inline(always)]
fn mx(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// `1 / d` per lane and axis, with zero components replaced by a tiny value of the same sign
/// (the slab of a parallel axis then spans everything or nothing, as it should).
#[inline(always)]
fn reciprocals(d: &[Lanes; 3]) -> [Lanes; 3] {
    let mut inv = [[0.0; W]; 3];
    for a in 0..3 {
        for i in 0..W {
            let x = d[a][i];
            let x = if x.abs() < 1e-30 { 1e-30f32.copysign(x) } else { x };
            inv[a][i] = 1.0 / x;
        }
    }
    inv
}

/// Lanes whose segment `t d`, `t` in `[0, tmax]`, meets child `c`'s box (a bit mask).
#[inline(always)]
fn box_mask<const L: u8>(n: &Node, c: usize, inv: &[Lanes; 3], tmin: f32, tmax: &Lanes) -> u32 {
    let (lx, ly, lz) = (n.lo[0][c], n.lo[1][c], n.lo[2][c]);
    let (hx, hy, hz) = (n.hi[0][c], n.hi[1][c], n.hi[2][c]);
    let mut tn = [0.0; W];
    let mut tf = [0.0; W];
    for i in 0..W {
        let (ax, bx) = (lx * inv[0][i], hx * inv[0][i]);
        let (ay, by) = (ly * inv[1][i], hy * inv[1][i]);
        let (az, bz) = (lz * inv[2][i], hz * inv[2][i]);
        tn[i] = mx(mx(mn(ax, bx), mn(ay, by)), mx(mn(az, bz), tmin));
        tf[i] = mn(mn(mx(ax, bx), mx(ay, by)), mn(mx(az, bz), tmax[i]));
    }
    le_mask::<L>(&tn, &tf)
}

/// The bit mask of lanes with `a[i] <= b[i]` (false for NaN), with the instruction set `L`
/// (2: AVX-512, 1: AVX2, 0: SSE2) the caller is compiled for.
#[inline(always)]
fn le_mask<const L: u8>(a: &Lanes, b: &Lanes) -> u32 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: `L` is the level of the `dispatch!` wrapper this is inlined into, which runs
        // only on CPUs with those features (runtime detection); loads are unaligned-safe and
        // within the two arrays of 16 f32.
        unsafe {
            if L == 2 {
                let (x, y) = (_mm512_loadu_ps(a.as_ptr()), _mm512_loadu_ps(b.as_ptr()));
                return _mm512_cmp_ps_mask::<_CMP_LE_OQ>(x, y) as u32;
            }
            if L == 1 {
                let mut m = 0u32;
                for h in 0..2 {
                    let x = _mm256_loadu_ps(a.as_ptr().add(8 * h));
                    let y = _mm256_loadu_ps(b.as_ptr().add(8 * h));
                    m |= (_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(x, y)) as u32) << (8 * h);
                }
                return m;
            }
            let mut m = 0u32;
            for q in 0..4 {
                let x = _mm_loadu_ps(a.as_ptr().add(4 * q));
                let y = _mm_loadu_ps(b.as_ptr().add(4 * q));
                m |= (_mm_movemask_ps(_mm_cmple_ps(x, y)) as u32) << (4 * q);
            }
            m
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut m = 0u32;
        for i in 0..W {
            m |= ((a[i] <= b[i]) as u32) << i;
        }
        m
    }
}

/// The edge-function test of [`Tri::intersect`] on all lanes, applied: a lane that hits
/// triangle `id` within its range gets `tmax = t`, `slot = id` (`CLOSEST`) or retires
/// (`tmax = -inf`; the slot is not tracked).
#[inline(always)]
fn tri_update<const CLOSEST: bool>(t: &Tri, id: u32, p: &mut Packet) {
    let (d, tmin) = (&p.d, p.tmin);
    for i in 0..W {
        let (x, y, z) = (d[0][i], d[1][i], d[2][i]);
        let wa = (x * t.na[0] + y * t.na[1]) + z * t.na[2];
        let wb = (x * t.nb[0] + y * t.nb[1]) + z * t.nb[2];
        let wc = (x * t.nc[0] + y * t.nc[1]) + z * t.nc[2];
        let den = (x * t.n[0] + y * t.n[1]) + z * t.n[2];
        let s = t.det / den;
        let pos = (wa >= 0.0) & (wb >= 0.0) & (wc >= 0.0);
        let neg = (wa <= 0.0) & (wb <= 0.0) & (wc <= 0.0);
        // Closest hit keeps the first of equal distances (strictly nearer replaces).
        let within = if CLOSEST { s < p.tmax[i] } else { s <= p.tmax[i] };
        let hit = (pos | neg) & (den != 0.0) & (s >= tmin) & within;
        let new_t = if CLOSEST { s } else { f32::NEG_INFINITY };
        p.tmax[i] = if hit { new_t } else { p.tmax[i] };
        if CLOSEST {
            p.slot[i] = if hit { id } else { p.slot[i] };
        }
    }
}

/// A packet's rays `t d`, `t` in `[tmin, tmax[i]]`: directions, per-lane `tmax` (below `tmin`:
/// retired or unused lane) and, for closest-hit queries, the BVH slot of the hit found
/// (`u32::MAX`: none).
pub(crate) struct Packet {
    pub d: [Lanes; 3],
    pub tmin: f32,
    pub tmax: Lanes,
    pub slot: [u32; W],
}

impl Packet {
    /// All lanes unused (direction +z, retired), `tmin = 0`.
    pub fn new() -> Self {
        Self {
            d: [[0.0; W], [0.0; W], [1.0; W]],
            tmin: 0.0,
            tmax: [f32::NEG_INFINITY; W],
            slot: [u32::MAX; W],
        }
    }

    /// Sets lane `i` to the ray `t d`, `t` up to `tmax`.
    #[inline]
    pub fn set(&mut self, i: usize, d: [f32; 3], tmax: f32) {
        for (a, x) in d.into_iter().enumerate() {
            self.d[a][i] = x;
        }
        self.tmax[i] = tmax;
    }

    /// Lanes still tracing (`tmax >= tmin`), as a bit mask.
    #[inline(always)]
    fn live<const L: u8>(&self) -> u32 {
        le_mask::<L>(&[self.tmin; W], &self.tmax)
    }
}

/// Traces a packet through the tree: for `CLOSEST`, the nearest hit per lane (`tmax` becomes
/// its distance, `slot` its triangle); otherwise any hit on `[tmin, tmax]` (`tmax` becomes
/// `-inf`). `stack` is scratch.
#[inline(always)]
fn trace<const CLOSEST: bool, const L: u8>(
    nodes: &[Node],
    tris: &[Tri],
    p: &mut Packet,
    stack: &mut Vec<u32>,
) {
    if nodes.is_empty() {
        return;
    }
    let inv = reciprocals(&p.d);
    let live = p.live::<L>();
    if live == 0 {
        return;
    }
    let f = live.trailing_zeros() as usize;
    let neg = [p.d[0][f] < 0.0, p.d[1][f] < 0.0, p.d[2][f] < 0.0];
    stack.clear();
    stack.push(0);
    while let Some(ni) = stack.pop() {
        let n = &nodes[ni as usize];
        let m = [
            box_mask::<L>(n, 0, &inv, p.tmin, &p.tmax),
            box_mask::<L>(n, 1, &inv, p.tmin, &p.tmax),
        ];
        let near = n.near(neg);
        for c in [near, 1 - near] {
            if m[c] == 0 || n.count[c] == 0 {
                continue;
            }
            let a = n.child[c] as usize;
            for (k, t) in tris[a..a + n.count[c] as usize].iter().enumerate() {
                tri_update::<CLOSEST>(t, (a + k) as u32, p);
            }
            if !CLOSEST && p.live::<L>() == 0 {
                return;
            }
        }
        let far = 1 - near;
        if m[far] != 0 && n.count[far] == 0 {
            stack.push(n.child[far]);
        }
        if m[near] != 0 && n.count[near] == 0 {
            stack.push(n.child[near]);
        }
    }
}

/// Runs `$body` (a closure-free block using the generic kernels) compiled for AVX-512, AVX2
/// or the baseline target, chosen at run time.
macro_rules! dispatch {
    (fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        pub(crate) fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn generic<const L: u8>($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
                fn avx512($($arg: $ty),*) {
                    generic::<2>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
                fn avx2($($arg: $ty),*) {
                    generic::<1>($($arg),*)
                }
                if simd_level() == 2 {
                    // SAFETY: the CPU has the features `avx512` is compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if simd_level() == 1 {
                    // SAFETY: the CPU has the features `avx2` is compiled for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            generic::<0>($($arg),*)
        }
    };
}

/// 2: AVX-512 (F, VL, BW, DQ), 1: AVX2 + FMA, 0: baseline; `MOCAP_VIS_SIMD=0|1|2` caps it (for
/// tests and measurements of the fallbacks).
#[cfg(target_arch = "x86_64")]
pub(crate) fn simd_level() -> u8 {
    use std::sync::atomic::{AtomicU8, Ordering};
    static LEVEL: AtomicU8 = AtomicU8::new(u8::MAX);
    let l = LEVEL.load(Ordering::Relaxed);
    if l != u8::MAX {
        return l;
    }
    let common = std::arch::is_x86_feature_detected!("bmi1")
        && std::arch::is_x86_feature_detected!("bmi2")
        && std::arch::is_x86_feature_detected!("lzcnt")
        && std::arch::is_x86_feature_detected!("popcnt")
        && std::arch::is_x86_feature_detected!("fma");
    let mut l = if common
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512vl")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512dq")
    {
        2
    } else if common && std::arch::is_x86_feature_detected!("avx2") {
        1
    } else {
        0
    };
    if let Some(cap) = std::env::var("MOCAP_VIS_SIMD").ok().and_then(|s| s.parse::<u8>().ok()) {
        l = l.min(cap);
    }
    LEVEL.store(l, Ordering::Relaxed);
    l
}

/// The instruction set the packet kernels run with: "avx512", "avx2" or "baseline".
pub fn simd_name() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        match simd_level() {
            2 => return "avx512",
            1 => return "avx2",
            _ => {}
        }
    }
    "baseline"
}

dispatch! {
    fn occlusion_chunk(
        nodes: &[Node],
        tris: &[Tri],
        order: &[u32],
        tmax0: f32,
        out: &mut [bool],
    ) {
        let mut stack = Vec::with_capacity(64);
        for (ord, o) in order.chunks(W).zip(out.chunks_mut(W)) {
            let mut p = Packet::new();
            for (i, &s) in ord.iter().enumerate() {
                let s = s as usize;
                let c = tris[s].c;
                let ok = !tris[s].is_degenerate() && c != [0.0; 3];
                p.set(i, c, if ok { tmax0 } else { f32::NEG_INFINITY });
            }
            trace::<false, L>(nodes, tris, &mut p, &mut stack);
            for (i, v) in o.iter_mut().enumerate() {
                // Retired lanes (hit something, or degenerate) have tmax = -inf.
                *v = p.tmax[i] >= 0.0;
            }
        }
    }
}

dispatch! {
    fn trace_packet(nodes: &[Node], tris: &[Tri], closest: bool, p: &mut Packet, stack: &mut Vec<u32>) {
        if closest {
            trace::<true, L>(nodes, tris, p, stack)
        } else {
            trace::<false, L>(nodes, tris, p, stack)
        }
    }
}

dispatch! {
    fn closest_packets(nodes: &[Node], tris: &[Tri], packets: &mut [Packet]) {
        let mut stack = Vec::with_capacity(64);
        for p in packets {
            trace::<true, L>(nodes, tris, p, &mut stack);
        }
    }
}
