//! `protocol-report`: the statistics of a protocol folder (`scripts/protocol.sh`).
//!
//! ```text
//! protocol-report ROOT --size small --split test --commit abc1234 --command "scripts/protocol.sh small"
//! ```
//!
//! Reads every finished stage `ROOT/<evidence>/r<k>/<stage>/summary.json` and writes into ROOT:
//! `paper_protocol.json` / `.md` (means and 95 % t-intervals over runs, paired differences),
//! `failure.md` (per-sequence changes under adaptation and their causes) and
//! `plots/error_vs_iteration_<evidence>.png` (Figure 3 with interval bands and the paper's
//! final per-joint errors as dashed lines).

use anyhow::{Context, Result};
use clap::Parser;
use mocap_graph::protocol::{
    collect, curve_bands, failure_markdown, markdown, sequence_changes, summarise, write_results,
};
use mocap_graph::writers::{plot_bands, write_atomic, BandCurve};
use std::path::PathBuf;

/// The paper's per-joint errors (Tung et al. 2017, Table 1) drawn as references.
const PAPER_PER_JOINT: [(&str, f64); 2] =
    [("paper: Pretrained 101.6 mm", 101.6), ("paper: Pretrained+Self-Sup 64.4 mm", 64.4)];

#[derive(Parser)]
#[command(about = "Means, 95 % intervals and paired differences of a protocol folder")]
struct Args {
    /// The protocol's split folder (holding `<evidence>/r<k>/<stage>/`).
    root: PathBuf,
    /// The protocol size label recorded in the results.
    #[arg(long, default_value = "small")]
    size: String,
    /// The split label recorded in the results.
    #[arg(long, default_value = "test")]
    split: String,
    /// The commit recorded in the results.
    #[arg(long, default_value = "unknown")]
    commit: String,
    /// The command recorded in the results.
    #[arg(long, default_value = "scripts/protocol.sh")]
    command: String,
}

fn main() -> Result<()> {
    let a = Args::parse();
    let runs = collect(&a.root).with_context(|| format!("reading {}", a.root.display()))?;
    anyhow::ensure!(!runs.is_empty(), "no finished stage under {}", a.root.display());
    let res = summarise(&runs, &a.size, &a.split, &a.commit, &a.command);
    write_results(&a.root, &res)?;
    let changes = sequence_changes(&runs)?;
    let mut fail = String::from(
        "Per-sequence changes of adaptation against the run's pretrained network (means over \
         each sequence's frames). Causes: `orientation` (rotation error up > 20 deg), `limb \
         depth flips` (fraction of bones pointing the wrong way in depth up > 0.05), \
         `articulation` (PA-MPJPE up > 5 mm), else `other`.\n\n",
    );
    fail += &failure_markdown(&changes);
    write_atomic(&a.root.join("failure.md"), fail.as_bytes())?;
    let evidences: std::collections::BTreeSet<String> =
        runs.iter().map(|r| r.evidence.clone()).collect();
    for ev in evidences {
        let mut curves: Vec<BandCurve> = curve_bands(&runs, &ev)
            .into_iter()
            .map(|(label, pts)| BandCurve {
                label,
                points: pts.iter().map(|(x, i)| (*x, i.mean, i.lo, i.hi)).collect(),
                reference: false,
            })
            .collect();
        let (x0, x1) = curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.0))
            .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
        if curves.is_empty() {
            continue;
        }
        for (label, y) in PAPER_PER_JOINT {
            curves.push(BandCurve {
                label: label.into(),
                points: vec![(x0, y, y, y), (x1, y, y, y)],
                reference: true,
            });
        }
        let path = a.root.join("plots").join(format!("error_vs_iteration_{ev}.png"));
        plot_bands(
            &path,
            &format!("Per-joint error of the adapted frames, {ev} evidence (mean and 95 % interval over runs)"),
            "per-joint error (mm)",
            &curves,
        )?;
    }
    print!("{}", markdown(&res));
    Ok(())
}
