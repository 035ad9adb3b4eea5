//! The GRPO learner: the Gaussian policy over the RAID head (mean = the head's
//! z-scored output, scale = exp(`log_std`)), its frozen reference copy, the loss
//! (−A · mean_t log π + β · mean_t KL(π ‖ π_ref), each rollout divided by G, plus
//! 0.01·‖log_std‖²), and Adam with an explicit state so a resumed run continues
//! bit for bit.

use crate::error::{GrpoError, ResumeError};
use crate::policy::Neighbours;
use raid_train::checkpoint::{Checkpoint, Tensors};
use raid_train::model::{Policy, Retrieved};
use std::collections::BTreeMap;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Dimensions of an action (Δposition, Δrotation, gripper).
const A: i64 = 7;

/// Bounds of `log_std` after every step.
pub const LOG_STD_RANGE: (f64, f64) = (-3.0, 0.0);
/// Weight of the ‖log_std‖² penalty.
pub const LOG_STD_PENALTY: f64 = 0.01;
const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// What one rollout contributes to an update: per step the head's input, the
/// retrieved neighbours and the sampled (pre-clip) z-scored action.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    /// Policy steps taken (the rollout's length after the warm-up).
    pub steps: usize,
    /// steps x in_dim head inputs `concat(f_t, f_next)`.
    pub x: Vec<f32>,
    /// The k neighbours of every step, step after step.
    pub nb: Neighbours,
    /// steps x 7 sampled z-scored actions, before clipping.
    pub z: Vec<f32>,
}

/// The numbers of one optimiser step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    /// The minimised loss: −A·mean log π + β·KL per rollout over G, plus the log_std penalty.
    pub loss: f64,
    /// Mean closed-form KL(π ‖ π_ref) over the visited states.
    pub kl: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
}

/// The trainable policy, its frozen reference and the optimiser state.
pub struct Learner {
    vs: VarStore,
    policy: Policy,
    _ref_vs: VarStore,
    reference: Policy,
    in_dim: i64,
    k: i64,
    /// Adam moments by variable name, and the step count.
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
    t: u64,
}

impl Learner {
    /// A learner starting from `ck` (a RAID checkpoint: the only head with `log_std`).
    pub fn new(ck: &Checkpoint) -> Result<Learner, GrpoError> {
        let (vs, policy) = ck.policy(Device::Cpu)?;
        let (mut ref_vs, reference) = ck.policy(Device::Cpu)?;
        if policy.raid().is_none() {
            return Err(GrpoError::NoLogStd(ck.meta.config.model.to_string()));
        }
        ref_vs.freeze();
        let trainable = trainable(&vs);
        let zeros = |t: &Tensor| t.zeros_like();
        Ok(Learner {
            m: trainable
                .iter()
                .map(|(n, t)| (n.clone(), zeros(t)))
                .collect(),
            v: trainable
                .iter()
                .map(|(n, t)| (n.clone(), zeros(t)))
                .collect(),
            t: 0,
            in_dim: 2 * ck.meta.feat_dim as i64,
            k: ck.meta.config.k as i64,
            vs,
            policy,
            _ref_vs: ref_vs,
            reference,
        })
    }

    /// The current weights, for the rollout threads' copies and for checkpoints.
    pub fn weights(&self) -> Tensors {
        self.vs
            .variables()
            .into_iter()
            .map(|(n, t)| (n, to_entry(&t)))
            .collect()
    }

    /// The optimiser state as named tensors (`adam.m.*`, `adam.v.*`, `adam.t`).
    pub fn optimizer_state(&self) -> Tensors {
        let mut out = BTreeMap::new();
        for (n, t) in &self.m {
            out.insert(format!("adam.m.{n}"), to_entry(t));
        }
        for (n, t) in &self.v {
            out.insert(format!("adam.v.{n}"), to_entry(t));
        }
        out.insert("adam.t".into(), (vec![1], vec![self.t as f32]));
        out
    }

    /// Restores weights and optimiser state saved by [`Learner::weights`] and
    /// [`Learner::optimizer_state`].
    pub fn restore(&mut self, weights: &Tensors, state: &Tensors) -> Result<(), GrpoError> {
        let bad = |name: &str| GrpoError::from(ResumeError::MissingTensor(name.to_string()));
        tch::no_grad(|| -> Result<(), GrpoError> {
            for (n, var) in self.vs.variables() {
                let (shape, v) = weights.get(&n).ok_or_else(|| bad(&n))?;
                var.shallow_clone().copy_(&from_entry(shape, v));
            }
            for (n, m) in self.m.iter_mut() {
                let (shape, v) = state.get(&format!("adam.m.{n}")).ok_or_else(|| bad(n))?;
                *m = from_entry(shape, v);
            }
            for (n, s) in self.v.iter_mut() {
                let (shape, v) = state.get(&format!("adam.v.{n}")).ok_or_else(|| bad(n))?;
                *s = from_entry(shape, v);
            }
            Ok(())
        })?;
        self.t = state.get("adam.t").ok_or_else(|| bad("adam.t"))?.1[0] as u64;
        Ok(())
    }

    /// The current `log_std` (7).
    pub fn log_std(&self) -> Vec<f64> {
        let t = &self.policy.raid().expect("a RAID head").log_std;
        Vec::<f64>::try_from(t.to_kind(Kind::Double)).expect("7 values")
    }

    /// One step on the group's trajectories with advantages `adv` (one per
    /// trajectory; empty trajectories contribute nothing).
    pub fn step(
        &mut self,
        group: &[(Trajectory, f64)],
        beta: f64,
        lr: f64,
        grad_clip: f64,
    ) -> StepStats {
        let g = group.len().max(1) as f64;
        let log_std = self
            .policy
            .raid()
            .expect("a RAID head")
            .log_std
            .shallow_clone();
        let ref_log_std = self.reference.raid().expect("a RAID head").log_std.detach();
        let mut loss = (&log_std * &log_std).sum(Kind::Float) * LOG_STD_PENALTY;
        let (mut kl_sum, mut kl_n) = (0.0, 0usize);
        for (traj, adv) in group.iter().filter(|(t, _)| t.steps > 0) {
            let n = traj.steps as i64;
            let x = Tensor::from_slice(&traj.x).reshape([n, self.in_dim]);
            let nb = Retrieved::from_slices(self.k as usize, traj.nb.slices(), Device::Cpu);
            let z = Tensor::from_slice(&traj.z).reshape([n, A]);
            let mu = self.policy.forward(&x, &nb, false);
            let mu_ref = tch::no_grad(|| self.reference.forward(&x, &nb, false));
            let logp = gaussian_log_prob(&z, &mu, &log_std).mean(Kind::Float);
            let kl = gaussian_kl(&mu, &log_std, &mu_ref, &ref_log_std);
            kl_sum += kl.sum(Kind::Double).double_value(&[]);
            kl_n += traj.steps;
            loss += (logp * (-*adv) + kl.mean(Kind::Float) * beta) / g;
        }
        for mut t in self.vs.trainable_variables() {
            t.zero_grad();
        }
        loss.backward();
        let grad_norm = self.apply_adam(lr, grad_clip);
        tch::no_grad(|| {
            let mut ls = log_std.shallow_clone();
            let _ = ls.clamp_(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
        });
        StepStats {
            loss: loss.double_value(&[]),
            kl: kl_sum / kl_n.max(1) as f64,
            grad_norm,
        }
    }

    /// Clips the gradients to global norm `clip` and takes one Adam step; returns
    /// the norm before clipping.
    fn apply_adam(&mut self, lr: f64, clip: f64) -> f64 {
        let vars = trainable(&self.vs);
        let grads: Vec<Option<Tensor>> = vars
            .iter()
            .map(|(_, t)| Some(t.grad()).filter(Tensor::defined))
            .collect();
        let norm = grads
            .iter()
            .flatten()
            .map(|g| g.square().sum(Kind::Double).double_value(&[]))
            .sum::<f64>()
            .sqrt();
        let scale = if norm > clip {
            clip / (norm + 1e-6)
        } else {
            1.0
        };
        self.t += 1;
        let (c1, c2) = (
            1.0 - BETA1.powi(self.t as i32),
            1.0 - BETA2.powi(self.t as i32),
        );
        tch::no_grad(|| {
            for ((name, var), grad) in vars.iter().zip(grads) {
                let Some(grad) = grad else { continue };
                let g = grad * scale;
                let m = &self.m[name] * BETA1 + &g * (1.0 - BETA1);
                let v = &self.v[name] * BETA2 + g.square() * (1.0 - BETA2);
                let update = (&m / c1) / ((&v / c2).sqrt() + EPS) * lr;
                let mut p = var.shallow_clone();
                let _ = p.g_sub_(&update);
                self.m.insert(name.clone(), m);
                self.v.insert(name.clone(), v);
            }
        });
        norm
    }
}

/// The trainable variables by name, in name order.
fn trainable(vs: &VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(_, t)| t.requires_grad())
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn to_entry(t: &Tensor) -> (Vec<usize>, Vec<f32>) {
    let shape = t.size().iter().map(|d| *d as usize).collect();
    let values =
        Vec::<f32>::try_from(t.detach().to_kind(Kind::Float).flatten(0, -1)).expect("f32 tensor");
    (shape, values)
}

fn from_entry(shape: &[usize], values: &[f32]) -> Tensor {
    let shape: Vec<i64> = shape.iter().map(|d| *d as i64).collect();
    Tensor::from_slice(values).reshape(shape)
}

/// log N(z; μ, exp(log_std)²), summed over the 7 dims (n).
pub fn gaussian_log_prob(z: &Tensor, mu: &Tensor, log_std: &Tensor) -> Tensor {
    let var = (log_std * 2.0).exp();
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    ((z - mu).square() / (var * 2.0) * -1.0 - log_std - half_log_2pi).sum_dim_intlist(
        -1,
        false,
        Kind::Float,
    )
}

/// Closed-form KL(N(μ, σ²) ‖ N(μ_r, σ_r²)) of diagonal Gaussians, summed over the
/// 7 dims (n): Σ log σ_r − log σ + (σ² + (μ − μ_r)²) / (2σ_r²) − ½. Never negative.
pub fn gaussian_kl(mu: &Tensor, log_std: &Tensor, mu_r: &Tensor, log_std_r: &Tensor) -> Tensor {
    let var = (log_std * 2.0).exp();
    let var_r = (log_std_r * 2.0).exp();
    (log_std_r - log_std + (var + (mu - mu_r).square()) / (var_r * 2.0) - 0.5).sum_dim_intlist(
        -1,
        false,
        Kind::Float,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kl_is_zero_for_equal_gaussians_and_matches_the_formula() {
        let mu = Tensor::from_slice(&[0.5f32, -1.0, 0.0, 0.0, 0.0, 0.0, 2.0]).reshape([1, 7]);
        let ls = Tensor::from_slice(&[-1.0f32; 7]);
        let kl = gaussian_kl(&mu, &ls, &mu, &ls).double_value(&[0]);
        assert!(kl.abs() < 1e-6, "{kl}");
        // One dim apart by 1 with σ = σ_r = 1: KL = ½.
        let zero = Tensor::zeros([1, 7], (Kind::Float, Device::Cpu));
        let one = zero.copy();
        let _ = one.narrow(1, 0, 1).fill_(1.0);
        let ls0 = Tensor::zeros([7], (Kind::Float, Device::Cpu));
        let kl = gaussian_kl(&one, &ls0, &zero, &ls0).double_value(&[0]);
        assert!((kl - 0.5).abs() < 1e-6, "{kl}");
    }

    #[test]
    fn log_prob_of_the_mean_is_the_normalising_constant() {
        let mu = Tensor::zeros([1, 7], (Kind::Float, Device::Cpu));
        let ls = Tensor::zeros([7], (Kind::Float, Device::Cpu));
        let lp = gaussian_log_prob(&mu, &mu, &ls).double_value(&[0]);
        let want = -7.0 * 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((lp - want).abs() < 1e-5, "{lp} vs {want}");
    }
}
