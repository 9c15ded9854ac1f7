//! Parsing and validating a pipeline before anything runs.

use crate::error::{Location, PipelineError};
use crate::ports::{Port, Signature};
use crate::registry::{Role, Trainable};
use crate::schema::{NodeKind, PipelineSpec, Schedule};
use crate::source::SourceText;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A resolved edge: output `from.from_port` feeds input `to.to_port`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Edge {
    /// Producing node id.
    pub from: String,
    /// Its output port.
    pub from_port: &'static str,
    /// Consuming node id.
    pub to: String,
    /// Its input port.
    pub to_port: &'static str,
}

/// A pipeline that parsed and passed every check: it can run.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The file it came from.
    pub file: PathBuf,
    /// The pipeline's name (its `name`, else the file stem).
    pub name: String,
    /// The parsed file.
    pub spec: PipelineSpec,
    /// Every edge, resolved to typed ports.
    pub edges: Vec<Edge>,
    /// Node ids in an order where every node comes after all that feed it (ties by id).
    pub order: Vec<String>,
    /// The pipeline's text with every `extends` and override applied (what was validated,
    /// saved with every run as `pipeline.ron`).
    pub text: String,
}

impl Pipeline {
    /// Reads and validates a pipeline file (resolving `extends`, see [`crate::compose`]).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, PipelineError> {
        Self::load_with(path, &[])
    }

    /// Reads a pipeline file, applies `overrides` (`path`, RON value; after the file's own) and
    /// validates the result.
    pub fn load_with(
        path: impl AsRef<Path>,
        overrides: &[(String, String)],
    ) -> Result<Self, PipelineError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| PipelineError {
            file: path.to_path_buf(),
            location: None,
            message: format!("cannot read the pipeline: {e}"),
            hint: None,
        })?;
        Self::parse_with(&text, path, overrides)
    }

    /// Parses and validates pipeline text; `file` names it in errors (and is where an
    /// `extends` path starts from).
    pub fn parse(text: &str, file: impl AsRef<Path>) -> Result<Self, PipelineError> {
        Self::parse_with(text, file, &[])
    }

    /// [`Pipeline::parse`] with overrides applied after the text's own.
    pub fn parse_with(
        text: &str,
        file: impl AsRef<Path>,
        overrides: &[(String, String)],
    ) -> Result<Self, PipelineError> {
        let file = file.as_ref().to_path_buf();
        let set: Vec<(&str, &str)> =
            overrides.iter().map(|(p, v)| (p.as_str(), v.as_str())).collect();
        let resolved = crate::compose::resolve(&file, text)
            .and_then(|t| crate::compose::apply_overrides(&t, &set))
            .map_err(|mut e| {
                e.file = file.clone();
                e
            })?;
        let text = resolved.as_str();
        use ron::extensions::Extensions;
        let options = ron::Options::default().with_default_extension(
            Extensions::IMPLICIT_SOME | Extensions::UNWRAP_VARIANT_NEWTYPES,
        );
        let spec: PipelineSpec = options.from_str(text).map_err(|e| PipelineError {
            file: file.clone(),
            location: Some(Location { line: e.span.start.line, col: e.span.start.col }),
            message: e.code.to_string(),
            hint: parse_hint(&e.code),
        })?;
        let checker = Checker { file: &file, src: SourceText::new(text), spec: &spec };
        checker.nodes()?;
        let edges = checker.edges()?;
        checker.settings()?;
        let order = checker.order(&edges)?;
        checker.schedule()?;
        checker.memory()?;
        let name = spec.name.clone().unwrap_or_else(|| {
            file.file_stem().map_or_else(|| "pipeline".into(), |s| s.to_string_lossy().into_owned())
        });
        Ok(Self { file, name, spec, edges, order, text: resolved.clone() })
    }
}

fn parse_hint(code: &ron::Error) -> Option<String> {
    let text = code.to_string();
    if text.contains("`Plot`") {
        Some("`Plot()` is no longer a node: write `plots: true` at the top of the pipeline".into())
    } else if text.contains("variant") {
        Some("node kinds are written `Kind(setting: value, ...)`; see pipelines/README.md for the list".into())
    } else if text.contains("field") {
        Some("see pipelines/README.md for each node kind's settings".into())
    } else {
        None
    }
}

struct Checker<'a> {
    file: &'a Path,
    src: SourceText<'a>,
    spec: &'a PipelineSpec,
}

impl Checker<'_> {
    fn error(&self, at: Option<usize>, message: String, hint: Option<String>) -> PipelineError {
        PipelineError {
            file: self.file.to_path_buf(),
            location: at.map(|offset| self.src.location(offset)),
            message,
            hint,
        }
    }

    /// Byte offset of node `id`'s key in the `nodes` map.
    fn node_at(&self, id: &str) -> Option<usize> {
        let nodes = self.src.find_field(0, "nodes").unwrap_or(0);
        self.src.find_map_key(nodes, id)
    }

    /// A pipeline has nodes and exactly one source.
    fn nodes(&self) -> Result<(), PipelineError> {
        let at = self.src.find_field(0, "nodes");
        if self.spec.nodes.is_empty() {
            return Err(self.error(
                at,
                "the pipeline has no nodes".into(),
                Some("see pipelines/README.md for a complete example".into()),
            ));
        }
        let sources: Vec<&str> = self
            .spec
            .nodes
            .iter()
            .filter(|(_, n)| n.kind.role() == Role::Source)
            .map(|(id, _)| id.as_str())
            .collect();
        let kinds = "SyntheticSequences, SurrealClips or VideoFolder";
        match sources.as_slice() {
            [_] => Ok(()),
            [] => Err(self.error(
                at,
                "the pipeline has no source node".into(),
                Some(format!("add one source ({kinds}) to feed the other nodes")),
            )),
            [_, second, ..] => Err(self.error(
                self.node_at(second).or(at),
                format!(
                    "the pipeline has {} source nodes ({}); a pipeline reads one source",
                    sources.len(),
                    sources.iter().map(|s| format!("`{s}`")).collect::<Vec<_>>().join(", ")
                ),
                Some("run each source in its own pipeline (a Suite runs several)".into()),
            )),
        }
    }

    /// Every input resolved to a typed edge. Positions for error messages are looked up only
    /// when there is an error (each lookup scans the text), so validation stays linear in the
    /// size of the pipeline.
    fn edges(&self) -> Result<Vec<Edge>, PipelineError> {
        let mut edges = Vec::new();
        for (id, node) in &self.spec.nodes {
            let node_at = || self.node_at(id);
            let inputs_at = || node_at().and_then(|at| self.src.find_field(at, "inputs"));
            let sig = node.kind.signature();
            for (port, source) in &node.inputs {
                let port_at =
                    || inputs_at().and_then(|at| self.src.find_map_key(at, port)).or_else(node_at);
                let Some(input) = find_port(sig.inputs, port) else {
                    return Err(self.error(
                        port_at(),
                        format!("node `{id}` ({}) has no input `{port}`", node.kind.name()),
                        Some(port_hint(port, sig.inputs, "inputs")),
                    ));
                };
                let source_at = || {
                    let p = port_at();
                    p.and_then(|at| self.src.find_string(at, source)).or(p)
                };
                let Some((from, from_port)) = source.split_once('.') else {
                    return Err(self.error(
                        source_at(),
                        format!(
                            "input `{id}.{port}` comes from `{source}`, which is not `node.port`"
                        ),
                        Some(
                            "write the producing node's id and output port, e.g. \"net.params\""
                                .into(),
                        ),
                    ));
                };
                let Some(producer) = self.spec.nodes.get(from) else {
                    let ids: Vec<&str> = self.spec.nodes.keys().map(String::as_str).collect();
                    return Err(self.error(
                        source_at(),
                        format!("input `{id}.{port}` comes from unknown node `{from}`"),
                        Some(name_hint(from, &ids, "nodes")),
                    ));
                };
                let out_sig = producer.kind.signature();
                let Some(output) = find_port(out_sig.outputs, from_port) else {
                    return Err(self.error(
                        source_at(),
                        format!(
                            "node `{from}` ({}) has no output `{from_port}`",
                            producer.kind.name()
                        ),
                        Some(port_hint(from_port, out_sig.outputs, "outputs")),
                    ));
                };
                if output.ty != input.ty {
                    return Err(self.error(
                        source_at(),
                        format!(
                            "`{source}` carries {} but input `{id}.{port}` takes {}",
                            output.ty, input.ty
                        ),
                        Some(outputs_of_type(self.spec, input)),
                    ));
                }
                edges.push(Edge {
                    from: from.to_string(),
                    from_port: output.name,
                    to: id.clone(),
                    to_port: input.name,
                });
            }
            if let Some(missing) =
                sig.inputs.iter().find(|p| p.required && !node.inputs.contains_key(p.name))
            {
                return Err(self.error(
                    inputs_at().or_else(node_at),
                    format!(
                        "node `{id}` ({}) needs input `{}` ({})",
                        node.kind.name(),
                        missing.name,
                        missing.ty
                    ),
                    Some(outputs_of_type(self.spec, missing)),
                ));
            }
        }
        Ok(edges)
    }

    fn settings(&self) -> Result<(), PipelineError> {
        for (id, node) in &self.spec.nodes {
            if let Err(crate::registry::SettingsProblem { field, problem }) = node.kind.validate() {
                let node_at = self.node_at(id);
                let at = node_at.and_then(|at| self.src.find_field(at, field)).or(node_at);
                return Err(self.error(
                    at,
                    format!("node `{id}` ({}): `{field}` {problem}", node.kind.name()),
                    None,
                ));
            }
        }
        Ok(())
    }

    /// Kahn's algorithm with ties broken by id; a leftover node lies on or behind a cycle.
    fn order(&self, edges: &[Edge]) -> Result<Vec<String>, PipelineError> {
        let mut indegree: BTreeMap<&str, usize> =
            self.spec.nodes.keys().map(|id| (id.as_str(), 0)).collect();
        for e in edges {
            *indegree.entry(e.to.as_str()).or_default() += 1;
        }
        let mut consumers: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
        for e in edges {
            consumers.entry(e.from.as_str()).or_default().push(e.to.as_str());
        }
        let mut ready: std::collections::BTreeSet<&str> =
            indegree.iter().filter(|(_, &d)| d == 0).map(|(&id, _)| id).collect();
        let mut order = Vec::with_capacity(indegree.len());
        while let Some(id) = ready.pop_first() {
            order.push(id.to_string());
            for &to in consumers.get(id).map_or(&[][..], Vec::as_slice) {
                let d = indegree.entry(to).or_default();
                *d -= 1;
                if *d == 0 {
                    ready.insert(to);
                }
            }
        }
        if order.len() == self.spec.nodes.len() {
            return Ok(order);
        }
        let cycle = find_cycle(edges, &order);
        let first = cycle.first().cloned().unwrap_or_default();
        Err(self.error(
            self.node_at(&first),
            format!("the graph has a cycle: {}", cycle.join(" -> ")),
            Some("a node's inputs must come from nodes that do not depend on it".into()),
        ))
    }

    /// What the run would hold in memory against this machine's memory, so that a setting no
    /// machine can satisfy (`frames: 1000000000`, a Train over `u64::MAX` sequences,
    /// `pairs_per_batch: 100000`) is refused here instead of aborting on allocation. The
    /// estimate is a lower bound ([`sample_bytes`], [`activation_bytes`]).
    fn memory(&self) -> Result<(), PipelineError> {
        let Some((sid, source)) =
            self.spec.nodes.iter().find(|(_, n)| n.kind.role() == Role::Source)
        else {
            return Ok(());
        };
        let facts = source.kind.facts();
        let crop = facts.crop_size.unwrap_or(crate::nodes::source::DEFAULT_CROP);
        let per_frame = sample_bytes(crop);
        let per_sample = self
            .spec
            .nodes
            .values()
            .find_map(|n| match &n.kind {
                NodeKind::Regressor(r) => Some(activation_bytes(r.preset, crop)),
                _ => None,
            })
            .unwrap_or(0.0);
        let frames = facts.frames.map(|f| f as f64);
        let sequences = facts.sequences.unwrap_or(1) as f64;
        let limit = machine_memory() as f64;
        let source_at = |field: &str| {
            let at = self.node_at(sid);
            at.and_then(|a| self.src.find_field(a, field)).or(at)
        };
        let too_much = |at: Option<usize>, what: String, bytes: f64, hint: &str| {
            Err(self.error(
                at,
                format!(
                    "{what} would need at least {} of memory, more than this machine's {}",
                    gib(bytes),
                    gib(limit)
                ),
                Some(hint.to_string()),
            ))
        };
        // The prepared frames the run holds at once: Train keeps every sequence, streamed Train
        // its shuffle window and the next one being filled, the other schedules the sequence
        // being fitted and the ones the source prepares ahead.
        if let Some(frames) = frames {
            let (held, what) = match self.spec.schedule {
                Schedule::Train { steps: Some(_), shuffle, .. } => {
                    let window = shuffle.unwrap_or(crate::run::stream::DEFAULT_SHUFFLE) as f64;
                    (
                        frames * (2.0 * window + 2.0),
                        format!(
                            "source `{sid}`: streamed Train holds two windows of {window} \
                             sequences x {frames} frames ({:.1} MiB per frame at crop {crop})",
                            per_frame / (1u64 << 20) as f64
                        ),
                    )
                }
                Schedule::Train { .. } => (
                    frames * sequences,
                    format!(
                        "source `{sid}`: Train holds all {sequences} sequences x {frames} frames \
                         ({:.1} MiB per frame at crop {crop})",
                        per_frame / (1u64 << 20) as f64
                    ),
                ),
                _ => (
                    frames * 3.0,
                    format!(
                        "source `{sid}`: {frames} frames per sequence ({:.1} MiB per frame at \
                         crop {crop}, up to 3 sequences prepared at once)",
                        per_frame / (1u64 << 20) as f64
                    ),
                ),
            };
            if held * per_frame > limit {
                let field = if frames * per_frame * 3.0 > limit { "frames" } else { "sequences" };
                return too_much(
                    source_at(field),
                    what,
                    held * per_frame,
                    "lower the source's `frames` / `sequences` (or `max_frames`)",
                );
            }
        }
        // The samples of one step through the network (its activations for the backward pass).
        let at = self.src.find_field(0, "schedule");
        let (batch, field) = match self.spec.schedule {
            Schedule::Train { batch, .. } => (batch as f64, "batch"),
            Schedule::Adapt { pairs_per_batch, .. } => {
                (2.0 * pairs_per_batch as f64, "pairs_per_batch")
            }
            Schedule::Optimize { .. } | Schedule::Evaluate => (0.0, ""),
        };
        let step = batch * (per_sample + per_frame);
        if step > limit {
            return too_much(
                at.and_then(|a| self.src.find_field(a, field)).or(at),
                format!(
                    "`{field}`: one step of {batch} samples through the regressor at crop {crop}"
                ),
                step,
                "lower the schedule's batch",
            );
        }
        Ok(())
    }

    /// An Adapt or Optimize schedule's `optimizer` (the schedule at `at`), checked by the
    /// network crate's own rule; the error points at the offending setting.
    fn optimizer(
        &self,
        at: Option<usize>,
        setting: crate::schema::OptimizerSetting,
        learning_rate: f32,
    ) -> Result<(), PipelineError> {
        let Err(e) = setting.with_rate(learning_rate).validate() else { return Ok(()) };
        let opt = self.src.find_field(at.unwrap_or(0), "optimizer").or(at);
        let (field, message) = match e {
            mocap_net::NetError::Config { field, message } => {
                (field.strip_prefix("sgd.").unwrap_or(field), message)
            }
            other => ("optimizer", other.to_string()),
        };
        let field = if field == "lr" { "learning_rate" } else { field };
        let here = match field {
            "momentum" => self.src.find_field(opt.unwrap_or(0), "momentum").or(opt),
            _ => opt,
        };
        Err(self.error(
            here,
            format!("schedule `optimizer` {setting:?}: `{field}`: {message}"),
            Some(
                "`optimizer` is `Adam` (the default) or `Sgd(momentum: m)` with 0 <= m < 1 \
                 (0 is the paper's plain gradient descent)"
                    .into(),
            ),
        ))
    }

    fn schedule(&self) -> Result<(), PipelineError> {
        let kinds: Vec<&NodeKind> = self.spec.nodes.values().map(|n| &n.kind).collect();
        let has = |f: fn(&NodeKind) -> bool| kinds.iter().any(|k| f(k));
        let at = self.src.find_field(0, "schedule");
        let fail = |message: &str, hint: &str| {
            Err(self.error(at, message.to_string(), Some(hint.to_string())))
        };
        match &self.spec.schedule {
            Schedule::Train {
                epochs,
                steps,
                batch,
                learning_rate,
                final_learning_rate,
                shuffle,
                repeat,
                checkpoint_every,
                workers,
                keep_checkpoints,
            } => {
                match (epochs, steps) {
                    (Some(e), None) => {
                        positive_usize("epochs", *e).map_err(|p| self.error(at, p, None))?;
                        let streamed = [
                            ("shuffle", shuffle.is_some()),
                            ("repeat", repeat.is_some()),
                            ("checkpoint_every", checkpoint_every.is_some()),
                            ("workers", workers.is_some()),
                            ("keep_checkpoints", *keep_checkpoints),
                        ];
                        if let Some((f, _)) = streamed.iter().find(|(_, set)| *set) {
                            return fail(
                                &format!("`{f}` belongs to the streamed Train form (`steps`), not to `epochs`"),
                                "use `steps: N` to stream fresh sequences, or drop the setting",
                            );
                        }
                    }
                    (None, Some(n)) => {
                        positive_usize("steps", *n).map_err(|p| self.error(at, p, None))?;
                        for (f, v) in [
                            ("shuffle", shuffle),
                            ("repeat", repeat),
                            ("checkpoint_every", checkpoint_every),
                            ("workers", workers),
                        ] {
                            if let Some(v) = v {
                                positive_usize(f, *v).map_err(|p| self.error(at, p, None))?;
                            }
                        }
                        if !has(|k| k.name() == "SyntheticSequences") {
                            return fail(
                                "the streamed Train form (`steps`) needs a SyntheticSequences source",
                                "only the generator can draw fresh sequences; use `epochs` for clips from disk",
                            );
                        }
                    }
                    _ => {
                        return fail(
                            "a Train schedule takes exactly one of `epochs` (passes over the source, in memory) and `steps` (streamed from the generator)",
                            "e.g. Train(epochs: 20, ..) or Train(steps: 20000, ..)",
                        )
                    }
                }
                if *batch < 2 {
                    return Err(self.error(
                        at,
                        format!("`batch` must be at least 2, got {batch}"),
                        Some(
                            "BatchNorm needs two samples per step: a batch of 1 would take no \
                             step and save the initial weights"
                                .into(),
                        ),
                    ));
                }
                positive_f32("learning_rate", *learning_rate)
                    .map_err(|p| self.error(at, p, None))?;
                if let Some(end) = final_learning_rate {
                    positive_f32("final_learning_rate", *end)
                        .map_err(|p| self.error(at, p, None))?;
                }
                if !has(|k| k.role() == Role::Predictor(Trainable::Network))
                    || !has(NodeKind::is_loss)
                {
                    return fail("a Train schedule needs a Regressor and at least one loss", "add a ParameterSupervision node fed by the regressor's params and the source's gt");
                }
            }
            Schedule::Adapt { learning_rate, pairs_per_batch, optimizer, .. } => {
                positive_usize("pairs_per_batch", *pairs_per_batch)
                    .map_err(|p| self.error(at, p, None))?;
                positive_f32("learning_rate", *learning_rate)
                    .map_err(|p| self.error(at, p, None))?;
                self.optimizer(at, *optimizer, *learning_rate)?;
                if !has(|k| k.role() == Role::Predictor(Trainable::Network))
                    || !has(NodeKind::is_loss)
                {
                    return fail(
                        "an Adapt schedule needs a Regressor and at least one loss",
                        "adaptation back-propagates the losses into the regressor's weights",
                    );
                }
            }
            Schedule::Optimize { learning_rate, optimizer, .. } => {
                positive_f32("learning_rate", *learning_rate)
                    .map_err(|p| self.error(at, p, None))?;
                self.optimizer(at, *optimizer, *learning_rate)?;
                if !has(|k| k.role() == Role::Predictor(Trainable::Free)) || !has(NodeKind::is_loss)
                {
                    return fail(
                        "an Optimize schedule needs FreeParameters and at least one loss",
                        "direct optimisation minimises the losses over free per-frame parameters",
                    );
                }
            }
            Schedule::Evaluate => {}
        }
        Ok(())
    }
}

/// Bytes of one prepared frame: crop RGB planes and heat maps (f32) plus the full frame's RGB,
/// mask and flow at SURREAL's 320 x 240 (a lower bound for real video; the estimate only has
/// to catch requests no machine can hold).
fn sample_bytes(crop: usize) -> f64 {
    let c2 = (crop * crop) as f64;
    4.0 * c2 * (3 + crate::sample::HEATMAPS) as f64 + 320.0 * 240.0 * (3.0 + 1.0 + 8.0)
}

/// Bytes of the network's activations kept for the backward pass of one sample: a rough lower
/// bound of `base width x crop^2` floats over the blocks (8 full-resolution equivalents).
fn activation_bytes(preset: crate::schema::NetPreset, crop: usize) -> f64 {
    let width = match preset {
        crate::schema::NetPreset::Paper => 64.0,
        crate::schema::NetPreset::Light => 16.0,
        crate::schema::NetPreset::Tiny => 2.0,
    };
    4.0 * 8.0 * width * (crop * crop) as f64
}

/// This machine's memory in bytes (`MemTotal` of `/proc/meminfo`; 16 GiB where that is not
/// available).
pub fn machine_memory() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            t.lines().find_map(|l| {
                let kb = l.strip_prefix("MemTotal:")?.trim().strip_suffix("kB")?.trim();
                kb.parse::<u64>().ok().map(|k| k * 1024)
            })
        })
        .unwrap_or(16 << 30)
}

fn gib(bytes: f64) -> String {
    if bytes >= 1e6 * (1u64 << 30) as f64 {
        format!("{:.1e} GiB", bytes / (1u64 << 30) as f64)
    } else {
        format!("{:.1} GiB", bytes / (1u64 << 30) as f64)
    }
}

impl Pipeline {
    /// Checks that the files and folders the pipeline names exist: a regressor `checkpoint`
    /// given as a path (not `"@stage"`, which an earlier suite stage writes), the body `model`,
    /// the sources' `root` and motion-capture `dir`. `graph-run --check` runs it; a run would
    /// otherwise stop at the first missing file after starting.
    ///
    /// # Errors
    /// A [`PipelineError`] at the setting, naming the missing path.
    pub fn check_files(&self) -> Result<(), PipelineError> {
        let checker =
            Checker { file: &self.file, src: SourceText::new(&self.text), spec: &self.spec };
        for (id, node) in &self.spec.nodes {
            let mut wanted: Vec<(&'static str, &Path, &str)> = Vec::new();
            match &node.kind {
                NodeKind::Regressor(r) => {
                    if let Some(ck) = r.checkpoint.as_deref() {
                        if !ck.to_string_lossy().starts_with('@') {
                            wanted.push(("checkpoint", ck, "checkpoint file"));
                        }
                    }
                }
                NodeKind::Smpl(s) => {
                    if let Some(m) = s.model.as_deref() {
                        wanted.push(("model", m, "body model file (.npz or .pkl)"));
                    }
                }
                NodeKind::SurrealClips(s) => {
                    wanted.push(("root", &s.root, "folder of SURREAL clips"))
                }
                NodeKind::VideoFolder(s) => wanted.push(("root", &s.root, "video folder or file")),
                NodeKind::SyntheticSequences(s) => {
                    if let Some(m) = s.motion.mocap() {
                        wanted.push(("motion", &m.dir, "motion-capture folder"));
                    }
                }
                _ => {}
            }
            for (field, path, what) in wanted {
                if !path.exists() {
                    let at = checker.node_at(id);
                    return Err(checker.error(
                        at.and_then(|a| checker.src.find_field(a, field)).or(at),
                        format!(
                            "node `{id}` ({}): `{field}`: {} does not exist (expected a {what})",
                            node.kind.name(),
                            path.display()
                        ),
                        Some(match field {
                            "motion" => {
                                "paths are relative to the folder graph-run runs in; \
                                         scripts/fetch_motion.sh fetches the clips into data/motion"
                                    .into()
                            }
                            _ => "paths are relative to the folder graph-run runs in".into(),
                        }),
                    ));
                }
            }
        }
        Ok(())
    }
}

fn find_port<'p>(ports: &'p [Port], name: &str) -> Option<&'p Port> {
    ports.iter().find(|p| p.name == name)
}

fn port_hint(name: &str, ports: &[Port], what: &str) -> String {
    let names: Vec<&str> = ports.iter().map(|p| p.name).collect();
    name_hint(name, &names, what)
}

fn name_hint(name: &str, names: &[&str], what: &str) -> String {
    if names.is_empty() {
        return format!("it has no {what}");
    }
    let best =
        names.iter().min_by_key(|n| edit_distance(name, n)).filter(|n| edit_distance(name, n) <= 2);
    match best {
        Some(b) => format!("did you mean `{b}`? {what}: {}", names.join(", ")),
        None => format!("{what}: {}", names.join(", ")),
    }
}

/// A hint listing the outputs in the pipeline that could feed `input`.
fn outputs_of_type(spec: &PipelineSpec, input: &Port) -> String {
    let candidates: Vec<String> = spec
        .nodes
        .iter()
        .flat_map(|(id, n)| {
            let Signature { outputs, .. } = n.kind.signature();
            outputs.iter().filter(|p| p.ty == input.ty).map(move |p| format!("\"{id}.{}\"", p.name))
        })
        .collect();
    if candidates.is_empty() {
        format!("no node in this pipeline produces {}", input.ty)
    } else {
        format!("outputs of type {}: {}", input.ty, candidates.join(", "))
    }
}

/// Levenshtein distance, for "did you mean" hints.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diag = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let next = (diag + usize::from(ca != cb)).min(row[j] + 1).min(row[j + 1] + 1);
            diag = row[j + 1];
            row[j + 1] = next;
        }
    }
    row[b.len()]
}

/// One cycle among the nodes Kahn's algorithm could not order, as a closed path of ids.
fn find_cycle(edges: &[Edge], ordered: &[String]) -> Vec<String> {
    let done: std::collections::HashSet<&str> = ordered.iter().map(String::as_str).collect();
    let left: std::collections::BTreeSet<&str> =
        edges.iter().map(|e| e.to.as_str()).filter(|id| !done.contains(id)).collect();
    let Some(&start) = left.first() else { return Vec::new() };
    // The smallest unordered predecessor of each unordered node.
    let mut pred: std::collections::HashMap<&str, &str> = std::collections::HashMap::new();
    for e in edges {
        let (to, from) = (e.to.as_str(), e.from.as_str());
        if left.contains(to) && left.contains(from) {
            let p = pred.entry(to).or_insert(from);
            *p = (*p).min(from);
        }
    }
    // Every unordered node has an unordered predecessor; walking predecessors must revisit one.
    let mut path = vec![start];
    let mut on_path: std::collections::HashMap<&str, usize> = [(start, 0)].into();
    loop {
        let cur = path[path.len() - 1];
        let Some(&prev) = pred.get(cur) else {
            return path.iter().rev().map(|s| s.to_string()).collect();
        };
        if let Some(&i) = on_path.get(prev) {
            let mut cycle: Vec<String> = path[i..].iter().rev().map(|s| s.to_string()).collect();
            let first =
                cycle.iter().enumerate().min_by_key(|(_, id)| id.as_str()).map_or(0, |(k, _)| k);
            cycle.rotate_left(first);
            cycle.push(cycle[0].clone());
            return cycle;
        }
        on_path.insert(prev, path.len());
        path.push(prev);
    }
}

fn positive_usize(field: &str, v: usize) -> Result<(), String> {
    if v == 0 {
        Err(format!("`{field}` must be at least 1"))
    } else {
        Ok(())
    }
}

fn positive_f32(field: &str, v: f32) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("`{field}` must be a positive finite number, got {v}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edit_distance_counts_edits() {
        assert_eq!(edit_distance("joints2d", "joints2d"), 0);
        assert_eq!(edit_distance("jionts2d", "joints2d"), 2);
        assert_eq!(edit_distance("", "abc"), 3);
    }
}
