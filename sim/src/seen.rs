//! Init states the policy has seen. A bank's demos started from some of the
//! benchmark's init states (an episode records which: the `init_state_index` of a
//! simulator recording, or the match ingest made of a LIBERO demo's first state),
//! and a GRPO run trained on its `init_states`, one per update. Evaluated from one
//! of those, the kNN world model replays the demo: `eval` refuses them, naming
//! where each was seen, unless told to run them anyway.

use crate::bank_episodes::bank_episodes;
use crate::policy::PolicySource;
use raid_ingest::init_states::{benchmark_fingerprint, demo_matches, recorded};
use raid_ingest::libero::suite_of;
use raid_schemas::eval::EvalSeenInitState;
use raid_schemas::{short_id, BankManifest, RunManifest};
use raid_store::{Store, StoreError};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Lines of a refusal before the rest is counted.
const SHOWN: usize = 20;
/// Places named on a line before the rest is counted.
const PLACES: usize = 3;

/// Why an evaluation's init states are refused, or could not be checked.
#[derive(Debug, thiserror::Error)]
pub enum SeenError {
    /// Init states the policy has seen were asked for.
    #[error("{}", refusal(.run, .suite, .seen))]
    Refused {
        /// The evaluated run.
        run: String,
        /// Suite of the evaluation.
        suite: String,
        /// The init states seen, and where.
        seen: Vec<EvalSeenInitState>,
    },
    /// The bank's episodes could not be read.
    #[error("checking the init states against the bank's episodes: {0}")]
    Store(#[from] StoreError),
    /// A GRPO run's manifest does not say which init states it trained on.
    #[error("GRPO run {run}: manifest `config`: {source}")]
    GrpoConfig {
        /// Id of the GRPO run whose manifest it is.
        run: String,
        /// Why its `config` has no readable `init_states`.
        source: serde_json::Error,
    },
}

/// One init state the policy has seen, and where.
#[derive(Debug, Clone, PartialEq)]
struct Start {
    suite: String,
    task: usize,
    index: usize,
    seen_in: String,
}

/// The init states of `tasks` x `init_states` of `suite` that the policy of
/// `source` has seen: started from by an episode of its bank (or of the bank
/// the run pinned, when another is retrieved from), or trained on by the GRPO
/// run (and the GRPO runs it continued). Refused unless `allow`.
pub async fn check(
    store: &Store,
    source: &PolicySource,
    suite: &str,
    tasks: &[usize],
    init_states: &[usize],
    allow: bool,
) -> Result<Vec<EvalSeenInitState>, SeenError> {
    let starts = policy_starts(store, source).await?;
    let seen = seen_among(suite, tasks, init_states, &starts);
    if seen.is_empty() || allow {
        if !seen.is_empty() {
            tracing::warn!(
                "running anyway (--allow-seen-init-states): {}",
                listing(suite, &seen)
            );
        }
        return Ok(seen);
    }
    Err(SeenError::Refused {
        run: source.run.id.to_string(),
        suite: suite.into(),
        seen,
    })
}

/// Every init state the policy of `source` has seen, and where.
async fn policy_starts(store: &Store, source: &PolicySource) -> Result<Vec<Start>, SeenError> {
    let bank = &source.bank.manifest;
    let mut starts = bank_starts(store, bank).await?;
    let pinned = &source.run.bank;
    if pinned.id != bank.id {
        match store.bank_manifest(&pinned.name, pinned.id.as_str()).await? {
            Some(m) => starts.extend(bank_starts(store, &m).await?),
            None => tracing::warn!(
                "the bank run {} was trained on ({}@{}) is gone: its demos' init states are not checked",
                source.run.id,
                pinned.name,
                short_id(pinned.id.as_str())
            ),
        }
    }
    starts.extend(grpo_starts(store, &source.run).await?);
    Ok(starts)
}

/// The init states the episodes of `bank` (both splits) started from.
async fn bank_starts(store: &Store, bank: &BankManifest) -> Result<Vec<Start>, SeenError> {
    let mut out = Vec::new();
    for ep in bank_episodes(store, bank).await?.values() {
        let seen_in = format!(
            "bank {}@{}: dataset {}, episode {} ({} of {})",
            bank.name,
            short_id(bank.id.as_str()),
            ep.dataset,
            short_id(&ep.id),
            ep.demo_key,
            ep.source_uri
        );
        for m in episode_starts(&ep.attrs, ep.file_attrs.as_deref(), ep.task_index) {
            out.push(Start {
                suite: m.0,
                task: m.1,
                index: m.2,
                seen_in: seen_in.clone(),
            });
        }
    }
    Ok(out)
}

/// The (suite, task, init state) an episode started from: as ingest recorded
/// it, else (an episode ingested before ingest recorded it) from its demo's and
/// file's attributes the same way.
fn episode_starts(
    attrs: &str,
    file: Option<&str>,
    task: Option<i64>,
) -> Vec<(String, usize, usize)> {
    let attrs: Value = serde_json::from_str(attrs).unwrap_or(Value::Null);
    let matches = recorded(&attrs).unwrap_or_else(|| {
        // Stores from before the `sources` table keep the file's attributes here.
        let file: Value = file
            .and_then(|f| serde_json::from_str(f).ok())
            .unwrap_or_else(|| attrs.get("file").cloned().unwrap_or(Value::Null));
        let suite = file.as_object().and_then(suite_of);
        let task = task.and_then(|t| i32::try_from(t).ok());
        match attrs.get("demo").and_then(Value::as_object) {
            Some(demo) => demo_matches(suite.as_deref(), task, demo),
            None => Vec::new(),
        }
    });
    matches
        .into_iter()
        .map(|m| (m.suite, m.task, m.index))
        .collect()
}

/// What a GRPO run's `config` says about its rollouts.
#[derive(serde::Deserialize)]
struct GrpoRollouts {
    suite: String,
    task: usize,
    init_states: Vec<usize>,
}

/// The init states the updates of GRPO run `run` trained on, and of the GRPO
/// runs it fine-tuned in turn.
async fn grpo_starts(store: &Store, run: &RunManifest) -> Result<Vec<Start>, SeenError> {
    let mut out = Vec::new();
    let mut visited = BTreeSet::new();
    let mut next = Some(run.clone());
    while let Some(m) = next.take() {
        let Some(g) = &m.grpo else { break };
        if !visited.insert(m.id.clone()) {
            break;
        }
        out.extend(grpo_updates(&m, g.updates_done)?);
        next = store.run_manifest(g.initial_run.as_str()).await?;
    }
    Ok(out)
}

/// Update `u` (from 0) of a GRPO run starts from `init_states[u % len]`.
fn grpo_updates(m: &RunManifest, updates_done: usize) -> Result<Vec<Start>, SeenError> {
    let c: GrpoRollouts =
        serde_json::from_value(m.config.clone()).map_err(|source| SeenError::GrpoConfig {
            run: m.id.to_string(),
            source,
        })?;
    if c.init_states.is_empty() {
        return Ok(Vec::new());
    }
    let mut by_state: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for u in 0..updates_done {
        let i = c.init_states[u % c.init_states.len()];
        by_state.entry(i).or_default().push(u + 1);
    }
    Ok(by_state
        .into_iter()
        .map(|(index, updates)| Start {
            suite: c.suite.clone(),
            task: c.task,
            index,
            seen_in: format!("GRPO run {}, {}", m.id, updates_text(&updates)),
        })
        .collect())
}

/// `update 3`, `updates 1, 3, 5`, `updates 1, 3, 5, 7, ... (50 in all)`.
fn updates_text(updates: &[usize]) -> String {
    let shown: Vec<String> = updates.iter().take(4).map(|u| u.to_string()).collect();
    match updates.len() {
        1 => format!("update {}", shown[0]),
        n if n <= 4 => format!("updates {}", shown.join(", ")),
        n => format!("updates {}, ... ({n} in all)", shown.join(", ")),
    }
}

/// One identity per physical state: its fingerprint when the benchmark table
/// has it (two suites that share a state share it), else its name.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
enum StateKey {
    Fingerprint(&'static str),
    Named(String, usize, usize),
}

fn state_key(suite: &str, task: usize, index: usize) -> StateKey {
    benchmark_fingerprint(suite, task, index)
        .map(StateKey::Fingerprint)
        .unwrap_or_else(|| StateKey::Named(suite.into(), task, index))
}

/// The asked-for init states that `starts` has, each with where it was seen, in
/// the order asked.
fn seen_among(
    suite: &str,
    tasks: &[usize],
    init_states: &[usize],
    starts: &[Start],
) -> Vec<EvalSeenInitState> {
    let mut by_key: HashMap<StateKey, Vec<String>> = HashMap::new();
    for s in starts {
        let places = by_key
            .entry(state_key(&s.suite, s.task, s.index))
            .or_default();
        if !places.contains(&s.seen_in) {
            places.push(s.seen_in.clone());
        }
    }
    let mut out = Vec::new();
    for &task in tasks {
        for &init_state in init_states {
            if let Some(places) = by_key.get(&state_key(suite, task, init_state)) {
                out.push(EvalSeenInitState {
                    task,
                    init_state,
                    seen_in: places.clone(),
                });
            }
        }
    }
    out
}

/// The seen init states, one line each (the first places, and how many more).
fn listing(suite: &str, seen: &[EvalSeenInitState]) -> String {
    let mut out = String::new();
    for s in seen.iter().take(SHOWN) {
        let more = match s.seen_in.len() {
            n if n <= PLACES => String::new(),
            n => format!(" (and {} more)", n - PLACES),
        };
        out.push_str(&format!(
            "\n  {suite} task {}, init state {}: {}{more}",
            s.task,
            s.init_state,
            s.seen_in[..s.seen_in.len().min(PLACES)].join("; ")
        ));
    }
    if seen.len() > SHOWN {
        out.push_str(&format!("\n  ... and {} more", seen.len() - SHOWN));
    }
    out
}

fn refusal(run: &str, suite: &str, seen: &[EvalSeenInitState]) -> String {
    format!(
        "run {run} would be evaluated from {} init state(s) its bank's demos or its GRPO updates \
         started from, where the kNN world model replays the demo:{}\n\
         evaluate from others with --init-states (eval's default is the last --episodes of 0-49; \
         `sim collect` takes the first), or pass --allow-seen-init-states to run them anyway",
        seen.len(),
        listing(suite, seen)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use raid_schemas::EvalManifest;
    use serde_json::json;

    fn start(suite: &str, task: usize, index: usize, seen_in: &str) -> Start {
        Start {
            suite: suite.into(),
            task,
            index,
            seen_in: seen_in.into(),
        }
    }

    #[test]
    fn only_the_asked_init_states_that_were_started_from_are_seen() {
        let starts = [
            start("libero_spatial", 0, 3, "demo a"),
            start("libero_spatial", 0, 3, "demo b"),
            start("libero_spatial", 0, 3, "demo b"),
            start("libero_spatial", 1, 4, "demo c"),
            start("libero_goal", 0, 5, "demo d"),
            start("my_suite", 0, 6, "demo e"),
        ];
        let seen = seen_among("libero_spatial", &[0, 1], &[3, 4, 5], &starts);
        let got: Vec<_> = seen
            .iter()
            .map(|s| (s.task, s.init_state, s.seen_in.clone()))
            .collect();
        assert_eq!(
            got,
            [
                (0, 3, vec!["demo a".to_string(), "demo b".to_string()]),
                (1, 4, vec!["demo c".to_string()]),
            ],
            "another suite's init state 5 is another state"
        );
        let seen = seen_among("my_suite", &[0], &[6, 40], &starts);
        assert_eq!(seen.len(), 1, "a suite the table lacks is matched by name");
        assert!(seen_among("libero_spatial", &[0], &[40, 41], &starts).is_empty());
    }

    #[test]
    fn an_episode_names_its_start_as_recorded_or_from_its_attributes() {
        let recorded = json!({ "demo": {}, "benchmark_init_states": [
            { "suite": "libero_spatial", "task": 0, "index": 7, "by": "init_state" }
        ]});
        assert_eq!(
            episode_starts(&recorded.to_string(), None, Some(0)),
            [("libero_spatial".to_string(), 0, 7)]
        );
        // A simulator recording ingested before ingest recorded matches.
        let old = json!({ "demo": { "init_state_index": 3, "init_state": [0.0, 1.0] } });
        let file = json!({ "bddl_file_name": "x/bddl_files/libero_spatial/t.bddl" });
        assert_eq!(
            episode_starts(&old.to_string(), Some(&file.to_string()), Some(2)),
            [("libero_spatial".to_string(), 2, 3)]
        );
        let oldest = json!({ "demo": old["demo"], "file": file });
        assert_eq!(
            episode_starts(&oldest.to_string(), None, Some(2)),
            [("libero_spatial".to_string(), 2, 3)],
            "the file's attributes kept in the episode"
        );
        assert!(episode_starts("{}", None, Some(2)).is_empty());
        assert!(episode_starts("not json", None, None).is_empty());
    }

    fn grpo_manifest(init_states: &[usize], updates_done: usize) -> RunManifest {
        serde_json::from_value(json!({
            "format": 1, "id": "g1", "kind": "grpo", "created_at": "", "raidstore_version": "",
            "device": "cpu", "model": "raid", "seed": 0,
            "bank": { "reference": "b", "name": "b", "id": "00", "protocol": "honest",
                      "encoder_id": "e", "alignment": "next", "tables": {} },
            "config": { "suite": "libero_spatial", "task": 2, "init_states": init_states },
            "metrics": { "best_epoch": 0, "best_val_mse": 0.0, "val_mse_per_dim": [],
                         "final_train_mse": 0.0, "final_val_mse": 0.0, "epochs": 0,
                         "train_transitions": 0, "val_transitions": 0 },
            "wall_seconds": 0.0, "files": {},
            "grpo": { "initial_run": "r0", "initial_checkpoint_sha256": "",
                      "updates_done": updates_done, "updates_skipped": 0,
                      "best_mean_reward": 0.0, "best_reward_update": 0,
                      "best_success_rate": 0.0, "best_success_update": 0,
                      "action_clipping": "" }
        }))
        .unwrap()
    }

    #[test]
    fn a_grpo_run_has_seen_the_init_states_of_its_updates_done() {
        let m = grpo_manifest(&[5, 6, 7], 4);
        let starts = grpo_updates(&m, 4).unwrap();
        assert_eq!(
            starts,
            [
                start("libero_spatial", 2, 5, "GRPO run g1, updates 1, 4"),
                start("libero_spatial", 2, 6, "GRPO run g1, update 2"),
                start("libero_spatial", 2, 7, "GRPO run g1, update 3"),
            ]
        );
        assert_eq!(
            grpo_updates(&m, 1).unwrap().len(),
            1,
            "only the updates done"
        );
        let mut bad = m.clone();
        bad.config = json!({ "task": 2 });
        let err = grpo_updates(&bad, 1).unwrap_err().to_string();
        assert!(
            err.contains("GRPO run g1") && err.contains("suite"),
            "{err}"
        );
        assert_eq!(
            updates_text(&[1, 3, 5, 7, 9, 11]),
            "updates 1, 3, 5, 7, ... (6 in all)"
        );
    }

    #[test]
    fn the_refusal_names_the_task_the_init_states_and_where_they_were_seen() {
        let seen = vec![EvalSeenInitState {
            task: 0,
            init_state: 3,
            seen_in: [
                "bank b@1234: dataset d, episode e (demo_0 of f)",
                "y",
                "z",
                "w",
            ]
            .map(String::from)
            .to_vec(),
        }];
        let err = SeenError::Refused {
            run: "r1".into(),
            suite: "libero_spatial".into(),
            seen,
        }
        .to_string();
        for want in [
            "run r1",
            "libero_spatial task 0, init state 3: bank b@1234: dataset d, episode e (demo_0 of f); y; z (and 1 more)",
            "--allow-seen-init-states",
        ] {
            assert!(err.contains(want), "{want}: {err}");
        }
    }

    #[test]
    fn a_manifest_from_before_the_check_reads_as_not_allowed() {
        let old = json!({
            "format": 1, "id": "e1", "kind": "eval", "created_at": "", "raidstore_version": "",
            "subject": { "run_id": "r", "model": "raid", "checkpoint_sha256": "", "bank_name": "b",
                         "bank_id": "00", "encoder_id": "e", "world_model": "knn" },
            "suite": "libero_spatial", "max_steps": 1, "seed": 0, "init_states": [0],
            "workers": 1, "simulator": {}, "tasks": [], "episodes": [],
            "timing": { "seconds": 0.0, "env_steps": 0, "env_steps_per_second": 0.0,
                        "policy_ms_mean": 0.0, "policy_ms_p50": 0.0, "policy_ms_p95": 0.0 },
            "recorded_dataset": null, "files": {}
        });
        let m: EvalManifest = serde_json::from_value(old).unwrap();
        assert!(!m.allow_seen_init_states);
        assert!(m.seen_init_states.is_empty());
        let back = serde_json::to_value(&m).unwrap();
        assert_eq!(back["allow_seen_init_states"], false);
        assert!(back.get("seen_init_states").is_none(), "absent when empty");
    }
}
