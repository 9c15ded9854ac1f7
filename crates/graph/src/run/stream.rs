//! The streamed Train form: supervised pretraining on sequences drawn fresh from the generator
//! while the network trains (see [`crate::schema::Schedule::Train`]).
//!
//! The source's workers generate sequence `0, 1, 2, ...` in the background and deliver them in
//! index order ([`crate::sources::spawn_ordered`]). Sequences are grouped into windows of
//! `shuffle` consecutive sequences; window `w` holds sequences `w * shuffle ..`. Its frames are
//! shuffled `repeat` times (one permutation per pass, seeded by the pipeline seed, the window
//! and the pass) and the concatenated passes are cut into batches; the frames left over after
//! the last full batch of a window are dropped. So step `s` is window `s / steps_per_window`,
//! batch `s % steps_per_window`: a pure function of the seed and `s`, whatever the threads do.
//! While a window trains, the runner takes the next window's sequences off the channel as they
//! arrive (without waiting), so the workers never idle on a full channel. A checkpoint records
//! the step; a rerun regenerates the current window from its first sequence, skips the batches
//! already done and continues exactly.

use super::{progress, Run};
pub(crate) use crate::checkpoint::StreamPosition;
use crate::checkpoint::{Checkpoints, TrainState};
use crate::error::{GraphError, ResultExt};
use crate::sample::{Sample, SequenceSamples};
use crate::schema::cosine_learning_rate;
use crate::sources::{Source, SourceOptions};
use crate::writers::write_json;
use crossbeam::channel::TryRecvError;
use mocap_data::rng::Rng;
use serde::Serialize;
use std::collections::HashSet;
use std::time::Instant;

/// Default sequences per shuffle window.
pub const DEFAULT_SHUFFLE: usize = 32;
/// Default steps between checkpoints.
pub const DEFAULT_CHECKPOINT_EVERY: usize = 500;
/// Default generation threads.
pub const DEFAULT_WORKERS: usize = 2;

/// Salt of the window permutations' random stream.
const SHUFFLE_STREAM: u64 = 0x5354_5245_414d;

/// The resolved settings of a streamed Train schedule.
#[derive(Debug, Clone)]
pub(crate) struct StreamPlan {
    pub steps: usize,
    pub batch: usize,
    pub learning_rate: f32,
    pub final_learning_rate: Option<f32>,
    pub shuffle: usize,
    pub repeat: usize,
    pub checkpoint_every: usize,
    pub workers: usize,
    pub keep_checkpoints: bool,
}

/// Throughput of a streamed run, written as `throughput.json`.
#[derive(Debug, Clone, Serialize)]
struct Throughput {
    steps: usize,
    frames: usize,
    batch: usize,
    workers: usize,
    seconds: f64,
    frames_per_second: f64,
    /// Time the trainer waited for the generator (the rest overlapped generation).
    waiting_seconds: f64,
    /// Sequences generated (including a resumed window's regenerated ones).
    sequences_generated: usize,
}

/// The frame order of window `window`: `repeat` permutations of its `frames` frames.
fn window_order(seed: u64, window: usize, frames: usize, repeat: usize) -> Vec<usize> {
    let root = Rng::new(seed ^ SHUFFLE_STREAM).fork(window as u64);
    let mut all = Vec::with_capacity(frames * repeat);
    for pass in 0..repeat {
        let mut order: Vec<usize> = (0..frames).collect();
        let mut rng = root.fork(pass as u64 + 1);
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i + 1));
        }
        all.extend(order);
    }
    all
}

/// The stream of sequences with its look-ahead buffer.
struct Feed {
    rx: crate::sources::SequenceStream,
    /// Sequences taken off the channel for the next window.
    next: Vec<SequenceSamples>,
    generated: usize,
    waited: f64,
}

impl Feed {
    /// Takes what has arrived, up to `want` buffered sequences, without waiting.
    fn poll(&mut self, want: usize) -> Result<(), GraphError> {
        while self.next.len() < want {
            match self.rx.try_recv() {
                Ok(r) => {
                    self.next.push(r?);
                    self.generated += 1;
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    return Err(GraphError::Invalid("the sequence stream ended early".into()))
                }
            }
        }
        Ok(())
    }

    /// The next `n` sequences, waiting for those not yet generated.
    fn window(&mut self, n: usize) -> Result<Vec<SequenceSamples>, GraphError> {
        self.poll(n)?;
        let t = Instant::now();
        while self.next.len() < n {
            let r = self
                .rx
                .recv()
                .map_err(|_| GraphError::Invalid("the sequence stream ended early".into()))?;
            self.next.push(r?);
            self.generated += 1;
        }
        self.waited += t.elapsed().as_secs_f64();
        Ok(std::mem::take(&mut self.next))
    }
}

impl Run<'_> {
    /// The streamed Train form.
    pub(super) fn train_stream(
        &mut self,
        source: &dyn Source,
        opts: &SourceOptions,
        plan: &StreamPlan,
    ) -> Result<(), GraphError> {
        let cks = Checkpoints::new(self.out, self.p);
        let ck = cks.checkpoint();
        let state_path = cks.state_file();
        // Weights, running statistics, Adam's state, the curves so far and the stream position:
        // the run continues exactly (or the checkpoint is refused with the reason; its
        // fingerprint covers the seed, the nodes and the stream's layout).
        let mut state: TrainState = match cks.resume(self.graph.regressor()?)? {
            Some(saved) => {
                self.rec.restore(&saved.curves).ok_or_else(|| GraphError::Checkpoint {
                    path: ck.clone(),
                    problem: "its recorded curves are of other loss nodes than this pipeline's"
                        .into(),
                })?;
                if saved.steps > 0 && saved.stream.is_none() {
                    return Err(GraphError::Checkpoint {
                        path: ck.clone(),
                        problem: "was written by an in-memory Train run (`epochs`); this run \
                                  streams (`steps`): use another --out"
                            .into(),
                    });
                }
                tracing::info!(
                    steps = saved.steps,
                    next_sequence = saved.stream.as_ref().map_or(0, |p| p.next_sequence),
                    "resuming streamed training from {}",
                    ck.display()
                );
                saved
            }
            None => cks.start(self.rec.snapshot()),
        };
        if state.steps < plan.steps {
            // Final losses recorded before are of steps that are no longer the last.
            self.rec.clear_final();
        }
        if state.steps >= plan.steps {
            tracing::info!(
                "training already complete ({} steps); reusing {}",
                plan.steps,
                ck.display()
            );
            return Ok(());
        }
        // Sample fields no edge reads are dropped from the windows (memory).
        let used = self.source_ports_used();
        let known_spw = state.stream.as_ref().map(|p| p.steps_per_window);
        let first_window = known_spw.map_or(0, |spw| state.steps / spw);
        let mut feed = Feed {
            rx: source.stream(opts.clone(), first_window * plan.shuffle, plan.workers)?,
            next: Vec::new(),
            generated: 0,
            waited: 0.0,
        };
        let pb = progress(self.opts.progress, plan.steps as u64, "train");
        pb.set_position(state.steps as u64);
        let start = Instant::now();
        let start_steps = state.steps;
        let mut window = first_window;
        while state.steps < plan.steps {
            let seqs = feed.window(plan.shuffle)?;
            let fps = seqs.first().map_or(0, |s| s.frames.len());
            if let Some(bad) = seqs.iter().find(|s| s.frames.len() != fps) {
                return Err(GraphError::Invalid(format!(
                    "streamed training needs sequences of one length: sequence {} has {} frames, \
                     sequence {} has {fps}",
                    bad.index,
                    bad.frames.len(),
                    seqs[0].index
                )));
            }
            let spw = (plan.shuffle * fps * plan.repeat) / plan.batch;
            if spw == 0 {
                return Err(GraphError::Invalid(format!(
                    "a shuffle window of {} sequences x {fps} frames x repeat {} holds less than \
                     one batch of {}: raise `shuffle`",
                    plan.shuffle, plan.repeat, plan.batch
                )));
            }
            if let Some(k) = known_spw {
                if k != spw {
                    return Err(GraphError::Invalid(format!(
                        "{} was written with {k} steps per window; the source now gives {spw} \
                         (were the frames per sequence changed?)",
                        state_path.display()
                    )));
                }
            }
            for s in &seqs {
                self.sinks.sequence_names.insert(s.index, s.name.clone());
            }
            let frames: Vec<Sample> =
                seqs.into_iter().flat_map(|s| s.frames).map(|f| strip(f, &used)).collect();
            let order = window_order(self.p.spec.seed, window, frames.len(), plan.repeat);
            let first_step = window * spw;
            for k in state.steps - first_step..spw {
                let s = first_step + k;
                if s >= plan.steps {
                    break;
                }
                feed.poll(plan.shuffle)?;
                let lr = match plan.final_learning_rate {
                    Some(end) => cosine_learning_rate(plan.learning_rate, end, s, plan.steps),
                    None => plan.learning_rate,
                };
                let samples: Vec<Sample> = order[k * plan.batch..(k + 1) * plan.batch]
                    .iter()
                    .map(|&i| frames[i].clone())
                    .collect();
                let _span = tracing::info_span!("train", window, step = s).entered();
                let losses = self.train_step(&samples, lr)?;
                // The final losses: the last window's worth of steps.
                if s + spw >= plan.steps {
                    self.rec.add_final(&losses);
                }
                self.rec.record(s, &losses, &mut self.sinks);
                state.steps = s + 1;
                pb.inc(1);
                let total: f64 = losses.iter().map(|l| l.1).sum();
                pb.set_message(format!("loss {total:.3}"));
                if state.steps.is_multiple_of(plan.checkpoint_every) || state.steps == plan.steps {
                    let w = state.steps / spw;
                    state.stream = Some(StreamPosition {
                        shuffle: plan.shuffle,
                        repeat: plan.repeat,
                        batch: plan.batch,
                        frames_per_sequence: fps,
                        steps_per_window: spw,
                        next_sequence: w * plan.shuffle,
                        frames_seen: state.steps * plan.batch,
                    });
                    self.checkpoint(&cks, &mut state, plan.keep_checkpoints)?;
                }
            }
            window += 1;
        }
        pb.finish_and_clear();
        let seconds = start.elapsed().as_secs_f64();
        let steps = state.steps - start_steps;
        let t = Throughput {
            steps,
            frames: steps * plan.batch,
            batch: plan.batch,
            workers: plan.workers,
            seconds,
            frames_per_second: (steps * plan.batch) as f64 / seconds.max(1e-9),
            waiting_seconds: feed.waited,
            sequences_generated: feed.generated,
        };
        tracing::info!(
            frames = t.frames,
            seconds = t.seconds,
            frames_per_second = t.frames_per_second,
            waiting_seconds = t.waiting_seconds,
            "streamed training"
        );
        write_json(&self.out.join("throughput.json"), &t)
    }

    /// Saves the checkpoint with its record (and a weights-only copy per step when `keep`).
    fn checkpoint(
        &mut self,
        cks: &Checkpoints,
        state: &mut TrainState,
        keep: bool,
    ) -> Result<(), GraphError> {
        state.curves = self.rec.snapshot();
        let reg = self.graph.regressor()?;
        cks.save(reg, state)?;
        if keep {
            let copy =
                cks.checkpoint().with_file_name(format!("step_{:07}.safetensors", state.steps));
            reg.save(&copy).context("saving the step's weights")?;
        }
        tracing::info!(step = state.steps, "checkpoint {}", cks.checkpoint().display());
        Ok(())
    }

    /// The source ports some edge reads.
    fn source_ports_used(&self) -> HashSet<String> {
        let source: Vec<&String> = self
            .p
            .spec
            .nodes
            .iter()
            .filter(|(_, n)| n.kind.role() == crate::registry::Role::Source)
            .map(|(id, _)| id)
            .collect();
        self.p
            .edges
            .iter()
            .filter(|e| source.contains(&&e.from))
            .map(|e| e.from_port.to_string())
            .collect()
    }
}

/// A sample without the fields no edge reads, and without the full frame (it only feeds the
/// overlays of evaluation passes, which training has not).
fn strip(mut f: Sample, used: &HashSet<String>) -> Sample {
    use crate::nodes::source::{FLOW, MASK};
    if !used.contains(MASK.name) {
        f.mask = None;
    }
    if !used.contains(FLOW.name) {
        f.flow = None;
    }
    f.rgb = None;
    f
}

#[cfg(test)]
mod tests {
    use super::window_order;

    #[test]
    fn each_pass_of_a_window_is_a_permutation_and_windows_differ() {
        let o = window_order(3, 0, 10, 2);
        assert_eq!(o.len(), 20);
        for pass in o.chunks(10) {
            let mut p = pass.to_vec();
            p.sort_unstable();
            assert_eq!(p, (0..10).collect::<Vec<_>>());
        }
        assert_ne!(o[..10], o[10..], "the passes are shuffled independently");
        assert_ne!(window_order(3, 1, 10, 1), o[..10]);
        assert_eq!(window_order(3, 0, 10, 2), o, "a pure function of its arguments");
    }
}
