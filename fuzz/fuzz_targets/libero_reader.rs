//! Fuzz the LIBERO HDF5 reader: any bytes must give episodes or an error, never a
//! panic. Run with `cargo fuzz run libero_reader` (seed the corpus with the fixture).
#![no_main]

use libfuzzer_sys::fuzz_target;
use raid_ingest::{LiberoReader, SourceReader};

fuzz_target!(|data: &[u8]| {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("fuzz_demo.hdf5");
    std::fs::write(&path, data).expect("write input");
    let _ = LiberoReader.read(&path, None);
});
