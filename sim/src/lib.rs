//! raidstore's simulator stage: the bridge to the LIBERO simulator (a Python worker
//! process behind a length-prefixed binary protocol), and the scripted expert that
//! makes real simulator demonstrations on any machine.
#![warn(missing_docs)]

pub mod bank_episodes;
pub mod bddl;
pub mod collect;
pub mod env;
pub mod error;
pub mod eval;
pub mod expert;
pub mod figures;
pub mod grpo;
pub mod indices;
pub mod ingest;
pub mod install;
pub mod policy;
pub mod pool;
pub mod progress;
pub mod protocol;
pub mod record;
pub mod render;
pub mod rollout;
pub mod seen;
pub mod timing;
pub mod worker;
pub mod world;

pub use env::{Env, EnvError, Observation, ResetRequest, Timeouts, WorkerEnv};
pub use expert::{Extent, PickPlace};
pub use install::{WorkerKind, WorkerScripts};
pub use rollout::{expert_episode, Rollout};
pub use worker::{Worker, WorkerError, WorkerSpec};
