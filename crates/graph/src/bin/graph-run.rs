//! `graph-run PIPELINE --out DIR`: validates a pipeline (or a suite of pipelines) and runs it.

use anyhow::{Context, Result};
use clap::Parser;
use mocap_graph::{run_pipeline, run_suite, suite::is_suite, Pipeline, RunOptions};
use std::path::PathBuf;
use tracing_subscriber::prelude::*;

/// Runs a RON pipeline (or a `Suite` of pipelines) and writes everything under `--out`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// The pipeline or suite file (RON).
    #[arg(required_unless_present = "kinds")]
    pipeline: Option<PathBuf>,
    /// Output folder (created; a training run resumes from its checkpoint there). Locked while
    /// the run lasts: a second run into the same folder is refused.
    #[arg(long, default_value = "out/run")]
    out: PathBuf,
    /// Train from the beginning: remove a Train schedule's checkpoint in the output folder
    /// instead of resuming from it (needed after changing a setting that shapes training).
    #[arg(long)]
    fresh: bool,
    /// Only validate the file, run nothing.
    #[arg(long)]
    check: bool,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
    /// Record per-loss gradient diagnostics (`diagnostics.json`, `diagnostics.md`).
    #[arg(long)]
    diagnose: bool,
    /// Override a setting: `--set seg.weight=10`, `--set schedule.iterations=300` (RON values;
    /// applied after the file's own `extends` overrides; for a suite, to every stage that has
    /// the node).
    #[arg(long = "set", value_name = "PATH=VALUE")]
    set: Vec<String>,
    /// Sweep a setting over values: `--sweep seg.weight=1,10,20` (repeat for a grid); runs
    /// every combination into `--out`/NNN and writes `sweep.md` and `sweep.json`.
    #[arg(long = "sweep", value_name = "PATH=V1,V2,..")]
    sweep: Vec<String>,
    /// Print the table of node kinds (ports, roles) and exit.
    #[arg(long)]
    kinds: bool,
}

fn main() {
    if let Err(e) = run() {
        let chain = mocap_graph::error_chain(e.as_ref());
        eprintln!("error: {}", chain[0]);
        for cause in &chain[1..] {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let args = Args::parse();
    if args.kinds {
        print!("{}", mocap_graph::kinds_markdown());
        return Ok(());
    }
    let pipeline = args.pipeline.clone().context("no pipeline file given")?;
    let text = std::fs::read_to_string(&pipeline)
        .with_context(|| format!("reading {}", pipeline.display()))?;
    let overrides = args
        .set
        .iter()
        .map(|s| mocap_graph::compose::parse_assignment(s))
        .collect::<Result<Vec<_>, _>>()?;
    let axes = args
        .sweep
        .iter()
        .map(|s| mocap_graph::sweep::parse_axis(s))
        .collect::<Result<Vec<_>, _>>()?;
    // Validate everything before creating any output.
    enum Job {
        One(Box<Pipeline>),
        Suite(mocap_graph::suite::LoadedSuite),
        Sweep,
    }
    let job = if is_suite(&text) {
        anyhow::ensure!(axes.is_empty(), "--sweep takes a pipeline, not a suite");
        Job::Suite(mocap_graph::suite::load_suite_with(&pipeline, &text, &overrides)?)
    } else if !axes.is_empty() {
        for point in mocap_graph::sweep::grid(&axes) {
            let all: Vec<_> = overrides.iter().chain(&point).cloned().collect();
            Pipeline::parse_with(&text, &pipeline, &all)?;
        }
        Job::Sweep
    } else {
        Job::One(Box::new(Pipeline::parse_with(&text, &pipeline, &overrides)?))
    };
    if args.check {
        println!("{}: valid", pipeline.display());
        return Ok(());
    }
    // The folder's lock first: a second run must not touch even the log of the first.
    let _lock = mocap_graph::folder::FolderLock::acquire(&args.out)?;
    // Appended: a resumed run keeps the log of the run it resumes.
    let log_path = args.out.join("run.log");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    {
        use std::io::Write;
        let argv: Vec<String> = std::env::args().collect();
        writeln!(log, "==== pid {}: {}", std::process::id(), argv.join(" "))
            .with_context(|| format!("writing {}", log_path.display()))?;
    }
    let filter = || {
        tracing_subscriber::EnvFilter::try_from_default_env()
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"))
    };
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
                .with_writer(std::io::stderr)
                .with_filter(filter()),
        )
        .with(
            tracing_subscriber::fmt::layer()
                .with_ansi(false)
                .with_writer(std::sync::Mutex::new(log))
                .with_filter(filter()),
        )
        .init();
    let opts = RunOptions { progress: !args.quiet, diagnose: args.diagnose, fresh: args.fresh };
    let start = std::time::Instant::now();
    match job {
        Job::One(p) => {
            let s = run_pipeline(&p, &args.out, &opts)?;
            if let Some(m) = &s.metrics {
                print!("{}", mocap_graph::metrics::markdown_table(std::slice::from_ref(m)));
            }
            for (k, v) in &s.losses {
                println!("loss {k}: {v:.4}");
            }
        }
        Job::Sweep => {
            let rows =
                mocap_graph::sweep::run_sweep(&pipeline, &overrides, &axes, &args.out, &opts)?;
            print!("{}", mocap_graph::sweep::table(&axes, &rows));
        }
        Job::Suite(s) => {
            let sums = run_suite(&s, &args.out, &opts)?;
            let rows: Vec<_> = sums.iter().filter_map(|s| s.metrics.clone()).collect();
            print!("{}", mocap_graph::metrics::markdown_table(&rows));
            println!("report: {}", args.out.join("report.md").display());
        }
    }
    println!("done in {:.1} s; outputs in {}", start.elapsed().as_secs_f64(), args.out.display());
    Ok(())
}
