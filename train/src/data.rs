//! The training and validation sets of a bank: inputs, targets and each
//! transition's k neighbours, retrieved once up front with the bank's own index.
//!
//! Who may retrieve what follows the bank's protocol:
//! - `honest`: the index holds training transitions only; a training query never
//!   retrieves its own episode; validation queries see only training keys.
//! - `paper`: the RAID reference's behaviour, reproduced to measure its leak: the
//!   index holds validation transitions too and no query excludes itself.

use crate::error::TrainError;
use raid_bank::payload::EpisodeCodes;
use raid_bank::{Exclude, Index, Payload};
use raid_schemas::run::RetrievalAudit;
use raid_schemas::Protocol;

use crate::model::{similarities, NeighbourSlices};
pub use crate::model::{A, MISSING_SIMILARITY};

/// One split, row-major: n inputs of `in_dim`, n targets of 7, n x k neighbours.
#[derive(Debug, Clone, Default)]
pub struct Split {
    /// Payload row of each transition.
    pub rows: Vec<usize>,
    /// n x in_dim inputs `concat(f_t, f_next)`, as stored (standardised by the model).
    pub x: Vec<f32>,
    /// n x 7 z-scored actions.
    pub y: Vec<f32>,
    /// n x k x 7 z-scored actions of the neighbours (zeros where invalid).
    pub nb_actions: Vec<f32>,
    /// n x k cosine similarities of the neighbours to their query
    /// ([`MISSING_SIMILARITY`] where invalid).
    pub nb_sims: Vec<f32>,
    /// n x k validity of the neighbours.
    pub nb_valid: Vec<bool>,
    /// n x k payload rows of the neighbours (`-1`: none).
    pub nb_rows: Vec<i64>,
}

impl Split {
    /// Transitions.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The neighbours of every transition, as slices.
    pub fn neighbours(&self) -> NeighbourSlices<'_> {
        NeighbourSlices {
            actions: &self.nb_actions,
            sims: &self.nb_sims,
            valid: &self.nb_valid,
        }
    }

    /// Each query's top-1 similarity ([`MISSING_SIMILARITY`] when it has no
    /// neighbour), for `k` neighbours per query.
    pub fn top1_sims(&self, k: usize) -> Vec<f32> {
        self.nb_sims.chunks_exact(k).map(|s| s[0]).collect()
    }
}

/// Both splits of a bank, ready to train on.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Feature width (inputs are twice that).
    pub feat_dim: usize,
    /// Neighbours per transition.
    pub k: usize,
    /// The bank's protocol.
    pub protocol: Protocol,
    /// Training transitions.
    pub train: Split,
    /// Validation transitions.
    pub val: Split,
    /// Audit of the training split's neighbours.
    pub train_audit: RetrievalAudit,
    /// Audit of the validation split's neighbours.
    pub val_audit: RetrievalAudit,
}

impl Prepared {
    /// Input width: `concat(f_t, f_next)`.
    pub fn in_dim(&self) -> usize {
        2 * self.feat_dim
    }
}

/// Builds both splits of `payload` and retrieves every transition's k neighbours.
pub fn prepare(payload: &Payload, protocol: Protocol, k: usize) -> Result<Prepared, TrainError> {
    let (index, index_rows, codes) = payload.index()?;
    if index.is_empty() {
        return Err(TrainError::EmptyIndex);
    }
    let retriever = Retriever {
        payload,
        index,
        index_rows,
        codes,
        protocol,
        k,
    };
    let (train, train_audit) = retriever.split(retriever.rows(true));
    let (val, val_audit) = retriever.split(retriever.rows(false));
    if train.is_empty() {
        return Err(TrainError::NoTrainTransitions);
    }
    if val.is_empty() {
        return Err(TrainError::NoValTransitions);
    }
    Ok(Prepared {
        feat_dim: payload.feat_dim,
        k,
        protocol,
        train,
        val,
        train_audit,
        val_audit,
    })
}

/// A bank's payload with its index, retrieving neighbours as its protocol allows.
struct Retriever<'a> {
    payload: &'a Payload,
    index: Index,
    /// Payload row of each index row.
    index_rows: Vec<usize>,
    codes: EpisodeCodes,
    protocol: Protocol,
    k: usize,
}

impl Retriever<'_> {
    /// Payload rows of the training (`train`) or validation split, in order.
    fn rows(&self, train: bool) -> Vec<usize> {
        (0..self.payload.len())
            .filter(|r| self.payload.train[*r] == train)
            .collect()
    }

    /// The split of payload `rows`: inputs, targets and their neighbours, audited.
    fn split(&self, rows: Vec<usize>) -> (Split, RetrievalAudit) {
        let (p, k) = (self.payload, self.k);
        let d = p.feat_dim;
        let w = 2 * d;
        let mut queries = Vec::with_capacity(rows.len() * w);
        let mut x = Vec::with_capacity(rows.len() * w);
        let mut y = Vec::with_capacity(rows.len() * A);
        let mut exclude = Vec::with_capacity(rows.len());
        for &r in &rows {
            queries.extend_from_slice(p.key(r));
            x.extend_from_slice(&p.feat_t[r * d..(r + 1) * d]);
            x.extend_from_slice(&p.feat_next[r * d..(r + 1) * d]);
            y.extend_from_slice(&p.action_norm[r * A..(r + 1) * A]);
            exclude.push(match self.protocol {
                Protocol::Honest => Exclude {
                    episode: self.codes.code(&p.episode_id[r]),
                    task: None,
                },
                Protocol::Paper => Exclude::default(),
            });
        }
        let nb = self.index.search(&queries, &exclude, k);
        let nb_rows: Vec<i64> = nb
            .rows
            .iter()
            .zip(&nb.valid)
            .map(|(i, v)| {
                if *v {
                    self.index_rows[*i as usize] as i64
                } else {
                    -1
                }
            })
            .collect();
        let audit = self.audit(&rows, &nb_rows);
        let nb_sims = similarities(&nb.scores, &nb.valid);
        let split = Split {
            rows,
            x,
            y,
            nb_actions: nb.actions,
            nb_sims,
            nb_valid: nb.valid,
            nb_rows,
        };
        (split, audit)
    }

    /// What the queries of `rows` retrieved (`nb_rows`: k payload rows each, `-1`
    /// for none): validation rows, their own episode, themselves.
    fn audit(&self, rows: &[usize], nb_rows: &[i64]) -> RetrievalAudit {
        let (p, k) = (self.payload, self.k);
        let mut audit = RetrievalAudit {
            queries: rows.len(),
            ..Default::default()
        };
        for (q, &r) in rows.iter().enumerate() {
            let hits = &nb_rows[q * k..(q + 1) * k];
            if hits.iter().any(|h| *h < 0) {
                audit.short_queries += 1;
            }
            for &h in hits.iter().filter(|h| **h >= 0) {
                let h = h as usize;
                audit.neighbours += 1;
                audit.from_val += usize::from(!p.train[h]);
                audit.from_own_episode += usize::from(p.episode_id[h] == p.episode_id[r]);
                audit.self_hits += usize::from(h == r);
            }
        }
        audit
    }
}

/// Floor of the similarity std `raid-sa` standardises with.
const MIN_SIM_STD: f64 = 1e-3;

/// Mean and std (floored at 1e-3) of the valid neighbours' similarities of
/// `split`: (0, 1) when it has none.
pub fn similarity_stats(split: &Split) -> (f32, f32) {
    let valid: Vec<f64> = split
        .nb_sims
        .iter()
        .zip(&split.nb_valid)
        .filter(|(_, v)| **v)
        .map(|(s, _)| *s as f64)
        .collect();
    if valid.is_empty() {
        return (0.0, 1.0);
    }
    let n = valid.len() as f64;
    let mean = valid.iter().sum::<f64>() / n;
    let var = valid.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / n;
    (mean as f32, var.sqrt().max(MIN_SIM_STD) as f32)
}

/// Per-dimension mean and std of the training inputs (std floored at 1e-6), the
/// standardisation the models apply to their inputs.
pub fn input_stats(split: &Split, in_dim: usize) -> (Vec<f32>, Vec<f32>) {
    let n = split.len().max(1) as f64;
    let mut sum = vec![0f64; in_dim];
    let mut sq = vec![0f64; in_dim];
    for row in split.x.chunks_exact(in_dim) {
        for (j, v) in row.iter().enumerate() {
            sum[j] += *v as f64;
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    for row in split.x.chunks_exact(in_dim) {
        for (j, v) in row.iter().enumerate() {
            let d = *v as f64 - mean[j];
            sq[j] += d * d;
        }
    }
    let std = sq
        .iter()
        .map(|s| ((s / n).sqrt()).max(1e-6) as f32)
        .collect();
    (mean.iter().map(|m| *m as f32).collect(), std)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A payload of `eps` episodes x `steps` transitions, 2 tasks; the last episode
    /// of each task is validation. Features are noisy one-hots of the step, so
    /// neighbours of a transition are the same step of other episodes.
    pub(crate) fn toy_payload(eps: usize, steps: usize, paper: bool) -> Payload {
        let d = 4;
        let mut p = Payload {
            feat_dim: d,
            ..Default::default()
        };
        for e in 0..eps {
            let task = (e % 2) as i64;
            let train = e + 2 < eps;
            for s in 0..steps {
                p.episode_id.push(format!("ep{e}"));
                p.step.push(s as i64);
                p.next_step.push(s as i64 + 1);
                p.task.push(task);
                p.train.push(train);
                p.served.push(train || paper);
                let f: Vec<f32> = (0..d)
                    .map(|j| {
                        if j == s % d {
                            1.0
                        } else {
                            0.01 * (e + j) as f32
                        }
                    })
                    .collect();
                p.feat_t.extend_from_slice(&f);
                p.feat_next.extend_from_slice(&f);
                let mut key: Vec<f32> = f.iter().chain(&f).copied().collect();
                raid_bank::retrieval::normalise(&mut key);
                p.key.extend_from_slice(&key);
                let a: Vec<f32> = (0..A).map(|j| (s + j) as f32 * 0.1).collect();
                p.action.extend_from_slice(&a);
                p.action_norm.extend_from_slice(&a);
            }
        }
        p
    }

    #[test]
    fn honest_neighbours_are_train_only_and_never_the_own_episode() {
        let p = toy_payload(6, 5, false);
        let prep = prepare(&p, Protocol::Honest, 3).unwrap();
        assert_eq!(prep.train.len(), 20);
        assert_eq!(prep.val.len(), 10);
        for split in [&prep.train, &prep.val] {
            for (q, &r) in split.rows.iter().enumerate() {
                for &h in &split.nb_rows[q * 3..q * 3 + 3] {
                    assert!(h >= 0, "4 other train episodes leave 3 neighbours");
                    let h = h as usize;
                    assert!(p.train[h], "validation row {h} retrieved");
                    assert_ne!(p.episode_id[h], p.episode_id[r], "own episode retrieved");
                }
            }
        }
        for a in [&prep.train_audit, &prep.val_audit] {
            assert_eq!((a.from_val, a.from_own_episode, a.self_hits), (0, 0, 0));
        }
        assert_eq!(prep.val_audit.neighbours, 30);
    }

    #[test]
    fn paper_protocol_reproduces_the_reference_leak() {
        let p = toy_payload(6, 5, true);
        let prep = prepare(&p, Protocol::Paper, 3).unwrap();
        // Every query finds itself at cosine 1.
        assert_eq!(prep.val_audit.self_hits, prep.val.len());
        assert_eq!(prep.train_audit.self_hits, prep.train.len());
        assert!(prep.val_audit.from_val > 0);
    }

    #[test]
    fn a_bank_without_validation_rows_is_refused() {
        let mut p = toy_payload(4, 3, false);
        p.train.iter_mut().for_each(|t| *t = true);
        p.served.iter_mut().for_each(|t| *t = true);
        let err = prepare(&p, Protocol::Honest, 3).unwrap_err().to_string();
        assert!(err.contains("no validation"), "{err}");
    }

    #[test]
    fn similarities_are_the_cosines_of_the_keys_and_minus_one_where_missing() {
        // 3 train episodes: a training query has 2 other episodes' rows at its step.
        let p = toy_payload(5, 4, false);
        let prep = prepare(&p, Protocol::Honest, 3).unwrap();
        let s = &prep.train;
        let w = 2 * p.feat_dim;
        for q in 0..s.len() {
            for j in 0..3 {
                let (h, sim) = (s.nb_rows[q * 3 + j], s.nb_sims[q * 3 + j]);
                if h < 0 {
                    assert_eq!(sim, MISSING_SIMILARITY);
                    assert!(!s.nb_valid[q * 3 + j]);
                    continue;
                }
                let (a, b) = (p.key(s.rows[q]), p.key(h as usize));
                let cos: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                assert!(
                    (cos - sim).abs() < 1e-5,
                    "query {q} neighbour {j}: {cos} vs {sim}"
                );
                assert_eq!(a.len(), w);
            }
            let row = &s.nb_sims[q * 3..q * 3 + 3];
            assert!(row[0] >= row[1] && row[1] >= row[2], "best first: {row:?}");
        }
        assert_eq!(s.top1_sims(3).len(), s.len());
        let (mean, std) = similarity_stats(s);
        assert!(mean > 0.0 && mean <= 1.0 && std >= 1e-3, "{mean} {std}");
    }

    #[test]
    fn similarity_stats_count_only_valid_neighbours() {
        let s = Split {
            nb_sims: vec![0.5, 0.7, MISSING_SIMILARITY, 0.6],
            nb_valid: vec![true, true, false, true],
            ..Default::default()
        };
        let (mean, std) = similarity_stats(&s);
        assert!((mean - 0.6).abs() < 1e-6);
        assert!((std - (0.02f32 / 3.0).sqrt()).abs() < 1e-6);
        assert_eq!(similarity_stats(&Split::default()), (0.0, 1.0));
    }

    #[test]
    fn input_stats_are_the_column_moments() {
        let s = Split {
            rows: vec![0, 1],
            x: vec![1.0, 5.0, 3.0, 5.0],
            ..Default::default()
        };
        let (m, sd) = input_stats(&s, 2);
        assert_eq!(m, vec![2.0, 5.0]);
        assert_eq!(sd, vec![1.0, 1e-6]);
    }
}
