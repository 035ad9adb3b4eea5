//! The predictors: the RAID head, the direct-MLP baseline and the kNN baseline.
//!
//! All work in z-scored action space. Inputs are `concat(f_t, f_next)`,
//! standardised with the training split's per-dimension mean and std (held as
//! non-trainable buffers, so a checkpoint carries them).

use crate::config::{ModelKind, TrainConfig};
use crate::data::A;
use tch::nn::{self, Module};
use tch::Tensor;

/// Logit given to masked neighbours: finite, so an all-masked row gives no NaN.
const MASKED_LOGIT: f64 = -1e9;

/// Linear(in,h)–LayerNorm–ReLU–Dropout–Linear(h,h)–LayerNorm–ReLU–Dropout–Linear(h,7).
#[derive(Debug)]
pub struct Trunk {
    l1: nn::Linear,
    n1: nn::LayerNorm,
    l2: nn::Linear,
    n2: nn::LayerNorm,
    l3: nn::Linear,
    dropout: f64,
}

impl Trunk {
    /// A trunk under `p` from `in_dim` inputs to the 7 action dims.
    pub fn new(p: &nn::Path, in_dim: usize, hidden: usize, dropout: f64) -> Self {
        let (i, h) = (in_dim as i64, hidden as i64);
        Trunk {
            l1: nn::linear(p / "l1", i, h, Default::default()),
            n1: nn::layer_norm(p / "n1", vec![h], Default::default()),
            l2: nn::linear(p / "l2", h, h, Default::default()),
            n2: nn::layer_norm(p / "n2", vec![h], Default::default()),
            l3: nn::linear(p / "l3", h, A as i64, Default::default()),
            dropout,
        }
    }

    /// Batch x 7 output for batch x in_dim standardised inputs.
    pub fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let h = self
            .n1
            .forward(&self.l1.forward(x))
            .relu()
            .dropout(self.dropout, train);
        let h = self
            .n2
            .forward(&self.l2.forward(&h))
            .relu()
            .dropout(self.dropout, train);
        self.l3.forward(&h)
    }
}

/// The cross-attention prior: q = W_q x, k_i = W_k a_i, α = softmax(q·k_i/√d)
/// over the valid neighbours, prior = Σ α_i a_i.
#[derive(Debug)]
pub struct Prior {
    wq: nn::Linear,
    wk: nn::Linear,
    scale: f64,
}

impl Prior {
    /// A prior under `p` with attention width `attn_dim`.
    pub fn new(p: &nn::Path, in_dim: usize, attn_dim: usize) -> Self {
        let no_bias = nn::LinearConfig {
            bias: false,
            ..Default::default()
        };
        Prior {
            wq: nn::linear(p / "wq", in_dim as i64, attn_dim as i64, no_bias),
            wk: nn::linear(p / "wk", A as i64, attn_dim as i64, no_bias),
            scale: 1.0 / (attn_dim as f64).sqrt(),
        }
    }

    /// Attention weights (batch x k) and the prior (batch x 7) for inputs x
    /// (batch x in), neighbour actions (batch x k x 7) and validity (batch x k).
    /// Rows without a valid neighbour get all-zero weights and a zero prior (the
    /// mean action).
    pub fn forward(&self, x: &Tensor, actions: &Tensor, valid: &Tensor) -> (Tensor, Tensor) {
        let q = self.wq.forward(x).unsqueeze(-1); // b x d x 1
        let keys = self.wk.forward(actions); // b x k x d
        let logits = keys.matmul(&q).squeeze_dim(-1) * self.scale; // b x k
        let logits = logits.masked_fill(&valid.logical_not(), MASKED_LOGIT);
        let kind = logits.kind();
        let alpha = logits.softmax(-1, kind) * valid.to_kind(kind);
        let prior = (alpha.unsqueeze(-1) * actions).sum_dim_intlist(1, false, kind);
        (alpha, prior)
    }
}

/// The RAID head: g ⊙ trunk(x) + (1 − g) ⊙ prior, g = σ(W_g x + b), with prior
/// dropout and jitter in training only, and a learnable `log_std`.
#[derive(Debug)]
pub struct RaidHead {
    trunk: Trunk,
    prior: Prior,
    gate: nn::Linear,
    /// Log std of the Gaussian policy (7), for GRPO.
    pub log_std: Tensor,
    prior_dropout: f64,
    prior_jitter: f64,
}

/// The parts of a RAID forward pass, for tests and inspection.
#[derive(Debug)]
pub struct RaidParts {
    /// The blended output (batch x 7).
    pub output: Tensor,
    /// Trunk output.
    pub trunk: Tensor,
    /// The prior after dropout and jitter.
    pub prior: Tensor,
    /// Gate values in (0, 1).
    pub gate: Tensor,
    /// Attention weights.
    pub alpha: Tensor,
}

impl RaidHead {
    /// A RAID head under `p`.
    pub fn new(p: &nn::Path, in_dim: usize, c: &TrainConfig) -> Self {
        RaidHead {
            trunk: Trunk::new(&(p / "trunk"), in_dim, c.hidden, c.trunk_dropout),
            prior: Prior::new(&(p / "prior"), in_dim, c.attn_dim),
            gate: nn::linear(p / "gate", in_dim as i64, A as i64, Default::default()),
            log_std: p.var("log_std", &[A as i64], nn::Init::Const(c.log_std_init)),
            prior_dropout: c.prior_dropout,
            prior_jitter: c.prior_jitter,
        }
    }

    /// The forward pass with its parts.
    pub fn parts(&self, x: &Tensor, actions: &Tensor, valid: &Tensor, train: bool) -> RaidParts {
        let trunk = self.trunk.forward(x, train);
        let (alpha, mut prior) = self.prior.forward(x, actions, valid);
        if train {
            prior = prior.dropout(self.prior_dropout, true);
            if self.prior_jitter > 0.0 {
                prior = &prior + prior.randn_like() * self.prior_jitter;
            }
        }
        let gate = self.gate.forward(x).sigmoid();
        let output = &gate * &trunk + (1.0 - &gate) * &prior;
        RaidParts {
            output,
            trunk,
            prior,
            gate,
            alpha,
        }
    }
}

/// A predictor with its input standardisation.
#[derive(Debug)]
pub struct Policy {
    /// Which model.
    pub kind: ModelKind,
    input_mean: Tensor,
    input_std: Tensor,
    net: Net,
}

#[derive(Debug)]
enum Net {
    Raid(RaidHead),
    Direct(Trunk),
    Knn,
}

impl Policy {
    /// A fresh predictor under `p` for inputs of `in_dim`, standardised with
    /// (`mean`, `std`) — stored as non-trainable variables `norm.input_mean/std`.
    pub fn new(p: &nn::Path, in_dim: usize, c: &TrainConfig, mean: &[f32], std: &[f32]) -> Self {
        let norm = p / "norm";
        let mut input_mean = norm.zeros_no_train("input_mean", &[in_dim as i64]);
        let mut input_std = norm.ones_no_train("input_std", &[in_dim as i64]);
        tch::no_grad(|| {
            input_mean.copy_(&Tensor::from_slice(mean).to_device(p.device()));
            input_std.copy_(&Tensor::from_slice(std).to_device(p.device()));
        });
        let net = match c.model {
            ModelKind::Raid => Net::Raid(RaidHead::new(&(p / "raid"), in_dim, c)),
            ModelKind::Direct => Net::Direct(Trunk::new(
                &(p / "direct" / "trunk"),
                in_dim,
                c.hidden,
                c.trunk_dropout,
            )),
            ModelKind::Knn => Net::Knn,
        };
        Policy {
            kind: c.model,
            input_mean,
            input_std,
            net,
        }
    }

    /// The RAID head, when this is one.
    pub fn raid(&self) -> Option<&RaidHead> {
        match &self.net {
            Net::Raid(h) => Some(h),
            _ => None,
        }
    }

    /// z-scored action predictions (batch x 7) for raw inputs x (batch x in),
    /// neighbour actions (batch x k x 7) and their validity (batch x k, bool).
    pub fn forward(&self, x: &Tensor, actions: &Tensor, valid: &Tensor, train: bool) -> Tensor {
        let xs = (x - &self.input_mean) / &self.input_std;
        match &self.net {
            Net::Raid(h) => h.parts(&xs, actions, valid, train).output,
            Net::Direct(t) => t.forward(&xs, train),
            Net::Knn => knn(actions, valid),
        }
    }
}

/// The kNN baseline: mean of the valid neighbours' actions (zero when none).
pub fn knn(actions: &Tensor, valid: &Tensor) -> Tensor {
    let kind = actions.kind();
    let w = valid.to_kind(kind);
    let n = w.sum_dim_intlist(1, true, kind).clamp_min(1.0);
    (actions * w.unsqueeze(-1)).sum_dim_intlist(1, false, kind) / n
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn::VarStore, Device, Kind};

    fn small() -> TrainConfig {
        TrainConfig {
            hidden: 8,
            attn_dim: 4,
            ..Default::default()
        }
    }

    fn set(t: &Tensor, v: &Tensor) {
        let mut t = t.shallow_clone();
        tch::no_grad(|| t.copy_(v));
    }

    fn neighbours() -> (Tensor, Tensor) {
        let a = Tensor::from_slice(&[
            1f32, 0., 0., 0., 0., 0., 0., //
            0., 2., 0., 0., 0., 0., 0., //
            0., 0., 3., 0., 0., 0., 0.,
        ])
        .reshape([1, 3, 7]);
        (a, Tensor::from_slice(&[true, true, true]).reshape([1, 3]))
    }

    #[test]
    fn shapes_and_log_std_init() {
        let vs = VarStore::new(Device::Cpu);
        let c = small();
        let p = Policy::new(&vs.root(), 6, &c, &[0.0; 6], &[1.0; 6]);
        let x = Tensor::randn([5, 6], (Kind::Float, Device::Cpu));
        let a = Tensor::randn([5, 3, 7], (Kind::Float, Device::Cpu));
        let v = Tensor::ones([5, 3], (Kind::Bool, Device::Cpu));
        assert_eq!(p.forward(&x, &a, &v, true).size(), vec![5, 7]);
        let h = p.raid().unwrap();
        let parts = h.parts(&x, &a, &v, false);
        assert_eq!(parts.alpha.size(), vec![5, 3]);
        assert_eq!(parts.gate.size(), vec![5, 7]);
        assert_eq!(Vec::<f32>::try_from(&h.log_std).unwrap(), vec![-1.0; 7]);
        // Only the standardisation buffers are frozen.
        let frozen = vs.variables().len() - vs.trainable_variables().len();
        assert_eq!(frozen, 2);
    }

    #[test]
    fn gate_selects_trunk_or_prior() {
        let vs = VarStore::new(Device::Cpu);
        let h = RaidHead::new(&vs.root(), 6, &small());
        let x = Tensor::randn([1, 6], (Kind::Float, Device::Cpu));
        let (a, v) = neighbours();
        set(
            &h.gate.ws,
            &Tensor::zeros([7, 6], (Kind::Float, Device::Cpu)),
        );
        let bias = h.gate.bs.as_ref().unwrap();
        set(bias, &Tensor::full([7], 30.0, (Kind::Float, Device::Cpu)));
        let p = h.parts(&x, &a, &v, false);
        assert!(f64::try_from((&p.output - &p.trunk).abs().max()).unwrap() < 1e-6);
        set(bias, &Tensor::full([7], -30.0, (Kind::Float, Device::Cpu)));
        let p = h.parts(&x, &a, &v, false);
        assert!(f64::try_from((&p.output - &p.prior).abs().max()).unwrap() < 1e-6);
    }

    #[test]
    fn attention_follows_the_keys_and_respects_the_mask() {
        let vs = VarStore::new(Device::Cpu);
        let h = RaidHead::new(&vs.root(), 6, &small());
        let x = Tensor::ones([1, 6], (Kind::Float, Device::Cpu));
        let (a, v) = neighbours();
        // q = (6, 0, 0, 0); k_i = 10 * a_i[1] in the first coordinate: the second
        // neighbour (a[1] = 2) dominates.
        let wq = Tensor::zeros([4, 6], (Kind::Float, Device::Cpu));
        let _ = wq.get(0).fill_(1.0);
        set(&h.prior.wq.ws, &wq);
        let wk = Tensor::zeros([4, 7], (Kind::Float, Device::Cpu));
        let _ = wk.get(0).get(1).fill_(10.0);
        set(&h.prior.wk.ws, &wk);
        let (alpha, prior) = h.prior.forward(&x, &a, &v);
        let alpha = Vec::<f32>::try_from(alpha.flatten(0, -1)).unwrap();
        assert!(alpha[1] > 0.999, "{alpha:?}");
        let prior = Vec::<f32>::try_from(prior.flatten(0, -1)).unwrap();
        assert!((prior[1] - 2.0).abs() < 1e-3, "{prior:?}");
        // Mask the dominant neighbour: equal logits for the other two.
        let v = Tensor::from_slice(&[true, false, true]).reshape([1, 3]);
        let (alpha, prior) = h.prior.forward(&x, &a, &v);
        let alpha = Vec::<f32>::try_from(alpha.flatten(0, -1)).unwrap();
        assert_eq!(alpha[1], 0.0);
        assert!((alpha[0] - 0.5).abs() < 1e-6 && (alpha[2] - 0.5).abs() < 1e-6);
        let prior = Vec::<f32>::try_from(prior.flatten(0, -1)).unwrap();
        assert!((prior[0] - 0.5).abs() < 1e-6 && (prior[2] - 1.5).abs() < 1e-6);
    }

    #[test]
    fn all_masked_retrieval_gives_a_zero_prior_not_nan() {
        let vs = VarStore::new(Device::Cpu);
        let p = Policy::new(&vs.root(), 6, &small(), &[0.0; 6], &[1.0; 6]);
        let x = Tensor::randn([2, 6], (Kind::Float, Device::Cpu));
        let a = Tensor::zeros([2, 3, 7], (Kind::Float, Device::Cpu));
        let v = Tensor::zeros([2, 3], (Kind::Bool, Device::Cpu));
        let h = p.raid().unwrap();
        let parts = h.parts(&x, &a, &v, false);
        assert_eq!(
            f64::try_from(parts.prior.abs().sum(Kind::Float)).unwrap(),
            0.0
        );
        let out = p.forward(&x, &a, &v, true);
        assert_eq!(i64::try_from(out.isnan().sum(Kind::Int64)).unwrap(), 0);
        let loss = out.square().mean(Kind::Float);
        loss.backward();
        for t in vs.trainable_variables() {
            let g = t.grad();
            if g.defined() {
                assert_eq!(i64::try_from(g.isnan().sum(Kind::Int64)).unwrap(), 0);
            }
        }
        assert_eq!(
            Vec::<f32>::try_from(knn(&a, &v).flatten(0, -1)).unwrap(),
            vec![0.0; 14]
        );
    }

    #[test]
    fn knn_is_the_mean_of_the_valid_neighbours() {
        let (a, _) = neighbours();
        let v = Tensor::from_slice(&[true, false, true]).reshape([1, 3]);
        let m = Vec::<f32>::try_from(knn(&a, &v).flatten(0, -1)).unwrap();
        assert_eq!(m, vec![0.5, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut vs = VarStore::new(Device::Cpu);
        let c = small();
        let h = RaidHead::new(&vs.root(), 6, &c);
        vs.set_kind(Kind::Double);
        let opts = (Kind::Double, Device::Cpu);
        let x = Tensor::randn([4, 6], opts);
        let a = Tensor::randn([4, 3, 7], opts);
        let v = Tensor::from_slice(&[
            true, true, true, true, false, true, false, false, false, true, true, false,
        ])
        .reshape([4, 3]);
        let target = Tensor::randn([4, 7], opts);
        let loss = |h: &RaidHead| {
            (h.parts(&x, &a, &v, false).output - &target)
                .square()
                .mean(Kind::Double)
        };
        loss(&h).backward();
        let eps = 1e-6;
        for (name, var) in vs.variables() {
            if name.ends_with("log_std") {
                continue;
            }
            let grad = var.grad().flatten(0, -1);
            let flat = var.flatten(0, -1);
            for i in [0i64, flat.size()[0] - 1] {
                let orig = flat.double_value(&[i]);
                let e = flat.shallow_clone();
                let _ = tch::no_grad(|| e.get(i).fill_(orig + eps));
                let up = loss(&h).double_value(&[]);
                let _ = tch::no_grad(|| e.get(i).fill_(orig - eps));
                let down = loss(&h).double_value(&[]);
                let _ = tch::no_grad(|| e.get(i).fill_(orig));
                let numeric = (up - down) / (2.0 * eps);
                let analytic = grad.double_value(&[i]);
                assert!(
                    (numeric - analytic).abs() < 1e-6 * (1.0 + analytic.abs()),
                    "{name}[{i}]: numeric {numeric} vs autograd {analytic}"
                );
            }
        }
    }
}
