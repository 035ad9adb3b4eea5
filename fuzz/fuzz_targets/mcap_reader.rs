//! Fuzz the MCAP reader end to end (summary, chunk stream, decoding, resampling):
//! any bytes give episodes or an error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use raid_ingest::{McapReader, SourceReader, TopicMapping};

fuzz_target!(|data: &[u8]| {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("fuzz.mcap");
    std::fs::write(&path, data).expect("write input");
    let mapping = TopicMapping {
        image_topic: Some("/agentview/image".into()),
        action_topic: Some("/action".into()),
        ..Default::default()
    };
    let _ = McapReader::new(mapping)
        .expect("valid mapping")
        .read(&path, None);
});
