//! The end-to-end tests: each module drives the built binary the way a user does.
//! They are one test binary, not one per file, so the stack (DataFusion, libtorch,
//! ONNX Runtime) is linked once rather than once per file.

mod common;

mod bad_input;
mod banks;
mod cli_output;
mod cluster;
mod concurrent_writers;
mod deploy;
mod effnet_lite0;
mod export_lerobot;
mod external_readers;
mod features;
mod gr1_export;
mod ingest_lerobot;
mod ingest_libero;
mod ingest_mcap;
mod previous_store;
mod rebuild;
mod refusals;
mod s3_store;
mod seen_init_states;
mod serve;
mod shards;
mod sim;
mod sql_limits;
mod synthetic;
mod train;
