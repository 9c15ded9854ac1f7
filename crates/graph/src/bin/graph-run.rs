//! `graph-run PIPELINE --out DIR`: validates a pipeline (or a suite of pipelines) and runs it.
//! `graph-run merge DIR` combines the shards of runs made with `--shard K/N`.
//! `graph-run average --out FILE CHECKPOINT...` writes the mean of a training run's checkpoints.

use anyhow::{Context, Result};
use clap::Parser;
use mocap_graph::{run_pipeline, run_suite, suite::is_suite, Pipeline, RunOptions};
use std::path::PathBuf;
use tracing_subscriber::prelude::*;

/// Runs a RON pipeline (or a `Suite` of pipelines) and writes everything under `--out`.
///
/// `graph-run merge DIR` combines the shards `DIR/shard-K-of-N/` of a run made with
/// `--shard K/N` into what the unsharded run writes at `DIR`; `graph-run average --out FILE
/// CHECKPOINT...` writes the mean of a training run's kept checkpoints.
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
    /// Time each node's forward and backward pass in the optimisation steps: writes
    /// `timing.json` and `timing.md` (median and minimum per stage) and prints the table.
    #[arg(long)]
    profile: bool,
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
    /// Run shard K of N (K = 1..=N): the sequences whose index i has i mod N = K-1, written
    /// into `--out`/shard-K-of-N/; `graph-run merge DIR` combines the shards. Not for Train
    /// (a suite's Train stages must have finished: see --train-only).
    #[arg(long, value_name = "K/N")]
    shard: Option<mocap_graph::shard::Shard>,
    /// Run only the suite's Train stages (the unsharded part of a sharded suite).
    #[arg(long, conflicts_with = "shard")]
    train_only: bool,
}

/// `graph-run average --out FILE CHECKPOINT...`: the element-wise mean of several checkpoints
/// of one network (weights and BatchNorm running statistics; `Regressor::average`), e.g. the
/// last checkpoints a Train schedule kept with `keep_checkpoints: true`. A pipeline reads the
/// result like any checkpoint (`--set net.checkpoint="FILE"`).
#[derive(Parser, Debug)]
#[command(name = "graph-run average")]
struct AverageArgs {
    /// The averaged checkpoint to write (atomically).
    #[arg(long)]
    out: PathBuf,
    /// The checkpoints to average (one configuration).
    #[arg(required = true)]
    checkpoints: Vec<PathBuf>,
}

/// `graph-run merge DIR`.
#[derive(Parser, Debug)]
#[command(name = "graph-run merge")]
struct MergeArgs {
    /// The `--out` folder of the sharded run (it holds `shard-K-of-N/` folders).
    dir: PathBuf,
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
    if let Some(args) = subcommand_args("merge") {
        return merge(MergeArgs::parse_from(args));
    }
    if let Some(args) = subcommand_args("average") {
        return average(AverageArgs::parse_from(args));
    }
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
            let p = Pipeline::parse_with(&text, &pipeline, &all)?;
            if args.check {
                p.check_files()?;
            }
        }
        Job::Sweep
    } else {
        Job::One(Box::new(Pipeline::parse_with(&text, &pipeline, &overrides)?))
    };
    if let (Job::One(p), Some(_)) = (&job, args.shard) {
        mocap_graph::shard::check_shardable(p)?;
    }
    anyhow::ensure!(
        !args.train_only || matches!(job, Job::Suite(_)),
        "--train-only takes a suite (it runs the suite's Train stages)"
    );
    if args.check {
        // The files the pipelines name must exist (a run would stop at the first missing one).
        match &job {
            Job::One(p) => p.check_files()?,
            Job::Suite(s) => s.pipelines.iter().try_for_each(Pipeline::check_files)?,
            Job::Sweep => {}
        }
        println!("{}: valid", pipeline.display());
        return Ok(());
    }
    // A shard logs into its own folder: the shards of one run share `--out`.
    let log_dir = match args.shard {
        Some(s) => args.out.join(s.folder()),
        None => args.out.clone(),
    };
    // The folder's lock first: a second run must not touch even the log of the first.
    let _lock = mocap_graph::folder::FolderLock::acquire(&log_dir)?;
    // Appended: a resumed run keeps the log of the run it resumes.
    let log_path = log_dir.join("run.log");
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
    init_logging(log);
    let opts = RunOptions {
        progress: !args.quiet,
        diagnose: args.diagnose,
        profile: args.profile,
        shard: args.shard,
        fresh: args.fresh,
    };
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
            if args.profile {
                if let Ok(md) = std::fs::read_to_string(log_dir.join("timing.md")) {
                    print!("{md}");
                }
            }
        }
        Job::Sweep => {
            let rows =
                mocap_graph::sweep::run_sweep(&pipeline, &overrides, &axes, &args.out, &opts)?;
            print!("{}", mocap_graph::sweep::table(&axes, &rows));
        }
        Job::Suite(s) if args.train_only => {
            let sums = mocap_graph::shard::run_training_stages(&s, &args.out, &opts)?;
            println!("{} Train stage(s) done", sums.len());
        }
        Job::Suite(s) => {
            let sums = run_suite(&s, &args.out, &opts)?;
            let rows: Vec<_> = sums.iter().filter_map(|s| s.metrics.clone()).collect();
            print!("{}", mocap_graph::metrics::markdown_table(&rows));
            if opts.shard.is_none() {
                println!("report: {}", args.out.join("report.md").display());
            }
        }
    }
    match args.shard {
        Some(s) => println!(
            "shard {s} done in {:.1} s; outputs in {}; combine the shards with `graph-run merge {}`",
            start.elapsed().as_secs_f64(),
            log_dir.display(),
            args.out.display()
        ),
        None => println!(
            "done in {:.1} s; outputs in {}",
            start.elapsed().as_secs_f64(),
            args.out.display()
        ),
    }
    Ok(())
}

/// When the first argument is `name`, the arguments as that subcommand's parser takes them
/// (its name as the program name, then the rest).
fn subcommand_args(name: &str) -> Option<impl Iterator<Item = std::ffi::OsString>> {
    std::env::args_os().nth(1).is_some_and(|a| a == name).then(|| {
        std::iter::once(format!("graph-run {name}").into()).chain(std::env::args_os().skip(2))
    })
}

/// `graph-run average`: writes the mean of the checkpoints.
fn average(args: AverageArgs) -> Result<()> {
    let mean = mocap_net::Regressor::average(&args.checkpoints)
        .with_context(|| format!("averaging {} checkpoints", args.checkpoints.len()))?;
    mean.save(&args.out)?;
    println!("{}: the mean of {} checkpoints", args.out.display(), args.checkpoints.len());
    Ok(())
}

/// `graph-run merge DIR`: combines the shards into `DIR` and prints the merged metrics.
fn merge(args: MergeArgs) -> Result<()> {
    anyhow::ensure!(
        args.dir.is_dir(),
        "{}: no such folder (give the --out folder of the sharded run)",
        args.dir.display()
    );
    let _lock = mocap_graph::folder::FolderLock::acquire(&args.dir)?;
    let log_file = args.dir.join("merge.log");
    let log = std::fs::File::create(&log_file)
        .with_context(|| format!("creating {}", log_file.display()))?;
    init_logging(log);
    let merged = mocap_graph::shard::merge(&args.dir)
        .with_context(|| format!("merging the shards in {}", args.dir.display()))?;
    match merged {
        mocap_graph::shard::Merged::Run(s) => {
            if let Some(m) = &s.metrics {
                print!("{}", mocap_graph::metrics::markdown_table(std::slice::from_ref(m)));
            }
        }
        mocap_graph::shard::Merged::Suite(sums) => {
            let rows: Vec<_> = sums.iter().filter_map(|s| s.metrics.clone()).collect();
            print!("{}", mocap_graph::metrics::markdown_table(&rows));
            println!("report: {}", args.dir.join("report.md").display());
        }
        mocap_graph::shard::Merged::Sweep(axes, rows) => {
            print!("{}", mocap_graph::sweep::table(&axes, &rows));
        }
    }
    println!("merged into {}", args.dir.display());
    Ok(())
}

/// Logs to stderr and to `log`.
fn init_logging(log: std::fs::File) {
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
}
