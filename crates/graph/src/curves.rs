//! The curves of a run: each loss and their total against the iteration (averaged over
//! sequences), the per-joint error of the optimised frames, and the final evaluation's mean
//! losses.

use crate::engine::Graph;
use crate::nodes::SinkState;
use crate::shard::Exact;
use crate::writers::Curve;
use std::collections::HashMap;

/// One addition to the curves, as a sharded run records it ([`crate::shard`]): replaying a
/// run's events in sequence order gives the unsharded run's curves and final losses exactly.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) enum Event {
    /// One optimisation step of a sequence: each loss by its position among the loss nodes,
    /// and the mean per-joint error of the step's frames when the Metrics node measured it.
    Step { sequence: usize, it: usize, losses: Vec<(usize, Exact)>, error: Option<Exact> },
    /// One final evaluation chunk's losses.
    Final { sequence: usize, losses: Vec<(usize, Exact)> },
}

impl Event {
    /// The sequence the event belongs to.
    pub(crate) fn sequence(&self) -> usize {
        match self {
            Event::Step { sequence, .. } | Event::Final { sequence, .. } => *sequence,
        }
    }
}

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

/// What a `Recorder` has recorded, as a training checkpoint keeps it (so that a resumed run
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
    /// The sequence being recorded.
    sequence: usize,
    /// Every addition, when kept ([`Recorder::keep_log`]).
    log: Option<Vec<Event>>,
    /// Per loss: optimisation steps recorded, and whether any gave a non-zero value.
    activity: Vec<(usize, bool)>,
}

impl Recorder {
    pub(crate) fn new(graph: &Graph) -> Self {
        let loss_pos = graph
            .kinds
            .iter()
            .enumerate()
            .filter(|(_, k)| k.is_loss())
            .enumerate()
            .map(|(j, (i, _))| (i, j))
            .collect();
        Self { loss_pos, ..Self::with_ids(graph.loss_ids()) }
    }

    fn with_ids(loss_ids: Vec<String>) -> Self {
        Self {
            loss_curves: loss_ids.iter().map(|_| CurveAcc::default()).collect(),
            final_losses: vec![(0.0, 0); loss_ids.len()],
            activity: vec![(0, false); loss_ids.len()],
            loss_ids,
            loss_pos: HashMap::new(),
            total_curve: CurveAcc::default(),
            error_curve: CurveAcc::default(),
            sequence: 0,
            log: None,
        }
    }

    /// The curves of recorded events (those of several shards, in sequence order).
    pub(crate) fn replay(loss_ids: Vec<String>, events: &[Event]) -> Self {
        let mut rec = Self::with_ids(loss_ids);
        for e in events {
            rec.apply(e.clone());
        }
        rec
    }

    /// Keeps every addition from now on ([`Recorder::log`]).
    pub(crate) fn keep_log(&mut self) {
        self.log = Some(Vec::new());
    }

    /// The kept additions (empty unless [`Recorder::keep_log`] was called).
    pub(crate) fn log(&self) -> &[Event] {
        self.log.as_deref().unwrap_or(&[])
    }

    /// The sequence the next additions belong to.
    pub(crate) fn begin_sequence(&mut self, sequence: usize) {
        self.sequence = sequence;
    }

    /// Records one optimisation step into the curves.
    pub(crate) fn record(&mut self, it: usize, losses: &[(usize, f64)], sinks: &mut SinkState) {
        let losses = losses.iter().map(|&(i, v)| (self.loss_pos[&i], Exact(v))).collect();
        let error = if sinks.frame_errors.is_empty() {
            None
        } else {
            let m: f64 = sinks.frame_errors.iter().map(|e| e.2.per_joint_mm).sum::<f64>()
                / sinks.frame_errors.len() as f64;
            sinks.frame_errors.clear();
            Some(Exact(m))
        };
        self.apply(Event::Step { sequence: self.sequence, it, losses, error });
    }

    /// Adds losses into the final means.
    pub(crate) fn add_final(&mut self, losses: &[(usize, f64)]) {
        let losses = losses.iter().map(|&(i, v)| (self.loss_pos[&i], Exact(v))).collect();
        self.apply(Event::Final { sequence: self.sequence, losses });
    }

    /// The one place the curves and final means accumulate.
    fn apply(&mut self, e: Event) {
        match &e {
            Event::Step { it, losses, error, .. } => {
                let mut total = 0.0;
                for &(j, Exact(v)) in losses {
                    self.loss_curves[j].add(*it, v);
                    self.activity[j].0 += 1;
                    self.activity[j].1 |= v != 0.0;
                    total += v;
                }
                self.total_curve.add(*it, total);
                if let Some(Exact(m)) = error {
                    self.error_curve.add(*it, *m);
                }
            }
            Event::Final { losses, .. } => {
                for &(j, Exact(v)) in losses {
                    let f = &mut self.final_losses[j];
                    f.0 += v;
                    f.1 += 1;
                }
            }
        }
        if let Some(log) = &mut self.log {
            log.push(e);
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
            sequence: 0,
            log: None,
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
