//! The runner: builds the nodes of a validated pipeline (`engine.rs`) and executes its
//! schedule (Train, Adapt, Optimize, Evaluate), then writes the run's outputs.
//!
//! Per step the nodes run in topological order (forward); then, when the schedule optimises
//! something, their vector-Jacobian products run in reverse order (backward), each node
//! receiving the summed gradient of its outputs. The source runs ahead on its own thread
//! ([`crate::sources`]). Every node step runs inside a `tracing` span named after the node.

pub use crate::diagnostics::Diagnostic;
pub use crate::nodes::predictors::{resolve_checkpoint, CHECKPOINT};

use crate::checkpoint::Checkpoints;
use crate::curves::Recorder;
use crate::diagnostics::diagnostics_table;
use crate::engine::{Graph, RunFacts};
use crate::error::{GraphError, ResultExt};
use crate::faults::kill_point;
use crate::folder::{clean_temporaries, remove_stale_outputs, FolderLock, RUN_SUBDIRS};
use crate::metrics::{markdown_table, MethodMetrics};
use crate::nodes::{FrameId, Mode, SinkState, Step};
use crate::sample::{Sample, SequenceSamples};
use crate::schema::{cosine_learning_rate, warmup_rate, BatchNormMode, OptimizerSetting, Schedule};
use crate::sources::SourceOptions;
pub use crate::writers::Curve;
use crate::writers::{plot, write_atomic, write_json};
use crate::Pipeline;
use indicatif::{ProgressBar, ProgressStyle};
use mocap_data::rng::Rng;
use mocap_net::{AdamConfig, BnMode, Optimizer};
use mocap_smpl::BodyModel;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Frames per inference batch in evaluation passes.
const EVAL_BATCH: usize = 8;

/// Options of a run that do not belong in the pipeline file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Show progress bars (on a terminal).
    pub progress: bool,
    /// Record per-loss gradient diagnostics of Adapt and Optimize (`diagnostics.json`,
    /// `diagnostics.md`): at the first, middle and last iteration of every sequence, each loss
    /// node's value and the norm of its own gradient with respect to the predicted parameters
    /// (per group), its cosine with the direction to the ground truth and with the other losses'
    /// gradients. Costs one extra backward pass per loss at those iterations.
    pub diagnose: bool,
    /// Time every node's forward and backward pass in the schedule's optimisation steps and
    /// write `timing.json` and `timing.md` (median and minimum per stage; see
    /// `graph-run --profile`). Evaluation passes are not timed.
    pub profile: bool,
    /// Run only this shard of the sequences, into `out/shard-K-of-N/`
    /// ([`crate::shard`]; `graph-run merge` combines the shards). Not for `Train`.
    pub shard: Option<crate::shard::Shard>,
    /// Train from the beginning: remove a Train run's checkpoint and its record first instead
    /// of resuming from them (`graph-run --fresh`; needed after changing a setting that shapes
    /// training, see [`crate::checkpoint`]).
    pub fresh: bool,
}

/// What a run produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// The pipeline's name (the method name in tables).
    pub method: String,
    /// The schedule's kind.
    pub schedule: String,
    /// Averaged metrics, when the pipeline has a Metrics node and ground truth.
    pub metrics: Option<MethodMetrics>,
    /// Mean value per loss node in the final pass, by node id.
    pub losses: Vec<(String, f64)>,
    /// Loss and error curves against iterations.
    pub curves: Vec<Curve>,
    /// The output folder.
    pub out: PathBuf,
    /// Wall time in seconds.
    pub seconds: f64,
}

pub(crate) mod stream;

fn progress(enabled: bool, total: u64, what: &str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(
        "{prefix:>12} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
    ) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_prefix(what.to_string());
    pb
}

/// Frame ids of a batch of samples.
fn ids(batch: &[Sample]) -> Vec<FrameId> {
    batch.iter().map(|s| FrameId { sequence: s.sequence, frame: s.frame }).collect()
}

/// Writes the pipeline's resolved text (extends and overrides applied) and its resolved graph
/// into the run folder.
fn write_pipeline(p: &Pipeline, out: &Path, facts: &RunFacts) -> Result<(), GraphError> {
    write_atomic(&out.join("pipeline.ron"), p.text.as_bytes())?;
    let resolved = serde_json::json!({
        "name": p.name,
        "file": p.file,
        "seed": p.spec.seed,
        "order": p.order,
        "edges": p.edges.iter().map(|e| format!("{}.{} -> {}.{}", e.from, e.from_port, e.to, e.to_port)).collect::<Vec<_>>(),
        "nodes": p.order.iter().map(|id| (id.clone(), format!("{:?}", p.spec.nodes[id].kind))).collect::<HashMap<_, _>>(),
        "schedule": format!("{:?}", p.spec.schedule),
        "resolved": facts.resolved.iter().cloned().collect::<serde_json::Map<_, _>>(),
    });
    write_json(&out.join("resolved.json"), &resolved)
}

/// What every schedule shares while it runs.
struct Run<'a> {
    p: &'a Pipeline,
    out: &'a Path,
    opts: &'a RunOptions,
    graph: Graph,
    model: BodyModel,
    sinks: SinkState,
    rec: Recorder,
    diagnostics: Vec<crate::diagnostics::Diagnostic>,
    sequences: usize,
}

/// Runs a validated pipeline, writing everything under `out`.
///
/// The folder is locked for the run ([`FolderLock`]: a second run into it is refused); the
/// temporary files of an interrupted run and the previous run's results are removed first
/// ([`crate::folder`]); a Train schedule resumes from its checkpoint there
/// ([`crate::checkpoint`]).
///
/// With [`RunOptions::shard`] the run covers that shard's sequences and writes into
/// `out/shard-K-of-N/` (see [`crate::shard`]).
pub fn run_pipeline(p: &Pipeline, out: &Path, opts: &RunOptions) -> Result<RunSummary, GraphError> {
    let start = std::time::Instant::now();
    let shard_out;
    let out = match opts.shard {
        None => out,
        Some(shard) => {
            crate::shard::check_shardable(p)?;
            shard_out = out.join(shard.folder());
            &shard_out
        }
    };
    let _lock = FolderLock::acquire(out)?;
    if opts.shard.is_some() {
        // A record left by an earlier run of this shard would vouch for outputs this run has
        // not written yet.
        let record = out.join(crate::shard::RECORD);
        if record.exists() {
            std::fs::remove_file(&record).map_err(|e| GraphError::io("removing", &record, e))?;
        }
    }
    clean_temporaries(out, RUN_SUBDIRS);
    if let Schedule::Train { epochs, steps, .. } = &p.spec.schedule {
        // A checkpoint that cannot be resumed is refused before anything in the folder changes.
        let cks = Checkpoints::new(out, p);
        if opts.fresh {
            cks.discard()?;
        }
        if let Some(saved) = cks.check()? {
            let (done, asked, what) = match (epochs, steps) {
                (Some(e), _) => (saved.epochs_done, *e, "epochs"),
                (None, Some(n)) => (saved.steps, *n, "steps"),
                (None, None) => (0, 0, "steps"),
            };
            if done > asked {
                return Err(GraphError::Checkpoint {
                    path: cks.checkpoint(),
                    problem: format!(
                        "holds {done} {what} of training but the pipeline asks for {asked}; {}",
                        crate::checkpoint::START_OVER
                    ),
                });
            }
        }
    }
    remove_stale_outputs(out)?;
    let facts = RunFacts::of(p);
    write_pipeline(p, out, &facts)?;

    let mut graph = Graph::build(p, out, &facts)?;
    if opts.profile {
        graph.enable_profile();
    }
    let model = model_of(&facts)?;
    tracing::info!(pipeline = %p.name, source = %facts.describe, "running");
    let source = graph.take_source()?;
    let source_opts = SourceOptions {
        seed: p.spec.seed,
        depth: facts.depth,
        crop: facts.crop as u32,
        model: Some(model.clone()),
        shard: opts.shard,
    };
    let start_source = || source.start(source_opts.clone());
    // The shard's sequences (the sources skip the others; this guards any that does not).
    let mine = |s: &Result<SequenceSamples, GraphError>| match (opts.shard, s) {
        (Some(shard), Ok(seq)) => shard.contains(seq.index),
        _ => true,
    };
    let sinks =
        SinkState { out: out.to_path_buf(), known_focal: facts.known_focal, ..Default::default() };
    let rec = Recorder::new(&graph);
    let mut run = Run {
        p,
        out,
        opts,
        graph,
        model,
        sinks,
        rec,
        diagnostics: Vec::new(),
        sequences: facts.sequences,
    };
    if let Some(shard) = opts.shard {
        run.rec.keep_log();
        run.sequences = (0..facts.sequences).filter(|&i| shard.contains(i)).count();
    }
    let schedule_name = match &p.spec.schedule {
        Schedule::Train {
            epochs: Some(epochs), batch, learning_rate, final_learning_rate, ..
        } => {
            let mut seqs: Vec<SequenceSamples> = Vec::new();
            for s in start_source()?.iter() {
                seqs.push(s?);
            }
            run.train(&seqs, *epochs, *batch, *learning_rate, *final_learning_rate)?;
            "Train"
        }
        Schedule::Train {
            steps: Some(steps),
            batch,
            learning_rate,
            final_learning_rate,
            shuffle,
            repeat,
            checkpoint_every,
            workers,
            keep_checkpoints,
            ..
        } => {
            let plan = stream::StreamPlan {
                steps: *steps,
                batch: *batch,
                learning_rate: *learning_rate,
                final_learning_rate: *final_learning_rate,
                shuffle: shuffle.unwrap_or(stream::DEFAULT_SHUFFLE),
                repeat: repeat.unwrap_or(1),
                checkpoint_every: checkpoint_every.unwrap_or(stream::DEFAULT_CHECKPOINT_EVERY),
                workers: workers.unwrap_or(stream::DEFAULT_WORKERS),
                keep_checkpoints: *keep_checkpoints,
            };
            run.train_stream(source.as_ref(), &source_opts, &plan)?;
            "Train"
        }
        Schedule::Train { .. } => {
            return Err(GraphError::Invalid(
                "a Train schedule takes exactly one of `epochs` and `steps`".into(),
            ))
        }
        Schedule::Adapt {
            iterations,
            learning_rate,
            pairs_per_batch,
            batchnorm,
            optimizer,
            warmup,
        } => {
            let bn = match batchnorm {
                BatchNormMode::Frozen => BnMode::Frozen,
                BatchNormMode::Batch => BnMode::BatchStats,
            };
            let fit = Fit {
                iterations: *iterations,
                learning_rate: *learning_rate,
                warmup: *warmup,
                optimizer: *optimizer,
                mode: Mode::Adapt,
                bn,
                pairs_per_batch: Some(*pairs_per_batch),
            };
            let pb = progress(opts.progress, (run.sequences * iterations) as u64, "adapt");
            for seq in start_source()?.iter().filter(mine) {
                run.fit_sequence(&seq?, &fit, &pb)?;
            }
            pb.finish_and_clear();
            "Adapt"
        }
        Schedule::Optimize { iterations, learning_rate, optimizer, warmup } => {
            let fit = Fit {
                iterations: *iterations,
                learning_rate: *learning_rate,
                warmup: *warmup,
                optimizer: *optimizer,
                mode: Mode::Optimize,
                bn: BnMode::Frozen,
                pairs_per_batch: None,
            };
            let pb = progress(opts.progress, (run.sequences * iterations) as u64, "optimize");
            for seq in start_source()?.iter().filter(mine) {
                run.fit_sequence(&seq?, &fit, &pb)?;
            }
            pb.finish_and_clear();
            "Optimize"
        }
        Schedule::Evaluate => {
            let pb = progress(opts.progress, run.sequences as u64, "evaluate");
            for seq in start_source()?.iter().filter(mine) {
                run.evaluate_only(&seq?)?;
                pb.inc(1);
            }
            pb.finish_and_clear();
            "Evaluate"
        }
    };
    if let Some(shard) = opts.shard {
        if run.sinks.sequence_names.is_empty() {
            tracing::warn!(
                "shard {shard} has no sequences (the source has fewer than {}); it finishes \
                 empty and the merge accepts it",
                shard.index
            );
        }
    }
    kill_point("outputs");
    run.write_outputs(schedule_name, start)
}

/// The settings of an Adapt or Optimize schedule.
struct Fit {
    iterations: usize,
    learning_rate: f32,
    /// Steps of the linear warm-up ([`warmup_rate`]).
    warmup: usize,
    optimizer: OptimizerSetting,
    mode: Mode,
    bn: BnMode,
    /// Adapt: random frame pairs per step; Optimize (`None`): every frame.
    pairs_per_batch: Option<usize>,
}

impl Run<'_> {
    fn train(
        &mut self,
        seqs: &[SequenceSamples],
        epochs: usize,
        batch: usize,
        learning_rate: f32,
        final_learning_rate: Option<f32>,
    ) -> Result<(), GraphError> {
        for s in seqs {
            self.sinks.sequence_names.insert(s.index, s.name.clone());
        }
        let frames: Vec<&Sample> = seqs.iter().flat_map(|s| s.frames.iter()).collect();
        if frames.is_empty() {
            return Err(GraphError::Invalid("the source delivered no frames".into()));
        }
        let cks = Checkpoints::new(self.out, self.p);
        let ck = cks.checkpoint();
        // Weights, running statistics, Adam's state and the curves so far: the run continues
        // exactly (or the checkpoint is refused with the reason).
        let mut state = match cks.resume(self.graph.regressor()?)? {
            Some(saved) => {
                self.rec.restore(&saved.curves).ok_or_else(|| GraphError::Checkpoint {
                    path: ck.clone(),
                    problem: "its recorded curves are of other loss nodes than this pipeline's"
                        .into(),
                })?;
                saved
            }
            None => cks.start(self.rec.snapshot()),
        };
        let steps_per_epoch = frames.len().div_ceil(batch);
        let total_steps = epochs * steps_per_epoch;
        let pb = progress(self.opts.progress, total_steps as u64, "train");
        pb.set_position((state.epochs_done * steps_per_epoch) as u64);
        if state.epochs_done < epochs {
            // Final losses recorded before are of an epoch that is no longer the last (a
            // finished run extended by raising `epochs`).
            self.rec.clear_final();
        }
        if state.epochs_done == epochs {
            tracing::info!("training already complete ({epochs} epochs); reusing {}", ck.display());
        }
        for epoch in state.epochs_done..epochs {
            let mut order: Vec<usize> = (0..frames.len()).collect();
            let mut rng = Rng::new(self.p.spec.seed).fork(epoch as u64 + 1);
            for i in (1..order.len()).rev() {
                order.swap(i, rng.below(i + 1));
            }
            for (k, chunk) in order.chunks(batch).enumerate() {
                if chunk.len() < 2 {
                    continue; // BatchNorm needs two samples
                }
                // The step's place in the whole run (also after a resume) sets its rate.
                let lr = match final_learning_rate {
                    Some(end) => cosine_learning_rate(
                        learning_rate,
                        end,
                        epoch * steps_per_epoch + k,
                        total_steps,
                    ),
                    None => learning_rate,
                };
                let samples: Vec<Sample> = chunk.iter().map(|&i| frames[i].clone()).collect();
                let _span = tracing::info_span!("train", epoch, step = k).entered();
                let losses = self.train_step(&samples, lr)?;
                if epoch + 1 == epochs {
                    self.rec.add_final(&losses);
                }
                self.rec.record(state.steps, &losses, &mut self.sinks);
                state.steps += 1;
                kill_point("step");
                pb.inc(1);
                let total: f64 = losses.iter().map(|l| l.1).sum();
                pb.set_message(format!("loss {total:.3}"));
            }
            // Epoch done: the checkpoint (with its record) atomically, then `state.json`.
            state.epochs_done = epoch + 1;
            state.curves = self.rec.snapshot();
            cks.save(self.graph.regressor()?, &mut state)?;
            tracing::info!(epoch = epoch + 1, "checkpoint {}", ck.display());
        }
        pb.finish_and_clear();
        Ok(())
    }

    /// One supervised training step on `samples` at learning rate `lr` (both Train forms):
    /// batch statistics in BatchNorm, Adam.
    pub(crate) fn train_step(
        &mut self,
        samples: &[Sample],
        lr: f32,
    ) -> Result<Vec<(usize, f64)>, GraphError> {
        let frame_ids = ids(samples);
        let mut step = Step {
            frames: &frame_ids,
            pairs: &[],
            mode: Mode::Train,
            optimizer: Optimizer::Adam(AdamConfig { lr, ..AdamConfig::default() }),
            bn: BnMode::BatchStats,
            model: &self.model,
            sinks: &mut self.sinks,
        };
        self.graph.step(samples, &mut step, true)
    }

    /// The seed of sequence `index` (every node's per-sequence randomness derives from it).
    fn sequence_seed(&self, index: usize) -> u64 {
        Rng::new(self.p.spec.seed).fork(index as u64).next_u64()
    }

    /// Adapt or Optimize on one sequence, then evaluate every frame. Adapt fits the network on
    /// random consecutive frame pairs; Optimize fits the free parameters on every frame.
    fn fit_sequence(
        &mut self,
        seq: &SequenceSamples,
        fit: &Fit,
        pb: &ProgressBar,
    ) -> Result<(), GraphError> {
        self.sinks.sequence_names.insert(seq.index, seq.name.clone());
        self.rec.begin_sequence(seq.index);
        let _span = tracing::info_span!("sequence", name = seq.name.as_str()).entered();
        let seed = self.sequence_seed(seq.index);
        self.graph.begin_sequence(seed)?;
        let mut rng = Rng::new(seed);
        let t_max = seq.frames.len().saturating_sub(1).max(1);
        let all_pairs: Vec<(usize, usize)> =
            (0..seq.frames.len().saturating_sub(1)).map(|t| (t, t + 1)).collect();
        for it in 0..fit.iterations {
            let (samples, pairs) = match fit.pairs_per_batch {
                Some(k) => {
                    let mut samples = Vec::with_capacity(2 * k);
                    let mut pairs = Vec::with_capacity(k);
                    for _ in 0..k {
                        let t = rng.below(t_max).min(seq.frames.len() - 1);
                        let t1 = (t + 1).min(seq.frames.len() - 1);
                        pairs.push((samples.len(), samples.len() + 1));
                        samples.push(seq.frames[t].clone());
                        samples.push(seq.frames[t1].clone());
                    }
                    (Cow::Owned(samples), Cow::Owned(pairs))
                }
                None => (Cow::Borrowed(seq.frames.as_slice()), Cow::Borrowed(all_pairs.as_slice())),
            };
            let frame_ids = ids(&samples);
            let optimizer = fit.optimizer.with_rate(warmup_rate(fit.learning_rate, fit.warmup, it));
            let mut step = Step {
                frames: &frame_ids,
                pairs: &pairs,
                mode: fit.mode,
                optimizer,
                bn: fit.bn,
                model: &self.model,
                sinks: &mut self.sinks,
            };
            let diagnose = self.opts.diagnose
                && (it == 0 || it == fit.iterations / 2 || it + 1 == fit.iterations);
            let losses = if diagnose {
                let (store, losses) = self.graph.forward(&samples, &mut step)?;
                let d = self.graph.diagnose(&mut step, &store, seq.index, it)?;
                self.diagnostics.extend(d);
                self.graph.backward(&mut step, &store, None)?;
                losses
            } else {
                self.graph.step(&samples, &mut step, true)?
            };
            self.rec.record(it, &losses, &mut self.sinks);
            pb.inc(1);
        }
        self.evaluate_sequence(seq)
    }

    /// The Evaluate schedule on one sequence.
    fn evaluate_only(&mut self, seq: &SequenceSamples) -> Result<(), GraphError> {
        self.sinks.sequence_names.insert(seq.index, seq.name.clone());
        self.rec.begin_sequence(seq.index);
        let seed = self.sequence_seed(seq.index);
        self.graph.begin_sequence(seed)?;
        if self.opts.diagnose {
            let pairs: Vec<(usize, usize)> =
                (0..seq.frames.len().saturating_sub(1)).map(|t| (t, t + 1)).collect();
            let frame_ids = ids(&seq.frames);
            let mut step = Step {
                frames: &frame_ids,
                pairs: &pairs,
                mode: Mode::Evaluate,
                optimizer: Optimizer::default(),
                bn: BnMode::Frozen,
                model: &self.model,
                sinks: &mut self.sinks,
            };
            let (store, _) = self.graph.forward(&seq.frames, &mut step)?;
            let d = self.graph.diagnose(&mut step, &store, seq.index, 0)?;
            self.diagnostics.extend(d);
            self.sinks.frame_errors.clear();
        }
        self.evaluate_sequence(seq)
    }

    /// A forward-only pass over every frame of a sequence, sinks active.
    fn evaluate_sequence(&mut self, seq: &SequenceSamples) -> Result<(), GraphError> {
        self.sinks.frame_errors.clear();
        for chunk in seq.frames.chunks(EVAL_BATCH) {
            let pairs: Vec<(usize, usize)> =
                (0..chunk.len().saturating_sub(1)).map(|t| (t, t + 1)).collect();
            let frame_ids = ids(chunk);
            let mut step = Step {
                frames: &frame_ids,
                pairs: &pairs,
                mode: Mode::Evaluate,
                optimizer: Optimizer::default(),
                bn: BnMode::Frozen,
                model: &self.model,
                sinks: &mut self.sinks,
            };
            let _span = tracing::debug_span!("evaluate", sequence = seq.name.as_str()).entered();
            let losses = self.graph.step(chunk, &mut step, false)?;
            self.rec.add_final(&losses);
            let mut e = std::mem::take(&mut self.sinks.frame_errors);
            self.sinks.evaluated.append(&mut e);
        }
        Ok(())
    }

    /// Diagnostics, curves, plots, metrics, the writers' files and the summary.
    fn write_outputs(
        mut self,
        schedule: &str,
        start: std::time::Instant,
    ) -> Result<RunSummary, GraphError> {
        let (p, out) = (self.p, self.out);
        if self.opts.diagnose && !self.diagnostics.is_empty() {
            write_diagnostics(out, &self.diagnostics)?;
        }
        if let Some(prof) = self.graph.profile().filter(|p| !p.is_empty()) {
            write_json(&out.join("timing.json"), prof)?;
            write_atomic(&out.join("timing.md"), prof.markdown().as_bytes())?;
        }
        let curves = self.rec.curves();
        write_curves(out, &p.name, p.spec.plots, &curves)?;
        let metrics =
            write_metrics(out, &p.name, &self.sinks.evaluated, &self.sinks.sequence_names)?;
        let depth = RunFacts::of(p).depth;
        self.graph.finish(&mut self.sinks, &self.model, depth)?;
        let summary = RunSummary {
            method: p.name.clone(),
            schedule: schedule.into(),
            metrics,
            losses: self.rec.final_losses(),
            curves,
            out: out.to_path_buf(),
            seconds: start.elapsed().as_secs_f64(),
        };
        write_json(&out.join("summary.json"), &summary)?;
        self.rec.warn_silent_losses();
        // A diverged fit fails loudly (its files are written, for inspection).
        if let Some(m) = &summary.metrics {
            m.check_plausible()?;
        }
        if let Some(shard) = self.opts.shard {
            // Last: the record marks the shard as finished.
            let facts = RunFacts::of(p);
            let info = crate::shard::RunInfo {
                method: p.name.clone(),
                schedule: schedule.into(),
                plots: p.spec.plots,
                params: p.spec.nodes.values().any(|n| n.kind.name() == "ParamWriter"),
                depth: facts.depth.to_bits(),
                known_focal: facts.known_focal.map(f32::to_bits),
                body_model: facts.body_model.clone(),
                loss_ids: self.graph.loss_ids(),
            };
            crate::shard::ShardRecord::of(
                shard,
                &p.text,
                info,
                &self.sinks,
                &self.rec,
                &self.diagnostics,
                self.opts.diagnose,
                summary.seconds,
            )
            .write(out)?;
        }
        Ok(summary)
    }
}

/// `diagnostics.json` and `diagnostics.md`.
pub(crate) fn write_diagnostics(out: &Path, d: &[Diagnostic]) -> Result<(), GraphError> {
    write_json(&out.join("diagnostics.json"), d)?;
    write_atomic(&out.join("diagnostics.md"), diagnostics_table(d).as_bytes())
}

/// `curves.json` and, when the pipeline plots, `plots/loss.png` and `plots/error.png`.
pub(crate) fn write_curves(
    out: &Path,
    name: &str,
    plots: bool,
    curves: &[Curve],
) -> Result<(), GraphError> {
    write_json(&out.join("curves.json"), curves)?;
    if plots {
        let n = curves.len();
        plot(
            &out.join("plots").join("loss.png"),
            &format!("{name}: loss"),
            "loss",
            &curves[..n - 1],
        )?;
        if !curves[n - 1].points.is_empty() {
            plot(
                &out.join("plots").join("error.png"),
                &format!("{name}: per-joint error of the optimised frames"),
                "per-joint error (mm)",
                &curves[n - 1..],
            )?;
        }
    }
    Ok(())
}

/// The metrics of the evaluated frames (`(sequence, frame, errors)` in the order they were
/// evaluated): `frames.json`, `metrics.json`, `metrics.md`; `None` when no frame was evaluated.
pub(crate) fn write_metrics(
    out: &Path,
    name: &str,
    evaluated: &[(usize, usize, crate::metrics::FrameErrors)],
    names: &HashMap<usize, String>,
) -> Result<Option<MethodMetrics>, GraphError> {
    if evaluated.is_empty() {
        return Ok(None);
    }
    let per_frame: Vec<_> = evaluated.iter().map(|e| e.2).collect();
    let m = MethodMetrics::average(name, &per_frame);
    let frames_json: Vec<_> = evaluated
        .iter()
        .map(|(s, f, e)| serde_json::json!({"sequence": names.get(s), "frame": f, "errors": e}))
        .collect();
    write_json(&out.join("frames.json"), &frames_json)?;
    write_json(&out.join("metrics.json"), &[&m])?;
    write_atomic(&out.join("metrics.md"), markdown_table(std::slice::from_ref(&m)).as_bytes())?;
    tracing::info!(
        method = %m.method,
        surface_mm = m.surface_mm,
        per_joint_mm = m.per_joint_mm,
        recon_mm = m.recon_mm,
        pa_mpjpe_mm = m.pa_mpjpe_mm,
        frames = m.frames,
        "metrics"
    );
    Ok(Some(m))
}

/// The body model: the one a node names, else the built-in model.
fn model_of(facts: &RunFacts) -> Result<BodyModel, GraphError> {
    match &facts.body_model {
        Some(path) => BodyModel::load(path)
            .with_context(|| format!("loading the body model {}", path.display())),
        None => Ok(BodyModel::builtin()),
    }
}
