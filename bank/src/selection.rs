//! Which episodes a bank holds and how they split into train and validation.
//!
//! Orders, per task (tasks ascending):
//! - *demo order*: source file name, then the demo key's number (`demo_2` before
//!   `demo_10`), then episode id;
//! - *seeded order* (`honest`): ascending sha256(seed, episode id). Each episode's
//!   rank depends only on the seed and its own id, so a demo ingested later slots
//!   in without reshuffling the others.
//!
//! `honest` takes the first K episodes of each task in seeded order and holds out
//! the last `n_val` of them; `paper` (the RAID reference) takes the first K in demo
//! order and holds out the last `n_val`. `n_val = max(1, floor(K * val_fraction))`
//! when `val_fraction > 0` (at most K - 1), else 0.

use crate::error::SelectionError;
use raid_schemas::bank::{Protocol, Splits};
use raid_schemas::EpisodeId;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// An episode that may be selected.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Its id in the `episodes` table (32 hex, derived from source and demo key).
    pub episode_id: String,
    /// Task index.
    pub task: i64,
    /// Source file (its name orders demo order).
    pub source_uri: String,
    /// Demo key inside the source (`demo_<i>`).
    pub demo_key: String,
}

/// What to select.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// Tasks (`None`: every task among the candidates).
    pub tasks: Option<Vec<i64>>,
    /// Episodes per task.
    pub demos_per_task: Option<usize>,
    /// Episodes in all, `demos / tasks` per task (the reference's "N demos").
    pub demos: Option<usize>,
    /// Fraction of each task's episodes held out.
    pub val_fraction: f64,
    /// Seed of the seeded order.
    pub seed: u64,
    /// `honest` (seeded selection) or `paper` (the reference's first K per task).
    pub protocol: Protocol,
}

/// Parses a task list such as `0-9` or `0,2,5-7` (sorted, deduplicated).
pub fn parse_tasks(s: &str) -> Result<Vec<i64>, SelectionError> {
    let bad = || SelectionError::TaskList(s.to_string());
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (i64, i64) = (
                    a.trim().parse().map_err(|_| bad())?,
                    b.trim().parse().map_err(|_| bad())?,
                );
                if a > b || a < 0 || b - a > 100_000 {
                    return Err(bad());
                }
                out.extend(a..=b);
            }
            None => {
                let t: i64 = part.parse().map_err(|_| bad())?;
                if t < 0 {
                    return Err(bad());
                }
                out.push(t);
            }
        }
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// Validation episodes for a task holding `k` selected episodes.
pub fn n_val(k: usize, val_fraction: f64) -> usize {
    if val_fraction <= 0.0 || k < 2 {
        return 0;
    }
    (((k as f64) * val_fraction + 1e-9).floor() as usize).clamp(1, k - 1)
}

fn demo_number(key: &str) -> u64 {
    key.rsplit('_')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or(u64::MAX)
}

fn file_name(uri: &str) -> &str {
    uri.rsplit(['/', '\\']).next().unwrap_or(uri)
}

fn seeded_rank(seed: u64, episode_id: &str) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(seed.to_le_bytes());
    h.update(episode_id.as_bytes());
    h.finalize().into()
}

/// Selects and splits `candidates` as `req` says.
pub fn select(candidates: &[Candidate], req: &Request) -> Result<Splits, SelectionError> {
    if !(0.0..1.0).contains(&req.val_fraction) {
        return Err(SelectionError::ValFraction(req.val_fraction));
    }
    let mut by_task: BTreeMap<i64, Vec<&Candidate>> = BTreeMap::new();
    for c in candidates {
        by_task.entry(c.task).or_default().push(c);
    }
    let tasks: Vec<i64> = match &req.tasks {
        Some(t) => t.clone(),
        None => by_task.keys().copied().collect(),
    };
    if tasks.is_empty() {
        return Err(SelectionError::NoTasks);
    }
    let per_task = match (req.demos_per_task, req.demos) {
        (Some(_), Some(_)) => return Err(SelectionError::BothSizes),
        (Some(k), None) => Some(k),
        (None, Some(n)) => {
            let k = n / tasks.len();
            if k == 0 {
                return Err(SelectionError::LessThanOnePerTask {
                    demos: n,
                    tasks: tasks.len(),
                });
            }
            Some(k)
        }
        (None, None) => None,
    };
    if per_task == Some(0) {
        return Err(SelectionError::ZeroPerTask);
    }
    let mut splits = Splits::default();
    for task in tasks {
        let mut pool: Vec<&Candidate> = by_task.get(&task).cloned().unwrap_or_default();
        if pool.is_empty() {
            return Err(SelectionError::EmptyTask(task));
        }
        pool.sort_by(|a, b| {
            (
                file_name(&a.source_uri),
                demo_number(&a.demo_key),
                &a.demo_key,
                &a.episode_id,
            )
                .cmp(&(
                    file_name(&b.source_uri),
                    demo_number(&b.demo_key),
                    &b.demo_key,
                    &b.episode_id,
                ))
        });
        if req.protocol == Protocol::Honest {
            pool.sort_by_cached_key(|c| seeded_rank(req.seed, &c.episode_id));
        }
        let k = per_task.unwrap_or(pool.len());
        if pool.len() < k {
            return Err(SelectionError::TooFewEpisodes {
                task,
                found: pool.len(),
                requested: k,
            });
        }
        let nv = n_val(k, req.val_fraction);
        if req.val_fraction > 0.0 && nv == 0 {
            return Err(SelectionError::NoValidation { task, selected: k });
        }
        let chosen = &pool[..k];
        splits.train.extend(
            chosen[..k - nv]
                .iter()
                .map(|c| EpisodeId::from_stored(&c.episode_id)),
        );
        splits.val.extend(
            chosen[k - nv..]
                .iter()
                .map(|c| EpisodeId::from_stored(&c.episode_id)),
        );
    }
    Ok(splits)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cands(tasks: usize, per: usize) -> Vec<Candidate> {
        (0..tasks)
            .flat_map(|t| {
                (0..per).map(move |d| Candidate {
                    episode_id: format!("ep{t}_{d}"),
                    task: t as i64,
                    source_uri: format!("/data/task_{t}.hdf5"),
                    demo_key: format!("demo_{d}"),
                })
            })
            .collect()
    }

    fn req(protocol: Protocol) -> Request {
        Request {
            tasks: None,
            demos_per_task: None,
            demos: Some(25),
            val_fraction: 0.2,
            seed: 0,
            protocol,
        }
    }

    #[test]
    fn task_lists_parse() {
        assert_eq!(parse_tasks("0-3").unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(parse_tasks("5, 0,2-3,2").unwrap(), vec![0, 2, 3, 5]);
        for bad in ["", "a", "3-1", "-1", "1-"] {
            assert!(parse_tasks(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn paper_protocol_is_the_references_selection() {
        // N = 25 over 10 tasks: 2 per task, the last one (demo_1) validation.
        let s = select(&cands(10, 12), &req(Protocol::Paper)).unwrap();
        assert_eq!(s.train.len(), 10);
        assert_eq!(s.val.len(), 10);
        assert_eq!(s.train[0].as_str(), "ep0_0");
        assert_eq!(s.val[0].as_str(), "ep0_1");
        // Demo order is numeric: demo_10 after demo_2.
        let mut c = cands(1, 12);
        c.reverse();
        let s = select(
            &c,
            &Request {
                demos: None,
                demos_per_task: Some(11),
                ..req(Protocol::Paper)
            },
        )
        .unwrap();
        let val: Vec<&str> = s.val.iter().map(|e| e.as_str()).collect();
        assert_eq!(val, vec!["ep0_9", "ep0_10"]);
        assert_eq!(n_val(5, 0.2), 1);
        assert_eq!(n_val(10, 0.2), 2);
        assert_eq!(n_val(20, 0.2), 4);
    }

    #[test]
    fn honest_selection_is_seeded_and_stable_under_new_demos() {
        let r = Request {
            demos: None,
            demos_per_task: Some(4),
            ..req(Protocol::Honest)
        };
        let a = select(&cands(3, 10), &r).unwrap();
        assert_eq!(a, select(&cands(3, 10), &r).unwrap());
        assert_ne!(
            a,
            select(
                &cands(3, 10),
                &Request {
                    seed: 1,
                    ..r.clone()
                }
            )
            .unwrap()
        );
        // A new demo either enters the selection or leaves it untouched.
        let mut more = cands(3, 10);
        more.push(Candidate {
            episode_id: "new".into(),
            task: 0,
            source_uri: "/data/task_0_more.hdf5".into(),
            demo_key: "demo_0".into(),
        });
        let b = select(&more, &r).unwrap();
        let kept = a
            .train
            .iter()
            .chain(&a.val)
            .filter(|e| b.train.contains(e) || b.val.contains(e))
            .count();
        assert!(kept >= a.train.len() + a.val.len() - 1);
    }

    #[test]
    fn impossible_selections_are_refused() {
        let c = cands(2, 3);
        let r = |k| Request {
            demos: None,
            demos_per_task: Some(k),
            ..req(Protocol::Honest)
        };
        assert!(select(&c, &r(4))
            .unwrap_err()
            .to_string()
            .contains("task 0 has 3 episode(s), 4 requested"));
        assert!(select(&c, &r(1))
            .unwrap_err()
            .to_string()
            .contains("too few for a validation split"));
        assert!(select(
            &c,
            &Request {
                tasks: Some(vec![7]),
                ..r(2)
            }
        )
        .unwrap_err()
        .to_string()
        .contains("task 7 has no episodes"));
        assert!(select(&[], &r(1)).is_err());
        assert!(select(
            &c,
            &Request {
                val_fraction: 0.0,
                ..r(1)
            }
        )
        .is_ok());
    }

    proptest! {
        /// Splits are disjoint, cover exactly K per task, and give every task a
        /// validation episode when K >= 2 and val_fraction > 0.
        #[test]
        fn splits_are_disjoint_and_sized(tasks in 1usize..6, per in 1usize..12, k in 1usize..12,
                                         frac in 0.0f64..0.9, seed: u64, paper: bool) {
            let r = Request {
                tasks: None, demos_per_task: Some(k), demos: None, val_fraction: frac, seed,
                protocol: if paper { Protocol::Paper } else { Protocol::Honest },
            };
            match select(&cands(tasks, per), &r) {
                Ok(s) => {
                    prop_assert!(k <= per);
                    prop_assert_eq!(s.train.len() + s.val.len(), tasks * k);
                    prop_assert!(s.train.iter().all(|e| !s.val.contains(e)));
                    prop_assert_eq!(s.val.len(), tasks * n_val(k, frac));
                    if frac > 0.0 { prop_assert!(s.val.len() >= tasks); }
                }
                Err(_) => prop_assert!(k > per || (frac > 0.0 && k < 2)),
            }
        }
    }
}
