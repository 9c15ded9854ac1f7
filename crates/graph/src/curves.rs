//! The curves of a run: each loss and their total against the iteration (averaged over
//! sequences), the per-joint error of the optimised frames, and the final evaluation's mean
//! losses.

use crate::engine::Graph;
use crate::nodes::SinkState;
use crate::writers::Curve;
use std::collections::HashMap;

/// Running sums of a curve over sequences.
#[derive(Default)]
struct CurveAcc {
    sums: Vec<(f64, usize)>,
}

impl CurveAcc {
    fn add(&mut self, it: usize, v: f64) {
        if self.sums.len() <= it {
            self.sums.resize(it + 1, (0.0, 0));
        }
        if v.is_finite() {
            self.sums[it].0 += v;
            self.sums[it].1 += 1;
        }
    }
    fn curve(&self, label: &str) -> Curve {
        Curve {
            label: label.to_string(),
            points: self
                .sums
                .iter()
                .enumerate()
                .filter(|(_, (_, n))| *n > 0)
                .map(|(i, (s, n))| (i as f64, s / *n as f64))
                .collect(),
        }
    }
}

/// The loss and error curves of a run, and the final evaluation's mean losses.
pub(crate) struct Recorder {
    loss_ids: Vec<String>,
    /// Loss node index -> position among the loss nodes.
    loss_pos: HashMap<usize, usize>,
    loss_curves: Vec<CurveAcc>,
    total_curve: CurveAcc,
    error_curve: CurveAcc,
    final_losses: Vec<(f64, usize)>,
    /// Per loss: optimisation steps recorded, and whether any gave a non-zero value.
    activity: Vec<(usize, bool)>,
}

impl Recorder {
    pub(crate) fn new(graph: &Graph) -> Self {
        let loss_ids = graph.loss_ids();
        let loss_pos = graph
            .kinds
            .iter()
            .enumerate()
            .filter(|(_, k)| k.is_loss())
            .enumerate()
            .map(|(j, (i, _))| (i, j))
            .collect();
        Self {
            loss_curves: loss_ids.iter().map(|_| CurveAcc::default()).collect(),
            final_losses: vec![(0.0, 0); loss_ids.len()],
            activity: vec![(0, false); loss_ids.len()],
            loss_ids,
            loss_pos,
            total_curve: CurveAcc::default(),
            error_curve: CurveAcc::default(),
        }
    }

    /// Records one optimisation step into the curves.
    pub(crate) fn record(&mut self, it: usize, losses: &[(usize, f64)], sinks: &mut SinkState) {
        let mut total = 0.0;
        for &(i, v) in losses {
            let j = self.loss_pos[&i];
            self.loss_curves[j].add(it, v);
            self.activity[j].0 += 1;
            self.activity[j].1 |= v != 0.0;
            total += v;
        }
        self.total_curve.add(it, total);
        if !sinks.frame_errors.is_empty() {
            let m: f64 = sinks.frame_errors.iter().map(|e| e.2.per_joint_mm).sum::<f64>()
                / sinks.frame_errors.len() as f64;
            self.error_curve.add(it, m);
            sinks.frame_errors.clear();
        }
    }

    /// Adds losses into the final means.
    pub(crate) fn add_final(&mut self, losses: &[(usize, f64)]) {
        for &(i, v) in losses {
            let e = &mut self.final_losses[self.loss_pos[&i]];
            e.0 += v;
            e.1 += 1;
        }
    }

    /// Every curve: the total, each loss, then the per-joint error.
    pub(crate) fn curves(&self) -> Vec<Curve> {
        let mut curves = vec![self.total_curve.curve("total loss")];
        for (id, c) in self.loss_ids.iter().zip(&self.loss_curves) {
            curves.push(c.curve(id));
        }
        curves.push(self.error_curve.curve("per-joint error (mm)"));
        curves
    }

    /// The losses that were exactly 0 at every optimisation step: they changed nothing, which
    /// is almost never what the pipeline meant (no evidence reached them, a weight of 0, a
    /// mask scaled away).
    pub(crate) fn silent_losses(&self) -> Vec<&str> {
        self.loss_ids
            .iter()
            .zip(&self.activity)
            .filter(|(_, (steps, nonzero))| *steps > 0 && !nonzero)
            .map(|(id, _)| id.as_str())
            .collect()
    }

    /// Logs a warning for each of [`Recorder::silent_losses`], saying why it may be silent.
    pub(crate) fn warn_silent_losses(&self) {
        for id in self.silent_losses() {
            tracing::warn!(
                "loss `{id}` was exactly 0 at every step, so it did not change the result: \
                 check that its evidence reaches it (the source's masks / flow / keypoints: a \
                 VideoFolder with `flow: Off` has no flow), its `weight`, and for a \
                 SegmentationLoss that the mask at its `scale` still has foreground pixels"
            );
        }
    }

    pub(crate) fn final_losses(&self) -> Vec<(String, f64)> {
        self.loss_ids
            .iter()
            .zip(&self.final_losses)
            .map(|(id, (s, n))| (id.clone(), if *n > 0 { s / *n as f64 } else { f64::NAN }))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A loss that stayed exactly 0 over every step is reported; one that moved is not, nor is
    /// a loss that was never optimised (Evaluate).
    #[test]
    fn losses_that_stay_zero_are_reported() {
        let mut r = Recorder {
            loss_ids: vec!["kpt".into(), "seg".into(), "flow".into()],
            loss_pos: [(3, 0), (4, 1), (5, 2)].into(),
            loss_curves: (0..3).map(|_| CurveAcc::default()).collect(),
            total_curve: CurveAcc::default(),
            error_curve: CurveAcc::default(),
            final_losses: vec![(0.0, 0); 3],
            activity: vec![(0, false); 3],
        };
        assert!(r.silent_losses().is_empty());
        let mut sinks = SinkState::default();
        for it in 0..3 {
            r.record(it, &[(3, 1.0 / (it + 1) as f64), (4, 0.0)], &mut sinks);
        }
        assert_eq!(r.silent_losses(), ["seg"]);
        r.record(3, &[(4, 1e-9)], &mut sinks);
        assert!(r.silent_losses().is_empty());
    }
}
