//! The predictors: the RAID head (and its similarity-aware variant), the
//! direct-MLP baseline and the kNN baseline.
//!
//! All work in z-scored action space. Inputs are `concat(f_t, f_next)`,
//! standardised with the training split's per-dimension mean and std (held as
//! non-trainable buffers, so a checkpoint carries them). `raid-sa` also holds the
//! mean and std of the training split's neighbour similarities.

use crate::config::{ModelKind, TrainConfig};
use raid_schemas::schema::ACTION_DIM;
use tch::nn::{self, Module};
use tch::{Device, Tensor};

/// Action dimensions the heads predict (7: Δposition, Δrotation, gripper); also
/// what [`crate::data`] re-exports for the splits' targets.
pub const A: usize = ACTION_DIM as usize;

/// Logit given to masked neighbours: finite, so an all-masked row gives no NaN.
const MASKED_LOGIT: f64 = -1e9;

/// Similarity a missing neighbour counts as.
pub const MISSING_SIMILARITY: f32 = -1.0;

/// The similarities the heads read from a search's cosine `scores`:
/// [`MISSING_SIMILARITY`] where the neighbour is not `valid`.
pub fn similarities(scores: &[f32], valid: &[bool]) -> Vec<f32> {
    scores
        .iter()
        .zip(valid)
        .map(|(s, v)| if *v { *s } else { MISSING_SIMILARITY })
        .collect()
}

/// Width of the similarity summary the `raid-sa` gate reads: max, mean, sd.
const SUMMARY: i64 = 3;

/// Initial scale λ of the standardised similarity in the `raid-sa` attention.
const SIM_SCALE_INIT: f64 = 1.0;

/// One batch of retrieved neighbours as row-major slices: as stored and passed around.
#[derive(Debug, Clone, Copy)]
pub struct NeighbourSlices<'a> {
    /// n x k x 7 z-scored actions (zeros where invalid).
    pub actions: &'a [f32],
    /// n x k cosine similarities (−1 where invalid).
    pub sims: &'a [f32],
    /// n x k validity.
    pub valid: &'a [bool],
}

/// The retrieved neighbours of a batch, as the heads read them.
#[derive(Debug)]
pub struct Retrieved {
    /// batch x k x 7 z-scored actions (zeros where invalid).
    pub actions: Tensor,
    /// batch x k cosine similarities ([`MISSING_SIMILARITY`] where invalid).
    pub sims: Tensor,
    /// batch x k validity.
    pub valid: Tensor,
}

impl Retrieved {
    /// The neighbours of `n` queries, `k` each, from their slices, on `device`.
    pub fn from_slices(k: usize, nb: NeighbourSlices<'_>, device: Device) -> Retrieved {
        let (n, k) = ((nb.valid.len() / k.max(1)) as i64, k as i64);
        Retrieved {
            actions: Tensor::from_slice(nb.actions)
                .reshape([n, k, A as i64])
                .to_device(device),
            sims: Tensor::from_slice(nb.sims)
                .reshape([n, k])
                .to_device(device),
            valid: Tensor::from_slice(nb.valid)
                .reshape([n, k])
                .to_device(device),
        }
    }

    /// Rows `start..start + len`.
    pub fn narrow(&self, start: i64, len: i64) -> Retrieved {
        Retrieved {
            actions: self.actions.narrow(0, start, len),
            sims: self.sims.narrow(0, start, len),
            valid: self.valid.narrow(0, start, len),
        }
    }

    /// The rows `idx` picks.
    pub fn index_select(&self, idx: &Tensor) -> Retrieved {
        Retrieved {
            actions: self.actions.index_select(0, idx),
            sims: self.sims.index_select(0, idx),
            valid: self.valid.index_select(0, idx),
        }
    }
}

/// What a predictor standardises with, from the training split.
#[derive(Debug, Clone, PartialEq)]
pub struct Standardisation {
    /// Per-dimension mean of the inputs.
    pub input_mean: Vec<f32>,
    /// Per-dimension std of the inputs.
    pub input_std: Vec<f32>,
    /// Mean of the valid neighbours' similarities (`raid-sa` only).
    pub sim_mean: f32,
    /// Their std (`raid-sa` only).
    pub sim_std: f32,
}

impl Standardisation {
    /// No standardisation at all, for `in_dim` inputs (a checkpoint overwrites it).
    pub fn identity(in_dim: usize) -> Standardisation {
        Standardisation {
            input_mean: vec![0.0; in_dim],
            input_std: vec![1.0; in_dim],
            sim_mean: 0.0,
            sim_std: 1.0,
        }
    }
}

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

/// The cross-attention prior: q = W_q x, k_i = W_k a_i, α = softmax(q·k_i/√d
/// [+ λ z_i]) over the valid neighbours, prior = Σ α_i a_i. The λ z_i term, a
/// learned scale on the standardised similarity, is `raid-sa`'s.
#[derive(Debug)]
pub struct Prior {
    wq: nn::Linear,
    wk: nn::Linear,
    scale: f64,
    /// λ, when the attention sees similarities.
    sim_scale: Option<Tensor>,
}

impl Prior {
    /// A prior under `p` with attention width `attn_dim`; with `aware`, the
    /// attention logits also get λ times each neighbour's standardised similarity.
    pub fn new(p: &nn::Path, in_dim: usize, attn_dim: usize, aware: bool) -> Self {
        let no_bias = nn::LinearConfig {
            bias: false,
            ..Default::default()
        };
        Prior {
            wq: nn::linear(p / "wq", in_dim as i64, attn_dim as i64, no_bias),
            wk: nn::linear(p / "wk", A as i64, attn_dim as i64, no_bias),
            scale: 1.0 / (attn_dim as f64).sqrt(),
            sim_scale: aware.then(|| p.var("sim_scale", &[1], nn::Init::Const(SIM_SCALE_INIT))),
        }
    }

    /// Attention weights (batch x k) and the prior (batch x 7) for inputs x
    /// (batch x in), neighbours `nb` and their standardised similarities `z`
    /// (batch x k). Rows without a valid neighbour get all-zero weights and a zero
    /// prior (the mean action).
    pub fn forward(&self, x: &Tensor, nb: &Retrieved, z: &Tensor) -> (Tensor, Tensor) {
        let q = self.wq.forward(x).unsqueeze(-1); // b x d x 1
        let keys = self.wk.forward(&nb.actions); // b x k x d
        let mut logits = keys.matmul(&q).squeeze_dim(-1) * self.scale; // b x k
        if let Some(lambda) = &self.sim_scale {
            logits += z * lambda;
        }
        let logits = logits.masked_fill(&nb.valid.logical_not(), MASKED_LOGIT);
        let kind = logits.kind();
        let alpha = logits.softmax(-1, kind) * nb.valid.to_kind(kind);
        let prior = (alpha.unsqueeze(-1) * &nb.actions).sum_dim_intlist(1, false, kind);
        (alpha, prior)
    }
}

/// The RAID head: g ⊙ trunk(x) + (1 − g) ⊙ prior, g = σ(W_g x + b), with prior
/// dropout and jitter in training only, and a learnable `log_std`. In `raid-sa`
/// the gate also reads the summary (max, mean, sd) of the standardised
/// similarities: g = σ(W_g [x; max z; mean z; sd z] + b).
#[derive(Debug)]
pub struct RaidHead {
    trunk: Trunk,
    prior: Prior,
    gate: nn::Linear,
    /// Log std of the Gaussian policy (7), for GRPO.
    pub log_std: Tensor,
    prior_dropout: f64,
    prior_jitter: f64,
    /// (mean, std) that standardise similarities, in `raid-sa`.
    sim_norm: Option<(Tensor, Tensor)>,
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
    /// A RAID head under `p`; `sim_norm` (non-trainable buffers) makes it `raid-sa`.
    pub fn new(
        p: &nn::Path,
        in_dim: usize,
        c: &TrainConfig,
        sim_norm: Option<(Tensor, Tensor)>,
    ) -> Self {
        let aware = sim_norm.is_some();
        let gate_in = in_dim as i64 + if aware { SUMMARY } else { 0 };
        RaidHead {
            trunk: Trunk::new(&(p / "trunk"), in_dim, c.hidden, c.trunk_dropout),
            prior: Prior::new(&(p / "prior"), in_dim, c.attn_dim, aware),
            gate: nn::linear(p / "gate", gate_in, A as i64, Default::default()),
            log_std: p.var("log_std", &[A as i64], nn::Init::Const(c.log_std_init)),
            prior_dropout: c.prior_dropout,
            prior_jitter: c.prior_jitter,
            sim_norm,
        }
    }

    /// The standardised similarities z = (s − μ_s) / σ_s (batch x k); zeros
    /// (unused) in `raid`.
    fn standardised(&self, nb: &Retrieved) -> Tensor {
        match &self.sim_norm {
            Some((mean, std)) => (&nb.sims - mean) / std,
            None => nb.sims.zeros_like(),
        }
    }

    /// The gate's input: x, and in `raid-sa` the (max, mean, sd) of z.
    fn gate_input(&self, x: &Tensor, z: &Tensor) -> Tensor {
        if self.sim_norm.is_none() {
            return x.shallow_clone();
        }
        let kind = z.kind();
        let max = z.amax(-1, true);
        let mean = z.mean_dim(-1, true, kind);
        let sd = z.std_dim(-1, false, true);
        Tensor::cat(&[x, &max, &mean, &sd], -1)
    }

    /// The forward pass with its parts.
    pub fn parts(&self, x: &Tensor, nb: &Retrieved, train: bool) -> RaidParts {
        let trunk = self.trunk.forward(x, train);
        let z = self.standardised(nb);
        let (alpha, mut prior) = self.prior.forward(x, nb, &z);
        if train {
            prior = prior.dropout(self.prior_dropout, true);
            if self.prior_jitter > 0.0 {
                prior = &prior + prior.randn_like() * self.prior_jitter;
            }
        }
        let gate = self.gate.forward(&self.gate_input(x, &z)).sigmoid();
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

/// A non-trainable buffer `name` under `p` holding `values`.
fn buffer(p: &nn::Path, name: &str, values: &[f32]) -> Tensor {
    let mut t = p.zeros_no_train(name, &[values.len() as i64]);
    tch::no_grad(|| t.copy_(&Tensor::from_slice(values).to_device(p.device())));
    t
}

impl Policy {
    /// A fresh predictor under `p` for inputs of `in_dim`, standardised with
    /// `norm`, stored as non-trainable variables `norm.input_mean/std` (and
    /// `norm.sim_mean/std` in `raid-sa`).
    pub fn new(p: &nn::Path, in_dim: usize, c: &TrainConfig, norm: &Standardisation) -> Self {
        let np = p / "norm";
        let input_mean = buffer(&np, "input_mean", &norm.input_mean);
        let input_std = buffer(&np, "input_std", &norm.input_std);
        let net = match c.model {
            ModelKind::Raid => Net::Raid(RaidHead::new(&(p / "raid"), in_dim, c, None)),
            ModelKind::RaidSa => {
                let sim_norm = (
                    buffer(&np, "sim_mean", &[norm.sim_mean]),
                    buffer(&np, "sim_std", &[norm.sim_std]),
                );
                Net::Raid(RaidHead::new(&(p / "raid_sa"), in_dim, c, Some(sim_norm)))
            }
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

    /// The RAID head (`raid` or `raid-sa`), when this is one.
    pub fn raid(&self) -> Option<&RaidHead> {
        match &self.net {
            Net::Raid(h) => Some(h),
            _ => None,
        }
    }

    /// Standardises raw inputs x (batch x in) as the head reads them.
    pub fn standardise(&self, x: &Tensor) -> Tensor {
        (x - &self.input_mean) / &self.input_std
    }

    /// z-scored action predictions (batch x 7) for raw inputs x (batch x in) and
    /// their retrieved neighbours.
    pub fn forward(&self, x: &Tensor, nb: &Retrieved, train: bool) -> Tensor {
        let xs = self.standardise(x);
        match &self.net {
            Net::Raid(h) => h.parts(&xs, nb, train).output,
            Net::Direct(t) => t.forward(&xs, train),
            Net::Knn => knn(&nb.actions, &nb.valid),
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

    const F: (Kind, Device) = (Kind::Float, Device::Cpu);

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

    /// Neighbours with the given similarities (and validity), for 1 query.
    fn retrieved(sims: [f32; 3], valid: [bool; 3]) -> Retrieved {
        let a = [
            1f32, 0., 0., 0., 0., 0., 0., //
            0., 2., 0., 0., 0., 0., 0., //
            0., 0., 3., 0., 0., 0., 0.,
        ];
        let nb = NeighbourSlices {
            actions: &a,
            sims: &sims,
            valid: &valid,
        };
        Retrieved::from_slices(3, nb, Device::Cpu)
    }

    fn neighbours() -> Retrieved {
        retrieved([0.9; 3], [true; 3])
    }

    /// A `raid-sa` head whose similarities standardise with (`mean`, `std`).
    fn aware_head(vs: &VarStore, mean: f32, std: f32) -> RaidHead {
        let norm = (Tensor::from_slice(&[mean]), Tensor::from_slice(&[std]));
        RaidHead::new(&vs.root(), 6, &small(), Some(norm))
    }

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
    }

    #[test]
    fn shapes_and_log_std_init() {
        for (model, frozen) in [(ModelKind::Raid, 2), (ModelKind::RaidSa, 4)] {
            let vs = VarStore::new(Device::Cpu);
            let c = TrainConfig { model, ..small() };
            let p = Policy::new(&vs.root(), 6, &c, &Standardisation::identity(6));
            let x = Tensor::randn([5, 6], F);
            let a = Tensor::randn([5, 3, 7], F);
            let nb = Retrieved {
                actions: a,
                sims: Tensor::rand([5, 3], F),
                valid: Tensor::ones([5, 3], (Kind::Bool, Device::Cpu)),
            };
            assert_eq!(p.forward(&x, &nb, true).size(), vec![5, 7]);
            let h = p.raid().unwrap();
            let parts = h.parts(&x, &nb, false);
            assert_eq!(parts.alpha.size(), vec![5, 3]);
            assert_eq!(parts.gate.size(), vec![5, 7]);
            assert_eq!(values(&h.log_std), vec![-1.0; 7]);
            // Only the standardisation buffers are frozen.
            let all = vs.variables().len() - vs.trainable_variables().len();
            assert_eq!(all, frozen, "{model}");
        }
    }

    #[test]
    fn gate_selects_trunk_or_prior() {
        let vs = VarStore::new(Device::Cpu);
        let h = RaidHead::new(&vs.root(), 6, &small(), None);
        let x = Tensor::randn([1, 6], F);
        let nb = neighbours();
        set(&h.gate.ws, &Tensor::zeros([7, 6], F));
        let bias = h.gate.bs.as_ref().unwrap();
        set(bias, &Tensor::full([7], 30.0, F));
        let p = h.parts(&x, &nb, false);
        assert!(f64::try_from((&p.output - &p.trunk).abs().max()).unwrap() < 1e-6);
        set(bias, &Tensor::full([7], -30.0, F));
        let p = h.parts(&x, &nb, false);
        assert!(f64::try_from((&p.output - &p.prior).abs().max()).unwrap() < 1e-6);
    }

    #[test]
    fn attention_follows_the_keys_and_respects_the_mask() {
        let vs = VarStore::new(Device::Cpu);
        let h = RaidHead::new(&vs.root(), 6, &small(), None);
        let x = Tensor::ones([1, 6], F);
        let nb = neighbours();
        let z = nb.sims.zeros_like();
        // q = (6, 0, 0, 0); k_i = 10 * a_i[1] in the first coordinate: the second
        // neighbour (a[1] = 2) dominates.
        let wq = Tensor::zeros([4, 6], F);
        let _ = wq.get(0).fill_(1.0);
        set(&h.prior.wq.ws, &wq);
        let wk = Tensor::zeros([4, 7], F);
        let _ = wk.get(0).get(1).fill_(10.0);
        set(&h.prior.wk.ws, &wk);
        let (alpha, prior) = h.prior.forward(&x, &nb, &z);
        let alpha = values(&alpha);
        assert!(alpha[1] > 0.999, "{alpha:?}");
        let prior = values(&prior);
        assert!((prior[1] - 2.0).abs() < 1e-3, "{prior:?}");
        // Mask the dominant neighbour: equal logits for the other two.
        let nb = retrieved([0.9; 3], [true, false, true]);
        let (alpha, prior) = h.prior.forward(&x, &nb, &z);
        let alpha = values(&alpha);
        assert_eq!(alpha[1], 0.0);
        assert!((alpha[0] - 0.5).abs() < 1e-6 && (alpha[2] - 0.5).abs() < 1e-6);
        let prior = values(&prior);
        assert!((prior[0] - 0.5).abs() < 1e-6 && (prior[2] - 1.5).abs() < 1e-6);
    }

    #[test]
    fn a_hand_set_similarity_scale_makes_attention_prefer_the_closer_neighbour() {
        let vs = VarStore::new(Device::Cpu);
        let h = aware_head(&vs, 0.5, 0.1);
        let x = Tensor::ones([1, 6], F);
        // q·k = 0 for every neighbour: only the similarity term ranks them.
        set(&h.prior.wq.ws, &Tensor::zeros([4, 6], F));
        let lambda = h.prior.sim_scale.as_ref().unwrap();
        let nb = retrieved([0.7, 0.6, 0.4], [true; 3]);
        let attend = |scale: f32| {
            set(lambda, &Tensor::from_slice(&[scale]));
            values(&h.parts(&x, &nb, false).alpha)
        };
        let flat = attend(0.0);
        assert!(
            flat.iter().all(|a| (a - 1.0 / 3.0).abs() < 1e-6),
            "{flat:?}"
        );
        // z = (2, 1, -1): α ∝ e^{2λ}, e^{λ}, e^{-λ}.
        let alpha = attend(1.0);
        let e = [2f32.exp(), 1f32.exp(), (-1f32).exp()];
        let total: f32 = e.iter().sum();
        for (a, w) in alpha.iter().zip(e) {
            assert!((a - w / total).abs() < 1e-6, "{alpha:?}");
        }
        let sharp = attend(5.0);
        assert!(
            sharp[0] > 0.99 && sharp[0] > sharp[1] && sharp[1] > sharp[2],
            "{sharp:?}"
        );
        // A masked closest neighbour gets nothing, however close.
        let nb = retrieved([0.9, 0.6, 0.4], [false, true, true]);
        let alpha = values(&h.parts(&x, &nb, false).alpha);
        assert_eq!(alpha[0], 0.0);
        assert!(alpha[1] > 0.99, "{alpha:?}");
    }

    #[test]
    fn similarities_all_at_minus_one_open_the_gate_to_the_trunk() {
        let vs = VarStore::new(Device::Cpu);
        let h = aware_head(&vs, 0.9, 0.05);
        let x = Tensor::randn([1, 6], F);
        // The gate reads only the summary: logit = −(max z) − (mean z).
        let w = Tensor::zeros([7, 9], F);
        let _ = w.narrow(1, 6, 2).fill_(-1.0);
        set(&h.gate.ws, &w);
        set(h.gate.bs.as_ref().unwrap(), &Tensor::zeros([7], F));
        let far = h.parts(&x, &retrieved([-1.0; 3], [true; 3]), false);
        assert!(f64::try_from((&far.output - &far.trunk).abs().max()).unwrap() < 1e-6);
        assert!(values(&far.gate).iter().all(|g| *g > 0.999_999));
        // No neighbour at all reads as all at −1 (missing ones count as −1).
        let none = retrieved([MISSING_SIMILARITY; 3], [false; 3]);
        let empty = h.parts(&x, &none, false);
        assert_eq!(values(&empty.gate), values(&far.gate));
        assert!(f64::try_from((&empty.output - &empty.trunk).abs().max()).unwrap() < 1e-6);
        // Close neighbours (z = 2) shut it towards the prior: σ(−4) ≈ 0.018.
        let close = h.parts(&x, &retrieved([1.0; 3], [true; 3]), false);
        assert!(values(&close.gate)
            .iter()
            .all(|g| (g - 0.01799).abs() < 1e-4));
        // The spread enters too: z = (2, 0, −2) has sd √(8/3).
        let mixed = Tensor::zeros([7, 9], F);
        let _ = mixed.narrow(1, 8, 1).fill_(1.0);
        set(&h.gate.ws, &mixed);
        let g = values(
            &h.parts(&x, &retrieved([1.0, 0.9, 0.8], [true; 3]), false)
                .gate,
        );
        let want = 1.0 / (1.0 + (-(8f32 / 3.0).sqrt()).exp());
        assert!((g[0] - want).abs() < 1e-5, "{g:?} vs {want}");
    }

    #[test]
    fn all_masked_retrieval_gives_a_zero_prior_not_nan() {
        for model in [ModelKind::Raid, ModelKind::RaidSa] {
            let vs = VarStore::new(Device::Cpu);
            let c = TrainConfig { model, ..small() };
            let p = Policy::new(&vs.root(), 6, &c, &Standardisation::identity(6));
            let x = Tensor::randn([2, 6], F);
            let nb = Retrieved {
                actions: Tensor::zeros([2, 3, 7], F),
                sims: Tensor::full([2, 3], MISSING_SIMILARITY as f64, F),
                valid: Tensor::zeros([2, 3], (Kind::Bool, Device::Cpu)),
            };
            let h = p.raid().unwrap();
            let parts = h.parts(&x, &nb, false);
            assert_eq!(
                f64::try_from(parts.prior.abs().sum(Kind::Float)).unwrap(),
                0.0
            );
            let out = p.forward(&x, &nb, true);
            assert_eq!(i64::try_from(out.isnan().sum(Kind::Int64)).unwrap(), 0);
            let loss = out.square().mean(Kind::Float);
            loss.backward();
            for t in vs.trainable_variables() {
                let g = t.grad();
                if g.defined() {
                    assert_eq!(i64::try_from(g.isnan().sum(Kind::Int64)).unwrap(), 0);
                }
            }
            assert_eq!(values(&knn(&nb.actions, &nb.valid)), vec![0.0; 14]);
        }
    }

    #[test]
    fn knn_is_the_mean_of_the_valid_neighbours() {
        let nb = retrieved([0.9; 3], [true, false, true]);
        let m = values(&knn(&nb.actions, &nb.valid));
        assert_eq!(m, vec![0.5, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0]);
    }

    /// Checks every trainable weight's first and last gradient entry of `head`
    /// (in `vs`, already in double) against central finite differences.
    fn check_gradients(vs: &VarStore, h: &RaidHead) {
        let opts = (Kind::Double, Device::Cpu);
        let x = Tensor::randn([4, 6], opts);
        let valid = Tensor::from_slice(&[
            true, true, true, true, false, true, false, false, false, true, true, false,
        ])
        .reshape([4, 3]);
        let sims = Tensor::rand([4, 3], opts).masked_fill(&valid.logical_not(), -1.0);
        let nb = Retrieved {
            actions: Tensor::randn([4, 3, 7], opts),
            sims,
            valid,
        };
        let target = Tensor::randn([4, 7], opts);
        let loss = |h: &RaidHead| {
            (h.parts(&x, &nb, false).output - &target)
                .square()
                .mean(Kind::Double)
        };
        loss(h).backward();
        let eps = 1e-6;
        for (name, var) in vs.variables() {
            if !var.requires_grad() || name.ends_with("log_std") {
                continue;
            }
            let grad = var.grad().flatten(0, -1);
            let flat = var.flatten(0, -1);
            for i in [0i64, flat.size()[0] - 1] {
                let orig = flat.double_value(&[i]);
                let e = flat.shallow_clone();
                let _ = tch::no_grad(|| e.get(i).fill_(orig + eps));
                let up = loss(h).double_value(&[]);
                let _ = tch::no_grad(|| e.get(i).fill_(orig - eps));
                let down = loss(h).double_value(&[]);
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

    #[test]
    fn gradients_match_finite_differences() {
        let mut vs = VarStore::new(Device::Cpu);
        let h = RaidHead::new(&vs.root(), 6, &small(), None);
        vs.set_kind(Kind::Double);
        check_gradients(&vs, &h);
    }

    #[test]
    fn similarity_aware_gradients_match_finite_differences() {
        let mut vs = VarStore::new(Device::Cpu);
        let norm = (Tensor::from_slice(&[0.5f64]), Tensor::from_slice(&[0.3f64]));
        let h = RaidHead::new(&vs.root(), 6, &small(), Some(norm));
        vs.set_kind(Kind::Double);
        check_gradients(&vs, &h);
        // The similarity weights did get a gradient.
        let g = h.prior.sim_scale.as_ref().unwrap().grad();
        assert!(g.abs().double_value(&[0]) > 0.0);
    }
}
