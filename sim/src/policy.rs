//! The policy at deployment: frame → the run's encoder → f_t; a world model
//! dreams f_{t+1}; the pinned bank retrieves the k nearest transitions by
//! cos(concat(f_t, f_{t+1})); the trained head predicts; the de-standardised
//! action is clipped to [−1, 1].
//!
//! Everything is loaded once into a [`PolicySource`] (verified against the
//! manifests); each worker thread makes its own [`DeployPolicy`] from it.

use crate::env::{Observation, ACTION_DIM};
use crate::error::PolicyError;
use crate::grpo::files::current_file;
use crate::record::sim_camera;
use crate::world::{Dreamer, WorldModel, WorldSource};
use raid_bank::retrieval::normalise;
use raid_bank::{load, load_ref, Bank, Index};
use raid_features::encoder::encode_frames;
use raid_features::registry::{registered, reload, Registered};
use raid_features::{Device, Encoder, Frame};
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::run_dir;
use raid_schemas::{short_id, RunManifest};
use raid_store::Store;
use raid_train::checkpoint::{Checkpoint, Tensors};
use raid_train::model::{similarities, NeighbourSlices, Policy, Retrieved};
use raid_train::run::files::CHECKPOINT;
use std::time::Instant;
use tch::nn::VarStore;

/// What every thread's policy is made from, loaded and verified once.
pub struct PolicySource {
    /// The run's manifest.
    pub run: RunManifest,
    /// The run's checkpoint.
    pub checkpoint: Checkpoint,
    /// sha256 of the checkpoint file (checked against the manifest).
    pub checkpoint_sha256: String,
    /// The bank retrieved from.
    pub bank: Bank,
    /// The bank's served keys.
    index: Index,
    /// The registered encoder.
    pub encoder: Registered,
    /// Where f_{t+1} comes from.
    pub world: WorldSource,
}

impl PolicySource {
    /// Loads run `run_id`, the bank `bank_ref` names (default: the one the run
    /// pinned), the run's encoder and the world model. Refuses a bank whose
    /// encoder or alignment is not the run's.
    pub async fn load(
        store: &Store,
        run_id: &str,
        bank_ref: Option<&str>,
        world: &WorldModel,
    ) -> Result<PolicySource, PolicyError> {
        let (run, checkpoint, checkpoint_sha256) = load_run(store, run_id).await?;
        let bank = match bank_ref {
            Some(r) => load_ref(store, r).await?,
            None => load(store, &run.bank.name, run.bank.id.as_str()).await?,
        };
        check_compatible(run_id, &checkpoint, &bank)?;
        let encoder = registered(store, &checkpoint.meta.encoder_id)
            .await?
            .ok_or_else(|| PolicyError::UnknownEncoder(checkpoint.meta.encoder_id.clone()))?;
        // One query a step: f16 keys halve the bytes scanned, and the rescoring
        // against the f32 keys keeps the neighbours exactly those of the f32 scan.
        let index = bank.payload.index()?.0.with_f16();
        let world = WorldSource::load(store, world, &bank, &checkpoint.meta.encoder_id).await?;
        Ok(PolicySource {
            run,
            checkpoint,
            checkpoint_sha256,
            bank,
            index,
            encoder,
            world,
        })
    }

    /// The simulator camera the encoder reads.
    pub fn camera(&self) -> &str {
        sim_camera(&self.encoder.info.camera)
    }

    /// A policy for one thread: its own encoder, head and world model.
    pub fn instantiate(&self) -> Result<DeployPolicy<'_>, PolicyError> {
        let (encoder, _) = reload(&self.encoder, Device::Cpu)?;
        let (vs, head) = self.checkpoint.policy(tch::Device::Cpu)?;
        let dreamer = self.world.dreamer(&self.encoder.info.camera)?;
        Ok(DeployPolicy {
            source: self,
            encoder,
            vs,
            head,
            dreamer,
            latencies_ms: Vec::new(),
            stages: StageTimes::default(),
        })
    }
}

/// Reads a finished run's manifest and checkpoint, checking the checkpoint's hash.
/// A GRPO run's checkpoint is the one of the generation its manifest lists.
async fn load_run(
    store: &Store,
    run_id: &str,
) -> Result<(RunManifest, Checkpoint, String), PolicyError> {
    let run = store
        .run_manifest(run_id)
        .await?
        .ok_or_else(|| PolicyError::NoRun(run_id.into()))?;
    let key = current_file(&run, CHECKPOINT).map_err(|source| PolicyError::Generation {
        run: run_id.into(),
        source,
    })?;
    let path = format!("{}/{key}", run_dir(run_id));
    let Some(bytes) = store.get_object(&path).await? else {
        return Err(PolicyError::MissingCheckpoint {
            run: run_id.into(),
            path,
        });
    };
    let sha = sha256_hex(&bytes);
    if run.files.get(&key) != Some(&sha) {
        return Err(PolicyError::CheckpointHash {
            run: run_id.into(),
            path,
            sha: short_id(&sha).to_string(),
            listed: run
                .files
                .get(&key)
                .map_or("nothing", |s| short_id(s))
                .into(),
        });
    }
    let checkpoint = Checkpoint::from_bytes(&bytes, &path)?;
    Ok((run, checkpoint, sha))
}

/// A run may use a bank only with the encoder and alignment it was trained on.
fn check_compatible(run_id: &str, ck: &Checkpoint, bank: &Bank) -> Result<(), PolicyError> {
    let m = &bank.manifest;
    let mismatch = |what, run_value: &str, bank_value: &str| PolicyError::Mismatch {
        run: run_id.into(),
        bank: m.id.to_string(),
        what,
        run_value: run_value.into(),
        bank_value: bank_value.into(),
    };
    if ck.meta.encoder_id != m.encoder_id.as_str() {
        return Err(mismatch(
            "encoders",
            &ck.meta.encoder_id,
            m.encoder_id.as_str(),
        ));
    }
    if ck.meta.alignment != m.alignment.to_string() {
        return Err(mismatch(
            "alignments",
            &ck.meta.alignment,
            &m.alignment.to_string(),
        ));
    }
    if ck.meta.feat_dim != m.payload.feat_dim {
        return Err(mismatch(
            "feature widths",
            &ck.meta.feat_dim.to_string(),
            &m.payload.feat_dim.to_string(),
        ));
    }
    Ok(())
}

/// The k neighbours retrieved for each of a number of steps, step after step: what
/// the head reads besides its input (one step's for [`HeadInput`], a rollout's for
/// [`crate::grpo::learner::Trajectory`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Neighbours {
    /// steps x k x 7 z-scored actions of the retrieved neighbours.
    pub actions: Vec<f32>,
    /// steps x k cosine similarities of the neighbours to the query (−1 where invalid).
    pub sims: Vec<f32>,
    /// steps x k validity flags (false: fewer than k rows could be retrieved).
    pub valid: Vec<bool>,
}

impl Neighbours {
    /// The neighbours as `Checkpoint::predict` and `Retrieved::from_slices` read them.
    pub fn slices(&self) -> NeighbourSlices<'_> {
        NeighbourSlices {
            actions: &self.actions,
            sims: &self.sims,
            valid: &self.valid,
        }
    }

    /// Appends `other`'s steps after these.
    pub fn extend(&mut self, other: &Neighbours) {
        self.actions.extend_from_slice(&other.actions);
        self.sims.extend_from_slice(&other.sims);
        self.valid.extend_from_slice(&other.valid);
    }
}

/// What the head reads at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadInput {
    /// The encoder's feature of the current frame.
    pub f_t: Vec<f32>,
    /// The world model's f_{t+1}.
    pub f_next: Vec<f32>,
    /// The k neighbours retrieved by cos(concat(f_t, f_{t+1})).
    pub nb: Neighbours,
}

/// Time spent in each stage of the policy, summed over calls.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Calls timed.
    pub calls: usize,
    /// Encoder (preprocessing included), seconds.
    pub encode: f64,
    /// World model, seconds.
    pub dream: f64,
    /// Retrieval from the bank, seconds.
    pub retrieve: f64,
    /// The head and the de-standardisation, seconds.
    pub head: f64,
}

/// One thread's policy.
pub struct DeployPolicy<'a> {
    source: &'a PolicySource,
    encoder: Box<dyn Encoder>,
    vs: VarStore,
    head: Policy,
    dreamer: Dreamer<'a>,
    latencies_ms: Vec<f64>,
    stages: StageTimes,
}

impl DeployPolicy<'_> {
    /// The action for `obs` (its encoder camera's frame), clipped to [−1, 1].
    pub fn act(&mut self, obs: &Observation) -> Result<[f64; ACTION_DIM], PolicyError> {
        let started = Instant::now();
        let input = self.head_input(obs)?;
        let head_started = Instant::now();
        let raw = self.source.checkpoint.predict(
            &self.head,
            &input.f_t,
            &input.f_next,
            input.nb.slices(),
        )?;
        self.stages.head += head_started.elapsed().as_secs_f64();
        self.stages.calls += 1;
        let mut action = [0f64; ACTION_DIM];
        for (a, r) in action.iter_mut().zip(&raw) {
            *a = f64::from(*r).clamp(-1.0, 1.0);
        }
        self.latencies_ms
            .push(started.elapsed().as_secs_f64() * 1e3);
        Ok(action)
    }

    /// Everything the head reads for `obs`: f_t (the encoder), f_{t+1} (the world
    /// model) and the k neighbours retrieved by cos(concat(f_t, f_{t+1})).
    pub fn head_input(&mut self, obs: &Observation) -> Result<HeadInput, PolicyError> {
        let started = Instant::now();
        let camera = self.source.camera();
        let frame = obs
            .frames
            .get(camera)
            .ok_or_else(|| PolicyError::MissingFrame {
                step: obs.step,
                camera: camera.into(),
            })?;
        let frame = Frame {
            pixels: &frame.pixels,
            height: frame.height,
            width: frame.width,
            bottom_up: true,
        };
        let f_t = encode_frames(self.encoder.as_mut(), &[frame])?;
        let encoded = Instant::now();
        let f_next = self.dreamer.dream(&f_t, &frame)?;
        let dreamed = Instant::now();
        let mut key = [f_t.as_slice(), f_next.as_slice()].concat();
        normalise(&mut key);
        let k = self.source.checkpoint.meta.config.k;
        let nb = self.source.index.search_on(&key, &[], k, 1);
        let st = &mut self.stages;
        st.encode += (encoded - started).as_secs_f64();
        st.dream += (dreamed - encoded).as_secs_f64();
        st.retrieve += dreamed.elapsed().as_secs_f64();
        Ok(HeadInput {
            f_t,
            f_next,
            nb: Neighbours {
                sims: similarities(&nb.scores, &nb.valid),
                actions: nb.actions,
                valid: nb.valid,
            },
        })
    }

    /// The head's z-scored output (the mean of the GRPO policy) for `input`.
    pub fn mean_z(&self, input: &HeadInput) -> Vec<f32> {
        let x: Vec<f32> = [input.f_t.as_slice(), input.f_next.as_slice()].concat();
        let k = self.source.checkpoint.meta.config.k;
        let nb = Retrieved::from_slices(k, input.nb.slices(), tch::Device::Cpu);
        let z = tch::no_grad(|| {
            self.head.forward(
                &tch::Tensor::from_slice(&x).reshape([1, x.len() as i64]),
                &nb,
                false,
            )
        });
        Vec::<f32>::try_from(z.flatten(0, -1)).expect("7 values")
    }

    /// Replaces the head's weights (GRPO: the learner's, before each group).
    pub fn set_head_weights(&mut self, weights: &Tensors) {
        tch::no_grad(|| {
            for (name, var) in self.vs.variables() {
                if let Some((shape, v)) = weights.get(&name) {
                    let shape: Vec<i64> = shape.iter().map(|d| *d as i64).collect();
                    var.shallow_clone()
                        .copy_(&tch::Tensor::from_slice(v).reshape(shape));
                }
            }
        });
    }

    /// The action statistics that undo the z-scoring (mean, std).
    pub fn action_stats(&self) -> (&[f32], &[f32]) {
        self.source.checkpoint.action_stats()
    }

    /// The simulator camera the policy reads.
    pub fn camera(&self) -> &str {
        self.source.camera()
    }

    /// Time per stage over every `act` so far.
    pub fn stage_times(&self) -> StageTimes {
        self.stages
    }

    /// Latency of every `act` so far, in milliseconds.
    pub fn latencies_ms(&self) -> &[f64] {
        &self.latencies_ms
    }
}
