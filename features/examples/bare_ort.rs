//! Benchmark peer (not a test): the bare ONNX Runtime session on pre-decoded
//! tensors — the ceiling `raidstore features` is measured against.
//!
//! Loads the model of an encoder spec into a default CPU session (as
//! `raidstore features` does), builds `FRAMES` input images of the spec's size
//! in memory up front, and times only `session.run` over batches of `BATCH`.
//! Prints one JSON line: `{"frames": .., "batch": .., "seconds": .., "frames_per_s": ..}`.
//!
//! Usage: `cargo run --release -p raid-features --example bare_ort -- SPEC FRAMES BATCH`

use ort::session::Session;
use ort::value::TensorRef;
use raid_features::runtime::environment;
use raid_features::spec::{EncoderSpec, Layout};
use rand::{Rng, SeedableRng};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, spec, frames, batch] = &args[..] else {
        return Err("usage: bare_ort SPEC FRAMES BATCH".into());
    };
    let spec = EncoderSpec::load(std::path::Path::new(spec))?;
    let frames: usize = frames.parse()?;
    let batch: usize = batch.parse()?;
    let [h, w] = spec.resize.size;
    let per_frame = 3 * h * w;

    let mut session = Session::builder(environment()?)?.commit_from_file(&spec.model)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let data: Vec<f32> = (0..frames * per_frame)
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();

    let started = Instant::now();
    let mut sink = 0.0f32;
    for chunk in data.chunks(batch * per_frame) {
        let n = chunk.len() / per_frame;
        let shape = match spec.layout {
            Layout::Nchw => vec![n as i64, 3, h as i64, w as i64],
            Layout::Nhwc => vec![n as i64, h as i64, w as i64, 3],
        };
        let input = TensorRef::from_array_view((shape, chunk))?;
        let outputs = session.run(ort::inputs![spec.input.as_str() => input])?;
        let out = outputs.get(&spec.output).ok_or("no such output")?;
        let (_, out) = out.try_extract_tensor::<f32>()?;
        sink += out[0];
    }
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "{{\"frames\": {frames}, \"batch\": {batch}, \"seconds\": {seconds:.4}, \"frames_per_s\": {:.2}, \"checksum\": {sink}}}",
        frames as f64 / seconds
    );
    Ok(())
}
