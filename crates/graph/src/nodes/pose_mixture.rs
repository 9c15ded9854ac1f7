//! `PoseMixturePrior`: SMPLify's pose prior. A mixture of Gaussians is fitted on the body
//! poses of a motion-capture split (`mocap_data::mocap::mixture::PoseMixture`, every frame of
//! the split's clips and its mirror image, retargeted to the run's body model), and each frame's
//! 69 body-pose values pay the best component's penalty, `min_k (x - mu_k)^T S_k^-1 (x - mu_k)
//! / 2 - log w_k + log |S_k| / 2` (shifted to a minimum of 0). Beyond the paper: a remedy
//! against adaptation drifting into poses no capture holds.

use super::{check_weight, Node, Step};
use crate::error::GraphError;
use crate::ports::{Grad, Grads, Inputs, Outputs, Port, PortType as T, Value};
use crate::registry::{BuildContext, Built, NodeDef, Role, SettingsProblem};
use crate::sample::Params;
use mocap_data::mocap::library::{MocapLibrary, MocapSettings};
use mocap_data::mocap::mixture::PoseMixture;
use mocap_data::mocap::retarget::rest_joints;
use mocap_data::DataError;
use serde::Deserialize;

/// Settings of [`PoseMixturePrior`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseMixtureSettings {
    /// Weight of the loss in the total.
    #[serde(default = "one")]
    pub weight: f32,
    /// The clips the mixture is fitted on (`MocapSettings`; normally the protocol's train
    /// split, `split: Train`).
    pub mocap: MocapSettings,
    /// Number of Gaussians (SMPLify: 8).
    #[serde(default = "eight")]
    pub components: usize,
    /// Frames per second read from each clip for the fit.
    #[serde(default = "fifteen")]
    pub fps: f32,
}

fn one() -> f32 {
    1.0
}
fn eight() -> usize {
    8
}
fn fifteen() -> f32 {
    15.0
}

/// EM iterations of the fit (it stops earlier once the log-likelihood settles).
const FIT_ITERATIONS: usize = 60;

/// The predicted parameters.
pub const PARAMS: Port = Port::required("params", T::Params);
/// `weight * mean over frames of the pose's mixture penalty`.
pub const LOSS: Port = Port::required("loss", T::Loss);

/// The mixture pose prior's definition.
pub struct PoseMixturePrior;

impl NodeDef for PoseMixturePrior {
    type Settings = PoseMixtureSettings;
    const NAME: &'static str = "PoseMixturePrior";
    const DOC: &'static str = "SMPLify's pose prior: the best component's penalty of a Gaussian mixture fitted on a mocap split's body poses (beyond the paper).";
    const SETTINGS: &'static str =
        "`weight` (1), `mocap` (MocapSettings: the clips to fit on), `components` (8), `fps` (15)";
    const ROLE: Role = Role::Loss;
    const INPUTS: &'static [Port] = &[PARAMS];
    const OUTPUTS: &'static [Port] = &[LOSS];

    fn validate(s: &PoseMixtureSettings) -> Result<(), SettingsProblem> {
        check_weight("weight", s.weight)?;
        if !(1..=64).contains(&s.components) {
            return Err(SettingsProblem::new(
                "components",
                format!("must be 1 to 64, got {}", s.components),
            ));
        }
        if !(s.fps.is_finite() && s.fps > 0.0) {
            return Err(SettingsProblem::new("fps", format!("must be > 0, got {}", s.fps)));
        }
        s.mocap.check().map_err(|e| SettingsProblem::new("mocap", e.to_string()))
    }

    fn build(s: &PoseMixtureSettings, ctx: &BuildContext<'_>) -> Result<Built, GraphError> {
        let library = MocapLibrary::open(&s.mocap).map_err(DataError::from)?;
        Ok(Built::Node(Box::new(PoseMixtureNode {
            settings: s.clone(),
            seed: ctx.seed,
            library,
            mixture: None,
            grad: Vec::new(),
        })))
    }
}

/// The running prior: the clips, and the mixture the first step fits on the run's body model.
pub struct PoseMixtureNode {
    settings: PoseMixtureSettings,
    seed: u64,
    library: MocapLibrary,
    mixture: Option<PoseMixture>,
    grad: Vec<Params>,
}

/// Fits the mixture on every frame (and its mirror image) of `library`'s split, retargeted to
/// `model`'s rest pose.
fn fit(
    library: &MocapLibrary,
    s: &PoseMixtureSettings,
    seed: u64,
    model: &mocap_smpl::BodyModel,
) -> Result<PoseMixture, GraphError> {
    let t0 = std::time::Instant::now();
    let rest = rest_joints(model, &vec![0.0; model.num_betas()])
        .map_err(|e| GraphError::from(e).context("rest joints for the pose prior"))?;
    let frames = library.split_frames(&rest, f64::from(s.fps)).map_err(DataError::from)?;
    let poses: Vec<Vec<f64>> =
        frames.iter().map(|f| f.pose[3..].iter().map(|&v| f64::from(v)).collect()).collect();
    let m = PoseMixture::fit(&poses, s.components, FIT_ITERATIONS, seed).map_err(|e| {
        GraphError::Invalid(format!("fitting the pose prior on {}: {e}", s.mocap.dir.display()))
    })?;
    tracing::info!(
        "pose prior: {} components on {} poses of {} clips, mean log-likelihood {:.1}, {:.2} s",
        m.components(),
        poses.len(),
        library.split().get(s.mocap.split).len(),
        m.log_likelihood(),
        t0.elapsed().as_secs_f64()
    );
    Ok(m)
}

impl Node for PoseMixtureNode {
    fn forward(&mut self, step: &mut Step<'_>, inputs: &Inputs<'_>) -> Result<Outputs, GraphError> {
        let params = inputs.params(&PARAMS)?;
        let w = f64::from(self.settings.weight) / params.len().max(1) as f64;
        let mixture = match self.mixture {
            Some(ref m) => m,
            None => self.mixture.insert(fit(&self.library, &self.settings, self.seed, step.model)?),
        };
        let mut total = 0.0;
        let mut grad = Vec::with_capacity(params.len());
        for p in params {
            if p.pose.len() != mixture.dim() {
                return Err(GraphError::Input {
                    port: PARAMS.name,
                    problem: "holds a body pose of another length than the prior's 69 values",
                });
            }
            let mut g = Params::zeros(0.0);
            total += mixture.energy(&p.pose, &mut g.pose);
            g.pose.iter_mut().for_each(|v| *v *= w as f32);
            grad.push(g);
        }
        self.grad = grad;
        Ok(vec![(LOSS.name, Value::Loss(w * total))])
    }

    fn backward(
        &mut self,
        _step: &mut Step<'_>,
        _inputs: &Inputs<'_>,
        _grads: &Grads,
    ) -> Result<Vec<(&'static str, Grad)>, GraphError> {
        Ok(vec![(PARAMS.name, Grad::Params(self.grad.clone()))])
    }
}
