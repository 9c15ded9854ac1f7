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

/// What a [`Recorder`] has recorded, as a training checkpoint keeps it (so that a resumed run
/// reports the curves of the whole run, and a rerun of a finished one its final losses).
/// Sums are written as `null` when not finite (JSON has no NaN) and read back as NaN.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecordedCurves {
    /// The loss node ids, in the order of `losses` and `final_losses`.
    pub loss_ids: Vec<String>,
    /// Per loss node: per iteration the sum over sequences and their count.
    pub losses: Vec<Vec<(Option<f64>, usize)>>,
    /// The total loss, likewise.
    pub total: Vec<(Option<f64>, usize)>,
    /// The per-joint error, likewise.
    pub error: Vec<(Option<f64>, usize)>,
    /// Per loss node: the sum and count of the final pass's values.
    pub final_losses: Vec<(Option<f64>, usize)>,
}

fn to_json_sums(v: &[(f64, usize)]) -> Vec<(Option<f64>, usize)> {
    v.iter().map(|&(s, n)| (s.is_finite().then_some(s), n)).collect()
}

fn from_json_sums(v: &[(Option<f64>, usize)]) -> Vec<(f64, usize)> {
    v.iter().map(|&(s, n)| (s.unwrap_or(f64::NAN), n)).collect()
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
            self.loss_curves[self.loss_pos[&i]].add(it, v);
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

    /// What has been recorded so far.
    pub(crate) fn snapshot(&self) -> RecordedCurves {
        RecordedCurves {
            loss_ids: self.loss_ids.clone(),
            losses: self.loss_curves.iter().map(|c| to_json_sums(&c.sums)).collect(),
            total: to_json_sums(&self.total_curve.sums),
            error: to_json_sums(&self.error_curve.sums),
            final_losses: to_json_sums(&self.final_losses),
        }
    }

    /// Continues from a snapshot of a run of the same graph; `None` (and nothing changed) when
    /// its loss nodes are not this graph's.
    pub(crate) fn restore(&mut self, r: &RecordedCurves) -> Option<()> {
        if r.loss_ids != self.loss_ids
            || r.losses.len() != self.loss_curves.len()
            || r.final_losses.len() != self.final_losses.len()
        {
            return None;
        }
        for (c, sums) in self.loss_curves.iter_mut().zip(&r.losses) {
            c.sums = from_json_sums(sums);
        }
        self.total_curve.sums = from_json_sums(&r.total);
        self.error_curve.sums = from_json_sums(&r.error);
        self.final_losses = from_json_sums(&r.final_losses);
        Some(())
    }

    /// Forgets the final means (a resumed run whose last epoch is still to come).
    pub(crate) fn clear_final(&mut self) {
        self.final_losses.iter_mut().for_each(|e| *e = (0.0, 0));
    }

    pub(crate) fn final_losses(&self) -> Vec<(String, f64)> {
        self.loss_ids
            .iter()
            .zip(&self.final_losses)
            .map(|(id, (s, n))| (id.clone(), if *n > 0 { s / *n as f64 } else { f64::NAN }))
            .collect()
    }
}
