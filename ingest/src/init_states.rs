//! Which LIBERO benchmark init state a demonstration started from: the index a
//! simulator recording names (`init_state_index`), or its first simulator state
//! (`init_state`) matched against a fingerprint of every benchmark init state
//! (`assets/libero_init_states.txt`, made from the installed LIBERO package by
//! `assets/make_libero_init_states.py`; ingest calls no Python).
//!
//! A fingerprint drops the state's first element (the simulator clock: 0 in the
//! benchmark's states, whatever it read in a recording), rounds each value to the
//! nearest multiple of 1e-4 and hashes the cells. A value within 1e-6 of a
//! rounding edge is tried in both cells, so a state that went through f32 (or
//! was re-flattened by another MuJoCo build) still matches.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::sync::OnceLock;

/// Episode attribute recording the match: a list of [`InitStateRef`].
pub const ATTR: &str = raid_schemas::columns::episodes::ATTRS_INIT_STATES;
/// Demo attribute of a simulator recording: the init state it was reset to.
pub const INDEX_ATTR: &str = "init_state_index";
/// Demo attribute holding the demo's first simulator state.
pub const STATE_ATTR: &str = "init_state";

const TABLE: &str = include_str!("../assets/libero_init_states.txt");
/// Rounding step of a fingerprint (the table's header says the same).
const QUANTUM: f64 = 1e-4;
/// Hex digits of a fingerprint kept.
const DIGITS: usize = 10;
/// A value this close to a rounding edge is tried in both cells.
const EDGE: f64 = 1e-6;
/// At most this many values are tried both ways (2^12 lookups).
const MAX_EDGES: usize = 12;

/// How a demo's init state was identified.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatchedBy {
    /// Its `init_state` has the fingerprint of this benchmark init state.
    InitState,
    /// Its `init_state_index` names it (a simulator recording).
    InitStateIndex,
}

/// One benchmark init state a demo started from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InitStateRef {
    /// Suite, e.g. `libero_spatial`.
    pub suite: String,
    /// Task index in the suite's order.
    pub task: usize,
    /// Init state index of the task.
    pub index: usize,
    /// How it was identified.
    pub by: MatchedBy,
}

/// The parsed table: fingerprint -> init states, and the way back.
struct Table {
    by_fingerprint: HashMap<&'static str, Vec<(&'static str, usize, usize)>>,
    by_state: HashMap<(&'static str, usize), Vec<&'static str>>,
}

fn table() -> &'static Table {
    static T: OnceLock<Table> = OnceLock::new();
    T.get_or_init(|| {
        let mut t = Table {
            by_fingerprint: HashMap::new(),
            by_state: HashMap::new(),
        };
        for line in TABLE.lines().filter(|l| !l.starts_with('#')) {
            let mut words = line.split_whitespace();
            let (Some(suite), Some(task)) = (words.next(), words.next()) else {
                continue;
            };
            let task: usize = task.parse().expect("the embedded table's task indices");
            let fps: Vec<&'static str> = words.collect();
            for (index, fp) in fps.iter().enumerate() {
                t.by_fingerprint
                    .entry(fp)
                    .or_default()
                    .push((suite, task, index));
            }
            t.by_state.insert((suite, task), fps);
        }
        t
    })
}

/// The fingerprint of `state` (nearest rounding of every value); `None` for an
/// empty state or one with a value that is not finite.
pub fn fingerprint(state: &[f64]) -> Option<String> {
    let cells = cells(state)?;
    Some(hash_cells(state.len(), cells.iter().map(|c| c.0)))
}

/// Each value's nearest cell, and the other cell when it lies near an edge.
fn cells(state: &[f64]) -> Option<Vec<(i64, Option<i64>)>> {
    if state.len() < 2 || !state.iter().all(|v| v.is_finite()) {
        return None;
    }
    let near = EDGE / QUANTUM;
    Some(
        state[1..]
            .iter()
            .map(|v| {
                let t = v / QUANTUM + 0.5;
                let (cell, frac) = (t.floor(), t - t.floor());
                let other = if frac < near {
                    Some(cell as i64 - 1)
                } else if frac > 1.0 - near {
                    Some(cell as i64 + 1)
                } else {
                    None
                };
                (cell as i64, other)
            })
            .collect(),
    )
}

fn hash_cells(len: usize, cells: impl Iterator<Item = i64>) -> String {
    let mut h = Sha256::new();
    h.update((len as u32).to_le_bytes());
    for c in cells {
        h.update(c.to_le_bytes());
    }
    hex::encode(h.finalize())[..DIGITS].to_string()
}

/// Every fingerprint `state` may have: the nearest rounding, and each other
/// choice for values near an edge (the first [`MAX_EDGES`] of them).
fn candidate_fingerprints(state: &[f64]) -> Vec<String> {
    let Some(cells) = cells(state) else {
        return Vec::new();
    };
    let edges: Vec<usize> = (0..cells.len())
        .filter(|&i| cells[i].1.is_some())
        .take(MAX_EDGES)
        .collect();
    (0..1u32 << edges.len())
        .map(|choice| {
            let mut chosen: Vec<i64> = cells.iter().map(|c| c.0).collect();
            for (bit, &i) in edges.iter().enumerate() {
                if choice & (1 << bit) != 0 {
                    chosen[i] = cells[i].1.expect("an edge value");
                }
            }
            hash_cells(state.len(), chosen.into_iter())
        })
        .collect()
}

/// The benchmark init states `state` is (within the rounding), in table order.
pub fn benchmark_matches(state: &[f64]) -> Vec<InitStateRef> {
    let mut out: Vec<InitStateRef> = Vec::new();
    for fp in candidate_fingerprints(state) {
        for &(suite, task, index) in table()
            .by_fingerprint
            .get(fp.as_str())
            .into_iter()
            .flatten()
        {
            let r = InitStateRef {
                suite: suite.into(),
                task,
                index,
                by: MatchedBy::InitState,
            };
            if !out.contains(&r) {
                out.push(r);
            }
        }
    }
    out
}

/// The fingerprint of init state `index` of `task` of `suite`, when the table has it.
pub fn benchmark_fingerprint(suite: &str, task: usize, index: usize) -> Option<&'static str> {
    table()
        .by_state
        .get(&(suite, task))
        .and_then(|fps| fps.get(index).copied())
}

/// The benchmark init states a demo started from, from its attributes: the one
/// its `init_state_index` names (when the file's `suite` and `task` are known),
/// then those its `init_state` matches.
pub fn demo_matches(
    suite: Option<&str>,
    task: Option<i32>,
    demo: &Map<String, Value>,
) -> Vec<InitStateRef> {
    let mut out = Vec::new();
    let named = demo.get(INDEX_ATTR).and_then(Value::as_u64);
    let task = task.and_then(|t| usize::try_from(t).ok());
    if let (Some(suite), Some(task), Some(index)) = (suite, task, named) {
        out.push(InitStateRef {
            suite: suite.into(),
            task,
            index: index as usize,
            by: MatchedBy::InitStateIndex,
        });
    }
    if let Some(Value::Array(values)) = demo.get(STATE_ATTR) {
        let state: Option<Vec<f64>> = values.iter().map(Value::as_f64).collect();
        for r in benchmark_matches(&state.unwrap_or_default()) {
            if !out
                .iter()
                .any(|o| (&o.suite, o.task, o.index) == (&r.suite, r.task, r.index))
            {
                out.push(r);
            }
        }
    }
    out
}

/// The matches recorded in an episode's attributes (`None`: none recorded, as in
/// episodes ingested before matches were; an unreadable record is `None` too).
pub fn recorded(episode_attrs: &Value) -> Option<Vec<InitStateRef>> {
    serde_json::from_value(episode_attrs.get(ATTR)?.clone()).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// Init state 7 of task 0 of libero_spatial, as the LIBERO package holds it.
    fn sample() -> Vec<f64> {
        let text = include_str!("../../tests/data/libero_spatial_task0_init_state7.json");
        let v: Value = serde_json::from_str(text).unwrap();
        serde_json::from_value(v["init_state"].clone()).unwrap()
    }

    #[test]
    fn the_table_covers_every_task_of_the_libero_suites_with_fifty_states() {
        assert!(TABLE.contains(&format!("# quantum {QUANTUM} digits {DIGITS}")));
        for (suite, tasks) in [
            ("libero_spatial", 10),
            ("libero_object", 10),
            ("libero_goal", 10),
            ("libero_10", 10),
            ("libero_90", 90),
        ] {
            for task in 0..tasks {
                assert!(
                    benchmark_fingerprint(suite, task, 49).is_some(),
                    "{suite} {task}"
                );
                assert!(benchmark_fingerprint(suite, task, 50).is_none());
            }
        }
        assert_eq!(
            table().by_fingerprint.len(),
            130 * 50,
            "no two states share one"
        );
    }

    #[test]
    fn a_benchmark_state_matches_itself_as_stored_as_f32_and_at_another_clock() {
        let state = sample();
        assert_eq!(
            fingerprint(&state).as_deref(),
            benchmark_fingerprint("libero_spatial", 0, 7),
            "the Python generator and this module hash alike"
        );
        let want = vec![InitStateRef {
            suite: "libero_spatial".into(),
            task: 0,
            index: 7,
            by: MatchedBy::InitState,
        }];
        assert_eq!(benchmark_matches(&state), want);
        let mut recorded: Vec<f64> = state.iter().map(|&v| v as f32 as f64).collect();
        recorded[0] = 0.25;
        assert_eq!(benchmark_matches(&recorded), want);
    }

    #[test]
    fn a_state_near_a_rounding_edge_matches_from_either_side() {
        let mut state = sample();
        // Put one value 1e-7 below an edge: rounding it alone would flip its cell.
        state[5] = (state[5] / QUANTUM).round() * QUANTUM + QUANTUM / 2.0 - 1e-7;
        let nearest = fingerprint(&state).unwrap();
        let mut across = state.clone();
        across[5] += 2e-7;
        assert_ne!(fingerprint(&across).unwrap(), nearest);
        assert!(candidate_fingerprints(&across).contains(&nearest));
        assert!(candidate_fingerprints(&state).contains(&fingerprint(&across).unwrap()));
    }

    #[test]
    fn other_states_match_nothing() {
        let mut moved = sample();
        moved[12] += 0.01;
        assert!(benchmark_matches(&moved).is_empty());
        assert!(benchmark_matches(&moved[..40]).is_empty(), "another length");
        assert!(benchmark_matches(&[]).is_empty());
        assert!(benchmark_matches(&[0.0, f64::NAN]).is_empty());
    }

    #[test]
    fn a_recording_is_identified_by_its_index_and_a_demo_by_its_state() {
        let demo = json!({ "init_state_index": 3, "init_state": [0.5, 0.5] });
        let demo = demo.as_object().unwrap();
        let named = demo_matches(Some("libero_spatial"), Some(2), demo);
        assert_eq!(
            named,
            [InitStateRef {
                suite: "libero_spatial".into(),
                task: 2,
                index: 3,
                by: MatchedBy::InitStateIndex,
            }]
        );
        assert!(demo_matches(None, Some(2), demo).is_empty(), "no suite");
        let demo = json!({ "init_state": sample() });
        let found = demo_matches(None, None, demo.as_object().unwrap());
        assert_eq!((found[0].task, found[0].index), (0, 7));
        let attrs = json!({ ATTR: found.clone() });
        assert_eq!(recorded(&attrs), Some(found));
        assert_eq!(recorded(&json!({})), None);
        assert_eq!(
            serde_json::to_value(MatchedBy::InitStateIndex).unwrap(),
            "init_state_index"
        );
    }
}
