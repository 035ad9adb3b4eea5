//! raidstore's bank stage: memory-bank snapshots — deterministic selection and
//! episode-level split, train-split statistics, a payload in Arrow IPC segments
//! shared between snapshots (a new snapshot writes only its new episodes), a manifest
//! whose id hashes the content, crash-safe publishing, append-only tags,
//! references, verification, gc — and exact cosine top-k retrieval over the keys.
#![warn(missing_docs)]

pub mod admin;
pub mod build;
mod columns;
pub mod error;
pub mod kernels;
pub mod load;
pub mod payload;
pub mod publish;
pub mod query;
pub mod refs;
pub mod retrieval;
pub mod segment;
pub mod selection;
pub mod show;
pub mod topk;

pub use build::{build_bank, BuildReport};
pub use error::{BankError, IndexError, PrefixError, SelectionError};
pub use load::{load, load_ref, Bank};
pub use payload::Payload;
pub use publish::{move_tag, LATEST};
pub use refs::{resolve, Resolved};
pub use retrieval::{Exclude, Index, Neighbours};
pub use show::describe;
