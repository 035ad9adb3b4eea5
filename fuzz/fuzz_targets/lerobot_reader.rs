//! Fuzz the LeRobot reader end to end: a copy of the v3.0 image fixture with one of
//! its files (chosen by the first byte: info.json, tasks, episodes or data) replaced
//! by the rest of the input gives its identity's files and episodes, or an error,
//! never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use raid_ingest::{LerobotReader, SourceReader};
use std::path::Path;

const FILES: &[&str] = &[
    "meta/info.json",
    "meta/tasks.parquet",
    "meta/episodes/chunk-000/file-000.parquet",
    "data/chunk-000/file-000.parquet",
];

/// Copies the directory `from` to `to`.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("make dir");
    for entry in std::fs::read_dir(from).expect("read fixture") {
        let p = entry.expect("entry").path();
        let dest = to.join(p.file_name().expect("name"));
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).expect("copy");
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/lerobot/v3_image");
    let dir = tempfile::tempdir().expect("temp dir");
    let root = dir.path().join("ds");
    copy_dir(&fixture, &root);
    std::fs::write(root.join(FILES[which as usize % FILES.len()]), rest).expect("write input");
    let reader = LerobotReader::default();
    let _ = reader.source_files(&root);
    let _ = reader.read(&root, None);
});
