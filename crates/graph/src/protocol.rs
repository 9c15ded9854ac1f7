//! The evaluation protocol's statistics: means over independent runs with 95 % t-intervals,
//! paired differences between methods, the results file (`paper_protocol.json`), per-sequence
//! failure diagnostics and the error-against-iteration figure with interval bands.
//!
//! A protocol folder holds one run folder per (evidence mode, run, stage):
//! `ROOT/<evidence>/r<k>/<stage>/summary.json` (and `frames.json`), as `scripts/protocol.sh`
//! writes them. A run `k` is one pretraining and one set of evaluation sequences; the unit of
//! the statistics is the run (each run's metric is the mean over its frames), so an interval
//! covers the spread between pretrainings and between sequence sets.
//!
//! ```
//! use mocap_graph::protocol::{paired_interval, t_interval};
//!
//! let kpt = [70.0, 75.0, 80.0];
//! let all = [68.0, 72.5, 78.5];
//! let i = t_interval(&kpt).unwrap();
//! assert_eq!(i.mean, 75.0);
//! // sd 5, n 3: half width t(0.975, 2) * 5 / sqrt(3) = 4.303 * 2.887.
//! assert!((i.hi - 75.0 - 4.303 * 5.0 / 3f64.sqrt()).abs() < 1e-3);
//! // Paired: the differences -2, -2.5, -1.5 have mean -2 and sd 0.5: the run effect cancels.
//! let d = paired_interval(&all, &kpt).unwrap();
//! assert_eq!(d.mean, -2.0);
//! assert!(d.hi < 0.0);
//! ```

use crate::error::GraphError;
use crate::run::RunSummary;
use crate::writers::{write_atomic, write_json};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Two-sided 97.5 % quantiles of Student's t for 1..=30 degrees of freedom.
const T975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
    2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
    2.052, 2.048, 2.045, 2.042,
];

/// The 0.975 quantile of Student's t with `df` degrees of freedom (`df >= 1`; tabulated to
/// 30, then 40, 60, 120 and the normal 1.960, taking the next smaller tabulated `df`, which
/// errs on the wide side).
pub fn t975(df: usize) -> f64 {
    match df {
        0 => f64::NAN,
        1..=30 => T975[df - 1],
        31..=39 => 2.042,
        40..=59 => 2.021,
        60..=119 => 2.000,
        120..=999 => 1.980,
        _ => 1.960,
    }
}

/// A mean with its 95 % confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Interval {
    /// The mean.
    pub mean: f64,
    /// Lower end of the 95 % interval.
    pub lo: f64,
    /// Upper end of the 95 % interval.
    pub hi: f64,
}

/// The mean of `xs` and its 95 % t-interval (`mean +- t975(n - 1) s / sqrt(n)`, `s` the sample
/// standard deviation). `None` for fewer than two values or a non-finite one.
pub fn t_interval(xs: &[f64]) -> Option<Interval> {
    let n = xs.len();
    if n < 2 || xs.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let half = t975(n - 1) * (var / n as f64).sqrt();
    Some(Interval { mean, lo: mean - half, hi: mean + half })
}

/// [`t_interval`], or for a single value that value with an undefined (NaN, `null` in JSON)
/// interval; `None` for no value.
pub fn interval_or_single(xs: &[f64]) -> Option<Interval> {
    match xs {
        [] => None,
        [x] => Some(Interval { mean: *x, lo: f64::NAN, hi: f64::NAN }),
        _ => t_interval(xs),
    }
}

/// The t-interval of the paired differences `a[i] - b[i]` (same runs in the same order).
/// `None` when the lengths differ or [`t_interval`] gives none.
pub fn paired_interval(a: &[f64], b: &[f64]) -> Option<Interval> {
    if a.len() != b.len() {
        return None;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    t_interval(&d)
}

/// The four metrics of a method as intervals over runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodResult {
    /// Number of runs.
    pub runs: usize,
    /// Surface error, mm.
    pub surface_mm: Option<Interval>,
    /// Per-joint error (MPJPE), mm.
    pub per_joint_mm: Option<Interval>,
    /// Reconstruction error, mm.
    pub recon_mm: Option<Interval>,
    /// PA-MPJPE, mm.
    pub pa_mpjpe_mm: Option<Interval>,
}

/// Reads one metric of a run's metrics.
pub type Metric = fn(&crate::MethodMetrics) -> f64;

/// The metric names of [`MethodResult`], with their accessors into a run's metrics.
pub const METRICS: [(&str, Metric); 4] = [
    ("surface_mm", |m| m.surface_mm),
    ("per_joint_mm", |m| m.per_joint_mm),
    ("recon_mm", |m| m.recon_mm),
    ("pa_mpjpe_mm", |m| m.pa_mpjpe_mm),
];

/// One finished stage of a protocol run.
#[derive(Debug, Clone)]
pub struct StageRun {
    /// Evidence mode folder (`exact`, `detector`).
    pub evidence: String,
    /// Run number.
    pub run: usize,
    /// Stage folder name (`selfsup_kpt`, ...).
    pub stage: String,
    /// The run's summary.
    pub summary: RunSummary,
    /// Its folder.
    pub dir: PathBuf,
}

/// Reads every finished stage (`summary.json` present) under `root/<evidence>/r<k>/<stage>/`.
/// Unfinished stages (no summary yet) are skipped: the protocol is resumable.
pub fn collect(root: &Path) -> Result<Vec<StageRun>, GraphError> {
    let mut out = Vec::new();
    let list = |d: &Path| -> Result<Vec<PathBuf>, GraphError> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|e| GraphError::io("listing", d, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        v.sort();
        Ok(v)
    };
    for ev in list(root)? {
        let evidence = name_of(&ev);
        for rd in list(&ev)? {
            let Some(run) = name_of(&rd).strip_prefix('r').and_then(|k| k.parse::<usize>().ok())
            else {
                continue;
            };
            for sd in list(&rd)? {
                let file = sd.join("summary.json");
                let Ok(text) = std::fs::read_to_string(&file) else { continue };
                let summary: RunSummary = serde_json::from_str(&text).map_err(|source| {
                    GraphError::Json { what: file.display().to_string(), source }
                })?;
                out.push(StageRun {
                    evidence: evidence.clone(),
                    run,
                    stage: name_of(&sd),
                    summary,
                    dir: sd,
                });
            }
        }
    }
    Ok(out)
}

fn name_of(p: &Path) -> String {
    p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// A paired comparison of two stages reported under `differences`.
#[derive(Debug, Clone, Copy)]
pub struct Contrast {
    /// Key in the results (`kpt_seg_minus_kpt`).
    pub key: &'static str,
    /// The stage whose metric is subtracted from.
    pub a: &'static str,
    /// The stage subtracted.
    pub b: &'static str,
}

/// The issue's two ablation contrasts, then the extra ones the report shows.
pub const CONTRASTS: [Contrast; 8] = [
    Contrast { key: "kpt_seg_minus_kpt", a: "selfsup_kpt_seg", b: "selfsup_kpt" },
    Contrast { key: "all_minus_kpt_seg", a: "selfsup_all", b: "selfsup_kpt_seg" },
    Contrast { key: "all_minus_kpt", a: "selfsup_all", b: "selfsup_kpt" },
    Contrast { key: "all_minus_pretrained", a: "selfsup_all", b: "pretrained" },
    Contrast { key: "all_minus_optimization", a: "selfsup_all", b: "optimize" },
    Contrast { key: "all_minus_paper_all", a: "selfsup_all", b: "paper_all" },
    Contrast { key: "beyond_minus_all", a: "drift_prior_all", b: "selfsup_all" },
    Contrast { key: "prior_minus_anchor_only", a: "drift_prior_all", b: "drift_all" },
];

/// Everything the results file holds.
#[derive(Debug, Clone, Serialize)]
pub struct ProtocolResults {
    /// The protocol's size label (`small`, `full`).
    pub size: String,
    /// The split the table is on (`test`, `validation`).
    pub split: String,
    /// The commit that produced it.
    pub commit: String,
    /// The command that produced it.
    pub command: String,
    /// Per evidence mode and method name: the metrics over runs.
    #[serde(flatten)]
    pub modes: BTreeMap<String, BTreeMap<String, MethodResult>>,
    /// Per evidence mode and contrast key: the paired differences over runs.
    pub differences: BTreeMap<String, BTreeMap<String, MethodResult>>,
    /// Per evidence mode and method name: the stage folder name (for readers of the folders).
    pub stages: BTreeMap<String, BTreeMap<String, String>>,
}

/// The per-run values of `metric` of `stage` in `evidence`, keyed by run.
fn per_run(runs: &[StageRun], evidence: &str, stage: &str, metric: Metric) -> BTreeMap<usize, f64> {
    runs.iter()
        .filter(|r| r.evidence == evidence && r.stage == stage)
        .filter_map(|r| r.summary.metrics.as_ref().map(|m| (r.run, metric(m))))
        .collect()
}

/// The results over the stages found (`split` and the labels are recorded as given).
pub fn summarise(
    runs: &[StageRun],
    size: &str,
    split: &str,
    commit: &str,
    command: &str,
) -> ProtocolResults {
    let mut modes = BTreeMap::new();
    let mut differences = BTreeMap::new();
    let mut stages = BTreeMap::new();
    let evidences: std::collections::BTreeSet<&str> =
        runs.iter().map(|r| r.evidence.as_str()).collect();
    for ev in evidences {
        let mut methods = BTreeMap::new();
        let mut names = BTreeMap::new();
        let stage_names: std::collections::BTreeSet<&str> =
            runs.iter().filter(|r| r.evidence == ev).map(|r| r.stage.as_str()).collect();
        for st in stage_names {
            let Some(method) = runs
                .iter()
                .find(|r| r.evidence == ev && r.stage == st)
                .map(|r| r.summary.method.clone())
            else {
                continue;
            };
            let iv = |f| {
                let v: Vec<f64> = per_run(runs, ev, st, f).into_values().collect();
                interval_or_single(&v)
            };
            let n = per_run(runs, ev, st, |m| m.per_joint_mm).len();
            methods.insert(
                method.clone(),
                MethodResult {
                    runs: n,
                    surface_mm: iv(METRICS[0].1),
                    per_joint_mm: iv(METRICS[1].1),
                    recon_mm: iv(METRICS[2].1),
                    pa_mpjpe_mm: iv(METRICS[3].1),
                },
            );
            names.insert(method, st.to_string());
        }
        let mut diffs = BTreeMap::new();
        for c in CONTRASTS {
            let pair = |f| {
                let (a, b) = (per_run(runs, ev, c.a, f), per_run(runs, ev, c.b, f));
                let common: Vec<usize> = a.keys().filter(|k| b.contains_key(k)).copied().collect();
                let av: Vec<f64> = common.iter().map(|k| a[k]).collect();
                let bv: Vec<f64> = common.iter().map(|k| b[k]).collect();
                let d: Vec<f64> = av.iter().zip(&bv).map(|(x, y)| x - y).collect();
                (common.len(), interval_or_single(&d))
            };
            let (n, pj) = pair(METRICS[1].1);
            if n == 0 {
                continue;
            }
            diffs.insert(
                c.key.to_string(),
                MethodResult {
                    runs: n,
                    surface_mm: pair(METRICS[0].1).1,
                    per_joint_mm: pj,
                    recon_mm: pair(METRICS[2].1).1,
                    pa_mpjpe_mm: pair(METRICS[3].1).1,
                },
            );
        }
        modes.insert(ev.to_string(), methods);
        differences.insert(ev.to_string(), diffs);
        stages.insert(ev.to_string(), names);
    }
    ProtocolResults {
        size: size.into(),
        split: split.into(),
        commit: commit.into(),
        command: command.into(),
        modes,
        differences,
        stages,
    }
}

fn cell(i: &Option<Interval>) -> String {
    match i {
        Some(i) if i.lo.is_finite() => format!("{:.1} [{:.1}, {:.1}]", i.mean, i.lo, i.hi),
        Some(i) => format!("{:.1}", i.mean),
        None => "-".into(),
    }
}

/// The results as Markdown: a table per evidence mode (mean [95 % interval] over runs), then
/// the paired differences.
pub fn markdown(r: &ProtocolResults) -> String {
    let mut s = format!(
        "Protocol `{}`, {} split; mean [95 % t-interval] over runs, mm. Commit `{}`; `{}`.\n\n",
        r.size, r.split, r.commit, r.command
    );
    let head = "| method | runs | surface | per-joint | reconstruction | PA-MPJPE |\n|---|---:|---:|---:|---:|---:|\n";
    for (ev, methods) in &r.modes {
        s += &format!("### {ev} evidence\n\n{head}");
        // Stage order: the protocol's, then the rest alphabetically.
        let order = [
            "pretrained",
            "selfsup_kpt",
            "selfsup_kpt_seg",
            "selfsup_all",
            "paper_kpt",
            "paper_kpt_seg",
            "paper_all",
            "optimize",
        ];
        let stage_of =
            |m: &str| r.stages.get(ev).and_then(|n| n.get(m)).cloned().unwrap_or_default();
        let mut rows: Vec<(&String, &MethodResult)> = methods.iter().collect();
        rows.sort_by_key(|(m, _)| {
            let st = stage_of(m);
            (order.iter().position(|o| *o == st).unwrap_or(order.len()), st)
        });
        for (m, v) in rows {
            s += &format!(
                "| {m} | {} | {} | {} | {} | {} |\n",
                v.runs,
                cell(&v.surface_mm),
                cell(&v.per_joint_mm),
                cell(&v.recon_mm),
                cell(&v.pa_mpjpe_mm)
            );
        }
        if let Some(d) = r.differences.get(ev).filter(|d| !d.is_empty()) {
            s += &format!("\nPaired differences ({ev} evidence; below zero: the first is better):\n\n| difference | runs | surface | per-joint | reconstruction | PA-MPJPE |\n|---|---:|---:|---:|---:|---:|\n");
            for c in CONTRASTS {
                if let Some(v) = d.get(c.key) {
                    s += &format!(
                        "| `{}` ({} - {}) | {} | {} | {} | {} | {} |\n",
                        c.key,
                        c.a,
                        c.b,
                        v.runs,
                        cell(&v.surface_mm),
                        cell(&v.per_joint_mm),
                        cell(&v.recon_mm),
                        cell(&v.pa_mpjpe_mm)
                    );
                }
            }
        }
        s += "\n";
    }
    s
}

/// Writes `paper_protocol.json` and `paper_protocol.md` into `dir`.
pub fn write_results(dir: &Path, r: &ProtocolResults) -> Result<(), GraphError> {
    write_json(&dir.join("paper_protocol.json"), r)?;
    write_atomic(&dir.join("paper_protocol.md"), markdown(r).as_bytes())
}

// ---------------------------------------------------------------------------------------------

/// The per-joint error curve (error against iteration) of every stage, per evidence mode: the
/// mean over runs and its 95 % interval at each iteration all runs share.
pub fn curve_bands(runs: &[StageRun], evidence: &str) -> Vec<(String, Vec<(f64, Interval)>)> {
    let mut by_stage: BTreeMap<&str, Vec<&StageRun>> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.evidence == evidence) {
        by_stage.entry(r.stage.as_str()).or_default().push(r);
    }
    let mut out = Vec::new();
    for (_, rs) in by_stage {
        let curves: Vec<&Vec<(f64, f64)>> = rs
            .iter()
            .filter_map(|r| {
                r.summary
                    .curves
                    .iter()
                    .find(|c| c.label.starts_with("per-joint"))
                    .map(|c| &c.points)
            })
            .filter(|p| !p.is_empty())
            .collect();
        if curves.len() < 2 {
            continue;
        }
        let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
        let band: Vec<(f64, Interval)> = (0..len)
            .filter_map(|k| {
                let v: Vec<f64> = curves.iter().map(|c| c[k].1).collect();
                t_interval(&v).map(|i| (curves[0][k].0, i))
            })
            .collect();
        out.push((rs[0].summary.method.clone(), band));
    }
    out
}

// ---------------------------------------------------------------------------------------------

/// Per-sequence errors of one stage run: sequence name -> means of (per-joint, PA-MPJPE,
/// rotation, depth flips) over its frames.
pub fn sequence_means(dir: &Path) -> Result<BTreeMap<String, [f64; 4]>, GraphError> {
    let file = dir.join("frames.json");
    let text = std::fs::read_to_string(&file).map_err(|e| GraphError::io("reading", &file, e))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|source| GraphError::Json { what: file.display().to_string(), source })?;
    let mut acc: BTreeMap<String, ([f64; 4], [usize; 4])> = BTreeMap::new();
    for f in v.as_array().map(Vec::as_slice).unwrap_or(&[]) {
        let seq = f["sequence"].as_str().unwrap_or("?").to_string();
        let e = &f["errors"];
        let vals = ["per_joint_mm", "pa_mpjpe_mm", "rotation_deg", "depth_flips"]
            .map(|k| e[k].as_f64().unwrap_or(f64::NAN));
        let (s, n) = acc.entry(seq).or_insert(([0.0; 4], [0; 4]));
        for k in 0..4 {
            if vals[k].is_finite() {
                s[k] += vals[k];
                n[k] += 1;
            }
        }
    }
    Ok(acc
        .into_iter()
        .map(|(k, (s, n))| {
            (k, std::array::from_fn(|i| if n[i] == 0 { f64::NAN } else { s[i] / n[i] as f64 }))
        })
        .collect())
}

/// One sequence's change under adaptation.
#[derive(Debug, Clone, Serialize)]
pub struct SequenceChange {
    /// Evidence mode.
    pub evidence: String,
    /// Run.
    pub run: usize,
    /// The adapted stage.
    pub stage: String,
    /// Sequence name.
    pub sequence: String,
    /// Before (the pretrained network) and after: per-joint, PA-MPJPE, rotation (deg), depth
    /// flips (fraction of bones).
    pub before: [f64; 4],
    /// After adaptation.
    pub after: [f64; 4],
}

/// Every adapted stage's per-sequence change against the run's `pretrained` stage.
pub fn sequence_changes(runs: &[StageRun]) -> Result<Vec<SequenceChange>, GraphError> {
    let mut out = Vec::new();
    for base in runs.iter().filter(|r| r.stage == "pretrained") {
        let before = sequence_means(&base.dir)?;
        for r in runs.iter().filter(|r| {
            r.evidence == base.evidence && r.run == base.run && r.summary.schedule == "Adapt"
        }) {
            for (seq, after) in sequence_means(&r.dir)? {
                if let Some(b) = before.get(&seq) {
                    out.push(SequenceChange {
                        evidence: r.evidence.clone(),
                        run: r.run,
                        stage: r.stage.clone(),
                        sequence: seq,
                        before: *b,
                        after,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// Why a sequence's per-joint error rose: the largest of the changes in orientation
/// (rotation error up by more than 20 degrees), limb depth flips (up by more than 0.05) and
/// articulation (PA-MPJPE up by more than 5 mm); `other` when none is.
pub fn failure_cause(c: &SequenceChange) -> &'static str {
    let d_rot = c.after[2] - c.before[2];
    let d_flip = c.after[3] - c.before[3];
    let d_pa = c.after[1] - c.before[1];
    if d_rot > 20.0 {
        "orientation"
    } else if d_flip > 0.05 {
        "limb depth flips"
    } else if d_pa > 5.0 {
        "articulation"
    } else {
        "other"
    }
}

/// A Markdown failure analysis of the changes: per stage and evidence mode, how many
/// sequences got worse in per-joint error and in PA-MPJPE, the causes of the per-joint
/// failures, the mean changes, and the worst sequences.
pub fn failure_markdown(changes: &[SequenceChange]) -> String {
    let mut s = String::from(
        "| evidence | stage | sequences | per-joint worse | PA-MPJPE worse | causes of per-joint failures | mean change per-joint / PA / rotation (deg) / depth flips |\n|---|---|---:|---:|---:|---|---|\n",
    );
    let mut groups: BTreeMap<(String, String), Vec<&SequenceChange>> = BTreeMap::new();
    for c in changes {
        groups.entry((c.evidence.clone(), c.stage.clone())).or_default().push(c);
    }
    for ((ev, st), cs) in &groups {
        let n = cs.len();
        let worse: Vec<&&SequenceChange> = cs.iter().filter(|c| c.after[0] > c.before[0]).collect();
        let pa_worse = cs.iter().filter(|c| c.after[1] > c.before[1]).count();
        let mut causes: BTreeMap<&str, usize> = BTreeMap::new();
        for c in &worse {
            *causes.entry(failure_cause(c)).or_default() += 1;
        }
        let causes: Vec<String> = causes.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let mean = |k: usize| cs.iter().map(|c| c.after[k] - c.before[k]).sum::<f64>() / n as f64;
        s += &format!(
            "| {ev} | {st} | {n} | {} | {pa_worse} | {} | {:+.1} / {:+.1} / {:+.1} / {:+.3} |\n",
            worse.len(),
            if causes.is_empty() { "-".into() } else { causes.join(", ") },
            mean(0),
            mean(1),
            mean(2),
            mean(3)
        );
    }
    let mut worst: Vec<&SequenceChange> = changes.iter().collect();
    worst.sort_by(|a, b| (b.after[0] - b.before[0]).total_cmp(&(a.after[0] - a.before[0])));
    s += "\nThe sequences adaptation made worst (per-joint), before -> after:\n\n| evidence | run | stage | sequence | per-joint | PA-MPJPE | rotation (deg) | depth flips | cause |\n|---|---:|---|---|---|---|---|---|---|\n";
    for c in worst.iter().take(12).filter(|c| c.after[0] > c.before[0]) {
        s += &format!(
            "| {} | {} | {} | {} | {:.1} -> {:.1} | {:.1} -> {:.1} | {:.1} -> {:.1} | {:.3} -> {:.3} | {} |\n",
            c.evidence,
            c.run,
            c.stage,
            c.sequence,
            c.before[0],
            c.after[0],
            c.before[1],
            c.after[1],
            c.before[2],
            c.after[2],
            c.before[3],
            c.after[3],
            failure_cause(c)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MethodMetrics;

    #[test]
    fn t_interval_matches_a_hand_computation_and_needs_two_values() {
        // Mean 2, sample sd sqrt(2.5), n 5: half width 2.776 sqrt(2.5 / 5).
        let i = t_interval(&[0.0, 1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((i.mean - 2.0).abs() < 1e-12);
        assert!((i.hi - i.mean - 2.776 * 0.5f64.sqrt()).abs() < 1e-9, "{i:?}");
        assert!((i.mean - i.lo - (i.hi - i.mean)).abs() < 1e-12);
        assert!(t_interval(&[1.0]).is_none());
        assert!(t_interval(&[1.0, f64::NAN]).is_none());
        // Identical values: a zero-width interval.
        assert_eq!(t_interval(&[3.0, 3.0, 3.0]), Some(Interval { mean: 3.0, lo: 3.0, hi: 3.0 }));
        // The quantile table: decreasing towards the normal's 1.96.
        assert_eq!(t975(2), 4.303);
        assert!((1..2000).all(|d| t975(d) >= t975(d + 1) && t975(d) >= 1.96));
        assert!(t975(0).is_nan());
        let one = interval_or_single(&[4.0]).unwrap();
        assert!(one.mean == 4.0 && one.lo.is_nan() && one.hi.is_nan());
        assert!(interval_or_single(&[]).is_none());
        assert_eq!(interval_or_single(&[1.0, 3.0]), t_interval(&[1.0, 3.0]));
    }

    #[test]
    fn paired_differences_remove_the_shared_run_effect() {
        // Runs differ a lot (20 mm), the method effect is a constant -2 mm plus small noise:
        // the unpaired intervals overlap, the paired one is entirely below zero.
        let b = [60.0, 80.0, 100.0, 70.0];
        let a = [58.1, 77.9, 98.0, 68.2];
        let (ia, ib) = (t_interval(&a).unwrap(), t_interval(&b).unwrap());
        assert!(ia.hi > ib.lo);
        let d = paired_interval(&a, &b).unwrap();
        assert!(d.hi < 0.0 && d.lo > -3.0, "{d:?}");
        assert!((d.mean - (-1.95)).abs() < 1e-9);
        assert!(paired_interval(&a, &b[..3]).is_none());
    }

    fn stage(evidence: &str, run: usize, stage: &str, method: &str, pj: f64) -> StageRun {
        StageRun {
            evidence: evidence.into(),
            run,
            stage: stage.into(),
            summary: RunSummary {
                method: method.into(),
                schedule: "Adapt".into(),
                metrics: Some(MethodMetrics {
                    method: method.into(),
                    surface_mm: pj + 5.0,
                    per_joint_mm: pj,
                    recon_mm: pj - 1.0,
                    pa_mpjpe_mm: pj / 2.0,
                    frames: 10,
                }),
                losses: vec![],
                curves: vec![],
                out: PathBuf::new(),
                seconds: 0.0,
            },
            dir: PathBuf::new(),
        }
    }

    #[test]
    fn summaries_pair_the_contrasts_by_run_and_serialise_as_specified() {
        let mut runs = Vec::new();
        for (r, base) in [(1, 80.0), (2, 90.0), (3, 100.0)] {
            runs.push(stage("exact", r, "selfsup_kpt", "K", base));
            runs.push(stage("exact", r, "selfsup_kpt_seg", "KS", base - 2.0 - r as f64 * 0.1));
            runs.push(stage("exact", r, "selfsup_all", "A", base - 3.0));
        }
        // A run missing for one stage: the contrast pairs only the shared runs.
        runs.push(stage("exact", 4, "selfsup_kpt", "K", 95.0));
        let res = summarise(&runs, "small", "test", "abc", "scripts/protocol.sh");
        let k = &res.modes["exact"]["K"];
        assert_eq!(k.runs, 4);
        let d = &res.differences["exact"]["kpt_seg_minus_kpt"];
        assert_eq!(d.runs, 3);
        let pj = d.per_joint_mm.unwrap();
        assert!((pj.mean + 2.2).abs() < 1e-9 && pj.hi < 0.0, "{pj:?}");
        let a = res.differences["exact"]["all_minus_kpt_seg"].per_joint_mm.unwrap();
        assert!((a.mean + 0.8).abs() < 1e-9, "{a:?}");
        let json = serde_json::to_value(&res).unwrap();
        for key in ["mean", "lo", "hi"] {
            assert!(json["exact"]["K"]["per_joint_mm"][key].is_number(), "{json}");
            assert!(
                json["differences"]["exact"]["all_minus_kpt_seg"]["surface_mm"][key].is_number()
            );
        }
        assert_eq!(json["exact"]["K"]["runs"], 4);
        assert_eq!(json["commit"], "abc");
        assert!(markdown(&res).contains("| K | 4 |"));
    }

    #[test]
    fn failure_causes_name_the_largest_change() {
        let c = |before: [f64; 4], after: [f64; 4]| SequenceChange {
            evidence: "exact".into(),
            run: 1,
            stage: "s".into(),
            sequence: "q".into(),
            before,
            after,
        };
        assert_eq!(
            failure_cause(&c([100.0, 50.0, 10.0, 0.1], [130.0, 52.0, 160.0, 0.1])),
            "orientation"
        );
        assert_eq!(
            failure_cause(&c([100.0, 50.0, 10.0, 0.1], [110.0, 60.0, 12.0, 0.3])),
            "limb depth flips"
        );
        assert_eq!(
            failure_cause(&c([100.0, 50.0, 10.0, 0.1], [110.0, 60.0, 12.0, 0.1])),
            "articulation"
        );
        let md = failure_markdown(&[c([100.0, 50.0, 10.0, 0.1], [90.0, 45.0, 8.0, 0.1])]);
        assert!(md.contains("| exact | s | 1 | 0 | 0 | - |"), "{md}");
    }
}
