//! Crash safety of `graph-run`, end to end with the built binary: a small training run is
//! killed with SIGKILL at every fault point of [`mocap_graph::faults`] (each passage of each
//! point in turn), at chains of points, and after timed delays; each time it is rerun in the
//! same folder until it completes, and its checkpoint (every tensor and metadata entry), its
//! record, curves, summary and plot must equal an uninterrupted run's, with no temporary file
//! left. Plus the regressions of the probe: a missing or unreadable `state.json`, a changed
//! pipeline, reruns of finished runs, stale results beside a failed run, and the folder lock.

// Helpers outside #[test] functions unwrap too: a failure there is a test failure.
#![allow(clippy::unwrap_used)]
#![cfg(unix)]

use mocap_graph::faults::KILL_AT;
use mocap_graph::folder::{is_temporary, FolderLock};
use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Instant;

const BIN: &str = env!("CARGO_BIN_EXE_graph-run");

/// Tiny network, two sequences of four 32 px frames, batches of four: two steps per epoch
/// (about one second of CPU per run, most of it generating the built-in body model).
fn pipeline(schedule: &str) -> String {
    format!(
        r#"Pipeline(
    name: "crash",
    seed: 4,
    plots: true,
    nodes: {{
        "data": (kind: SyntheticSequences(preset: SurrealTrain, sequences: 2, frames: 4, crop: 32)),
        "net": (kind: Regressor(preset: Tiny), inputs: {{ "image": "data.crop", "heatmaps": "data.heatmaps" }}),
        "sup": (kind: ParameterSupervision(), inputs: {{ "params": "net.params", "gt": "data.gt" }}),
    }},
    schedule: {schedule},
)"#
    )
}

const SCHEDULE: &str = "Train(epochs: 2, batch: 4, learning_rate: 1e-3, final_learning_rate: 1e-4)";
const EPOCHS: usize = 2;
const STEPS: usize = 4;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mocap-crash-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_pipeline(dir: &Path, name: &str, text: &str) -> PathBuf {
    let f = dir.join(name);
    std::fs::write(&f, text).unwrap();
    f
}

fn command(file: &Path, out: &Path, kill: Option<&str>, args: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.arg(file).arg("--out").arg(out).arg("--quiet").args(args);
    c.env_remove(KILL_AT).env("RAYON_NUM_THREADS", "1").env("RUST_LOG", "warn");
    if let Some(k) = kill {
        c.env(KILL_AT, k);
    }
    c.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

fn graph_run(file: &Path, out: &Path, kill: Option<&str>, args: &[&str]) -> Output {
    command(file, out, kill, args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn killed(o: &Output) -> bool {
    o.status.signal() == Some(libc::SIGKILL)
}

fn succeed(file: &Path, out: &Path, args: &[&str]) -> Output {
    let o = graph_run(file, out, None, args);
    assert!(o.status.success(), "graph-run failed: {}", stderr(&o));
    o
}

/// Everything of a finished run that must not depend on interruptions.
#[derive(Debug, PartialEq)]
struct Outcome {
    tensors: BTreeMap<String, (Vec<usize>, Vec<u8>)>,
    metadata: BTreeMap<String, String>,
    state: serde_json::Value,
    summary: serde_json::Value,
    curves: serde_json::Value,
    plot: Vec<u8>,
    files: Vec<String>,
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Every file under `dir` (relative, sorted), except the log and the lock.
fn files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    out.retain(|f| f != "run.log" && f != ".lock");
    out.sort();
    out
}

fn outcome(out: &Path) -> Outcome {
    let ck = out.join("checkpoints").join("regressor.safetensors");
    let bytes = std::fs::read(&ck).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let tensors = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, (t.shape().to_vec(), t.data().to_vec())))
        .collect();
    let mut summary = json(&out.join("summary.json"));
    let s = summary.as_object_mut().unwrap();
    s.remove("seconds");
    s.remove("out");
    Outcome {
        tensors,
        metadata: mocap_net::read_metadata(&ck).unwrap(),
        state: json(&out.join("checkpoints").join("state.json")),
        summary,
        curves: json(&out.join("curves.json")),
        plot: std::fs::read(out.join("plots").join("loss.png")).unwrap(),
        files: files(out),
    }
}

/// What happened to one trial.
#[derive(Debug)]
enum Trial {
    /// Killed at every point of the chain, then completed and compared.
    Passed { kills: usize },
    /// The armed point was not reached (the run completed); compared too.
    NotReached,
}

/// Runs `kills` one after the other into a fresh `out` (each rerun killed at its point), then
/// once more unarmed, and checks the outcome against `reference`.
fn trial(file: &Path, out: &Path, kills: &[String], reference: &Outcome) -> Trial {
    let _ = std::fs::remove_dir_all(out);
    let mut done = 0;
    let mut reached = true;
    for k in kills {
        let o = graph_run(file, out, Some(k), &[]);
        if killed(&o) {
            done += 1;
        } else {
            assert!(o.status.success(), "{k}: {}", stderr(&o));
            reached = false;
            break;
        }
    }
    if reached {
        succeed(file, out, &[]);
    }
    check(out, reference, &format!("{kills:?}"));
    if reached {
        Trial::Passed { kills: done }
    } else {
        Trial::NotReached
    }
}

fn check(out: &Path, reference: &Outcome, what: &str) {
    let got = outcome(out);
    let temporaries: Vec<&String> = got
        .files
        .iter()
        .filter(|f| is_temporary(Path::new(f).file_name().unwrap().to_str().unwrap()))
        .collect();
    assert!(temporaries.is_empty(), "{what}: temporary files left: {temporaries:?}");
    assert!(got == *reference, "{what}: the outcome differs from an uninterrupted run's");
}

/// Runs `jobs` on two threads.
fn parallel<T: Send>(jobs: Vec<Box<dyn FnOnce() -> T + Send + '_>>) -> Vec<T> {
    let jobs = std::sync::Mutex::new(jobs.into_iter().enumerate().collect::<Vec<_>>());
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| loop {
                let job = jobs.lock().unwrap().pop();
                let Some((i, job)) = job else { break };
                let r = job();
                results.lock().unwrap().push((i, r));
            });
        }
    });
    let mut r = results.into_inner().unwrap();
    r.sort_by_key(|(i, _)| *i);
    r.into_iter().map(|(_, r)| r).collect()
}

#[test]
fn killed_at_any_point_a_rerun_ends_as_an_uninterrupted_run() {
    let dir = temp_dir("kill");
    let file = write_pipeline(&dir, "train.ron", &pipeline(SCHEDULE));
    let t0 = Instant::now();
    succeed(&file, &dir.join("reference"), &[]);
    let one_run = t0.elapsed();
    let reference = outcome(&dir.join("reference"));
    // The comparison is meaningful: a second uninterrupted run is identical, a different one
    // is not.
    succeed(&file, &dir.join("again"), &[]);
    assert!(outcome(&dir.join("again")) == reference, "two uninterrupted runs differ");
    let other =
        write_pipeline(&dir, "other.ron", &pipeline(SCHEDULE).replace("seed: 4", "seed: 5"));
    succeed(&other, &dir.join("other"), &[]);
    assert!(outcome(&dir.join("other")) != reference, "the comparison sees no difference");

    // Every passage of every point, in turn (one job per point, two jobs at a time).
    let events = [
        ("step", STEPS),
        ("checkpoint-half", EPOCHS),
        ("between-renames", EPOCHS),
        ("after-state", EPOCHS),
        ("outputs", 1),
        ("write", 0), // every atomic write: pipeline.ron, resolved.json, state.json, reports
    ];
    let (dir_ref, file_ref, reference_ref) = (&dir, &file, &reference);
    let jobs: Vec<Box<dyn FnOnce() -> (&'static str, usize) + Send>> = events
        .iter()
        .map(|&(event, expected)| {
            Box::new(move || {
                let mut n = 1;
                loop {
                    let out = dir_ref.join(format!("{event}-{n}"));
                    let t = trial(file_ref, &out, &[format!("{event}:{n}")], reference_ref);
                    let _ = std::fs::remove_dir_all(&out);
                    if matches!(t, Trial::NotReached) {
                        break;
                    }
                    n += 1;
                }
                let reached = n - 1;
                if expected > 0 {
                    assert_eq!(reached, expected, "{event}: passages");
                } else {
                    assert!(reached >= 5, "{event}: only {reached} passages");
                }
                (event, reached)
            }) as Box<dyn FnOnce() -> (&'static str, usize) + Send>
        })
        .collect();
    let counts = parallel(jobs);

    // Chains of kills in one folder, and kills after timed delays (landing anywhere).
    let chains: Vec<Vec<String>> = vec![
        vec!["between-renames:1".into(), "step:1".into(), "between-renames:1".into()],
        vec![
            "checkpoint-half:2".into(),
            "write:1".into(),
            "after-state:1".into(),
            "outputs:1".into(),
        ],
    ];
    let mut jobs: Vec<Box<dyn FnOnce() -> String + Send>> = Vec::new();
    for (i, c) in chains.into_iter().enumerate() {
        let out = dir.join(format!("chain-{i}"));
        jobs.push(Box::new(move || match trial(file_ref, &out, &c, reference_ref) {
            Trial::Passed { kills } => format!("chain {c:?}: {kills} kills"),
            Trial::NotReached => panic!("chain {c:?}: a point was not reached"),
        }));
    }
    let timed = 4;
    for k in 1..=timed {
        let out = dir.join(format!("timed-{k}"));
        let delay = one_run.mul_f64(k as f64 / (timed + 1) as f64);
        jobs.push(Box::new(move || {
            let mut child = command(file_ref, &out, None, &[]).spawn().unwrap();
            std::thread::sleep(delay);
            let _ = child.kill();
            let status = child.wait().unwrap();
            succeed(file_ref, &out, &[]);
            check(&out, reference_ref, &format!("killed after {delay:?}"));
            format!("timed {delay:?}: killed {}", status.signal() == Some(libc::SIGKILL))
        }));
    }
    let report = parallel(jobs);
    eprintln!(
        "kill points reached per event: {counts:?}; one run {:.2} s; {report:#?}",
        one_run.as_secs_f64()
    );
}

/// A finished reference run of the crash pipeline in `dir/name`.
fn finished(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    let file = write_pipeline(dir, "train.ron", &pipeline(SCHEDULE));
    let out = dir.join(name);
    succeed(&file, &out, &[]);
    (file, out)
}

#[test]
fn a_kill_between_the_checkpoint_and_its_record_is_seen_and_not_trained_again() {
    let dir = temp_dir("renames");
    let (file, reference) = finished(&dir, "reference");
    let out = dir.join("out");
    assert!(killed(&graph_run(&file, &out, Some("between-renames:2"), &[])));
    let state = json(&out.join("checkpoints").join("state.json"));
    assert_eq!(state["epochs_done"], 1, "state.json is one epoch behind the checkpoint");
    let o = succeed(&file, &out, &[]);
    assert!(stderr(&o).contains("is older than the checkpoint"), "{}", stderr(&o));
    check(&out, &outcome(&reference), "kill between the renames");
    // The log of the killed run is kept: two runs appended.
    let log = std::fs::read_to_string(out.join("run.log")).unwrap();
    assert_eq!(log.matches("==== pid").count(), 2, "{log}");
}

#[test]
fn a_missing_or_unreadable_record_never_retrains_a_finished_checkpoint() {
    let dir = temp_dir("record");
    let (file, out) = finished(&dir, "out");
    let reference = outcome(&out);
    let state = out.join("checkpoints").join("state.json");
    for damage in ["missing", "garbage"] {
        match damage {
            "missing" => std::fs::remove_file(&state).unwrap(),
            _ => std::fs::write(&state, b"{\"epochs_done\": ").unwrap(),
        }
        let o = succeed(&file, &out, &[]);
        assert!(
            stderr(&o).contains("continuing from the checkpoint's own record"),
            "{}",
            stderr(&o)
        );
        check(&out, &reference, damage);
    }
    // A checkpoint without a record (an older version's, or a plain `Regressor::save`) is
    // refused, not trained over; `--fresh` starts over.
    let ck = out.join("checkpoints").join("regressor.safetensors");
    mocap_net::Regressor::load(&ck).unwrap().save(&ck).unwrap();
    let o = graph_run(&file, &out, None, &[]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(err.contains("holds no training record") && err.contains("--fresh"), "{err}");
    succeed(&file, &out, &["--fresh"]);
    check(&out, &reference, "--fresh after a refused checkpoint");
}

#[test]
fn a_changed_pipeline_is_refused_naming_the_setting_and_fresh_starts_over() {
    let dir = temp_dir("changed");
    let (file, out) = finished(&dir, "out");
    let before = outcome(&out);
    let o = graph_run(&file, &out, None, &["--set", "schedule.learning_rate=1e-2"]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(err.contains("was trained with other settings"), "{err}");
    assert!(err.contains("learning_rate: 0.001 -> learning_rate: 0.01"), "{err}");
    assert!(err.contains("--fresh"), "{err}");
    assert!(outcome(&out).tensors == before.tensors, "the refused run changed the checkpoint");
    let o = graph_run(&file, &out, None, &["--set", "data.sequences=3"]);
    assert!(stderr(&o).contains("node `data`: sequences: 2 -> sequences: 3"), "{}", stderr(&o));
    // --fresh trains anew: as a run with the new rate in a new folder.
    succeed(&file, &out, &["--set", "schedule.learning_rate=1e-2", "--fresh"]);
    let new = dir.join("new");
    succeed(&file, &new, &["--set", "schedule.learning_rate=1e-2"]);
    check(&out, &outcome(&new), "--fresh with a new rate");
    // A sink observes training only: adding one keeps the checkpoint.
    let with_sink = pipeline(SCHEDULE).replace(
        "    },\n    schedule",
        "        \"params\": (kind: ParamWriter(), inputs: { \"params\": \"net.params\", \"crop\": \"data.crop\" }),\n    },\n    schedule",
    );
    let sink_file = write_pipeline(&dir, "sink.ron", &with_sink);
    let o = graph_run(&sink_file, &new, None, &["--set", "schedule.learning_rate=1e-2"]);
    assert!(o.status.success(), "a new sink refused the checkpoint: {}", stderr(&o));
}

#[test]
fn reruns_keep_the_reports_and_extending_a_constant_rate_run_continues_it() {
    let dir = temp_dir("rerun");
    let (file, out) = finished(&dir, "out");
    let first = outcome(&out);
    let sup = &first.summary["losses"][0];
    assert!(sup[0] == "sup" && sup[1].is_f64(), "{sup}");
    succeed(&file, &out, &[]);
    check(&out, &first, "rerun of a finished run");
    // Under a constant rate, more epochs continue a finished run exactly.
    let constant = |epochs: usize| {
        pipeline(&format!("Train(epochs: {epochs}, batch: 4, learning_rate: 1e-3)"))
    };
    let short = write_pipeline(&dir, "short.ron", &constant(1));
    let long = write_pipeline(&dir, "long.ron", &constant(2));
    succeed(&short, &dir.join("ext"), &[]);
    succeed(&long, &dir.join("ext"), &[]);
    succeed(&long, &dir.join("whole"), &[]);
    let (mut a, mut b) = (outcome(&dir.join("ext")), outcome(&dir.join("whole")));
    // The resolved pipeline texts differ only in their file names.
    a.files.clear();
    b.files.clear();
    assert!(a == b, "an extended run differs from a longer one");
    // Fewer epochs than the checkpoint holds is refused.
    let o = graph_run(&short, &dir.join("ext"), None, &[]);
    assert!(
        stderr(&o).contains("holds 2 epochs of training but the pipeline asks for 1"),
        "{}",
        stderr(&o)
    );
    // Under a cosine decay the count sets every rate: a change is refused.
    let o = graph_run(&file, &out, None, &["--set", "schedule.epochs=3"]);
    assert!(stderr(&o).contains("epochs: 2 -> epochs: 3"), "{}", stderr(&o));
}

const EVALUATE: &str = r#"Pipeline(
    name: "truth",
    nodes: {
        "data": (kind: SyntheticSequences(preset: SurrealTest, sequences: 1, frames: 4, crop: 32)),
        "truth": (kind: GroundTruth(), inputs: { "gt": "data.gt" }),
        "body": (kind: Smpl(), inputs: { "params": "truth.params" }),
        "cam": (kind: Camera(), inputs: {
            "params": "truth.params", "crop": "data.crop", "vertices": "body.vertices", "joints": "body.joints",
        }),
        "metrics": (kind: Metrics(), inputs: { "vertices": "cam.vertices_cam", "joints": "cam.joints_cam", "gt": "data.gt" }),
    },
    schedule: Evaluate,
)"#;

#[test]
fn a_failed_run_leaves_no_results_of_the_previous_run() {
    let dir = temp_dir("stale");
    let eval = write_pipeline(&dir, "eval.ron", EVALUATE);
    let out = dir.join("out");
    succeed(&eval, &out, &[]);
    assert!(out.join("metrics.json").exists() && out.join("frames.json").exists());
    let train = write_pipeline(&dir, "train.ron", &pipeline(SCHEDULE));
    assert!(killed(&graph_run(&train, &out, Some("outputs:1"), &[])));
    for stale in ["metrics.json", "metrics.md", "frames.json", "summary.json", "curves.json"] {
        assert!(!out.join(stale).exists(), "{stale} of the previous run is still there");
    }
    let text = std::fs::read_to_string(out.join("pipeline.ron")).unwrap();
    assert!(text.contains("\"crash\""), "pipeline.ron is not the new run's");
}

#[test]
fn a_second_run_into_a_locked_folder_is_refused_and_a_killed_runs_lock_is_not() {
    let dir = temp_dir("lock");
    let file = write_pipeline(&dir, "train.ron", &pipeline(SCHEDULE));
    let out = dir.join("out");
    let lock = FolderLock::acquire(&out).unwrap();
    let o = graph_run(&file, &out, None, &[]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    let holder = format!("is in use by another run (pid {} on ", std::process::id());
    assert!(err.contains(&holder) && err.contains("choose another --out"), "{err}");
    assert!(!out.join("run.log").exists(), "the refused run touched the folder");
    drop(lock);
    // A run killed while holding the lock leaves its lock file, which does not block.
    let child = command(&file, &out, Some("step:1"), &[]).spawn().unwrap();
    let pid = child.id();
    assert!(killed(&child.wait_with_output().unwrap()));
    let left = std::fs::read_to_string(out.join(".lock")).unwrap();
    assert!(left.starts_with(&format!("pid {pid} on ")), "{left}");
    succeed(&file, &out, &[]);
}

#[test]
fn rerunning_a_suite_with_a_finished_training_keeps_its_report() {
    let dir = temp_dir("suite");
    write_pipeline(&dir, "train.ron", &pipeline(SCHEDULE));
    let suite = write_pipeline(
        &dir,
        "suite.ron",
        r#"Suite(name: "crash", stages: [(name: "pretrain", pipeline: "train.ron")])"#,
    );
    let out = dir.join("out");
    // The stage's final losses in the report (the row without its seconds column).
    let row = || -> String {
        let report = std::fs::read_to_string(out.join("report.md")).unwrap();
        let line = report.lines().find(|l| l.starts_with("| pretrain |")).unwrap().to_string();
        let cells: Vec<&str> = line.split('|').collect();
        cells[cells.len() - 2].trim().to_string()
    };
    succeed(&suite, &out, &[]);
    let first = row();
    assert!(first.starts_with("sup ") && !first.contains("NaN"), "{first}");
    succeed(&suite, &out, &[]);
    assert_eq!(row(), first, "the rerun's report differs");
}
