//! Training configuration: the model, the optimiser and the head's hyperparameters.

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Which predictor to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// MLP trunk blended with a cross-attention prior over retrieved actions.
    Raid,
    /// RAID whose attention and gate also see how similar each neighbour is.
    #[serde(rename = "raid-sa")]
    RaidSa,
    /// The trunk alone.
    Direct,
    /// Mean of the retrieved actions (nothing trained).
    Knn,
}

impl ModelKind {
    /// Every model, in table order.
    pub const ALL: [ModelKind; 4] = [
        ModelKind::Raid,
        ModelKind::RaidSa,
        ModelKind::Direct,
        ModelKind::Knn,
    ];

    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Raid => "raid",
            ModelKind::RaidSa => "raid-sa",
            ModelKind::Direct => "direct",
            ModelKind::Knn => "knn",
        }
    }

    /// Whether the model has weights to train.
    pub fn trains(self) -> bool {
        self != ModelKind::Knn
    }

    /// Whether its predictions depend on the retrieved neighbours (and so on k).
    pub fn reads_neighbours(self) -> bool {
        self != ModelKind::Direct
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ModelKind {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        match s {
            "raid" => Ok(ModelKind::Raid),
            "raid-sa" => Ok(ModelKind::RaidSa),
            "direct" => Ok(ModelKind::Direct),
            "knn" => Ok(ModelKind::Knn),
            o => Err(ConfigError::UnknownModel(o.into())),
        }
    }
}

/// Everything that shapes a training run (recorded whole in the run manifest and
/// the checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// The predictor.
    pub model: ModelKind,
    /// Passes over the training transitions.
    pub epochs: usize,
    /// Transitions per optimiser step.
    pub batch: usize,
    /// Peak learning rate (cosine-annealed to 0 over the epochs).
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Seed of initialisation, shuffling, dropout and jitter.
    pub seed: u64,
    /// `cpu` or `cuda`.
    pub device: String,
    /// Neighbours retrieved per transition.
    pub k: usize,
    /// Width of the trunk's hidden layers.
    pub hidden: usize,
    /// Width of the attention's query and keys.
    pub attn_dim: usize,
    /// Dropout of the trunk's hidden layers.
    pub trunk_dropout: f64,
    /// Element-wise (inverted) dropout on the prior, training only.
    pub prior_dropout: f64,
    /// Std of the Gaussian jitter added to the prior, training only.
    pub prior_jitter: f64,
    /// Gradient-norm clip.
    pub grad_clip: f64,
    /// Initial value of the learnable `log_std`.
    pub log_std_init: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            model: ModelKind::Raid,
            epochs: 100,
            batch: 256,
            lr: 1e-3,
            weight_decay: 1e-4,
            seed: 42,
            device: "cpu".into(),
            k: 3,
            hidden: 256,
            attn_dim: 64,
            trunk_dropout: 0.1,
            prior_dropout: 0.4,
            prior_jitter: 0.05,
            grad_clip: 1.0,
            log_std_init: -1.0,
        }
    }
}

impl TrainConfig {
    /// Checks the values a run cannot start with.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.model.trains() && self.epochs == 0 {
            return Err(ConfigError::NoEpochs);
        }
        if self.batch == 0 {
            return Err(ConfigError::NoBatch);
        }
        if self.k == 0 {
            return Err(ConfigError::NoNeighbours);
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(ConfigError::LearningRate(self.lr));
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err(ConfigError::WeightDecay(self.weight_decay));
        }
        for (name, value) in [
            ("trunk dropout", self.trunk_dropout),
            ("prior dropout", self.prior_dropout),
        ] {
            if !(0.0..1.0).contains(&value) {
                return Err(ConfigError::Dropout { name, value });
            }
        }
        if self.device != "cpu" && self.device != "cuda" {
            return Err(ConfigError::Device(self.device.clone()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_reference_recipe_and_valid() {
        let c = TrainConfig::default();
        assert_eq!((c.epochs, c.batch, c.k), (100, 256, 3));
        assert_eq!((c.prior_dropout, c.prior_jitter), (0.4, 0.05));
        assert!(c.validate().is_ok());
        for m in ModelKind::ALL {
            assert_eq!(m.as_str().parse::<ModelKind>().unwrap(), m);
            let json = serde_json::to_string(&m).unwrap();
            assert_eq!(json, format!("\"{m}\""), "serde and the CLI spell it alike");
        }
        let bad = TrainConfig {
            device: "tpu".into(),
            ..c
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("cpu or cuda"));
    }

    #[test]
    fn refusals_name_the_flag_and_the_value() {
        let refusal = |c: TrainConfig| c.validate().unwrap_err().to_string();
        let base = TrainConfig::default;
        let cases = [
            (
                TrainConfig {
                    epochs: 0,
                    ..base()
                },
                "--epochs must be at least 1",
            ),
            (
                TrainConfig { batch: 0, ..base() },
                "--batch must be at least 1",
            ),
            (TrainConfig { k: 0, ..base() }, "k must be at least 1"),
            (
                TrainConfig { lr: -1.0, ..base() },
                "--lr must be positive, got -1",
            ),
            (
                TrainConfig {
                    weight_decay: f64::NAN,
                    ..base()
                },
                "--weight-decay must be non-negative, got NaN",
            ),
            (
                TrainConfig {
                    prior_dropout: 1.0,
                    ..base()
                },
                "prior dropout must be in [0, 1), got 1",
            ),
            (
                TrainConfig {
                    device: "tpu".into(),
                    ..base()
                },
                "--device must be cpu or cuda, got `tpu`",
            ),
        ];
        for (c, message) in cases {
            assert_eq!(refusal(c), message);
        }
        let knn = TrainConfig {
            model: ModelKind::Knn,
            epochs: 0,
            ..base()
        };
        assert!(
            knn.validate().is_ok(),
            "kNN trains nothing, so needs no epochs"
        );
        assert_eq!(
            "mlp".parse::<ModelKind>().unwrap_err().to_string(),
            "unknown model `mlp` (expected raid, raid-sa, direct or knn)"
        );
    }
}
