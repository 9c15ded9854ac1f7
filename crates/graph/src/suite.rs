//! Suites: a list of pipelines run one after the other into sibling folders, with one report.
//!
//! ```ron
//! Suite(
//!     name: "demo",
//!     stages: [
//!         (name: "pretrain", pipeline: "demo/pretrain.ron"),
//!         (name: "pretrained", pipeline: "demo/pretrained.ron"),
//!     ],
//! )
//! ```
//!
//! Stage `name` is the folder under the suite's output folder; pipeline paths are relative to
//! the suite file. A stage's Regressor can name an earlier stage's checkpoint as `"@stage"`.
//! The suite writes `metrics.json` and `metrics.md` (every method), `report.md` (the table, the
//! error-vs-iteration plot, the loss plots and overlays) and `plots/error_vs_iteration.png`.

use crate::error::GraphError;
use crate::metrics::{markdown_table, MethodMetrics};
use crate::run::{run_pipeline, RunOptions, RunSummary};
use crate::writers::{plot, write_atomic, write_json, Curve};
use crate::{Location, Pipeline, PipelineError};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// One stage of a suite.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    /// Output folder name (under the suite's folder).
    pub name: String,
    /// The pipeline file, relative to the suite file.
    pub pipeline: PathBuf,
}

/// A suite file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename = "Suite")]
pub struct Suite {
    /// Title of the report.
    #[serde(default)]
    pub name: Option<String>,
    /// The stages, in order.
    pub stages: Vec<Stage>,
}

/// Whether a pipeline file's text is a suite (its first item is `Suite(`).
pub fn is_suite(text: &str) -> bool {
    text.lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with("//"))
        .is_some_and(|l| l.starts_with("Suite"))
}

/// A parsed suite with every stage pipeline validated.
#[derive(Debug, Clone)]
pub struct LoadedSuite {
    /// The file.
    pub file: PathBuf,
    /// Its contents.
    pub suite: Suite,
    /// The stages' pipelines, validated.
    pub pipelines: Vec<Pipeline>,
}

/// Parses a suite and validates all its pipelines before anything runs.
pub fn load_suite(path: &Path, text: &str) -> Result<LoadedSuite, PipelineError> {
    load_suite_with(path, text, &[])
}

/// [`load_suite`] with command-line overrides: each applies to every stage whose pipeline has
/// its node (or, for `schedule.FIELD`, a schedule with settings), and must apply to one at
/// least.
pub fn load_suite_with(
    path: &Path,
    text: &str,
    overrides: &[(String, String)],
) -> Result<LoadedSuite, PipelineError> {
    let options =
        ron::Options::default().with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME);
    let suite: Suite = options.from_str(text).map_err(|e| PipelineError {
        file: path.to_path_buf(),
        location: Some(Location { line: e.span.start.line, col: e.span.start.col }),
        message: e.code.to_string(),
        hint: Some("a suite is `Suite(stages: [(name: \"..\", pipeline: \"..\"), ..])`".into()),
    })?;
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let mut pipelines = Vec::new();
    let mut used = vec![false; overrides.len()];
    for s in &suite.stages {
        let file = dir.join(&s.pipeline);
        let p = Pipeline::load(&file)?;
        let mut mine = Vec::new();
        for (k, o) in overrides.iter().enumerate() {
            if crate::compose::apply_override(&p.text, &o.0, &o.1).is_ok() {
                used[k] = true;
                mine.push(o.clone());
            }
        }
        pipelines.push(if mine.is_empty() {
            p
        } else {
            Pipeline::parse_with(&p.text, &file, &mine)?
        });
    }
    if let Some(k) = used.iter().position(|u| !u) {
        return Err(PipelineError {
            file: path.to_path_buf(),
            location: None,
            message: format!("the override `{}` applies to no stage of the suite", overrides[k].0),
            hint: Some("overrides are NODE.FIELD or schedule.FIELD of a stage's pipeline".into()),
        });
    }
    Ok(LoadedSuite { file: path.to_path_buf(), suite, pipelines })
}

/// Runs every stage into `out/<stage>` and writes the report.
pub fn run_suite(
    s: &LoadedSuite,
    out: &Path,
    opts: &RunOptions,
) -> Result<Vec<RunSummary>, GraphError> {
    let _lock = crate::folder::FolderLock::acquire(out)?;
    crate::folder::clean_temporaries(out, &["plots"]);
    crate::folder::remove_stale_outputs(out)?;
    let mut summaries = Vec::new();
    for (stage, p) in s.suite.stages.iter().zip(&s.pipelines) {
        let dir = out.join(&stage.name);
        let _span = tracing::info_span!("stage", name = stage.name.as_str()).entered();
        tracing::info!("stage `{}`: {}", stage.name, p.file.display());
        let sum = run_pipeline(p, &dir, opts)
            .map_err(|e| e.context(format!("stage `{}`", stage.name)))?;
        tracing::info!("stage `{}` done in {:.1} s", stage.name, sum.seconds);
        summaries.push(sum);
    }
    write_report(s, out, &summaries)?;
    Ok(summaries)
}

fn write_report(s: &LoadedSuite, out: &Path, sums: &[RunSummary]) -> Result<(), GraphError> {
    let rows: Vec<MethodMetrics> = sums.iter().filter_map(|r| r.metrics.clone()).collect();
    write_json(&out.join("metrics.json"), &rows)?;
    let table = markdown_table(&rows);
    write_atomic(&out.join("metrics.md"), table.as_bytes())?;
    // Error against iteration, one curve per optimising stage.
    let curves: Vec<Curve> = sums
        .iter()
        .filter(|r| r.schedule == "Adapt" || r.schedule == "Optimize")
        .filter_map(|r| {
            r.curves
                .iter()
                .find(|c| c.label.starts_with("per-joint"))
                .map(|c| Curve { label: r.method.clone(), points: c.points.clone() })
        })
        .filter(|c| !c.points.is_empty())
        .collect();
    let err_plot = out.join("plots").join("error_vs_iteration.png");
    if !curves.is_empty() {
        plot(
            &err_plot,
            "Per-joint error of the optimised frames",
            "per-joint error (mm)",
            &curves,
        )?;
    }
    let title = s.suite.name.clone().unwrap_or_else(|| "Report".into());
    let mut md = format!("# {title}\n\nGenerated by `graph-run {}`.\n\n", s.file.display());
    md.push_str("## Errors on the held-out sequences\n\n");
    md.push_str(&table);
    md.push_str(
        "\nErrors in millimetres, compared in the camera's orientation (pelvis-aligned for \
         surface and per-joint, centroid-aligned for reconstruction, similarity-aligned for \
         PA-MPJPE; see the mocap-graph `metrics` docs).\n\n",
    );
    md.push_str("## Stages\n\n| stage | schedule | method | seconds | final losses |\n|---|---|---|---:|---|\n");
    for (stage, r) in s.suite.stages.iter().zip(sums) {
        let losses: Vec<String> = r.losses.iter().map(|(k, v)| format!("{k} {v:.3}")).collect();
        md.push_str(&format!(
            "| {} | {} | {} | {:.1} | {} |\n",
            stage.name,
            r.schedule,
            r.method,
            r.seconds,
            losses.join(", ")
        ));
    }
    if err_plot.exists() {
        md.push_str("\n## Error against iteration\n\n![error vs iteration](plots/error_vs_iteration.png)\n\n");
    }
    md.push_str("\n## Loss curves\n\n");
    for (stage, r) in s.suite.stages.iter().zip(sums) {
        let p = r.out.join("plots").join("loss.png");
        if p.exists() {
            md.push_str(&format!(
                "### {}\n\n![loss of {}]({}/plots/loss.png)\n\n",
                r.method, stage.name, stage.name
            ));
        }
    }
    md.push_str(
        "## Overlays (predicted mesh over the frame; green: keypoints, red: projected joints)\n\n",
    );
    for (stage, r) in s.suite.stages.iter().zip(sums) {
        let dir = r.out.join("overlays");
        let Ok(rd) = std::fs::read_dir(&dir) else { continue };
        let mut files: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        files.sort();
        if files.is_empty() {
            continue;
        }
        md.push_str(&format!("### {}\n\n", r.method));
        for f in files.iter().take(3) {
            if let Some(name) = f.file_name() {
                md.push_str(&format!(
                    "![{}]({}/overlays/{}) ",
                    r.method,
                    stage.name,
                    name.to_string_lossy()
                ));
            }
        }
        md.push_str("\n\n");
    }
    write_atomic(&out.join("report.md"), md.as_bytes())?;
    Ok(())
}
