//! Per-stage timing of the optimisation steps (`graph-run --profile`).
//!
//! With profiling on, every step of a Train, Adapt or Optimize schedule records the wall time
//! of each node's forward and backward pass and of the whole step. A node's backward includes
//! what the node does there: the Regressor's is the CNN's backward pass and the optimiser's
//! update, the loss nodes' are their vector-Jacobian products. Evaluation passes are not timed.
//! The run writes `timing.json` (every step, in ms) and `timing.md` (median and minimum per
//! stage over the steps, the first step of each sequence excluded as a warm-up).

use serde::Serialize;
use std::time::Duration;

/// The times of one step: per node (forward, backward), and the whole step.
#[derive(Debug, Clone, Serialize)]
struct StepTimes {
    /// Per node in graph order: forward and backward wall time in ms.
    nodes_ms: Vec<[f64; 2]>,
    /// The whole step in ms (also the source's emission and the bookkeeping between nodes).
    step_ms: f64,
    /// Whether this was a sequence's (or the run's) first step.
    warmup: bool,
}

/// The timing record of a run.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct Profile {
    /// Node ids in graph order.
    ids: Vec<String>,
    /// Node kinds in graph order.
    kinds: Vec<String>,
    steps: Vec<StepTimes>,
    #[serde(skip)]
    current: Vec<[f64; 2]>,
    #[serde(skip)]
    next_is_warmup: bool,
}

/// One row of the summary table.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StageRow {
    /// `id (Kind) forward`, `... backward`, `other` or `step`.
    pub stage: String,
    /// Median over the timed steps, ms.
    pub median_ms: f64,
    /// Minimum over the timed steps, ms.
    pub min_ms: f64,
}

impl Profile {
    pub(crate) fn new(ids: Vec<String>, kinds: Vec<String>) -> Self {
        let n = ids.len();
        Self { ids, kinds, steps: Vec::new(), current: vec![[0.0; 2]; n], next_is_warmup: true }
    }

    /// Marks the next step as a warm-up (the first of a sequence).
    pub(crate) fn begin_sequence(&mut self) {
        self.next_is_warmup = true;
    }

    /// Starts a step: clears the per-node times.
    pub(crate) fn begin_step(&mut self) {
        self.current.iter_mut().for_each(|t| *t = [0.0; 2]);
    }

    /// Adds `d` to node `i`'s forward (`pass` 0) or backward (`pass` 1) time.
    pub(crate) fn add(&mut self, i: usize, pass: usize, d: Duration) {
        self.current[i][pass] += d.as_secs_f64() * 1e3;
    }

    /// Ends a step that took `total`.
    pub(crate) fn end_step(&mut self, total: Duration) {
        self.steps.push(StepTimes {
            nodes_ms: self.current.clone(),
            step_ms: total.as_secs_f64() * 1e3,
            warmup: std::mem::take(&mut self.next_is_warmup),
        });
    }

    /// Median and minimum per stage over the steps that are not warm-ups (all steps when
    /// every step is one). Stages that took no time in any step (nodes skipped in that pass)
    /// are left out; `other` is the step's time outside the nodes.
    pub(crate) fn rows(&self) -> Vec<StageRow> {
        let timed: Vec<&StepTimes> = match self.steps.iter().filter(|s| !s.warmup).count() {
            0 => self.steps.iter().collect(),
            _ => self.steps.iter().filter(|s| !s.warmup).collect(),
        };
        if timed.is_empty() {
            return Vec::new();
        }
        let row = |stage: String, mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            StageRow { stage, median_ms: v[(v.len() - 1) / 2], min_ms: v[0] }
        };
        let mut rows = Vec::new();
        for (i, (id, kind)) in self.ids.iter().zip(&self.kinds).enumerate() {
            for (pass, name) in [(0, "forward"), (1, "backward")] {
                let v: Vec<f64> = timed.iter().map(|s| s.nodes_ms[i][pass]).collect();
                if v.iter().any(|&t| t > 0.0) {
                    rows.push(row(format!("{id} ({kind}) {name}"), v));
                }
            }
        }
        let other: Vec<f64> = timed
            .iter()
            .map(|s| (s.step_ms - s.nodes_ms.iter().map(|t| t[0] + t[1]).sum::<f64>()).max(0.0))
            .collect();
        rows.push(row("other (source, bookkeeping)".into(), other));
        rows.push(row("step".into(), timed.iter().map(|s| s.step_ms).collect()));
        rows
    }

    /// The summary as a Markdown table.
    pub(crate) fn markdown(&self) -> String {
        let timed = self.steps.iter().filter(|s| !s.warmup).count();
        let mut md = format!(
            "Per-stage wall time of {} steps ({} timed; each sequence's first step is a \
             warm-up), ms:\n\n| stage | median | min |\n|---|---:|---:|\n",
            self.steps.len(),
            if timed == 0 { self.steps.len() } else { timed }
        );
        for r in self.rows() {
            md.push_str(&format!("| {} | {:.2} | {:.2} |\n", r.stage, r.median_ms, r.min_ms));
        }
        md
    }

    /// Whether any step was recorded.
    pub(crate) fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(x: f64) -> Duration {
        Duration::from_secs_f64(x / 1e3)
    }

    #[test]
    fn rows_take_medians_over_non_warmup_steps_and_account_for_the_rest() {
        let mut p = Profile::new(
            vec!["net".into(), "kpt".into()],
            vec!["Regressor".into(), "KeypointLoss".into()],
        );
        for (k, (fwd, bwd, total)) in
            [(100.0, 200.0, 400.0), (10.0, 20.0, 40.0), (12.0, 24.0, 50.0), (11.0, 22.0, 45.0)]
                .into_iter()
                .enumerate()
        {
            if k == 0 {
                p.begin_sequence();
            }
            p.begin_step();
            p.add(0, 0, ms(fwd));
            p.add(0, 1, ms(bwd));
            p.add(1, 0, ms(1.0));
            p.end_step(ms(total));
        }
        let rows = p.rows();
        let get =
            |s: &str| rows.iter().find(|r| r.stage == s).unwrap_or_else(|| panic!("{s}: {rows:?}"));
        // The warm-up (100 / 200 / 400) is excluded: medians of the other three.
        assert!((get("net (Regressor) forward").median_ms - 11.0).abs() < 1e-9);
        assert!((get("net (Regressor) backward").min_ms - 20.0).abs() < 1e-9);
        assert!((get("step").median_ms - 45.0).abs() < 1e-9);
        // other = step - sum of the nodes: 40-31, 50-37, 45-34 -> median 11.
        assert!((get("other (source, bookkeeping)").median_ms - 11.0).abs() < 1e-9);
        // The loss node never ran backward: no row for it.
        assert!(rows.iter().all(|r| r.stage != "kpt (KeypointLoss) backward"));
        assert!(p.markdown().contains("4 steps (3 timed"));
    }

    #[test]
    fn a_run_of_warmups_only_is_still_summarised() {
        let mut p = Profile::new(vec!["a".into()], vec!["K".into()]);
        p.begin_sequence();
        p.begin_step();
        p.add(0, 0, ms(3.0));
        p.end_step(ms(5.0));
        let rows = p.rows();
        assert_eq!(rows.len(), 3);
        assert!((rows[0].median_ms - 3.0).abs() < 1e-9);
    }
}
