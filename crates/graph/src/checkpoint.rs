//! Crash-safe training state: the regressor checkpoint of a Train schedule and its record.
//!
//! A Train run keeps `checkpoints/regressor.safetensors` (weights, BatchNorm statistics, both
//! Adam moments and the step count) and `checkpoints/state.json` (the [`TrainState`]: epochs and
//! steps done, the optimiser's step, the [`Fingerprint`] of the settings that shape training,
//! and the curves recorded so far). [`Checkpoints::save`] writes both to temporary files that
//! are renamed into place, checkpoint first; the checkpoint carries its own copy of the record
//! in its metadata, so the two can never disagree about what the weights are:
//!
//! - killed before the checkpoint's rename: the previous checkpoint and record stand, and the
//!   epoch is trained again from them (the same steps, the same result);
//! - killed between the two renames: `state.json` is one epoch behind; [`Checkpoints::resume`]
//!   sees it (its optimiser step is older than the checkpoint's), says so, and continues from the
//!   checkpoint's own record;
//! - `state.json` missing or unreadable beside a checkpoint: the same, with a warning; a
//!   checkpoint without a record (written by an older version, or not by a training run) is
//!   refused, never silently trained over;
//! - a pipeline whose training settings differ from the checkpoint's is refused with the settings
//!   that changed and how to start over (`graph-run --fresh`, [`Checkpoints::discard`]).
//!
//! A resumed run therefore takes exactly the steps an uninterrupted run takes and ends with the
//! same tensors, losses and curves (the crash tests in `crates/graph/tests/crash.rs` kill runs
//! at every [`crate::faults`] point and compare).

use crate::error::{GraphError, ResultExt};
use crate::faults::kill_point;
use crate::registry::Role;
use crate::schema::Schedule;
use crate::writers::{write_atomic, write_atomic_with_kill_point};
use crate::Pipeline;
use mocap_net::Regressor;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use crate::curves::RecordedCurves;
pub use crate::nodes::predictors::CHECKPOINT;

/// The record's file name beside the checkpoint.
pub const STATE: &str = "state.json";
/// The record's format tag.
pub const STATE_FORMAT: &str = "mocap-graph-train/1";
/// The checkpoint metadata key holding the record.
pub const METADATA_KEY: &str = "train_state";

/// What the regressor's training depends on: the seed, the schedule (without `epochs` under a
/// constant learning rate, so a finished run can be extended) and every node that is not a
/// sink (kind, settings and inputs), each as its resolved value (defaults filled in, so writing
/// a default out does not change it), and their hash (FNV-1a, 64 bits, hex).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// The hash of `settings`.
    pub hash: String,
    /// Setting -> value: `seed`, `schedule`, `node \`ID\``.
    pub settings: BTreeMap<String, String>,
}

impl Fingerprint {
    /// The fingerprint of a validated pipeline. Sinks (metrics, writers) and `plots` only
    /// observe training, so they are not part of it.
    pub fn of(p: &Pipeline) -> Self {
        let mut settings = BTreeMap::new();
        settings.insert("seed".to_string(), p.spec.seed.to_string());
        settings.insert("schedule".to_string(), schedule_setting(&p.spec.schedule));
        for (id, n) in &p.spec.nodes {
            if n.kind.role() != Role::Sink {
                settings
                    .insert(format!("node `{id}`"), format!("{:?}, inputs {:?}", n.kind, n.inputs));
            }
        }
        Self::from_settings(settings)
    }

    /// The fingerprint of the given settings.
    pub fn from_settings(settings: BTreeMap<String, String>) -> Self {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for (k, v) in &settings {
            for b in k.bytes().chain([0]).chain(v.bytes()).chain([0]) {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        }
        Self { hash: format!("{h:016x}"), settings }
    }

    /// The settings that differ from `before`, one line each (`schedule: learning_rate: 0.001
    /// -> learning_rate: 0.01`); empty when none does.
    pub fn changes_since(&self, before: &Fingerprint) -> Vec<String> {
        let mut keys: Vec<&String> = self.settings.keys().chain(before.settings.keys()).collect();
        keys.sort();
        keys.dedup();
        keys.into_iter()
            .filter_map(|k| match (before.settings.get(k), self.settings.get(k)) {
                (Some(a), Some(b)) if a == b => None,
                (Some(a), Some(b)) => Some(format!("{k}: {}", value_change(a, b))),
                (Some(a), None) => Some(format!("{k}: removed (was {a})")),
                (None, Some(b)) => Some(format!("{k}: added ({b})")),
                (None, None) => None,
            })
            .collect()
    }
}

/// The schedule as a setting. Under a constant learning rate the epochs (or streamed steps)
/// count is left out: every step is the same whatever the count, so a finished run can be
/// extended by raising it and ends as a run with the higher count from the start would. Under a
/// cosine decay the count sets every step's rate, so it is part of the setting. The streamed
/// form's `workers`, `checkpoint_every` and `keep_checkpoints` do not change what is trained,
/// so they are left out too.
fn schedule_setting(s: &Schedule) -> String {
    match s {
        Schedule::Train {
            epochs,
            steps,
            batch,
            learning_rate,
            final_learning_rate,
            shuffle,
            repeat,
            ..
        } => {
            let count = |name: &str, v: &Option<usize>| match (v, final_learning_rate) {
                (Some(n), Some(_)) => format!("{name}: {n}, "),
                (Some(_), None) => String::new(),
                (None, _) => String::new(),
            };
            let form = if epochs.is_some() {
                count("epochs", epochs)
            } else {
                format!(
                    "streamed, {}shuffle: {}, repeat: {}, ",
                    count("steps", steps),
                    shuffle.unwrap_or(crate::run::stream::DEFAULT_SHUFFLE),
                    repeat.unwrap_or(1)
                )
            };
            format!(
                "Train {{ {form}batch: {batch:?}, learning_rate: {learning_rate:?}, \
                 final_learning_rate: {final_learning_rate:?} }}"
            )
        }
        other => format!("{other:?}"),
    }
}

/// The parts of two resolved values that differ: the differing `field: value` pieces when both
/// have the same structure, else both whole.
fn value_change(a: &str, b: &str) -> String {
    let split = |s: &str| -> Vec<String> {
        s.split(['{', '}', '(', ')', '[', ']', ','])
            .map(|t| t.trim().to_string())
            .filter(|t| !t.is_empty())
            .collect()
    };
    let (ta, tb) = (split(a), split(b));
    if ta.len() == tb.len() {
        let diffs: Vec<String> = ta
            .iter()
            .zip(&tb)
            .filter(|(x, y)| x != y)
            .map(|(x, y)| format!("{x} -> {y}"))
            .collect();
        if !diffs.is_empty() {
            return diffs.join(", ");
        }
    }
    format!("{a} -> {b}")
}

/// A Train run's progress at a checkpoint, kept in `state.json` and inside the checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// [`STATE_FORMAT`].
    pub format: String,
    /// Epochs completed.
    pub epochs_done: usize,
    /// Training steps taken (recorded curve points) in all completed epochs.
    pub steps: usize,
    /// The optimiser's step count (the checkpoint's own `adam_step`).
    pub adam_step: u64,
    /// The settings the checkpoint was trained with.
    pub pipeline: Fingerprint,
    /// The curves and final losses recorded so far.
    pub curves: RecordedCurves,
    /// Streamed form: the stream's layout and the generator position.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stream: Option<StreamPosition>,
}

/// Where a streamed Train run is in its stream (part of its [`TrainState`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamPosition {
    /// Sequences per shuffle window.
    pub shuffle: usize,
    /// Passes over each window.
    pub repeat: usize,
    /// Samples per step.
    pub batch: usize,
    /// Frames of every sequence.
    pub frames_per_sequence: usize,
    /// Steps per window.
    pub steps_per_window: usize,
    /// The generator position: the first sequence of the window the next step draws from.
    pub next_sequence: usize,
    /// Frames seen so far (`steps x batch`).
    pub frames_seen: usize,
}

/// What `state.json` holds, or why it cannot be read (`"missing"` when absent).
type OnDisk = Result<TrainState, String>;

/// The checkpoints folder of a Train run and the fingerprint of its pipeline.
#[derive(Debug, Clone)]
pub struct Checkpoints {
    dir: PathBuf,
    fingerprint: Fingerprint,
}

fn refuse(path: &Path, problem: impl Into<String>) -> GraphError {
    GraphError::Checkpoint { path: path.to_path_buf(), problem: problem.into() }
}

/// How to start over, appended to every refusal.
pub(crate) const START_OVER: &str =
    "rerun with `--fresh` to train from the beginning (the checkpoint is \
                          replaced), or choose another --out";

impl Checkpoints {
    /// The checkpoints of a run of `p` into `out` (`out/checkpoints/`).
    pub fn new(out: &Path, p: &Pipeline) -> Self {
        Self { dir: out.join("checkpoints"), fingerprint: Fingerprint::of(p) }
    }

    /// The checkpoint file.
    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join(CHECKPOINT)
    }

    /// The record file (`state.json`).
    pub fn state_file(&self) -> PathBuf {
        self.dir.join(STATE)
    }

    /// The fingerprint of this run's pipeline.
    pub fn fingerprint(&self) -> &Fingerprint {
        &self.fingerprint
    }

    /// A record of no progress yet (what a fresh run starts from).
    pub fn start(&self, curves: RecordedCurves) -> TrainState {
        TrainState {
            format: STATE_FORMAT.into(),
            epochs_done: 0,
            steps: 0,
            adam_step: 0,
            pipeline: self.fingerprint.clone(),
            curves,
            stream: None,
        }
    }

    /// Removes the checkpoint and its record (`--fresh`); whether there was one.
    pub fn discard(&self) -> Result<bool, GraphError> {
        let mut any = false;
        for f in [self.checkpoint(), self.state_file()] {
            match std::fs::remove_file(&f) {
                Ok(()) => any = true,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(GraphError::io("removing", &f, e)),
            }
        }
        if any {
            tracing::info!("--fresh: removed the checkpoint in {}", self.dir.display());
        }
        Ok(any)
    }

    /// Saves `net` and `state` (its `adam_step`, `pipeline` and `format` are set here): the
    /// checkpoint with the record in its metadata to a temporary file renamed into place, then
    /// `state.json` likewise.
    pub fn save(&self, net: &Regressor, state: &mut TrainState) -> Result<(), GraphError> {
        state.format = STATE_FORMAT.into();
        state.adam_step = net.adam_step();
        state.pipeline = self.fingerprint.clone();
        let ck = self.checkpoint();
        let record = serde_json::to_string(state)
            .map_err(|source| GraphError::Json { what: "the training state".into(), source })?;
        let bytes = net
            .checkpoint_bytes(true, &[(METADATA_KEY, &record)])
            .with_context(|| format!("saving the checkpoint {}", ck.display()))?;
        write_atomic_with_kill_point(&ck, &bytes, "checkpoint-half")
            .with_context(|| format!("saving the checkpoint {}", ck.display()))?;
        kill_point("between-renames");
        let pretty = serde_json::to_string_pretty(state)
            .map_err(|source| GraphError::Json { what: "the training state".into(), source })?;
        write_atomic(&self.state_file(), pretty.as_bytes())?;
        kill_point("after-state");
        Ok(())
    }

    /// Checks the checkpoint without loading it: its record when there is one that this
    /// pipeline can resume from, `None` when there is no checkpoint, else the refusal (as
    /// [`Checkpoints::resume`]). Run it before touching anything in the folder, so that a refused
    /// run leaves the previous run's results alone.
    pub fn check(&self) -> Result<Option<TrainState>, GraphError> {
        Ok(self.inspect()?.map(|(saved, _)| saved))
    }

    /// The checkpoint's record, checked against the pipeline and the weights' step, and what
    /// `state.json` holds (or why it cannot be read).
    fn inspect(&self) -> Result<Option<(TrainState, OnDisk)>, GraphError> {
        let (ck, state_path) = (self.checkpoint(), self.state_file());
        if !ck.exists() {
            return Ok(None);
        }
        let meta = mocap_net::read_metadata(&ck)
            .map_err(|e| refuse(&ck, format!("cannot be read ({e}); {START_OVER}")))?;
        let Some(record) = meta.get(METADATA_KEY) else {
            return Err(refuse(
                &ck,
                format!(
                    "holds no training record (it was written by an older version or not by a \
                     training run), so neither its settings nor its progress can be checked; \
                     {START_OVER}"
                ),
            ));
        };
        let saved: TrainState = serde_json::from_str(record).map_err(|e| {
            refuse(&ck, format!("its training record is not readable ({e}); {START_OVER}"))
        })?;
        if saved.format != STATE_FORMAT {
            return Err(refuse(
                &ck,
                format!(
                    "its training record has format `{}`, expected `{STATE_FORMAT}`; {START_OVER}",
                    saved.format
                ),
            ));
        }
        let changes = self.fingerprint.changes_since(&saved.pipeline);
        if !changes.is_empty() {
            return Err(refuse(
                &ck,
                format!(
                    "was trained with other settings (pipeline hash {}, this pipeline's is {}): \
                     {}; {START_OVER}",
                    saved.pipeline.hash,
                    self.fingerprint.hash,
                    changes.join("; ")
                ),
            ));
        }
        let own_step = meta.get("adam_step").and_then(|s| s.parse::<u64>().ok());
        if own_step != Some(saved.adam_step) {
            return Err(refuse(
                &ck,
                format!(
                    "its training record says optimiser step {} but its weights are at step \
                     {own_step:?}; {START_OVER}",
                    saved.adam_step
                ),
            ));
        }
        let on_disk = match std::fs::read_to_string(&state_path) {
            Ok(text) => serde_json::from_str::<TrainState>(&text).map_err(|e| e.to_string()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err("missing".to_string()),
            Err(e) => Err(e.to_string()),
        };
        Ok(Some((saved, on_disk)))
    }

    /// Loads the checkpoint into `net` (weights, statistics and optimiser state) and returns its
    /// record, or `None` when there is no checkpoint (a fresh start). Refuses a checkpoint
    /// without a record, with a record that does not match its weights, or trained with other
    /// settings; repairs a missing, unreadable or outdated `state.json` from the checkpoint's
    /// own record, with a warning.
    pub fn resume(&self, net: &mut Regressor) -> Result<Option<TrainState>, GraphError> {
        let (ck, state_path) = (self.checkpoint(), self.state_file());
        let Some((saved, on_disk)) = self.inspect()? else {
            if state_path.exists() {
                tracing::warn!(
                    "{} has no checkpoint beside it: training starts from the beginning",
                    state_path.display()
                );
                std::fs::remove_file(&state_path)
                    .map_err(|e| GraphError::io("removing", &state_path, e))?;
            }
            return Ok(None);
        };
        let at = format!("epoch {}, step {}", saved.epochs_done, saved.adam_step);
        match &on_disk {
            Ok(s) if *s == saved => {}
            Ok(s) if s.adam_step < saved.adam_step => tracing::warn!(
                "{} (step {}) is older than the checkpoint: the previous run stopped between \
                 writing the two; continuing from the checkpoint's own record ({at})",
                state_path.display(),
                s.adam_step
            ),
            Ok(s) => tracing::warn!(
                "{} (epoch {}, step {}) does not match the checkpoint; continuing from the \
                 checkpoint's own record ({at}), which belongs to its weights",
                state_path.display(),
                s.epochs_done,
                s.adam_step
            ),
            Err(e) if e == "missing" => tracing::warn!(
                "{} is missing beside the checkpoint; continuing from the checkpoint's own \
                 record ({at})",
                state_path.display()
            ),
            Err(e) => tracing::warn!(
                "{} cannot be read ({e}); continuing from the checkpoint's own record ({at})",
                state_path.display()
            ),
        }
        net.resume(&ck).with_context(|| format!("resuming from {}", ck.display()))?;
        if net.adam_step() != saved.adam_step {
            return Err(refuse(
                &ck,
                format!(
                    "loaded optimiser step {} but its record says {}; {START_OVER}",
                    net.adam_step(),
                    saved.adam_step
                ),
            ));
        }
        if on_disk.as_ref().ok() != Some(&saved) {
            let pretty = serde_json::to_string_pretty(&saved)
                .map_err(|source| GraphError::Json { what: "the training state".into(), source })?;
            write_atomic(&state_path, pretty.as_bytes())?;
        }
        tracing::info!(
            epochs_done = saved.epochs_done,
            steps = saved.steps,
            "resuming training from {}",
            ck.display()
        );
        Ok(Some(saved))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fp(pairs: &[(&str, &str)]) -> Fingerprint {
        Fingerprint::from_settings(
            pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
        )
    }

    #[test]
    fn changed_settings_are_named_field_by_field() {
        let a = fp(&[
            ("seed", "1"),
            ("schedule", "Train { epochs: 3, batch: 4, learning_rate: 0.001 }"),
        ]);
        let b = fp(&[
            ("seed", "1"),
            ("schedule", "Train { epochs: 3, batch: 4, learning_rate: 0.01 }"),
            ("node `x`", "Extra"),
        ]);
        assert_ne!(a.hash, b.hash);
        assert_eq!(
            a.hash,
            fp(&[
                ("schedule", "Train { epochs: 3, batch: 4, learning_rate: 0.001 }"),
                ("seed", "1")
            ])
            .hash
        );
        let c = b.changes_since(&a);
        assert_eq!(
            c,
            ["node `x`: added (Extra)", "schedule: learning_rate: 0.001 -> learning_rate: 0.01"]
        );
        assert!(a.changes_since(&a).is_empty());
        assert_eq!(value_change("A(1)", "B { x: 2, y: 3 }"), "A(1) -> B { x: 2, y: 3 }");
    }
}
