//! The flat parameter vector of the optimisers and the supervision loss: the paper's layout
//! ([`mocap_losses::ParameterLayout::PAPER`]: pose 69, shape 10, angles 3, translation 2,
//! focal 1), with the focal length stored as its logarithm. Every flat index in the crate
//! comes from [`GROUPS`].

use crate::sample::Params;
use mocap_losses::ParameterLayout;
use std::ops::Range;

/// The layout every flat parameter vector in the graph uses.
pub const LAYOUT: ParameterLayout = ParameterLayout::PAPER;

/// Where each group lies in a flat vector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Groups {
    /// Body pose.
    pub pose: Range<usize>,
    /// Shape.
    pub betas: Range<usize>,
    /// Camera angles.
    pub angles: Range<usize>,
    /// Translation.
    pub trans: Range<usize>,
    /// The log focal length.
    pub ln_focal: Range<usize>,
}

/// The groups of [`LAYOUT`].
pub const GROUPS: Groups = {
    let l = LAYOUT;
    let a = l.pose;
    let b = a + l.shape;
    let c = b + l.angles;
    let d = c + l.translation;
    Groups { pose: 0..a, betas: a..b, angles: b..c, trans: c..d, ln_focal: d..d + l.focal }
};

/// Values in a flat vector.
pub const FLAT: usize = GROUPS.ln_focal.end;

/// The focal entry's index.
pub const FOCAL: usize = GROUPS.ln_focal.start;

/// Parameters as a flat vector (focal as `ln f`, floored at `1e-3`).
pub fn to_flat(p: &Params) -> Vec<f32> {
    let mut v = Vec::with_capacity(FLAT);
    v.extend_from_slice(&p.pose);
    v.extend_from_slice(&p.betas);
    v.extend_from_slice(&p.angles);
    v.extend_from_slice(&p.trans);
    v.push(p.focal.max(1e-3).ln());
    v
}

/// Parameters from a flat vector (focal from `ln f`).
pub fn from_flat(v: &[f32]) -> Params {
    let g = &GROUPS;
    let a = &v[g.angles.clone()];
    let t = &v[g.trans.clone()];
    Params {
        pose: v[g.pose.clone()].to_vec(),
        betas: v[g.betas.clone()].to_vec(),
        angles: [a[0], a[1], a[2]],
        trans: [t[0], t[1]],
        focal: v[FOCAL].exp(),
        rotation_grad: [[0.0; 3]; 3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_groups_tile_the_paper_layout() {
        assert_eq!(FLAT, 85);
        assert_eq!(GROUPS.angles, 79..82);
        let p = Params {
            pose: (0..69).map(|i| i as f32 * 0.01).collect(),
            betas: (0..10).map(|i| -(i as f32)).collect(),
            angles: [3.0, 0.2, -0.1],
            trans: [0.1, -0.2],
            focal: 250.0,
            rotation_grad: [[0.0; 3]; 3],
        };
        let flat = to_flat(&p);
        assert_eq!(flat.len(), FLAT);
        let back = from_flat(&flat);
        assert_eq!(
            (back.pose, back.betas, back.angles, back.trans),
            (p.pose, p.betas, p.angles, p.trans)
        );
        assert!((back.focal - 250.0).abs() < 1e-3);
    }
}
