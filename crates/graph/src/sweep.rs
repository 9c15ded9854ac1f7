//! Sweeps: one pipeline run over a grid of overrides, one results table.
//!
//! `graph-run P.ron --sweep seg.weight=1,10,20 --sweep schedule.iterations=100,300 --out DIR`
//! validates every combination first, runs them into `DIR/000`, `DIR/001`, ... (each with its
//! resolved `pipeline.ron`) and writes `DIR/sweep.md` and `DIR/sweep.json`: per run its
//! overrides, metrics and final losses. A `"@stage"` checkpoint resolves next to the run
//! folders (`DIR/stage`); point it elsewhere with `--set net.checkpoint='"PATH"'`.

use crate::error::{GraphError, PipelineError};
use crate::run::{run_pipeline, RunOptions, RunSummary};
use crate::writers::{write_atomic, write_json};
use crate::Pipeline;
use serde::Serialize;
use std::path::Path;

/// One axis of a grid: a path and its values (RON syntax).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Axis {
    /// The override path (`NODE.FIELD`, `schedule.FIELD`, `seed`).
    pub path: String,
    /// Its values.
    pub values: Vec<String>,
}

/// Parses `path=v1,v2,...` (commas inside brackets or strings do not split).
pub fn parse_axis(s: &str) -> Result<Axis, PipelineError> {
    let (path, list) = crate::compose::parse_assignment(s)?;
    let mut values = Vec::new();
    let (mut depth, mut in_str, mut cur) = (0i32, false, String::new());
    for c in list.chars() {
        match c {
            '"' => in_str = !in_str,
            '(' | '[' | '{' if !in_str => depth += 1,
            ')' | ']' | '}' if !in_str => depth -= 1,
            ',' if depth == 0 && !in_str => {
                values.push(std::mem::take(&mut cur).trim().to_string());
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    values.push(cur.trim().to_string());
    if values.iter().any(String::is_empty) {
        return Err(PipelineError {
            file: "<command line>".into(),
            location: None,
            message: format!("`{s}` has an empty value"),
            hint: Some("a sweep axis is `path=v1,v2,...`".into()),
        });
    }
    Ok(Axis { path, values })
}

/// Every combination of the axes' values (the last axis varies fastest).
pub fn grid(axes: &[Axis]) -> Vec<Vec<(String, String)>> {
    let mut out: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for a in axes {
        out = out
            .into_iter()
            .flat_map(|c| {
                a.values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((a.path.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    out
}

/// One run of a sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepRow {
    /// The run folder's name.
    pub run: String,
    /// The grid's overrides of this run.
    pub overrides: Vec<(String, String)>,
    /// What it produced.
    pub summary: RunSummary,
}

/// Runs `file` (with `base` overrides) once per grid point into `out/NNN`, then writes the table.
pub fn run_sweep(
    file: &Path,
    base: &[(String, String)],
    axes: &[Axis],
    out: &Path,
    opts: &RunOptions,
) -> Result<Vec<SweepRow>, GraphError> {
    let points = grid(axes);
    // Validate every point before running any.
    let mut pipelines = Vec::with_capacity(points.len());
    for point in &points {
        let all: Vec<(String, String)> = base.iter().chain(point).cloned().collect();
        pipelines.push(Pipeline::load_with(file, &all)?);
    }
    let _lock = crate::folder::FolderLock::acquire(out)?;
    crate::folder::clean_temporaries(out, &[]);
    crate::folder::remove_stale_outputs(out)?;
    let mut rows = Vec::with_capacity(points.len());
    for (k, (point, p)) in points.iter().zip(&pipelines).enumerate() {
        let run = format!("{k:03}");
        let label: Vec<String> = point.iter().map(|(a, v)| format!("{a}={v}")).collect();
        tracing::info!("sweep run {run}: {}", label.join(" "));
        let summary = run_pipeline(p, &out.join(&run), opts)
            .map_err(|e| e.context(format!("sweep run {run} ({})", label.join(" "))))?;
        rows.push(SweepRow { run, overrides: point.clone(), summary });
        // The table so far, so an interrupted sweep keeps its finished rows.
        write_json(&out.join("sweep.json"), &rows)?;
        write_atomic(&out.join("sweep.md"), table(axes, &rows).as_bytes())?;
    }
    Ok(rows)
}

/// The results table (Markdown): a row per run, a column per axis, the metrics and losses.
pub fn table(axes: &[Axis], rows: &[SweepRow]) -> String {
    let mut s = String::from("| run |");
    for a in axes {
        s += &format!(" {} |", a.path);
    }
    s += " surface | per-joint | recon | PA-MPJPE | final losses |\n|---|";
    s += &"---|".repeat(axes.len());
    s += "---:|---:|---:|---:|---|\n";
    for r in rows {
        s += &format!("| {} |", r.run);
        for (_, v) in &r.overrides {
            s += &format!(" {v} |");
        }
        match &r.summary.metrics {
            Some(m) => {
                s += &format!(
                    " {:.1} | {:.1} | {:.1} | {:.1} |",
                    m.surface_mm, m.per_joint_mm, m.recon_mm, m.pa_mpjpe_mm
                )
            }
            None => s += " - | - | - | - |",
        }
        let losses: Vec<String> =
            r.summary.losses.iter().map(|(k, v)| format!("{k} {v:.4}")).collect();
        s += &format!(" {} |\n", losses.join(", "));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_split_at_top_level_commas_and_grids_multiply() {
        let a = parse_axis("cam.projection=FixedDepth(5.0),KnownFocal(600.0)").unwrap();
        assert_eq!(a.values, ["FixedDepth(5.0)", "KnownFocal(600.0)"]);
        let b = parse_axis("name=\"a, b\",\"c\"").unwrap();
        assert_eq!(b.values, ["\"a, b\"", "\"c\""]);
        assert!(parse_axis("seg.weight=1,,2").is_err());
        let g = grid(&[a, parse_axis("seed=1,2,3").unwrap()]);
        assert_eq!(g.len(), 6);
        assert_eq!(
            g[1],
            [("cam.projection".into(), "FixedDepth(5.0)".into()), ("seed".into(), "2".into())]
        );
    }
}
