//! Sharded runs: one pipeline's sequences split over several processes (`--shard K/N`), and the
//! merge that turns the shards' folders into what one unsharded run writes (`graph-run merge`).
//!
//! Adaptation, direct optimisation and evaluation treat every sequence on its own: a
//! sequence's randomness derives from the run's seed and the sequence's index alone (the
//! runner's `sequence_seed`), never from the sequences before it. A shard therefore computes
//! exactly the numbers the unsharded run computes for its sequences. Shard `K` of `N`
//! (1-based: `1/2` and `2/2`) takes the sequences whose index `i` has `i mod N == K - 1`
//! (round robin: shard sizes differ by one at most, and a sequence's shard depends only on
//! its index and `N`, not on how many sequences the source has). The assignment changes with
//! `N`, so shards of different counts never mix: the merge refuses them.
//!
//! A shard writes its usual outputs into `DIR/shard-K-of-N/` and, when it finished, a record
//! of everything the combined outputs are made of (`shard.json`: the per-iteration losses of
//! every sequence, the per-frame errors, the per-frame parameters, the diagnostics, each as
//! the exact bits of the number). The merge checks that every shard `1..=N` finished with the
//! same pipeline, replays the records in sequence order through the same accumulators the
//! runner uses, and writes `curves.json`, the plots, `metrics.json`, `metrics.md`,
//! `frames.json`, `params/`, `diagnostics.*` and `summary.json` into `DIR`; per-sequence files
//! (meshes, overlays, animation files) are copied. The sums run in the unsharded run's order,
//! so the merged numbers are identical to the bit, not merely close.
//!
//! The `Train` schedule is not sharded (each step draws frames from every sequence): a
//! training pipeline under `--shard` is refused, and a suite run with `--shard` requires its
//! `Train` stages to have finished (run them once with `graph-run SUITE --out DIR
//! --train-only`; the Slurm template makes the array depend on that job).
//!
//! ```
//! use mocap_graph::shard::Shard;
//!
//! let s: Shard = "2/3".parse()?;
//! assert_eq!(s.folder(), "shard-2-of-3");
//! assert_eq!((0..8).filter(|&i| s.contains(i)).collect::<Vec<_>>(), [1, 4, 7]);
//! assert!("3/2".parse::<Shard>().is_err());
//! assert!("0/2".parse::<Shard>().is_err());
//! # Ok::<(), mocap_graph::shard::ShardError>(())
//! ```

use crate::curves::{Event, Recorder};
use crate::diagnostics::Diagnostic;
use crate::error::GraphError;
use crate::metrics::FrameErrors;
use crate::nodes::SinkState;
use crate::run::RunSummary;
use crate::sample::Params;
use crate::writers::{write_atomic, write_json};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The record a finished shard leaves in its folder.
pub const RECORD: &str = "shard.json";
/// The manifest a shard of a suite leaves in `DIR/shard-K-of-N/`.
pub const SUITE_MANIFEST: &str = "suite.json";
/// The manifest a shard of a sweep leaves in `DIR/shard-K-of-N/`.
pub const SWEEP_MANIFEST: &str = "sweep.json";
/// Version of the record format.
const FORMAT: u32 = 1;

/// What can be wrong with a shard specification or a set of shards to merge.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// `--shard` is not `K/N` with `1 <= K <= N`.
    #[error("--shard `{given}`: {problem}")]
    Spec {
        /// What was given.
        given: String,
        /// What is wrong with it.
        problem: String,
    },
    /// The folder holds no shard folders.
    #[error("{}: no shard folders (shard-K-of-N/) to merge", dir.display())]
    NoShards {
        /// The folder.
        dir: PathBuf,
    },
    /// Shard folders of different counts.
    #[error("{}: shards of different counts ({counts}): the sequences of one count are split differently from another's; remove the folders of the count you do not want", dir.display())]
    MixedCounts {
        /// The folder.
        dir: PathBuf,
        /// The counts found, e.g. `2 and 3`.
        counts: String,
    },
    /// A shard folder is missing.
    #[error("{}: shard {index} of {count} is missing (no {}/); run it with `--shard {index}/{count}`", dir.display(), Shard { index: *index, count: *count }.folder())]
    Missing {
        /// The folder.
        dir: PathBuf,
        /// The missing shard.
        index: usize,
        /// The shard count.
        count: usize,
    },
    /// A shard folder exists but its run did not finish.
    #[error("{}: the shard did not finish (no {RECORD}); rerun it", folder.display())]
    Unfinished {
        /// The shard's folder.
        folder: PathBuf,
    },
    /// Two shards disagree (pipeline, schedule, shard count, ...).
    #[error("{} and {} disagree: {what}", first.display(), other.display())]
    Mismatch {
        /// The first shard's folder.
        first: PathBuf,
        /// The disagreeing shard's folder.
        other: PathBuf,
        /// What differs.
        what: String,
    },
    /// A shard's record is not what this version writes.
    #[error("{}: {problem}", file.display())]
    Record {
        /// The record file.
        file: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A schedule or stage that cannot be sharded.
    #[error("{0}")]
    NotShardable(String),
}

/// Shard `index` (1-based) of `count`: the sequences `i` with `i mod count == index - 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Shard {
    /// 1-based shard number, `1..=count`.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// Shard `index` of `count`, checked (`1 <= index <= count`).
    pub fn new(index: usize, count: usize) -> Result<Self, ShardError> {
        let spec =
            |problem: String| ShardError::Spec { given: format!("{index}/{count}"), problem };
        if count == 0 {
            return Err(spec("the shard count N must be at least 1".into()));
        }
        if index == 0 || index > count {
            return Err(spec(format!(
                "the shard number K must be 1..={count} (shards are numbered from 1; a \
                 Kubernetes JOB_COMPLETION_INDEX i is shard i+1)"
            )));
        }
        Ok(Self { index, count })
    }

    /// Whether sequence `index` belongs to this shard.
    pub fn contains(&self, sequence: usize) -> bool {
        sequence % self.count == self.index - 1
    }

    /// The shard's folder name, `shard-K-of-N`.
    pub fn folder(&self) -> String {
        format!("shard-{}-of-{}", self.index, self.count)
    }

    /// The shard a folder name `shard-K-of-N` stands for.
    pub fn from_folder(name: &str) -> Option<Self> {
        let rest = name.strip_prefix("shard-")?;
        let (k, n) = rest.split_once("-of-")?;
        let (k, n) = (k.parse().ok()?, n.parse().ok()?);
        Self::new(k, n).ok().filter(|s| s.folder() == name)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = ShardError;

    fn from_str(s: &str) -> Result<Self, ShardError> {
        let spec = |problem: &str| ShardError::Spec { given: s.into(), problem: problem.into() };
        let (k, n) = s.split_once('/').ok_or_else(|| spec("expected K/N, e.g. 1/4"))?;
        let num = |t: &str, what: &str| {
            t.trim()
                .parse::<usize>()
                .map_err(|_| spec(&format!("{what} `{t}` is not a whole number (expected K/N)")))
        };
        let (k, n) = (num(k, "K")?, num(n, "N")?);
        Self::new(k, n).map_err(|e| match e {
            ShardError::Spec { problem, .. } => spec(&problem),
            other => other,
        })
    }
}

/// Refuses a pipeline whose schedule cannot be sharded (`Train`: every step draws frames from
/// every sequence).
pub fn check_shardable(p: &crate::Pipeline) -> Result<(), ShardError> {
    if is_train(p) {
        return Err(ShardError::NotShardable(format!(
            "{}: a Train schedule cannot be sharded (every step draws frames from all \
             sequences); run it once without --shard, then shard the pipelines that adapt or \
             evaluate its checkpoint",
            p.file.display()
        )));
    }
    Ok(())
}

/// The run folder a (possibly shard) output folder belongs to: `DIR` for `DIR/shard-K-of-N`,
/// else the folder itself. `"@stage"` checkpoints resolve next to it, as in an unsharded run.
pub fn run_folder(out: &Path) -> &Path {
    match (out.file_name().and_then(|n| n.to_str()), out.parent()) {
        (Some(name), Some(parent)) if Shard::from_folder(name).is_some() => parent,
        _ => out,
    }
}

/// A stable hash of a pipeline's resolved text (FNV-1a, 64 bits, hex): shards of one run
/// must have run the same pipeline.
pub fn pipeline_hash(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

// ---------------------------------------------------------------------------------------------
// Exact numbers in JSON: a float is stored as its bit pattern (an integer), which JSON carries
// exactly, so a merge sums exactly the values the shards computed.

/// An `f64` stored in JSON as its bits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Exact(pub f64);

impl Serialize for Exact {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(self.0.to_bits())
    }
}

impl<'de> Deserialize<'de> for Exact {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        u64::deserialize(d).map(|b| Self(f64::from_bits(b)))
    }
}

/// `f32` values stored in JSON as their bits.
fn bits32(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}
fn from_bits32(v: &[u32]) -> Vec<f32> {
    v.iter().map(|&b| f32::from_bits(b)).collect()
}

/// One evaluated frame's errors.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct ErrorsRec {
    sequence: usize,
    frame: usize,
    /// surface, per-joint, reconstruction, PA-MPJPE (mm), the alignment's rotation (degrees)
    /// and the share of depth-flipped bones.
    mm: [Exact; 6],
}

/// One evaluated frame's parameters and crop.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct ParamsRec {
    sequence: usize,
    frame: usize,
    pose: Vec<u32>,
    betas: Vec<u32>,
    angles: Vec<u32>,
    trans: Vec<u32>,
    focal: u32,
    /// Centre u, centre v, side.
    crop: [u32; 3],
    crop_size: u32,
}

/// A diagnostic with exact numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct DiagRec {
    sequence: usize,
    iteration: usize,
    loss: String,
    value: Exact,
    grad_norm: Vec<(String, Exact)>,
    cos_to_truth: Vec<(String, Exact)>,
    cos_with: Vec<(String, Exact)>,
}

fn exact_pairs(v: &[(String, f64)]) -> Vec<(String, Exact)> {
    v.iter().map(|(k, x)| (k.clone(), Exact(*x))).collect()
}
fn plain_pairs(v: &[(String, Exact)]) -> Vec<(String, f64)> {
    v.iter().map(|(k, x)| (k.clone(), x.0)).collect()
}

/// What the merge needs to know of the pipeline (so it does not rebuild it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct RunInfo {
    pub method: String,
    pub schedule: String,
    pub plots: bool,
    /// Whether a `ParamWriter` writes `params/`.
    pub params: bool,
    /// The camera's fixed depth (`f32` bits).
    pub depth: u32,
    pub known_focal: Option<u32>,
    /// The body model file, when a node names one (else the built-in model).
    pub body_model: Option<PathBuf>,
    pub loss_ids: Vec<String>,
}

/// The record of a finished shard ([`RECORD`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct ShardRecord {
    format: u32,
    shard: Shard,
    pipeline_hash: String,
    info: RunInfo,
    seconds: f64,
    /// `(index, name)` of the shard's sequences, in the order they ran.
    sequences: Vec<(usize, String)>,
    events: Vec<Event>,
    evaluated: Vec<ErrorsRec>,
    params: Vec<ParamsRec>,
    diagnostics: Vec<DiagRec>,
    diagnose: bool,
}

impl ShardRecord {
    /// The record of a run that just finished.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn of(
        shard: Shard,
        text: &str,
        info: RunInfo,
        sinks: &SinkState,
        rec: &Recorder,
        diagnostics: &[Diagnostic],
        diagnose: bool,
        seconds: f64,
    ) -> Self {
        let mut sequences: Vec<(usize, String)> =
            sinks.sequence_names.iter().map(|(i, n)| (*i, n.clone())).collect();
        sequences.sort();
        Self {
            format: FORMAT,
            shard,
            pipeline_hash: pipeline_hash(text),
            info,
            seconds,
            sequences,
            events: rec.log().to_vec(),
            evaluated: sinks
                .evaluated
                .iter()
                .map(|(s, f, e)| ErrorsRec {
                    sequence: *s,
                    frame: *f,
                    mm: [
                        Exact(e.surface_mm),
                        Exact(e.per_joint_mm),
                        Exact(e.recon_mm),
                        Exact(e.pa_mpjpe_mm),
                        Exact(e.rotation_deg),
                        Exact(e.depth_flips),
                    ],
                })
                .collect(),
            params: sinks
                .params
                .iter()
                .map(|(s, f, p, c)| ParamsRec {
                    sequence: *s,
                    frame: *f,
                    pose: bits32(&p.pose),
                    betas: bits32(&p.betas),
                    angles: bits32(&p.angles),
                    trans: bits32(&p.trans),
                    focal: p.focal.to_bits(),
                    crop: [c.centre[0].to_bits(), c.centre[1].to_bits(), c.side.to_bits()],
                    crop_size: c.size,
                })
                .collect(),
            diagnostics: diagnostics
                .iter()
                .map(|d| DiagRec {
                    sequence: d.sequence,
                    iteration: d.iteration,
                    loss: d.loss.clone(),
                    value: Exact(d.value),
                    grad_norm: exact_pairs(&d.grad_norm),
                    cos_to_truth: exact_pairs(&d.cos_to_truth),
                    cos_with: exact_pairs(&d.cos_with),
                })
                .collect(),
            diagnose,
        }
    }

    /// Writes the record into the shard's folder (the last file a shard writes).
    pub(crate) fn write(&self, folder: &Path) -> Result<(), GraphError> {
        let text = serde_json::to_string(self)
            .map_err(|source| GraphError::Json { what: "the shard record".into(), source })?;
        write_atomic(&folder.join(RECORD), text.as_bytes())
    }

    fn read(folder: &Path) -> Result<Self, GraphError> {
        let file = folder.join(RECORD);
        if !file.exists() {
            return Err(ShardError::Unfinished { folder: folder.to_path_buf() }.into());
        }
        let rec: Self = read_versioned(&file, "shard record", |r: &Self| r.format)?;
        let losses = rec.info.loss_ids.len();
        let bad = rec.events.iter().any(|e| match e {
            Event::Step { losses: l, .. } | Event::Final { losses: l, .. } => {
                l.iter().any(|(j, _)| *j >= losses)
            }
        });
        if bad {
            return Err(ShardError::Record {
                file,
                problem: format!("a loss position beyond the {losses} loss nodes it names"),
            }
            .into());
        }
        Ok(rec)
    }
}

/// Reads the JSON `file` (a shard record or manifest, `what`) written in this version's format.
fn read_versioned<T: serde::de::DeserializeOwned>(
    file: &Path,
    what: &str,
    format: impl Fn(&T) -> u32,
) -> Result<T, GraphError> {
    let text = std::fs::read_to_string(file).map_err(|e| GraphError::io("reading", file, e))?;
    let v: T = serde_json::from_str(&text).map_err(|e| ShardError::Record {
        file: file.to_path_buf(),
        problem: format!("not a {what}: {e}"),
    })?;
    if format(&v) != FORMAT {
        return Err(ShardError::Record {
            file: file.to_path_buf(),
            problem: format!(
                "{what} format {} (this graph-run reads format {FORMAT}); rerun the shard",
                format(&v)
            ),
        }
        .into());
    }
    Ok(v)
}

// ---------------------------------------------------------------------------------------------
// The merge.

/// The shard folders directly under `dir`: all of one count, every shard `1..=N` present.
fn shard_folders(dir: &Path) -> Result<Vec<(Shard, PathBuf)>, GraphError> {
    let rd = std::fs::read_dir(dir).map_err(|e| GraphError::io("listing", dir, e))?;
    let mut found: Vec<(Shard, PathBuf)> = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .filter_map(|e| {
            let name = e.file_name();
            Shard::from_folder(name.to_str()?).map(|s| (s, e.path()))
        })
        .collect();
    if found.is_empty() {
        return Err(ShardError::NoShards { dir: dir.to_path_buf() }.into());
    }
    found.sort_by_key(|(s, _)| (s.count, s.index));
    let mut counts: Vec<usize> = found.iter().map(|(s, _)| s.count).collect();
    counts.dedup();
    if counts.len() > 1 {
        let list: Vec<String> = counts.iter().map(ToString::to_string).collect();
        return Err(
            ShardError::MixedCounts { dir: dir.to_path_buf(), counts: list.join(" and ") }.into()
        );
    }
    let count = counts[0];
    for index in 1..=count {
        if !found.iter().any(|(s, _)| s.index == index) {
            return Err(ShardError::Missing { dir: dir.to_path_buf(), index, count }.into());
        }
    }
    Ok(found)
}

/// Files of a shard folder the merge writes itself (not copied).
fn regenerated(rel: &Path) -> bool {
    let s = rel.to_string_lossy().replace('\\', "/");
    matches!(
        s.as_str(),
        RECORD
            | "run.log"
            | "curves.json"
            | "metrics.json"
            | "metrics.md"
            | "frames.json"
            | "summary.json"
            | "diagnostics.json"
            | "diagnostics.md"
            | "plots/loss.png"
            | "plots/error.png"
    ) || s.starts_with("params/")
        // The shard's own lock file and an interrupted write's leftovers are not outputs.
        || s == crate::folder::LOCK_FILE
        || rel.file_name().is_some_and(|n| {
            let n = n.to_string_lossy();
            n.contains(".tmp") || crate::folder::is_temporary(&n)
        })
}

/// Every file under `root`, relative to it, sorted.
fn files_under(root: &Path) -> Result<Vec<PathBuf>, GraphError> {
    let mut out = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let dir = root.join(&rel);
        let rd = std::fs::read_dir(&dir).map_err(|e| GraphError::io("listing", &dir, e))?;
        for e in rd {
            let e = e.map_err(|e| GraphError::io("listing", &dir, e))?;
            let r = rel.join(e.file_name());
            // The entry itself, not what a symbolic link points at (no loops).
            let is_dir =
                e.file_type().map_err(|err| GraphError::io("reading", e.path(), err))?.is_dir();
            if is_dir {
                stack.push(r);
            } else {
                out.push(r);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Merges the shards `dir/shard-K-of-N/` of one pipeline run into `dir`, as the unsharded run
/// writes it; returns the merged run's summary.
pub fn merge_run(dir: &Path) -> Result<RunSummary, GraphError> {
    merge_run_of(dir, None)
}

/// [`merge_run`], checking the shards ran the pipeline with hash `expect` when given.
fn merge_run_of(dir: &Path, expect: Option<&str>) -> Result<RunSummary, GraphError> {
    let folders = shard_folders(dir)?;
    let mut records = Vec::with_capacity(folders.len());
    for (shard, folder) in &folders {
        let r = ShardRecord::read(folder)?;
        if r.shard != *shard {
            return Err(ShardError::Record {
                file: folder.join(RECORD),
                problem: format!("records shard {} but lies in {}", r.shard, shard.folder()),
            }
            .into());
        }
        records.push(r);
    }
    let (first, first_dir) = (&records[0], &folders[0].1);
    if let Some(h) = expect.filter(|h| *h != first.pipeline_hash) {
        return Err(ShardError::Record {
            file: first_dir.join(RECORD),
            problem: format!(
                "ran pipeline {} but the suite or sweep's shards recorded {h}: rerun this folder's shards",
                first.pipeline_hash
            ),
        }
        .into());
    }
    for (r, (_, folder)) in records.iter().zip(&folders).skip(1) {
        let mismatch = |what: String| ShardError::Mismatch {
            first: first_dir.clone(),
            other: folder.clone(),
            what,
        };
        if r.pipeline_hash != first.pipeline_hash {
            return Err(mismatch(format!(
                "they ran different pipelines (hash {} and {}; compare their pipeline.ron)",
                first.pipeline_hash, r.pipeline_hash
            ))
            .into());
        }
        if r.info != first.info || r.diagnose != first.diagnose {
            return Err(mismatch(
                "their run settings differ (--diagnose or the pipeline's facts)".into(),
            )
            .into());
        }
    }
    // Every sequence in its own shard, once.
    let mut owner: HashMap<usize, usize> = HashMap::new();
    for (r, (shard, folder)) in records.iter().zip(&folders) {
        for (i, name) in &r.sequences {
            if !shard.contains(*i) {
                return Err(ShardError::Record {
                    file: folder.join(RECORD),
                    problem: format!("sequence {i} (`{name}`) does not belong to shard {shard}"),
                }
                .into());
            }
            if let Some(k) = owner.insert(*i, shard.index) {
                return Err(ShardError::Record {
                    file: folder.join(RECORD),
                    problem: format!("sequence {i} was also run by shard {k}"),
                }
                .into());
            }
        }
    }

    // Per-sequence files, copied (identical files in several shards, such as pipeline.ron,
    // are written once; different contents under one name are refused). `checkpoints/` holds
    // the scratch copy of the initial weights, the same in every shard (up to the order of the
    // file header's keys): the first shard's is kept.
    let mut copied: BTreeMap<PathBuf, usize> = BTreeMap::new();
    for (shard, folder) in &folders {
        for rel in files_under(folder)? {
            if regenerated(&rel) {
                continue;
            }
            let src = folder.join(&rel);
            let bytes = std::fs::read(&src).map_err(|e| GraphError::io("reading", &src, e))?;
            let dst = dir.join(&rel);
            if let Some(k) = copied.get(&rel) {
                if rel.starts_with("checkpoints") {
                    continue;
                }
                let before = std::fs::read(&dst).map_err(|e| GraphError::io("reading", &dst, e))?;
                if before != bytes {
                    return Err(ShardError::Mismatch {
                        first: dir.join(Shard { index: *k, count: shard.count }.folder()),
                        other: folder.clone(),
                        what: format!("both wrote {} with different contents", rel.display()),
                    }
                    .into());
                }
                continue;
            }
            write_atomic(&dst, &bytes)?;
            copied.insert(rel, shard.index);
        }
    }

    // The records, in the unsharded run's order: by sequence, each sequence's in its order.
    let info = first.info.clone();
    let mut names: HashMap<usize, String> = HashMap::new();
    let (mut events, mut evaluated, mut params, mut diags) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for r in &records {
        names.extend(r.sequences.iter().cloned());
        events.extend(r.events.iter().cloned());
        evaluated.extend(r.evaluated.iter().cloned());
        params.extend(r.params.iter().cloned());
        diags.extend(r.diagnostics.iter().cloned());
    }
    events.sort_by_key(Event::sequence);
    evaluated.sort_by_key(|e| e.sequence);
    params.sort_by_key(|p| p.sequence);
    diags.sort_by_key(|d| d.sequence);

    let rec = Recorder::replay(info.loss_ids.clone(), &events);
    let curves = rec.curves();
    crate::run::write_curves(dir, &info.method, info.plots, &curves)?;
    let evaluated: Vec<(usize, usize, FrameErrors)> = evaluated
        .iter()
        .map(|e| {
            let [s, j, r, p, rot, flips] = e.mm.map(|x| x.0);
            (
                e.sequence,
                e.frame,
                FrameErrors {
                    surface_mm: s,
                    per_joint_mm: j,
                    recon_mm: r,
                    pa_mpjpe_mm: p,
                    rotation_deg: rot,
                    depth_flips: flips,
                },
            )
        })
        .collect();
    let metrics = crate::run::write_metrics(dir, &info.method, &evaluated, &names)?;
    if first.diagnose && !diags.is_empty() {
        let d: Vec<Diagnostic> = diags
            .iter()
            .map(|d| Diagnostic {
                sequence: d.sequence,
                iteration: d.iteration,
                loss: d.loss.clone(),
                value: d.value.0,
                grad_norm: plain_pairs(&d.grad_norm),
                cos_to_truth: plain_pairs(&d.cos_to_truth),
                cos_with: plain_pairs(&d.cos_with),
            })
            .collect();
        crate::run::write_diagnostics(dir, &d)?;
    }
    if info.params {
        let mut sinks = SinkState {
            out: dir.to_path_buf(),
            sequence_names: names.clone(),
            known_focal: info.known_focal.map(f32::from_bits),
            ..SinkState::default()
        };
        for p in &params {
            let crop = mocap_types::Crop::new(
                [f32::from_bits(p.crop[0]), f32::from_bits(p.crop[1])],
                f32::from_bits(p.crop[2]),
                p.crop_size,
            )?;
            let pred = Params {
                pose: from_bits32(&p.pose),
                betas: from_bits32(&p.betas),
                angles: array3(&p.angles)?,
                trans: array2(&p.trans)?,
                focal: f32::from_bits(p.focal),
                rotation_grad: [[0.0; 3]; 3],
            };
            sinks.params.push((p.sequence, p.frame, pred, crop));
        }
        let model = match &info.body_model {
            Some(path) => mocap_smpl::BodyModel::load(path).map_err(|e| {
                GraphError::from(e).context(format!("loading the body model {}", path.display()))
            })?,
            None => mocap_smpl::BodyModel::builtin(),
        };
        crate::writers::write_params(&sinks, &model, f32::from_bits(info.depth))?;
    }
    let summary = RunSummary {
        method: info.method.clone(),
        schedule: info.schedule.clone(),
        metrics,
        losses: rec.final_losses(),
        curves,
        out: dir.to_path_buf(),
        seconds: records.iter().map(|r| r.seconds).sum(),
    };
    write_json(&dir.join("summary.json"), &summary)?;
    tracing::info!("merged {} shards into {}", folders.len(), dir.display());
    Ok(summary)
}

fn array3(v: &[u32]) -> Result<[f32; 3], GraphError> {
    match v {
        [a, b, c] => Ok([f32::from_bits(*a), f32::from_bits(*b), f32::from_bits(*c)]),
        _ => Err(GraphError::Invalid(format!(
            "a shard record holds {} camera angles, not 3",
            v.len()
        ))),
    }
}

fn array2(v: &[u32]) -> Result<[f32; 2], GraphError> {
    match v {
        [a, b] => Ok([f32::from_bits(*a), f32::from_bits(*b)]),
        _ => Err(GraphError::Invalid(format!(
            "a shard record holds {} translation values, not 2",
            v.len()
        ))),
    }
}

// ---------------------------------------------------------------------------------------------
// Suites and sweeps.

/// What a shard of a suite or sweep leaves in `DIR/shard-K-of-N/` (the merge's guide).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Manifest {
    format: u32,
    shard: Shard,
    /// The suite or pipeline file.
    file: PathBuf,
    /// The suite's title.
    title: Option<String>,
    /// The suite's note (printed under the report's title).
    #[serde(default)]
    note: Option<String>,
    /// Per stage (suite) or grid point (sweep): folder name, pipeline file, whether it is
    /// sharded (Train stages are not), the hash of its resolved pipeline.
    parts: Vec<(String, PathBuf, bool, String)>,
    /// A sweep's axes: path and values.
    axes: Vec<(String, Vec<String>)>,
    /// A sweep's overrides per grid point.
    overrides: Vec<Vec<(String, String)>>,
}

/// Removes the finish marker `name` an earlier run of this shard left in `DIR/shard-K-of-N/`.
pub(crate) fn clear_marker(out: &Path, shard: Shard, name: &str) -> Result<(), GraphError> {
    let file = out.join(shard.folder()).join(name);
    if file.exists() {
        std::fs::remove_file(&file).map_err(|e| GraphError::io("removing", &file, e))?;
    }
    Ok(())
}

impl Manifest {
    fn write(&self, dir: &Path, name: &str) -> Result<(), GraphError> {
        write_json(&dir.join(self.shard.folder()).join(name), self)
    }

    fn read(folder: &Path, name: &str) -> Result<Self, GraphError> {
        let file = folder.join(name);
        read_versioned(&file, "shard manifest", |m: &Self| m.format)
    }
}

fn is_train(p: &crate::Pipeline) -> bool {
    matches!(p.spec.schedule, crate::Schedule::Train { .. })
}

/// The summary of a finished Train stage (`DIR/<stage>/summary.json` beside its checkpoint).
fn finished_training(dir: &Path, stage: &str, file: &Path) -> Result<RunSummary, GraphError> {
    let folder = dir.join(stage);
    let summary = folder.join("summary.json");
    let ck = folder.join("checkpoints").join(crate::run::CHECKPOINT);
    let text = match (ck.exists(), std::fs::read_to_string(&summary)) {
        (true, Ok(t)) => t,
        _ => {
            return Err(ShardError::NotShardable(format!(
                "stage `{stage}` trains, and training is not sharded: it must have finished \
                 before the sharded stages run (no {} beside {}); run `graph-run {} --out {} \
                 --train-only` first (scripts/slurm/submit.sh makes the array depend on that job)",
                summary.display(),
                ck.display(),
                file.display(),
                dir.display()
            ))
            .into())
        }
    };
    serde_json::from_str(&text)
        .map_err(|source| GraphError::Json { what: summary.display().to_string(), source })
}

/// A suite's shard: every Train stage must have finished (they are not sharded); every other
/// stage runs this shard of its sequences into `out/<stage>/shard-K-of-N/`.
pub(crate) fn run_suite_shard(
    s: &crate::suite::LoadedSuite,
    out: &Path,
    opts: &crate::RunOptions,
    shard: Shard,
) -> Result<Vec<RunSummary>, GraphError> {
    let manifest = Manifest {
        format: FORMAT,
        shard,
        file: s.file.clone(),
        title: s.suite.name.clone(),
        note: s.suite.note.clone(),
        parts: s
            .suite
            .stages
            .iter()
            .zip(&s.pipelines)
            .map(|(st, p)| {
                (st.name.clone(), st.pipeline.clone(), !is_train(p), pipeline_hash(&p.text))
            })
            .collect(),
        axes: Vec::new(),
        overrides: Vec::new(),
    };
    clear_marker(out, shard, SUITE_MANIFEST)?;
    // Check the training stages before running anything.
    for (stage, p) in s.suite.stages.iter().zip(&s.pipelines) {
        if is_train(p) {
            finished_training(out, &stage.name, &s.file)?;
        }
    }
    let mut sums = Vec::new();
    for (stage, p) in s.suite.stages.iter().zip(&s.pipelines) {
        if is_train(p) {
            continue;
        }
        let _span = tracing::info_span!("stage", name = stage.name.as_str()).entered();
        tracing::info!("stage `{}` shard {shard}: {}", stage.name, p.file.display());
        let sum = crate::run_pipeline(p, &out.join(&stage.name), opts)
            .map_err(|e| e.context(format!("stage `{}` shard {shard}", stage.name)))?;
        sums.push(sum);
    }
    // Last: the manifest marks the suite's shard as finished.
    manifest.write(out, SUITE_MANIFEST)?;
    Ok(sums)
}

/// Runs only a suite's Train stages (the part of a sharded suite that is not sharded).
pub fn run_training_stages(
    s: &crate::suite::LoadedSuite,
    out: &Path,
    opts: &crate::RunOptions,
) -> Result<Vec<RunSummary>, GraphError> {
    let opts = crate::RunOptions { shard: None, ..opts.clone() };
    let mut sums = Vec::new();
    for (stage, p) in s.suite.stages.iter().zip(&s.pipelines).filter(|(_, p)| is_train(p)) {
        tracing::info!("stage `{}`: {}", stage.name, p.file.display());
        let sum = crate::run_pipeline(p, &out.join(&stage.name), &opts)
            .map_err(|e| e.context(format!("stage `{}`", stage.name)))?;
        sums.push(sum);
    }
    Ok(sums)
}

/// Writes a sweep shard's manifest (`DIR/shard-K-of-N/sweep.json`).
pub(crate) fn write_sweep_manifest(
    file: &Path,
    axes: &[crate::sweep::Axis],
    points: &[Vec<(String, String)>],
    pipelines: &[crate::Pipeline],
    out: &Path,
    shard: Shard,
) -> Result<(), GraphError> {
    Manifest {
        format: FORMAT,
        shard,
        file: file.to_path_buf(),
        title: None,
        note: None,
        parts: pipelines
            .iter()
            .enumerate()
            .map(|(k, p)| (format!("{k:03}"), file.to_path_buf(), true, pipeline_hash(&p.text)))
            .collect(),
        axes: axes.iter().map(|a| (a.path.clone(), a.values.clone())).collect(),
        overrides: points.to_vec(),
    }
    .write(out, SWEEP_MANIFEST)
}

/// What a merge produced.
#[derive(Debug, Clone)]
pub enum Merged {
    /// One pipeline's shards.
    Run(RunSummary),
    /// A suite's stages (the report regenerated).
    Suite(Vec<RunSummary>),
    /// A sweep's runs (the table regenerated), with the axes.
    Sweep(Vec<crate::sweep::Axis>, Vec<crate::sweep::SweepRow>),
}

/// `graph-run merge DIR`: merges the shards of a pipeline, suite or sweep run with `--out DIR
/// --shard K/N` into `DIR`, as the unsharded run writes it.
pub fn merge(dir: &Path) -> Result<Merged, GraphError> {
    let folders = shard_folders(dir)?;
    let (_, first) = &folders[0];
    let kind = if first.join(SUITE_MANIFEST).exists() {
        SUITE_MANIFEST
    } else if first.join(SWEEP_MANIFEST).exists() {
        SWEEP_MANIFEST
    } else {
        return merge_run(dir).map(Merged::Run);
    };
    let mut manifests = Vec::new();
    for (_, folder) in &folders {
        if !folder.join(kind).exists() {
            return Err(ShardError::Unfinished { folder: folder.clone() }.into());
        }
        manifests.push(Manifest::read(folder, kind)?);
    }
    let m = &manifests[0];
    for (other, (_, folder)) in manifests.iter().zip(&folders).skip(1) {
        let same = Manifest { shard: m.shard, ..other.clone() };
        if same != *m {
            return Err(ShardError::Mismatch {
                first: first.clone(),
                other: folder.clone(),
                what: "they ran different suites or sweeps (stages, pipelines or overrides)".into(),
            }
            .into());
        }
    }
    let mut sums = Vec::new();
    for (name, _, sharded, hash) in &m.parts {
        let sum = if *sharded {
            merge_run_of(&dir.join(name), Some(hash))
                .map_err(|e| e.context(format!("merging `{name}`")))?
        } else {
            finished_training(dir, name, &m.file)?
        };
        sums.push(sum);
    }
    if kind == SUITE_MANIFEST {
        let loaded = crate::suite::LoadedSuite {
            file: m.file.clone(),
            suite: crate::Suite {
                name: m.title.clone(),
                note: m.note.clone(),
                stages: m
                    .parts
                    .iter()
                    .map(|(name, pipeline, _, _)| crate::suite::Stage {
                        name: name.clone(),
                        pipeline: pipeline.clone(),
                    })
                    .collect(),
            },
            pipelines: Vec::new(),
        };
        crate::suite::write_report(&loaded, dir, &sums)?;
        Ok(Merged::Suite(sums))
    } else {
        let axes: Vec<crate::sweep::Axis> = m
            .axes
            .iter()
            .map(|(path, values)| crate::sweep::Axis { path: path.clone(), values: values.clone() })
            .collect();
        let rows: Vec<crate::sweep::SweepRow> = m
            .parts
            .iter()
            .zip(&m.overrides)
            .zip(sums)
            .map(|(((run, ..), overrides), summary)| crate::sweep::SweepRow {
                run: run.clone(),
                overrides: overrides.clone(),
                summary,
            })
            .collect();
        crate::sweep::write_table(dir, &axes, &rows)?;
        Ok(Merged::Sweep(axes, rows))
    }
}
