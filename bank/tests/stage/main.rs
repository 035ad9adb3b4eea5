//! raid-bank's library-level tests, as one test binary: the stage API on a
//! synthetic store, and banks and runs written by an earlier raidstore.

mod previous_store;
mod stage_api;
