//! The graph of a running pipeline: its built nodes, its edges, and one step's forward and
//! backward passes.
//!
//! Forward: the nodes run in topological order; the source's ports carry the step's frames
//! ([`crate::nodes::source::emit`]), every other node reads its inputs from the outputs of the
//! nodes that feed it. Backward: the nodes run in reverse order, each receiving the summed
//! gradient of its outputs and returning the gradient of its inputs; predictors take their
//! optimiser step there. Nodes that feed no loss or sink are skipped.

use crate::error::{GraphError, ResultExt};
use crate::nodes::{source, Node, Step};
use crate::ports::{Grad, Inputs, Port, Value};
use crate::profile::Profile;
use crate::registry::{BuildContext, Built, Facts, Role};
use crate::sample::{Params, Sample};
use crate::schema::NodeKind;
use crate::sources::Source;
use crate::Pipeline;
use std::collections::HashMap;
use std::path::Path;

/// The outputs of a forward pass, per node and port.
pub(crate) type Store = Vec<HashMap<&'static str, Value>>;

/// A built node or the source's place in the order.
enum Slot {
    Node(Box<dyn Node>),
    Source,
}

/// The pipeline-wide facts the nodes declare ([`Facts`]), resolved.
#[derive(Debug, Clone)]
pub(crate) struct RunFacts {
    /// The camera model's depth (the first camera's; 5 m without one).
    pub depth: f32,
    /// The first known focal length among the cameras.
    pub known_focal: Option<f32>,
    /// The source's crop size.
    pub crop: usize,
    /// The source's number of sequences (1 when unknown).
    pub sequences: usize,
    /// The source's description.
    pub describe: String,
    /// The body model file, if any node names one.
    pub body_model: Option<std::path::PathBuf>,
    /// Per node id: what it resolved beyond its settings ([`Facts::resolved`]).
    pub resolved: Vec<(String, serde_json::Value)>,
}

impl RunFacts {
    pub(crate) fn of(p: &Pipeline) -> Self {
        let in_order: Vec<Facts> = p.order.iter().map(|id| p.spec.nodes[id].kind.facts()).collect();
        let source = in_order.iter().find(|f| f.crop_size.is_some());
        Self {
            depth: in_order.iter().find_map(|f| f.camera_depth).unwrap_or(5.0),
            known_focal: in_order.iter().find_map(|f| f.known_focal),
            crop: source.and_then(|f| f.crop_size).unwrap_or(source::DEFAULT_CROP),
            sequences: source.and_then(|f| f.sequences).unwrap_or(1),
            describe: source.and_then(|f| f.describe.clone()).unwrap_or_default(),
            // By node id, as the file lists them.
            body_model: p.spec.nodes.values().find_map(|n| n.kind.facts().body_model),
            resolved: p
                .order
                .iter()
                .zip(&in_order)
                .filter_map(|(id, f)| f.resolved.clone().map(|v| (id.clone(), v)))
                .collect(),
        }
    }
}

pub(crate) struct Graph {
    pub ids: Vec<String>,
    pub kinds: Vec<NodeKind>,
    slots: Vec<Slot>,
    /// Per node: (input port, producer index, producer port).
    inputs: Vec<Vec<(&'static str, usize, &'static str)>>,
    /// The source node's index and its declared outputs.
    source: usize,
    source_outputs: &'static [Port],
    source_impl: Option<Box<dyn Source>>,
    /// Whether a node feeds a loss or a sink (others are skipped).
    live: Vec<bool>,
    /// Per-stage timing of the steps, when profiling ([`Graph::enable_profile`]).
    profile: Option<Profile>,
}

impl Graph {
    pub(crate) fn build(p: &Pipeline, out: &Path, facts: &RunFacts) -> Result<Self, GraphError> {
        let index: HashMap<&str, usize> =
            p.order.iter().enumerate().map(|(i, id)| (id.as_str(), i)).collect();
        let kinds: Vec<NodeKind> = p.order.iter().map(|id| p.spec.nodes[id].kind.clone()).collect();
        let sources: Vec<usize> =
            (0..kinds.len()).filter(|&i| kinds[i].role() == Role::Source).collect();
        let source = match sources.as_slice() {
            [s] => *s,
            [] => {
                return Err(GraphError::Invalid(format!(
                    "{}: the pipeline has no source node",
                    p.file.display()
                )))
            }
            _ => {
                return Err(GraphError::Invalid(format!(
                    "{}: the runner supports one source node per pipeline",
                    p.file.display()
                )))
            }
        };
        let mut slots = Vec::with_capacity(kinds.len());
        let mut source_impl = None;
        for (id, k) in p.order.iter().zip(&kinds) {
            let ctx = BuildContext { id, seed: p.spec.seed, out, crop: facts.crop };
            match k.build(&ctx).with_context(|| format!("node `{id}` ({})", k.name()))? {
                Built::Node(n) => slots.push(Slot::Node(n)),
                Built::Source(s) => {
                    source_impl = Some(s);
                    slots.push(Slot::Source);
                }
            }
        }
        let mut inputs = vec![Vec::new(); kinds.len()];
        for e in &p.edges {
            inputs[index[e.to.as_str()]].push((e.to_port, index[e.from.as_str()], e.from_port));
        }
        // Live nodes: losses, sinks, and everything upstream of them.
        let mut live: Vec<bool> =
            kinds.iter().map(|k| k.is_loss() || k.signature().outputs.is_empty()).collect();
        for i in (0..kinds.len()).rev() {
            if live[i] {
                for &(_, from, _) in &inputs[i] {
                    live[from] = true;
                }
            }
        }
        // Predictors stay live (they own the optimised state).
        for (i, k) in kinds.iter().enumerate() {
            if k.is_predictor() {
                live[i] = true;
            }
        }
        for (id, l) in p.order.iter().zip(&live) {
            if !l {
                tracing::info!("node `{id}` feeds no loss or sink: skipped");
            }
        }
        let source_outputs = kinds[source].signature().outputs;
        Ok(Self {
            ids: p.order.clone(),
            kinds,
            slots,
            inputs,
            source,
            source_outputs,
            source_impl,
            live,
            profile: None,
        })
    }

    /// Times every node's forward and backward pass in [`Graph::step`] from now on.
    pub(crate) fn enable_profile(&mut self) {
        let kinds = self.kinds.iter().map(|k| k.name().to_string()).collect();
        self.profile = Some(Profile::new(self.ids.clone(), kinds));
    }

    /// The timing record, if profiling.
    pub(crate) fn profile(&self) -> Option<&Profile> {
        self.profile.as_ref()
    }

    /// The source, to start its thread (once).
    pub(crate) fn take_source(&mut self) -> Result<Box<dyn Source>, GraphError> {
        self.source_impl
            .take()
            .ok_or_else(|| GraphError::Invalid("the source was already started".into()))
    }

    pub(crate) fn loss_ids(&self) -> Vec<String> {
        self.ids
            .iter()
            .zip(&self.kinds)
            .filter(|(_, k)| k.is_loss())
            .map(|(i, _)| i.clone())
            .collect()
    }

    fn nodes_mut(&mut self) -> impl Iterator<Item = (&String, &mut Box<dyn Node>)> {
        self.ids.iter().zip(self.slots.iter_mut()).filter_map(|(id, s)| match s {
            Slot::Node(n) => Some((id, n)),
            Slot::Source => None,
        })
    }

    pub(crate) fn begin_sequence(&mut self, seed: u64) -> Result<(), GraphError> {
        if let Some(p) = &mut self.profile {
            p.begin_sequence();
        }
        for (id, n) in self.nodes_mut() {
            n.begin_sequence(seed).with_context(|| format!("node `{id}`"))?;
        }
        Ok(())
    }

    /// Calls every node's `finish`.
    pub(crate) fn finish(
        &mut self,
        sinks: &mut crate::nodes::SinkState,
        model: &mocap_smpl::BodyModel,
        depth: f32,
    ) -> Result<(), GraphError> {
        for (id, n) in self.nodes_mut() {
            n.finish(sinks, model, depth).with_context(|| format!("node `{id}` finish"))?;
        }
        Ok(())
    }

    /// The regressor of the pipeline.
    pub(crate) fn regressor(&mut self) -> Result<&mut mocap_net::Regressor, GraphError> {
        self.slots
            .iter_mut()
            .find_map(|s| match s {
                Slot::Node(n) => n.regressor(),
                Slot::Source => None,
            })
            .ok_or_else(|| GraphError::Invalid("the pipeline has no Regressor".into()))
    }

    /// One forward (and optionally backward) pass; returns each loss node's value.
    pub(crate) fn step(
        &mut self,
        batch: &[Sample],
        step: &mut Step<'_>,
        backward: bool,
    ) -> Result<Vec<(usize, f64)>, GraphError> {
        // Only optimisation steps are timed (evaluation passes have no backward).
        let t0 = std::time::Instant::now();
        if let (Some(p), true) = (&mut self.profile, backward) {
            p.begin_step();
        }
        let (store, losses) = self.forward(batch, step)?;
        if backward {
            self.backward(step, &store, None)?;
            if let Some(p) = &mut self.profile {
                p.end_step(t0.elapsed());
            }
        }
        Ok(losses)
    }

    /// The forward pass: every live node's outputs, and each loss node's value.
    pub(crate) fn forward(
        &mut self,
        batch: &[Sample],
        step: &mut Step<'_>,
    ) -> Result<(Store, Vec<(usize, f64)>), GraphError> {
        let n = self.slots.len();
        let mut store: Store = (0..n).map(|_| HashMap::new()).collect();
        let mut losses = Vec::new();
        for i in 0..n {
            if i == self.source {
                let declared = self.source_outputs;
                for (port, v) in source::emit(batch, true) {
                    if declared.iter().any(|p| p.name == port) {
                        store[i].insert(port, v);
                    }
                }
                continue;
            }
            if !self.live[i] {
                continue;
            }
            let (done, rest) = store.split_at_mut(i);
            let inputs =
                Inputs::new(self.inputs[i].iter().map(|&(to, from, port)| (to, &done[from][port])));
            let id = &self.ids[i];
            let kind = self.kinds[i].name();
            let _span = tracing::debug_span!("forward", node = id.as_str()).entered();
            let Slot::Node(node) = &mut self.slots[i] else { continue };
            let t0 = std::time::Instant::now();
            let outs = node
                .forward(step, &inputs)
                .with_context(|| format!("node `{id}` ({kind}) forward"))?;
            if let Some(p) = &mut self.profile {
                p.add(i, 0, t0.elapsed());
            }
            for (port, v) in outs {
                if let Value::Loss(l) = v {
                    if !l.is_finite() {
                        return Err(GraphError::NonFinite {
                            id: id.clone(),
                            kind,
                            what: format!("a non-finite loss ({l})"),
                        });
                    }
                    losses.push((i, l));
                }
                if let Value::Params(ps) = &v {
                    if ps.iter().any(|p| !params_finite(p)) {
                        return Err(GraphError::NonFinite {
                            id: id.clone(),
                            kind,
                            what: "non-finite parameters".into(),
                        });
                    }
                }
                rest[0].insert(port, v);
            }
        }
        Ok((store, losses))
    }

    /// The backward pass over a forward pass's `store`. With `only = Some(loss node)`, only that
    /// loss seeds the gradient and nothing is updated: the gradient reaching the predictor's
    /// parameters is returned instead (for diagnostics). Otherwise every loss seeds it and the
    /// predictors take their optimiser step.
    pub(crate) fn backward(
        &mut self,
        step: &mut Step<'_>,
        store: &Store,
        only: Option<usize>,
    ) -> Result<Option<Vec<Params>>, GraphError> {
        let n = self.slots.len();
        let mut grads: Vec<HashMap<&'static str, Grad>> = (0..n).map(|_| HashMap::new()).collect();
        for i in (0..n).rev() {
            let mine = std::mem::take(&mut grads[i]);
            let seeds = self.kinds[i].is_loss() && only.is_none_or(|o| o == i);
            if !self.live[i] || (mine.is_empty() && !seeds) {
                continue;
            }
            if only.is_some() && matches!(self.kinds[i].role(), Role::Predictor(_)) {
                return Ok(match mine.get(crate::nodes::predictors::PARAMS.name) {
                    Some(Grad::Params(g)) => Some(g.clone()),
                    _ => None,
                });
            }
            let inputs = Inputs::new(
                self.inputs[i].iter().map(|&(to, from, port)| (to, &store[from][port])),
            );
            let id = &self.ids[i];
            let kind = self.kinds[i].name();
            let _span = tracing::debug_span!("backward", node = id.as_str()).entered();
            let Slot::Node(node) = &mut self.slots[i] else { continue };
            let t0 = std::time::Instant::now();
            let gin = node
                .backward(step, &inputs, &mine)
                .with_context(|| format!("node `{id}` ({kind}) backward"))?;
            if let Some(p) = &mut self.profile {
                p.add(i, 1, t0.elapsed());
            }
            for (port, g) in gin {
                let Some(&(_, from, fport)) = self.inputs[i].iter().find(|(to, _, _)| *to == port)
                else {
                    continue;
                };
                match grads[from].get_mut(fport) {
                    Some(acc) => acc.accumulate(g)?,
                    None => {
                        grads[from].insert(fport, g);
                    }
                }
            }
        }
        Ok(None)
    }

    /// The source node's index.
    pub(crate) fn source_index(&self) -> usize {
        self.source
    }

    /// Indices of live loss nodes.
    pub(crate) fn live_losses(&self) -> Vec<usize> {
        (0..self.kinds.len()).filter(|&i| self.kinds[i].is_loss() && self.live[i]).collect()
    }
}

fn params_finite(p: &Params) -> bool {
    p.pose.iter().chain(&p.betas).all(|x| x.is_finite())
        && p.angles.iter().chain(&p.trans).all(|x| x.is_finite())
        && p.focal.is_finite()
}
