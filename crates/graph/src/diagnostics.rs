//! Per-loss gradient diagnostics ([`crate::RunOptions::diagnose`]): each loss node's own
//! gradient with respect to the predicted parameters, its cosine with the direction to the
//! ground truth and with the other losses' gradients.

use crate::engine::{Graph, Store};
use crate::error::GraphError;
use crate::nodes::losses::LOSS;
use crate::nodes::predictors::PARAMS;
use crate::nodes::source::GT;
use crate::nodes::Step;
use crate::ports::Value;
use crate::sample::Params;
use serde::{Deserialize, Serialize};

/// Parameter groups of the flat layout ([`crate::layout`]), and all of them.
fn groups() -> [(&'static str, std::ops::Range<usize>); 6] {
    let g = crate::layout::GROUPS;
    [
        ("pose", g.pose),
        ("betas", g.betas),
        ("angles", g.angles),
        ("trans", g.trans),
        ("ln_focal", g.ln_focal),
        ("all", 0..crate::layout::FLAT),
    ]
}

/// One loss node's gradient at one step (see [`crate::RunOptions::diagnose`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Diagnostic {
    /// Sequence index.
    pub sequence: usize,
    /// Iteration of the schedule.
    pub iteration: usize,
    /// The loss node's id.
    pub loss: String,
    /// Its (weighted) value.
    pub value: f64,
    /// Norm of d loss / d parameters per group (`ln_focal`: with respect to the log focal
    /// length), over the step's frames.
    pub grad_norm: Vec<(String, f64)>,
    /// Cosine of the descent direction (minus the gradient) with the direction from the
    /// prediction to the ground truth, per group (positive: the loss pulls towards the truth).
    pub cos_to_truth: Vec<(String, f64)>,
    /// Cosine of this loss's gradient with every other loss's (all groups).
    pub cos_with: Vec<(String, f64)>,
}

/// Flat parameter gradient with the focal entry taken with respect to ln f and the rotation
/// taken with respect to the angles.
fn flat_grad(g: &Params, p: &Params) -> Vec<f64> {
    let mut g = g.clone();
    g.fold_rotation_grad(p.angles);
    let mut v: Vec<f64> = g.pose.iter().chain(&g.betas).map(|&x| f64::from(x)).collect();
    v.resize(crate::layout::GROUPS.angles.start, 0.0);
    v.extend(g.angles.iter().chain(&g.trans).map(|&x| f64::from(x)));
    v.push(f64::from(g.focal) * f64::from(p.focal));
    v
}

/// Flat direction from `p` to the truth `t` (angles wrapped, focal as ln).
fn flat_to_truth(p: &Params, t: &Params) -> Vec<f64> {
    let d = |a: f32, b: f32| f64::from(b) - f64::from(a);
    let mut v: Vec<f64> = p.pose.iter().zip(&t.pose).map(|(&a, &b)| d(a, b)).collect();
    v.extend(p.betas.iter().zip(&t.betas).map(|(&a, &b)| d(a, b)));
    v.resize(crate::layout::GROUPS.angles.start, 0.0);
    for k in 0..3 {
        let two_pi = 2.0 * std::f64::consts::PI;
        let x = d(p.angles[k], t.angles[k]);
        v.push(x - two_pi * (x / two_pi).round());
    }
    v.extend((0..2).map(|k| d(p.trans[k], t.trans[k])));
    v.push(f64::from(t.focal.max(1e-3)).ln() - f64::from(p.focal.max(1e-3)).ln());
    v
}

fn dot_range(a: &[Vec<f64>], b: &[Vec<f64>], r: &std::ops::Range<usize>) -> f64 {
    a.iter().zip(b).map(|(x, y)| r.clone().map(|k| x[k] * y[k]).sum::<f64>()).sum()
}

fn cosine(a: &[Vec<f64>], b: &[Vec<f64>], r: &std::ops::Range<usize>) -> f64 {
    let den = (dot_range(a, a, r) * dot_range(b, b, r)).sqrt();
    if den > 0.0 {
        dot_range(a, b, r) / den
    } else {
        0.0
    }
}

impl Graph {
    /// Each loss node's own gradient with respect to the predicted parameters of the step
    /// (nothing is updated).
    pub(crate) fn diagnose(
        &mut self,
        step: &mut Step<'_>,
        store: &Store,
        sequence: usize,
        iteration: usize,
    ) -> Result<Vec<Diagnostic>, GraphError> {
        let Some(pred) =
            self.kinds.iter().position(|k| matches!(k.role(), crate::registry::Role::Predictor(_)))
        else {
            return Ok(Vec::new());
        };
        let Some(Value::Params(params)) = store[pred].get(PARAMS.name) else {
            return Ok(Vec::new());
        };
        let params = params.clone();
        // The truth the source emitted for this step.
        let truth: Option<Vec<Vec<f64>>> = match store[self.source_index()].get(GT.name) {
            Some(Value::Truth(t)) => t
                .iter()
                .zip(&params)
                .map(|(t, p)| t.as_ref().map(|t| flat_to_truth(p, &t.params)))
                .collect(),
            _ => None,
        };
        let losses = self.live_losses();
        let mut grads = Vec::with_capacity(losses.len());
        for &i in &losses {
            let g = self.backward(step, store, Some(i))?.unwrap_or_default();
            let flat: Vec<Vec<f64>> = g.iter().zip(&params).map(|(g, p)| flat_grad(g, p)).collect();
            grads.push(flat);
        }
        let mut out = Vec::with_capacity(losses.len());
        for (j, &i) in losses.iter().enumerate() {
            let g = &grads[j];
            let value = match store[i].get(LOSS.name) {
                Some(Value::Loss(v)) => *v,
                _ => f64::NAN,
            };
            let neg: Vec<Vec<f64>> = g.iter().map(|x| x.iter().map(|v| -v).collect()).collect();
            out.push(Diagnostic {
                sequence,
                iteration,
                loss: self.ids[i].clone(),
                value,
                grad_norm: groups()
                    .iter()
                    .map(|(n, r)| (n.to_string(), dot_range(g, g, r).sqrt()))
                    .collect(),
                cos_to_truth: truth
                    .as_ref()
                    .map(|t| {
                        groups().iter().map(|(n, r)| (n.to_string(), cosine(&neg, t, r))).collect()
                    })
                    .unwrap_or_default(),
                cos_with: losses
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| *k != j)
                    .map(|(k, &o)| (self.ids[o].clone(), cosine(g, &grads[k], &groups()[5].1)))
                    .collect(),
            });
        }
        Ok(out)
    }
}

/// Means over sequences per (iteration, loss), as Markdown.
pub(crate) fn diagnostics_table(d: &[Diagnostic]) -> String {
    let mut keys: Vec<(usize, String)> = Vec::new();
    for x in d {
        if !keys.iter().any(|k| k.0 == x.iteration && k.1 == x.loss) {
            keys.push((x.iteration, x.loss.clone()));
        }
    }
    keys.sort_by_key(|k| k.0);
    let names: Vec<&str> = groups().iter().map(|g| g.0).collect();
    let mut s = String::from("| iteration | loss | value |");
    for n in &names {
        s += &format!(" |g| {n} |");
    }
    for n in &names {
        s += &format!(" cos to truth {n} |");
    }
    s += " cos with other losses |\n|---|---|---:|";
    s += &"---:|".repeat(2 * names.len());
    s += "---|\n";
    for (it, loss) in keys {
        let rows: Vec<&Diagnostic> =
            d.iter().filter(|x| x.iteration == it && x.loss == loss).collect();
        let k = rows.len() as f64;
        let mean = |f: &dyn Fn(&Diagnostic) -> f64| rows.iter().map(|r| f(r)).sum::<f64>() / k;
        s += &format!("| {it} | {loss} | {:.4} |", mean(&|r| r.value));
        for g in 0..names.len() {
            s += &format!(" {:.3} |", mean(&|r| r.grad_norm[g].1));
        }
        for g in 0..names.len() {
            s += &format!(" {:.2} |", mean(&|r| r.cos_to_truth.get(g).map_or(f64::NAN, |c| c.1)));
        }
        let others: Vec<String> = rows[0]
            .cos_with
            .iter()
            .enumerate()
            .map(|(o, (n, _))| {
                format!("{n} {:.2}", mean(&|r| r.cos_with.get(o).map_or(f64::NAN, |c| c.1)))
            })
            .collect();
        s += &format!(" {} |\n", others.join(", "));
    }
    s
}
