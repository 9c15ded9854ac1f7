//! One definition per node kind, and the one table that registers them.
//!
//! A node kind is a type implementing [`NodeDef`] in its own file: its name, what it is
//! ([`Role`]), its typed input and output ports, its settings (a serde type read from the
//! pipeline file), their validation, and how to build the running node. The table at the end of
//! this file registers every kind; the pipeline schema ([`NodeKind`], what RON deserialises),
//! the validator, the docs table ([`kinds_markdown`]) and the factory ([`NodeKind::build`]) all
//! derive from it. Adding a kind is one file plus one line here (see `ARCHITECTURE.md`).

use crate::error::GraphError;
use crate::nodes::Node;
use crate::ports::{Port, Signature};
use crate::sources::Source;
use std::fmt;
use std::path::{Path, PathBuf};

/// What a node kind is, for the runner and the schedules.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Produces frames (the data ports); runs on its own thread.
    Source,
    /// Produces the per-frame parameters (`params`) the geometry consumes.
    Predictor(Trainable),
    /// Computes outputs from inputs (body model, camera, visibility).
    Transform,
    /// Produces a scalar `loss` that is summed into the objective.
    Loss,
    /// Consumes values and writes or records them; has no outputs.
    Sink,
}

/// What a predictor's optimiser changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trainable {
    /// Network weights (Train and Adapt schedules).
    Network,
    /// Free per-frame parameters (the Optimize schedule).
    Free,
    /// Nothing (for example the ground truth).
    Fixed,
}

/// A setting outside its range: the field and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SettingsProblem {
    /// The settings field.
    pub field: &'static str,
    /// What is expected and what was found.
    pub problem: String,
}

impl SettingsProblem {
    /// A problem with `field`.
    pub fn new(field: &'static str, problem: impl Into<String>) -> Self {
        Self { field, problem: problem.into() }
    }
}

/// What the runner needs to know about a node before building any (all optional).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Facts {
    /// The camera model's fixed (or nominal) depth: the ground truth is expressed at it.
    pub camera_depth: Option<f32>,
    /// The camera's known focal length (full-image pixels), under `KnownFocal`.
    pub known_focal: Option<f32>,
    /// The body model file the pipeline uses.
    pub body_model: Option<PathBuf>,
    /// A source's crop size in pixels (the network's input size).
    pub crop_size: Option<usize>,
    /// A source's number of sequences, when known in advance (for progress bars).
    pub sequences: Option<usize>,
    /// A source's frames per sequence, when known in advance (for the memory estimate of
    /// validation).
    pub frames: Option<usize>,
    /// A source's description, for logs.
    pub describe: Option<String>,
    /// Settings the node resolves beyond its file (e.g. a source's clip split), recorded under
    /// the node's id in the run's `resolved.json`.
    pub resolved: Option<serde_json::Value>,
}

/// Everything a kind's [`NodeDef::build`] may use.
#[derive(Debug, Clone, Copy)]
pub struct BuildContext<'a> {
    /// The node's id in the pipeline.
    pub id: &'a str,
    /// The pipeline's master seed.
    pub seed: u64,
    /// The run's output folder.
    pub out: &'a Path,
    /// The source's crop size (the network's input size).
    pub crop: usize,
}

/// A built node: an ordinary node, or a source (whose frames the runner emits on its ports).
pub enum Built {
    /// A node the runner calls forward and backward.
    Node(Box<dyn Node>),
    /// A source, started on its own thread.
    Source(Box<dyn Source>),
}

impl fmt::Debug for Built {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Built::Node(_) => "Built::Node",
            Built::Source(_) => "Built::Source",
        })
    }
}

/// The definition of one node kind. Implement it on a marker type and register the type in
/// [`NodeKind`]'s table.
pub trait NodeDef: 'static {
    /// The kind's settings, written `Kind(field: value, ...)` in pipelines.
    type Settings: fmt::Debug + Clone + PartialEq + serde::de::DeserializeOwned + Send + Sync;
    /// The kind's name, as written in pipelines (must equal its name in the table).
    const NAME: &'static str;
    /// One sentence for the docs table.
    const DOC: &'static str;
    /// The settings for the docs table (Markdown; empty for none).
    const SETTINGS: &'static str = "";
    /// What the kind is.
    const ROLE: Role;
    /// Input ports.
    const INPUTS: &'static [Port];
    /// Output ports.
    const OUTPUTS: &'static [Port];

    /// Checks the settings' ranges (the validator reports the field's position).
    fn validate(_settings: &Self::Settings) -> Result<(), SettingsProblem> {
        Ok(())
    }

    /// Facts the runner needs before building.
    fn facts(_settings: &Self::Settings) -> Facts {
        Facts::default()
    }

    /// Builds the running node.
    fn build(settings: &Self::Settings, ctx: &BuildContext<'_>) -> Result<Built, GraphError>;
}

/// The static description of a kind: what the schema, the validator and the docs read.
#[derive(Debug, Clone, Copy)]
pub struct KindInfo {
    /// The kind's name.
    pub name: &'static str,
    /// One sentence.
    pub doc: &'static str,
    /// The settings (Markdown).
    pub settings: &'static str,
    /// What it is.
    pub role: Role,
    /// Its ports.
    pub signature: Signature,
}

impl KindInfo {
    /// The description of kind `D`.
    pub const fn of<D: NodeDef>() -> Self {
        Self {
            name: D::NAME,
            doc: D::DOC,
            settings: D::SETTINGS,
            role: D::ROLE,
            signature: Signature { inputs: D::INPUTS, outputs: D::OUTPUTS },
        }
    }
}

const fn same_name(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

macro_rules! registry {
    ($($name:ident => $def:ty),* $(,)?) => {
        /// Every node kind, with its settings: what a pipeline's `kind: ...` deserialises to.
        /// Generated from the registration table in `registry.rs`; each variant's settings are
        /// its definition's [`NodeDef::Settings`].
        #[derive(Debug, Clone, PartialEq, serde::Deserialize)]
        pub enum NodeKind {
            $(
                #[doc = concat!("See [`", stringify!($def), "`].")]
                $name(<$def as NodeDef>::Settings),
            )*
        }

        /// Every registered kind, in table order.
        pub const KINDS: &[KindInfo] = &[$(KindInfo::of::<$def>()),*];

        // A kind's table name and its definition's NAME must agree (checked at compile time).
        $(const _: () = assert!(
            same_name(stringify!($name), <$def as NodeDef>::NAME),
            concat!("registry: `", stringify!($name), "` is registered under another name")
        );)*

        impl NodeKind {
            /// The kind's static description.
            pub fn info(&self) -> KindInfo {
                match self { $(Self::$name(_) => KindInfo::of::<$def>(),)* }
            }

            /// Checks the settings' ranges.
            pub fn validate(&self) -> Result<(), SettingsProblem> {
                match self { $(Self::$name(s) => <$def as NodeDef>::validate(s),)* }
            }

            /// Facts the runner needs before building.
            pub fn facts(&self) -> Facts {
                match self { $(Self::$name(s) => <$def as NodeDef>::facts(s),)* }
            }

            /// Builds the running node.
            pub fn build(&self, ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
                match self { $(Self::$name(s) => <$def as NodeDef>::build(s, ctx),)* }
            }
        }
    };
}

use crate::nodes as n;

// The registration table: one line per node kind.
registry! {
    SyntheticSequences => n::source::SyntheticSequences,
    SurrealClips => n::source::SurrealClips,
    VideoFolder => n::source::VideoFolder,
    Regressor => n::predictors::Regressor,
    FreeParameters => n::predictors::FreeParameters,
    GroundTruth => n::predictors::GroundTruth,
    Smpl => n::geometry::Smpl,
    Camera => n::geometry::Camera,
    Visibility => n::geometry::Visibility,
    KeypointLoss => n::losses::KeypointLoss,
    SegmentationLoss => n::losses::SegmentationLoss,
    MotionLoss => n::losses::MotionLoss,
    ParameterSupervision => n::losses::ParameterSupervision,
    JointSupervision => n::losses::JointSupervision,
    PosePrior => n::pose_prior::PosePrior,
    PoseMixturePrior => n::pose_mixture::PoseMixturePrior,
    Teacher => n::drift::Teacher,
    ParameterAnchor => n::drift::ParameterAnchor,
    TemporalSmoothness => n::drift::TemporalSmoothness,
    Metrics => n::sinks::Metrics,
    MeshWriter => n::sinks::MeshWriter,
    ParamWriter => n::sinks::ParamWriter,
    OverlayWriter => n::sinks::OverlayWriter,
    BvhWriter => n::animation::BvhWriter,
    GltfWriter => n::animation::GltfWriter,
    AmassWriter => n::animation::AmassWriter,
}

impl NodeKind {
    /// The kind's name as written in pipelines.
    pub fn name(&self) -> &'static str {
        self.info().name
    }

    /// The kind's ports.
    pub fn signature(&self) -> Signature {
        self.info().signature
    }

    /// What the kind is.
    pub fn role(&self) -> Role {
        self.info().role
    }

    /// Whether the node is a loss (its output is summed into the objective).
    pub fn is_loss(&self) -> bool {
        self.role() == Role::Loss
    }

    /// Whether the node owns optimised parameters (the network or free parameters).
    pub fn is_predictor(&self) -> bool {
        matches!(self.role(), Role::Predictor(Trainable::Network | Trainable::Free))
    }
}

/// The registered kind named `name`.
pub fn kind_info(name: &str) -> Option<KindInfo> {
    KINDS.iter().find(|k| k.name == name).copied()
}

fn ports_cell(ports: &[Port], inputs: bool) -> String {
    if ports.is_empty() {
        return "-".into();
    }
    ports
        .iter()
        .map(|p| {
            let opt = if p.required || !inputs { "" } else { "?" };
            format!("`{}{opt}`: {}", p.name, p.ty)
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The docs table of every registered kind (Markdown): name, role, settings, inputs (`?`:
/// optional), outputs and what it does. `pipelines/README.md` carries it; a test keeps it
/// current.
pub fn kinds_markdown() -> String {
    let mut s = String::from(
        "| kind | role | settings | inputs (`?`: optional) | outputs | what it does |\n\
         |---|---|---|---|---|---|\n",
    );
    for k in KINDS {
        let role = match k.role {
            Role::Source => "source",
            Role::Predictor(Trainable::Network) => "predictor (network)",
            Role::Predictor(Trainable::Free) => "predictor (free)",
            Role::Predictor(Trainable::Fixed) => "predictor (fixed)",
            Role::Transform => "transform",
            Role::Loss => "loss",
            Role::Sink => "sink",
        };
        s += &format!(
            "| `{}` | {role} | {} | {} | {} | {} |\n",
            k.name,
            if k.settings.is_empty() { "-" } else { k.settings },
            ports_cell(k.signature.inputs, true),
            ports_cell(k.signature.outputs, false),
            k.doc
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kind_names_are_unique_and_ports_well_formed() {
        for (i, k) in KINDS.iter().enumerate() {
            assert!(KINDS[..i].iter().all(|o| o.name != k.name), "{} twice", k.name);
            let sig = k.signature;
            for (j, p) in sig.inputs.iter().enumerate() {
                assert!(sig.inputs[..j].iter().all(|o| o.name != p.name), "{}.{}", k.name, p.name);
            }
            for (j, p) in sig.outputs.iter().enumerate() {
                assert!(sig.outputs[..j].iter().all(|o| o.name != p.name), "{}.{}", k.name, p.name);
            }
            match k.role {
                Role::Source => {
                    assert!(sig.inputs.is_empty(), "{}: a source has no inputs", k.name)
                }
                Role::Sink => assert!(sig.outputs.is_empty(), "{}: a sink has no outputs", k.name),
                Role::Loss => assert_eq!(sig.outputs.len(), 1, "{}", k.name),
                Role::Predictor(_) => {
                    assert!(sig.outputs.iter().any(|p| p.name == "params"), "{}", k.name)
                }
                Role::Transform => assert!(!sig.outputs.is_empty(), "{}", k.name),
            }
        }
        assert!(kind_info("Camera").is_some() && kind_info("Plot").is_none());
    }

    /// `pipelines/README.md` carries the generated table (regenerate it with
    /// `graph-run --kinds` after changing a kind).
    #[test]
    fn the_pipelines_readme_carries_the_current_kinds_table() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../pipelines/README.md");
        let readme = std::fs::read_to_string(path).expect("pipelines/README.md");
        assert!(
            readme.contains(&kinds_markdown()),
            "pipelines/README.md's node table is stale: replace it with `graph-run --kinds`"
        );
    }

    #[test]
    fn docs_table_has_a_row_per_kind() {
        let t = kinds_markdown();
        assert_eq!(t.lines().count(), KINDS.len() + 2);
        assert!(
            t.contains("| `KeypointLoss` | loss | `weight` | `joints2d`: Points2d, `keypoints`: Keypoints |"),
            "{t}"
        );
    }
}
