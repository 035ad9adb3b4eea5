//! Benchmark (not a test): exact cosine top-k of raid-bank's `Index` on random
//! unit vectors, the same ones `benches/retrieval_faiss.py` gives FAISS.
//!
//! Writes N keys and M queries (d dims, seeded, unit rows) as raw little-endian
//! f32 to DIR/keys.f32 and DIR/queries.f32, then times: one batched search of all
//! M queries, and S single-query searches, with f32 keys and with f16 keys.
//! Prints one JSON line per mode, and DIR/ours_top.i64 (batched top-k rows) for
//! the agreement check.
//!
//! Usage: `retrieval_bench DIR N M S [D] [K]`

use raid_bank::retrieval::normalise;
use raid_bank::Index;
use rand::{Rng, SeedableRng};
use std::io::Write;
use std::time::Instant;

fn unit_rows(n: usize, d: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut v: Vec<f32> = (0..n * d).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    for r in v.chunks_mut(d) {
        normalise(r);
    }
    v
}

fn write_f32(path: &std::path::Path, v: &[f32]) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    for x in v {
        f.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 5 {
        return Err("usage: retrieval_bench DIR N M S [D] [K]".into());
    }
    let dir = std::path::PathBuf::from(&a[1]);
    let (n, m, singles): (usize, usize, usize) = (a[2].parse()?, a[3].parse()?, a[4].parse()?);
    let d: usize = a.get(5).map_or(Ok(768), |s| s.parse())?;
    let k: usize = a.get(6).map_or(Ok(3), |s| s.parse())?;
    std::fs::create_dir_all(&dir)?;
    let keys = unit_rows(n, d, 1);
    let queries = unit_rows(m, d, 2);
    write_f32(&dir.join("keys.f32"), &keys)?;
    write_f32(&dir.join("queries.f32"), &queries)?;
    let episode: Vec<u32> = (0..n as u32).collect();
    let index = Index::new(d, keys, episode, vec![0; n], vec![0.0; n * 7])?;
    let gflop = |count: usize, secs: f64| 2.0 * n as f64 * d as f64 * count as f64 / secs / 1e9;

    for (mode, idx) in [("f32", index.clone()), ("f16", index.with_f16())] {
        if mode == "f32" {
            // Warm-up, then one timed batched search.
            idx.search(&queries[..d * m.min(64)], &[], k);
            let t = Instant::now();
            let got = idx.search(&queries, &[], k);
            let s = t.elapsed().as_secs_f64();
            println!(
                "{{\"impl\": \"raidstore\", \"mode\": \"batched\", \"keys\": \"f32\", \"n\": {n}, \"d\": {d}, \"m\": {m}, \"k\": {k}, \"seconds\": {s:.4}, \"qps\": {:.1}, \"gflops\": {:.1}}}",
                m as f64 / s,
                gflop(m, s)
            );
            let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("ours_top.i64"))?);
            for r in &got.rows {
                f.write_all(&r.to_le_bytes())?;
            }
        }
        let q1 = &queries[..d];
        idx.search(q1, &[], k);
        let t = Instant::now();
        for i in 0..singles {
            let q = &queries[(i % m) * d..(i % m + 1) * d];
            std::hint::black_box(idx.search(q, &[], k));
        }
        let s = t.elapsed().as_secs_f64();
        println!(
            "{{\"impl\": \"raidstore\", \"mode\": \"single\", \"keys\": \"{mode}\", \"n\": {n}, \"d\": {d}, \"queries\": {singles}, \"k\": {k}, \"ms_per_query\": {:.3}, \"gflops\": {:.1}}}",
            s * 1e3 / singles as f64,
            gflop(singles, s)
        );
    }
    Ok(())
}
