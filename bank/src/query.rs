//! Neighbours of a stored transition, for inspection (`bank query`).

use crate::error::BankError;
use crate::load::Bank;
use crate::retrieval::{Exclude, Neighbours};
use raid_schemas::schema::ACTION_DIM;
use raid_schemas::short_id;

const A: usize = ACTION_DIM as usize;

/// One neighbour of a query.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Neighbour {
    /// Rank, from 1.
    pub rank: usize,
    /// Cosine similarity of its key to the query's, in [-1, 1].
    pub score: f32,
    /// Episode of the neighbour.
    pub episode_id: String,
    /// Its step t (the transition is t → t+1).
    pub step: i64,
    /// Task index of its episode.
    pub task: i64,
    /// `train` or `val`: the split of its episode.
    pub split: String,
    /// Its action as recorded (7 values).
    pub action: Vec<f32>,
    /// Its action z-scored with the bank's statistics.
    pub action_norm: Vec<f32>,
}

/// The k neighbours the bank serves for its own transition (episode, step),
/// excluding the query's episode (and its task when `exclude_task`).
pub fn neighbours_of(
    bank: &Bank,
    episode: &str,
    step: i64,
    k: usize,
    exclude_task: bool,
) -> Result<Vec<Neighbour>, BankError> {
    let p = &bank.payload;
    let row = (0..p.len())
        .find(|r| p.episode_id[*r] == episode && p.step[*r] == step)
        .ok_or_else(|| BankError::NoTransition {
            snapshot: format!(
                "{}@{}",
                bank.manifest.name,
                short_id(bank.manifest.id.as_str())
            ),
            episode: episode.to_string(),
            step,
        })?;
    let (index, rows, codes) = p.index()?;
    let ex = Exclude {
        episode: codes.code(episode),
        task: exclude_task.then_some(p.task[row]),
    };
    let Neighbours {
        rows: hits,
        scores,
        valid,
        ..
    } = index.search(p.key(row), &[ex], k);
    Ok((0..k)
        .filter(|j| valid[*j])
        .map(|j| {
            let r = rows[hits[j] as usize];
            Neighbour {
                rank: j + 1,
                score: scores[j],
                episode_id: p.episode_id[r].clone(),
                step: p.step[r],
                task: p.task[r],
                split: if p.train[r] {
                    "train".into()
                } else {
                    "val".into()
                },
                action: p.action[r * A..(r + 1) * A].to_vec(),
                action_norm: p.action_norm[r * A..(r + 1) * A].to_vec(),
            }
        })
        .collect())
}
