//! raidstore's simulator stage: the bridge to the LIBERO simulator (a Python worker
//! process behind a length-prefixed binary protocol), and the scripted expert that
//! makes real simulator demonstrations on any machine.
#![warn(missing_docs)]

pub mod bddl;
pub mod env;
pub mod expert;
pub mod install;
pub mod protocol;
pub mod rollout;
pub mod worker;

pub use env::{Env, EnvError, Observation, ResetRequest, Timeouts, WorkerEnv};
pub use expert::{Extent, PickPlace};
pub use install::{WorkerKind, WorkerScripts};
pub use rollout::{expert_episode, Rollout};
pub use worker::{Worker, WorkerError, WorkerSpec};
