//! The training loop: AdamW, cosine schedule, gradient clipping, best-validation
//! weights, per-epoch and per-dimension MSE, a progress bar with the live loss.

use crate::config::TrainConfig;
use crate::data::{input_stats, similarity_stats, Prepared, Split, A};
use crate::error::{ConfigError, TrainError};
use crate::model::{Policy, Retrieved, Standardisation};
use indicatif::{ProgressBar, ProgressStyle};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::{self, OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

/// One epoch's numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch, from 1.
    pub epoch: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Mean training loss over the epoch's batches (training mode).
    pub train_mse: f64,
    /// Validation MSE (evaluation mode), mean over the 7 dims.
    pub val_mse: f64,
    /// Validation MSE per dimension.
    pub val_mse_per_dim: Vec<f64>,
}

/// What training produced.
#[derive(Debug)]
pub struct Trained {
    /// The variables, holding the best-validation weights.
    pub vs: VarStore,
    /// The predictor over `vs`.
    pub policy: Policy,
    /// Every epoch (empty for kNN).
    pub curves: Vec<EpochRecord>,
    /// Epoch of the kept weights (0 for kNN).
    pub best_epoch: usize,
    /// Validation MSE of the kept weights.
    pub best_val_mse: f64,
    /// Its per-dimension values.
    pub best_val_per_dim: Vec<f64>,
    /// Training-set MSE of the last epoch.
    pub final_train_mse: f64,
    /// Validation predictions of the kept weights (n_val x 7, z-scored).
    pub val_predictions: Vec<f32>,
    /// Seconds spent in the epochs.
    pub train_seconds: f64,
}

/// The best epoch so far: its number, val MSE, per-dim val MSE and weights.
struct Best {
    epoch: usize,
    val_mse: f64,
    per_dim: Vec<f64>,
    weights: Vec<(String, Tensor)>,
}

/// A split as tensors on the device.
struct Tensors {
    n: usize,
    x: Tensor,
    y: Tensor,
    nb: Retrieved,
}

impl Tensors {
    fn of(s: &Split, in_dim: usize, k: usize, device: Device) -> Tensors {
        let n = s.len() as i64;
        Tensors {
            n: s.len(),
            x: Tensor::from_slice(&s.x)
                .reshape([n, in_dim as i64])
                .to_device(device),
            y: Tensor::from_slice(&s.y)
                .reshape([n, A as i64])
                .to_device(device),
            nb: Retrieved::from_slices(k, s.neighbours(), device),
        }
    }
}

/// The device a config names, refusing CUDA where libtorch has none.
pub fn device(c: &TrainConfig) -> Result<Device, TrainError> {
    match c.device.as_str() {
        "cpu" => Ok(Device::Cpu),
        "cuda" if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        "cuda" => Err(TrainError::NoCuda),
        o => Err(ConfigError::Device(o.to_string()).into()),
    }
}

/// Per-dimension MSE of predictions against targets, evaluated in batches.
fn evaluate(policy: &Policy, t: &Tensors, batch: usize) -> (Vec<f64>, Tensor) {
    tch::no_grad(|| {
        let mut preds = Vec::new();
        for start in (0..t.n).step_by(batch.max(1) * 4) {
            let len = (batch * 4).min(t.n - start) as i64;
            let s = start as i64;
            preds.push(policy.forward(&t.x.narrow(0, s, len), &t.nb.narrow(s, len), false));
        }
        let pred = Tensor::cat(&preds, 0);
        let per_dim = (&pred - &t.y)
            .square()
            .mean_dim(0, false, Kind::Double)
            .to_device(Device::Cpu);
        (Vec::<f64>::try_from(&per_dim).expect("f64 vector"), pred)
    })
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// AdamW over `vs` (β 0.9/0.999, ε 1e-8, decoupled weight decay `wd`), as
/// `torch.optim.AdamW` on `model.parameters()`.
pub(crate) fn adamw(vs: &VarStore, lr: f64, wd: f64) -> Result<nn::Optimizer, TrainError> {
    Ok(nn::AdamW {
        beta1: 0.9,
        beta2: 0.999,
        wd,
        eps: 1e-8,
        amsgrad: false,
    }
    .build(vs, lr)?)
}

/// Cosine-annealed learning rate of `epoch` (from 0) of `epochs`.
pub fn cosine_lr(lr: f64, epoch: usize, epochs: usize) -> f64 {
    0.5 * lr * (1.0 + (std::f64::consts::PI * epoch as f64 / epochs.max(1) as f64).cos())
}

/// What a predictor trained on `train` standardises with.
fn standardisation(train: &Split, in_dim: usize) -> Standardisation {
    let (input_mean, input_std) = input_stats(train, in_dim);
    let (sim_mean, sim_std) = similarity_stats(train);
    Standardisation {
        input_mean,
        input_std,
        sim_mean,
        sim_std,
    }
}

/// Trains `c.model` on `data` (kNN: evaluates it) and keeps the best-validation
/// weights. Deterministic on CPU for equal data, config and seed.
pub fn train(data: &Prepared, c: &TrainConfig, progress: bool) -> Result<Trained, TrainError> {
    c.validate()?;
    let device = device(c)?;
    // Seeded before the variables exist: their initialisation draws from it.
    tch::manual_seed(c.seed as i64);
    let in_dim = data.in_dim();
    let vs = VarStore::new(device);
    let policy = Policy::new(&vs.root(), in_dim, c, &standardisation(&data.train, in_dim));
    let train_t = Tensors::of(&data.train, in_dim, data.k, device);
    let val_t = Tensors::of(&data.val, in_dim, data.k, device);
    if !c.model.trains() {
        return Ok(evaluated(vs, policy, &train_t, &val_t, c));
    }
    let Fit {
        curves,
        best,
        train_seconds,
    } = fit(&vs, &policy, &train_t, &val_t, c, progress)?;
    best.restore(&vs);
    let (_, pred) = evaluate(&policy, &val_t, c.batch);
    Ok(Trained {
        final_train_mse: curves.last().map(|r| r.train_mse).unwrap_or(f64::NAN),
        vs,
        policy,
        curves,
        best_epoch: best.epoch,
        best_val_mse: best.val_mse,
        best_val_per_dim: best.per_dim,
        val_predictions: to_vec(&pred),
        train_seconds,
    })
}

/// A model with nothing to train (kNN), evaluated on both splits.
fn evaluated(
    vs: VarStore,
    policy: Policy,
    train_t: &Tensors,
    val_t: &Tensors,
    c: &TrainConfig,
) -> Trained {
    let (per_dim, pred) = evaluate(&policy, val_t, c.batch);
    let (train_dims, _) = evaluate(&policy, train_t, c.batch);
    Trained {
        best_val_mse: mean(&per_dim),
        best_val_per_dim: per_dim,
        final_train_mse: mean(&train_dims),
        val_predictions: to_vec(&pred),
        vs,
        policy,
        curves: Vec::new(),
        best_epoch: 0,
        train_seconds: 0.0,
    }
}

/// What the epochs produced: their records, the best one and their seconds.
struct Fit {
    curves: Vec<EpochRecord>,
    best: Best,
    train_seconds: f64,
}

/// Runs the `c.epochs` epochs, evaluating after each and keeping the best weights.
fn fit(
    vs: &VarStore,
    policy: &Policy,
    train_t: &Tensors,
    val_t: &Tensors,
    c: &TrainConfig,
    progress: bool,
) -> Result<Fit, TrainError> {
    let mut opt = adamw(vs, c.lr, c.weight_decay)?;
    let mut rng = ChaCha8Rng::seed_from_u64(c.seed);
    let mut order: Vec<i64> = (0..train_t.n as i64).collect();
    let bar = progress_bar(c, progress);
    let mut curves = Vec::with_capacity(c.epochs);
    let mut best: Option<Best> = None;
    let started = std::time::Instant::now();
    for epoch in 0..c.epochs {
        let lr = cosine_lr(c.lr, epoch, c.epochs);
        opt.set_lr(lr);
        order.shuffle(&mut rng);
        let train_mse = train_epoch(policy, &mut opt, train_t, &order, c, &bar);
        if !train_mse.is_finite() {
            return Err(TrainError::Diverged {
                epoch: epoch + 1,
                loss: train_mse,
            });
        }
        let (per_dim, _) = evaluate(policy, val_t, c.batch);
        let val_mse = mean(&per_dim);
        if best.as_ref().is_none_or(|b| val_mse < b.val_mse) {
            best = Some(Best::capture(vs, epoch + 1, val_mse, &per_dim));
        }
        bar.set_message(format!("train {train_mse:.4} val {val_mse:.4}"));
        bar.inc(1);
        curves.push(EpochRecord {
            epoch: epoch + 1,
            lr,
            train_mse,
            val_mse,
            val_mse_per_dim: per_dim,
        });
    }
    bar.finish_and_clear();
    Ok(Fit {
        curves,
        best: best.expect("at least one epoch"),
        train_seconds: started.elapsed().as_secs_f64(),
    })
}

/// One pass over the training transitions in `order`, one optimiser step per
/// batch; returns the mean training loss.
fn train_epoch(
    policy: &Policy,
    opt: &mut nn::Optimizer,
    t: &Tensors,
    order: &[i64],
    c: &TrainConfig,
    bar: &ProgressBar,
) -> f64 {
    let (mut loss_sum, mut seen) = (0f64, 0usize);
    for chunk in order.chunks(c.batch) {
        let idx = Tensor::from_slice(chunk).to_device(t.x.device());
        let pred = policy.forward(&t.x.index_select(0, &idx), &t.nb.index_select(&idx), true);
        let loss = pred.mse_loss(&t.y.index_select(0, &idx), tch::Reduction::Mean);
        opt.backward_step_clip_norm(&loss, c.grad_clip);
        loss_sum += loss.double_value(&[]) * chunk.len() as f64;
        seen += chunk.len();
        bar.set_message(format!("loss {:.4}", loss_sum / seen as f64));
    }
    loss_sum / seen.max(1) as f64
}

/// The epoch bar (hidden without `progress`), showing the live loss.
fn progress_bar(c: &TrainConfig, progress: bool) -> ProgressBar {
    let bar = if progress {
        ProgressBar::new(c.epochs as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] epoch {pos}/{len} {msg} ({elapsed} < {eta})",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    bar.set_prefix(format!("train {}", c.model));
    bar
}

impl Best {
    /// A copy of `vs`'s weights after `epoch` (from 1), with its validation MSE.
    fn capture(vs: &VarStore, epoch: usize, val_mse: f64, per_dim: &[f64]) -> Best {
        let weights = vs
            .variables()
            .into_iter()
            .map(|(n, t)| (n, t.detach().copy()))
            .collect();
        Best {
            epoch,
            val_mse,
            per_dim: per_dim.to_vec(),
            weights,
        }
    }

    /// Puts the kept weights back into `vs`.
    fn restore(&self, vs: &VarStore) {
        let vars = vs.variables();
        tch::no_grad(|| {
            for (name, saved) in &self.weights {
                let mut v = vars[name].shallow_clone();
                v.copy_(saved);
            }
        });
    }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_device(Device::Cpu).flatten(0, -1)).expect("f32 tensor")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelKind;
    use crate::data::{prepare, tests::toy_payload};
    use raid_schemas::Protocol;

    #[test]
    fn cosine_schedule_starts_at_lr_and_decays() {
        assert_eq!(cosine_lr(1e-3, 0, 10), 1e-3);
        assert!((cosine_lr(1e-3, 5, 10) - 5e-4).abs() < 1e-12);
        assert!(cosine_lr(1e-3, 9, 10) < 3e-5);
    }

    #[test]
    fn training_lowers_the_loss_and_keeps_the_best_epoch() {
        let p = toy_payload(8, 6, false);
        let data = prepare(&p, Protocol::Honest, 3).unwrap();
        let c = TrainConfig {
            model: ModelKind::Direct,
            epochs: 30,
            batch: 8,
            hidden: 16,
            ..Default::default()
        };
        let t = train(&data, &c, false).unwrap();
        assert_eq!(t.curves.len(), 30);
        assert!(t.curves[29].train_mse < t.curves[0].train_mse);
        let best = t
            .curves
            .iter()
            .map(|r| r.val_mse)
            .fold(f64::INFINITY, f64::min);
        assert_eq!(t.best_val_mse, best);
        assert_eq!(t.curves[t.best_epoch - 1].val_mse, best);
        assert_eq!(t.val_predictions.len(), data.val.len() * 7);
    }
}
