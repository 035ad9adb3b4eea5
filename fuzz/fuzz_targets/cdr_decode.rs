//! Fuzz the schema-driven CDR decoder against a JointState schema: any payload
//! gives a value or an error, never a panic. Run with `cargo fuzz run cdr_decode`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use raid_ingest::{cdr, ros2msg};

const SCHEMA: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n\
=====\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";

fuzz_target!(|data: &[u8]| {
    let schema = ros2msg::parse("sensor_msgs/msg/JointState", SCHEMA).expect("valid schema");
    let _ = cdr::decode(&schema, data);
});
