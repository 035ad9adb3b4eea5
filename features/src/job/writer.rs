//! The writer stage: validates each encoded batch and commits every
//! `commit_every` rows to `features` under the run's claim, registering the
//! encoder just before its first commit. A stale append (another writer committed
//! features of this encoder) drops the rows that writer already committed and
//! commits the rest.

use crate::encoder::EncoderInfo;
use crate::error::FeatureError;
use crate::job::pipeline::Encoded;
use crate::job::plan::featurised_steps;
use crate::registry::register;
use crate::spec::EncoderSpec;
use deltalake::arrow::array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, StringArray,
};
use deltalake::arrow::datatypes::{DataType, Field};
use deltalake::arrow::record_batch::RecordBatch;
use indicatif::ProgressBar;
use raid_schemas::layout::FEATURES;
use raid_schemas::schema::features_schema;
use raid_store::fault;
use raid_store::{Appended, Claim, SessionOptions, Store};
use std::collections::{HashMap, HashSet};
use std::sync::Arc;

/// What the writer committed.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Written {
    /// Steps encoded here that another writer had committed first (dropped).
    pub(crate) already: u64,
    /// Steps committed.
    pub(crate) encoded: u64,
    /// Delta commits made.
    pub(crate) commits: u64,
    /// Version of `features` after the last commit (`None`: none made).
    pub(crate) version: Option<u64>,
}

/// The writer stage: validates encoded batches and commits them under the claim.
pub(crate) struct Writer<'a> {
    store: &'a Store,
    info: &'a EncoderInfo,
    source: Option<&'a EncoderSpec>,
    claim: Claim,
    /// Steps other writers committed, as last re-read after a stale append: with
    /// `claim.seen` moved past their commits, every later batch must skip them too.
    written_by_others: HashSet<(String, i64)>,
    registered: bool,
    /// What was committed so far.
    pub(crate) written: Written,
}

impl<'a> Writer<'a> {
    /// A writer that has registered nothing and knows of no other writer's rows yet.
    pub(crate) fn new(
        store: &'a Store,
        info: &'a EncoderInfo,
        source: Option<&'a EncoderSpec>,
        claim: Claim,
    ) -> Self {
        Writer {
            store,
            info,
            source,
            claim,
            written_by_others: HashSet::new(),
            registered: false,
            written: Written::default(),
        }
    }

    /// Validates each encoded batch and commits every `commit_every` rows.
    pub(crate) async fn write_all(
        &mut self,
        commit_every: usize,
        rx: &mut tokio::sync::mpsc::Receiver<Result<Encoded, FeatureError>>,
        bar: &ProgressBar,
    ) -> Result<(), FeatureError> {
        let mut pending: Vec<Encoded> = Vec::new();
        let mut pending_rows = 0usize;
        loop {
            let next = rx.recv().await;
            let finished = next.is_none();
            if let Some(r) = next {
                let enc = r?;
                check_output(self.info, &enc)?;
                pending_rows += enc.keys.len();
                bar.inc(enc.keys.len() as u64);
                pending.push(enc);
            }
            if pending_rows > 0 && (finished || pending_rows >= commit_every) {
                self.commit(std::mem::take(&mut pending)).await?;
                pending_rows = 0;
                fault::abort_after_commits(self.written.commits);
            }
            if finished {
                return Ok(());
            }
        }
    }

    /// Commits `rows` under the claim. When another writer committed features of
    /// this encoder since this one last looked, the rows it wrote are dropped (it
    /// encoded the same frames) and the rest are committed.
    async fn commit(&mut self, mut rows: Vec<Encoded>) -> Result<(), FeatureError> {
        // The encoder is registered once its first batch has proven good, just
        // before the first commit that refers to it.
        if !self.registered {
            register(self.store, self.info, self.source).await?;
            self.registered = true;
            fault::pause_at(fault::FEATURES_BEFORE_COMMIT);
        }
        let meta = HashMap::from([
            (
                "operation".to_string(),
                serde_json::json!("raidstore features"),
            ),
            ("encoder_id".to_string(), serde_json::json!(self.info.id)),
            ("camera".to_string(), serde_json::json!(self.info.camera)),
        ]);
        self.written.already += drop_done(&mut rows, &self.written_by_others) as u64;
        loop {
            let n: usize = rows.iter().map(|r| r.keys.len()).sum();
            if n == 0 {
                return Ok(());
            }
            let rb = features_batch(self.info, &rows)?;
            match self
                .store
                .append_claimed(FEATURES, &mut self.claim, vec![rb], meta.clone())
                .await?
            {
                Appended::Committed(v) => {
                    self.written.version = Some(v);
                    self.written.commits += 1;
                    self.written.encoded += n as u64;
                    return Ok(());
                }
                Appended::Stale(current) => {
                    // Read after the stale check, so it sees at least that commit.
                    self.claim.seen = current;
                    let ctx = self.store.session(SessionOptions::default()).await?;
                    self.written_by_others = featurised_steps(&ctx, self.info).await?;
                    let dropped = drop_done(&mut rows, &self.written_by_others);
                    tracing::debug!("features: another writer committed {dropped} of these frames");
                    self.written.already += dropped as u64;
                }
            }
        }
    }
}

/// Removes the rows whose (episode, step) is in `done`; returns how many.
fn drop_done(rows: &mut [Encoded], done: &HashSet<(String, i64)>) -> usize {
    let mut dropped = 0;
    for r in rows.iter_mut() {
        let dim = if r.keys.is_empty() {
            0
        } else {
            r.feats.len() / r.keys.len()
        };
        let (mut keys, mut feats) = (Vec::new(), Vec::new());
        for (k, f) in r.keys.drain(..).zip(r.feats.chunks(dim.max(1))) {
            if done.contains(&k) {
                dropped += 1;
            } else {
                keys.push(k);
                feats.extend_from_slice(f);
            }
        }
        r.keys = keys;
        r.feats = feats;
    }
    dropped
}

/// Refuses an encoded batch of the wrong size or with a non-finite value, naming
/// the first offending step.
fn check_output(info: &EncoderInfo, enc: &Encoded) -> Result<(), FeatureError> {
    if enc.feats.len() != enc.keys.len() * info.dim {
        return Err(FeatureError::Encoder {
            encoder: info.name.clone(),
            reason: format!(
                "returned {} values for {} frames, expected {} per frame",
                enc.feats.len(),
                enc.keys.len(),
                info.dim
            ),
        });
    }
    for (key, v) in enc.keys.iter().zip(enc.feats.chunks(info.dim)) {
        if let Some(j) = v.iter().position(|x| !x.is_finite()) {
            return Err(FeatureError::Frame {
                episode_id: key.0.clone(),
                step: key.1,
                field: format!("feat[{j}]"),
                reason: format!("encoder {} output {} (not finite)", info.name, v[j]),
            });
        }
    }
    Ok(())
}

/// The `features` rows of `rows`: one per (episode, step), tagged with the
/// encoder's id and camera.
fn features_batch(info: &EncoderInfo, rows: &[Encoded]) -> Result<RecordBatch, FeatureError> {
    let keys: Vec<&(String, i64)> = rows.iter().flat_map(|r| &r.keys).collect();
    let n = keys.len();
    let values: Vec<f32> = rows.iter().flat_map(|r| r.feats.iter().copied()).collect();
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    let feat = FixedSizeListArray::try_new(
        item,
        info.dim as i32,
        Arc::new(Float32Array::from(values)),
        None,
    )?;
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            keys.iter().map(|k| k.0.as_str()),
        )),
        Arc::new(Int64Array::from_iter_values(keys.iter().map(|k| k.1))),
        Arc::new(StringArray::from(vec![info.id.as_str(); n])),
        Arc::new(StringArray::from(vec![info.camera.as_str(); n])),
        Arc::new(feat),
    ];
    Ok(RecordBatch::try_new(
        features_schema(info.dim as i32),
        cols,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use deltalake::arrow::array::Array;

    fn info(dim: usize) -> EncoderInfo {
        EncoderInfo::new("tiny", "builtin", dim, "agentview", serde_json::json!({}))
    }

    fn key(ep: &str, step: i64) -> (String, i64) {
        (ep.to_string(), step)
    }

    /// Steps 0..n of episode `ep`, feature value `10 * step + j` in dim j.
    fn encoded(ep: &str, n: i64, dim: usize) -> Encoded {
        Encoded {
            keys: (0..n).map(|s| key(ep, s)).collect(),
            feats: (0..n)
                .flat_map(|s| (0..dim).map(move |j| (10 * s) as f32 + j as f32))
                .collect(),
        }
    }

    #[test]
    fn rows_another_writer_committed_are_dropped_with_their_features() {
        let mut rows = vec![encoded("a", 3, 2), encoded("b", 2, 2)];
        let done = HashSet::from([key("a", 1), key("b", 0), key("c", 0)]);
        assert_eq!(drop_done(&mut rows, &done), 2);
        assert_eq!(rows[0].keys, vec![key("a", 0), key("a", 2)]);
        assert_eq!(rows[0].feats, vec![0.0, 1.0, 20.0, 21.0]);
        assert_eq!(rows[1].keys, vec![key("b", 1)]);
        assert_eq!(rows[1].feats, vec![10.0, 11.0]);
        assert_eq!(drop_done(&mut rows, &done), 0, "nothing left to drop");
    }

    #[test]
    fn an_output_of_the_wrong_size_or_not_finite_is_refused_by_step() {
        assert!(check_output(&info(2), &encoded("a", 3, 2)).is_ok());
        let err = check_output(&info(3), &encoded("a", 3, 2))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("returned 6 values for 3 frames, expected 3"),
            "{err}"
        );
        let mut bad = encoded("a", 3, 2);
        bad.feats[3] = f32::NAN;
        let err = check_output(&info(2), &bad).unwrap_err().to_string();
        assert!(
            err.contains("episode a step 1, feat[1]") && err.contains("not finite"),
            "{err}"
        );
    }

    #[test]
    fn a_batch_has_one_row_per_step_tagged_with_the_encoder() {
        let rows = [encoded("a", 2, 3), encoded("b", 1, 3)];
        let info = info(3);
        let rb = features_batch(&info, &rows).unwrap();
        assert_eq!(rb.num_rows(), 3);
        assert_eq!(rb.schema(), features_schema(3));
        let ids = rb.column(0).as_any().downcast_ref::<StringArray>().unwrap();
        assert_eq!((ids.value(0), ids.value(2)), ("a", "b"));
        let enc = rb.column(2).as_any().downcast_ref::<StringArray>().unwrap();
        assert!((0..3).all(|i| enc.value(i) == info.id));
        let feat = rb.column(4);
        assert_eq!(feat.len(), 3);
        assert!(features_batch(&info, &[]).unwrap().num_rows() == 0);
    }
}
