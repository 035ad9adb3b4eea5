//! Exact cosine top-k over a bank's served keys.
//!
//! Keys are unit vectors, so cosine is the dot product. Batches of queries are
//! scored a tile at a time with SGEMM (`matrixmultiply`: runtime-detected AVX2/FMA
//! kernels) and each tile is folded straight into per-query top-k lists, so the
//! full score matrix never exists. Threads split the queries (large batches) or
//! the keys (a few queries). Exclusions (the query's own episode, optionally its
//! task) are applied during selection; when fewer than k rows are left, the
//! missing neighbours are marked invalid.
//!
//! With f16 key storage ([`Index::with_f16`]) single queries read half the bytes;
//! results stay exact: candidates are kept within a proven bound of the f16 k-th
//! score (f16 rounding moves a unit key's dot product by at most 2^-11 |q|) and
//! rescored against the f32 keys.

use crate::error::IndexError;
use crate::kernels::{dots_f16, dots_f32, scores_block};
use crate::topk::{TopK, EMPTY};
use half::f16;
use raid_schemas::schema::ACTION_DIM;

const A: usize = ACTION_DIM as usize;
/// Queries per SGEMM tile.
const QUERY_BLOCK: usize = 1024;
/// Keys per SGEMM tile.
const KEY_BLOCK: usize = 512;
/// Below this many queries, threads split the keys instead of the queries.
const FEW_QUERIES: usize = 16;

/// What a query must not retrieve.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Exclude {
    /// Episode code (see [`Index::episode_code`]) whose rows are skipped.
    pub episode: Option<u32>,
    /// Task whose rows are skipped.
    pub task: Option<i64>,
}

/// The k nearest rows of each of m queries, best first.
#[derive(Debug, Clone, PartialEq)]
pub struct Neighbours {
    /// Queries.
    pub m: usize,
    /// Neighbours per query.
    pub k: usize,
    /// m * k index rows (`-1`: no neighbour left).
    pub rows: Vec<i64>,
    /// m * k cosine scores (`-inf` where invalid).
    pub scores: Vec<f32>,
    /// m * k validity mask.
    pub valid: Vec<bool>,
    /// m * k * 7 normalised actions of the neighbours (zeros where invalid).
    pub actions: Vec<f32>,
}

/// The served keys of a bank, with what exclusion and the prior need per row.
#[derive(Debug, Clone)]
pub struct Index {
    dim: usize,
    keys: Vec<f32>,
    keys_f16: Option<Vec<f16>>,
    episode: Vec<u32>,
    task: Vec<i64>,
    actions: Vec<f32>,
}

impl Index {
    /// An index over `keys` (n x dim, unit rows) with each row's episode code,
    /// task and normalised action (n x 7).
    pub fn new(
        dim: usize,
        keys: Vec<f32>,
        episode: Vec<u32>,
        task: Vec<i64>,
        actions: Vec<f32>,
    ) -> Result<Self, IndexError> {
        let n = episode.len();
        if dim == 0 || keys.len() != n * dim || task.len() != n || actions.len() != n * A {
            return Err(IndexError::Shape {
                keys: keys.len(),
                rows: n,
                tasks: task.len(),
                actions: actions.len(),
                dim,
            });
        }
        if n >= EMPTY as usize {
            return Err(IndexError::TooManyRows {
                rows: n,
                max: EMPTY - 1,
            });
        }
        Ok(Index {
            dim,
            keys,
            keys_f16: None,
            episode,
            task,
            actions,
        })
    }

    /// Also keeps an f16 copy of the keys, used for small query batches.
    pub fn with_f16(mut self) -> Self {
        self.keys_f16 = Some(self.keys.iter().map(|v| f16::from_f32(*v)).collect());
        self
    }

    /// Rows in the index.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// Whether the index has no rows.
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// Key width.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Key of row `r`.
    pub fn key(&self, r: usize) -> &[f32] {
        &self.keys[r * self.dim..(r + 1) * self.dim]
    }

    /// Episode code of row `r`.
    pub fn episode_code(&self, r: usize) -> u32 {
        self.episode[r]
    }

    #[inline]
    fn excluded(&self, ex: &Exclude, r: usize) -> bool {
        ex.episode == Some(self.episode[r]) || ex.task == Some(self.task[r])
    }

    /// The `k` nearest rows of each query (`queries`: m x dim, row-major; need not
    /// be normalised — ranking is the same) with per-query exclusions
    /// (`exclude.len()` is m, or 0 for none).
    pub fn search(&self, queries: &[f32], exclude: &[Exclude], k: usize) -> Neighbours {
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(8);
        self.search_on(queries, exclude, k, threads)
    }

    /// [`Index::search`] on at most `threads` threads; with 1, on the calling
    /// thread (a policy querying once per step, where a spawn costs more than the scan).
    pub fn search_on(
        &self,
        queries: &[f32],
        exclude: &[Exclude],
        k: usize,
        threads: usize,
    ) -> Neighbours {
        let m = queries.len() / self.dim;
        assert_eq!(queries.len(), m * self.dim, "queries must be m x dim");
        assert!(
            exclude.is_empty() || exclude.len() == m,
            "one exclusion per query"
        );
        let none = vec![Exclude::default(); if exclude.is_empty() { m } else { 0 }];
        let exclude = if exclude.is_empty() {
            &none[..]
        } else {
            exclude
        };
        let k = k.max(1);
        let threads = threads.max(1);
        let top = if threads == 1 && m < FEW_QUERIES {
            // SGEMM pads one query to a full panel and packs every key per call:
            // one query on a 6807-key bank took 45 ms that way, 4 ms through the dot kernel.
            self.scan_range(queries, exclude, k, 0, self.len())
        } else if threads == 1 {
            self.gemm_range(queries, exclude, k)
        } else if m >= FEW_QUERIES {
            self.search_many(queries, exclude, k, threads)
        } else {
            self.search_few(queries, exclude, k, threads)
        };
        self.finish(top, m, k)
    }

    /// Threads split the queries; each scores tiles with SGEMM.
    fn search_many(&self, queries: &[f32], exclude: &[Exclude], k: usize, threads: usize) -> TopK {
        let m = queries.len() / self.dim;
        let per = m.div_ceil(threads).max(1);
        let parts: Vec<TopK> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..m)
                .step_by(per)
                .map(|q0| {
                    let q1 = (q0 + per).min(m);
                    s.spawn(move || {
                        self.gemm_range(&queries[q0 * self.dim..q1 * self.dim], &exclude[q0..q1], k)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("search thread"))
                .collect()
        });
        let mut top = TopK::new(0, k);
        for p in parts {
            top.scores.extend(p.scores);
            top.rows.extend(p.rows);
        }
        top
    }

    fn gemm_range(&self, queries: &[f32], exclude: &[Exclude], k: usize) -> TopK {
        let (dim, n) = (self.dim, self.len());
        let m = queries.len() / dim;
        let mut top = TopK::new(m, k);
        let mut tile = vec![0f32; QUERY_BLOCK.min(m) * KEY_BLOCK.min(n.max(1))];
        for q0 in (0..m).step_by(QUERY_BLOCK) {
            let qb = QUERY_BLOCK.min(m - q0);
            for k0 in (0..n).step_by(KEY_BLOCK) {
                let kb = KEY_BLOCK.min(n - k0);
                scores_block(
                    &queries[q0 * dim..],
                    qb,
                    &self.keys[k0 * dim..],
                    kb,
                    dim,
                    &mut tile,
                );
                for qi in 0..qb {
                    let q = q0 + qi;
                    let row = &tile[qi * kb..(qi + 1) * kb];
                    let mut thr = top.threshold(q);
                    for (j, &s) in row.iter().enumerate() {
                        if s > thr && !self.excluded(&exclude[q], k0 + j) {
                            top.insert(q, s, (k0 + j) as u32);
                            thr = top.threshold(q);
                        }
                    }
                }
            }
        }
        top
    }

    /// Threads split the keys; each scans its range for every query.
    fn search_few(&self, queries: &[f32], exclude: &[Exclude], k: usize, threads: usize) -> TopK {
        let n = self.len();
        let per = n.div_ceil(threads).max(1);
        let parts: Vec<TopK> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..n.max(1))
                .step_by(per)
                .map(|r0| {
                    let r1 = (r0 + per).min(n);
                    s.spawn(move || self.scan_range(queries, exclude, k, r0, r1))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("search thread"))
                .collect()
        });
        let mut parts = parts.into_iter();
        let mut top = parts.next().expect("one part");
        for p in parts {
            top.merge(&p);
        }
        top
    }

    fn scan_range(
        &self,
        queries: &[f32],
        exclude: &[Exclude],
        k: usize,
        r0: usize,
        r1: usize,
    ) -> TopK {
        let dim = self.dim;
        let m = queries.len() / dim;
        let mut top = TopK::new(m, k);
        let mut buf = vec![0f32; KEY_BLOCK];
        for (q, query) in queries.chunks_exact(dim).enumerate() {
            let ex = &exclude[q];
            match &self.keys_f16 {
                None => {
                    for c0 in (r0..r1).step_by(KEY_BLOCK) {
                        let c1 = (c0 + KEY_BLOCK).min(r1);
                        let out = &mut buf[..c1 - c0];
                        dots_f32(query, &self.keys[c0 * dim..c1 * dim], out);
                        let mut thr = top.threshold(q);
                        for (j, &s) in out.iter().enumerate() {
                            if s > thr && !self.excluded(ex, c0 + j) {
                                top.insert(q, s, (c0 + j) as u32);
                                thr = top.threshold(q);
                            }
                        }
                    }
                }
                Some(h) => self.scan_f16(query, ex, q, h, r0, r1, &mut top, &mut buf),
            }
        }
        top
    }

    /// f16 scan with exact rescoring (see the module docs for the bound).
    #[allow(clippy::too_many_arguments)]
    fn scan_f16(
        &self,
        query: &[f32],
        ex: &Exclude,
        q: usize,
        h: &[f16],
        r0: usize,
        r1: usize,
        top: &mut TopK,
        buf: &mut [f32],
    ) {
        let dim = self.dim;
        let norm = query
            .iter()
            .map(|v| (*v as f64) * (*v as f64))
            .sum::<f64>()
            .sqrt() as f32;
        // f16 rounding (2^-11 relative, 2^-25 absolute below the normal range) and
        // f32 accumulation in both scores, counted twice (candidate and threshold).
        let eps = norm
            * (2f32.powi(-11) + (dim as f32).sqrt() * 2f32.powi(-25) + dim as f32 * 2f32.powi(-23));
        let margin = 2.0 * eps;
        let mut approx = TopK::new(1, top.k());
        let mut candidates: Vec<(u32, f32)> = Vec::new();
        for c0 in (r0..r1).step_by(KEY_BLOCK) {
            let c1 = (c0 + KEY_BLOCK).min(r1);
            let out = &mut buf[..c1 - c0];
            dots_f16(query, &h[c0 * dim..c1 * dim], out);
            let mut thr = approx.threshold(0);
            for (j, &s) in out.iter().enumerate() {
                if s > thr - margin && !self.excluded(ex, c0 + j) {
                    candidates.push(((c0 + j) as u32, s));
                    if s > thr {
                        approx.insert(0, s, (c0 + j) as u32);
                        thr = approx.threshold(0);
                    }
                }
            }
            // Keep the candidate list short: drop those now provably out.
            if candidates.len() > 4096 {
                candidates.retain(|(_, s)| *s > thr - margin);
            }
        }
        let thr = approx.threshold(0);
        let mut exact = [0f32];
        for (r, s) in candidates {
            if s > thr - margin {
                let r = r as usize;
                dots_f32(query, &self.keys[r * dim..(r + 1) * dim], &mut exact);
                if exact[0] > top.threshold(q) {
                    top.insert(q, exact[0], r as u32);
                }
            }
        }
    }

    fn finish(&self, top: TopK, m: usize, k: usize) -> Neighbours {
        let mut actions = vec![0f32; m * k * A];
        let mut rows = Vec::with_capacity(m * k);
        let mut valid = Vec::with_capacity(m * k);
        for (i, (&r, &s)) in top.rows.iter().zip(&top.scores).enumerate() {
            let ok = r != EMPTY && s.is_finite();
            valid.push(ok);
            rows.push(if ok { r as i64 } else { -1 });
            if ok {
                let r = r as usize;
                actions[i * A..(i + 1) * A].copy_from_slice(&self.actions[r * A..(r + 1) * A]);
            }
        }
        let scores = top
            .scores
            .iter()
            .zip(&valid)
            .map(|(s, ok)| if *ok { *s } else { f32::NEG_INFINITY })
            .collect();
        Neighbours {
            m,
            k,
            rows,
            scores,
            valid,
            actions,
        }
    }
}

/// L2-normalises `v` in place (f64 accumulation); a zero vector stays zero.
pub fn normalise(v: &mut [f32]) {
    let n = v
        .iter()
        .map(|x| (*x as f64) * (*x as f64))
        .sum::<f64>()
        .sqrt();
    if n > 0.0 {
        for x in v.iter_mut() {
            *x = (*x as f64 / n) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};

    fn random_index(n: usize, dim: usize, episodes: u32, seed: u64) -> (Index, Vec<f32>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut keys: Vec<f32> = (0..n * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        for k in keys.chunks_mut(dim) {
            normalise(k);
        }
        let episode: Vec<u32> = (0..n)
            .map(|r| (r as u32 * episodes) / n.max(1) as u32)
            .collect();
        let task: Vec<i64> = episode.iter().map(|e| (*e % 3) as i64).collect();
        let actions: Vec<f32> = (0..n * A).map(|i| i as f32).collect();
        (
            Index::new(dim, keys.clone(), episode, task, actions).unwrap(),
            keys,
        )
    }

    /// Brute force in f64: the k best rows not excluded, ties broken by row.
    fn reference(
        keys: &[f32],
        index: &Index,
        q: &[f32],
        ex: &Exclude,
        k: usize,
    ) -> Vec<(usize, f64)> {
        let dim = q.len();
        let mut all: Vec<(usize, f64)> = keys
            .chunks(dim)
            .enumerate()
            .filter(|(r, _)| !index.excluded(ex, *r))
            .map(|(r, key)| {
                (
                    r,
                    key.iter().zip(q).map(|(a, b)| *a as f64 * *b as f64).sum(),
                )
            })
            .collect();
        all.sort_by(|a, b| b.1.partial_cmp(&a.1).unwrap().then(a.0.cmp(&b.0)));
        all.truncate(k);
        all
    }

    fn check(
        index: &Index,
        keys: &[f32],
        queries: &[f32],
        ex: &[Exclude],
        k: usize,
        threads: usize,
    ) -> Result<(), TestCaseError> {
        let dim = index.dim();
        let got = index.search_on(queries, ex, k, threads);
        for (qi, q) in queries.chunks(dim).enumerate() {
            let want = reference(keys, index, q, &ex[qi], k);
            for j in 0..k {
                let i = qi * k + j;
                match want.get(j) {
                    None => {
                        prop_assert!(!got.valid[i] && got.rows[i] == -1);
                        prop_assert!(got.actions[i * A..(i + 1) * A].iter().all(|a| *a == 0.0));
                    }
                    Some((r, s)) => {
                        prop_assert!(got.valid[i]);
                        let gr = got.rows[i] as usize;
                        prop_assert!(!index.excluded(&ex[qi], gr), "excluded row {} returned", gr);
                        // Same row, or a near-tie (f32 vs f64 rounding).
                        prop_assert!(
                            gr == *r || (got.scores[i] as f64 - s).abs() < 1e-5,
                            "query {} rank {}: row {} ({}) vs {} ({})",
                            qi,
                            j,
                            gr,
                            got.scores[i],
                            r,
                            s
                        );
                        prop_assert!((got.scores[i] as f64 - s).abs() < 1e-5);
                        prop_assert_eq!(
                            &got.actions[i * A..(i + 1) * A],
                            &index.actions[gr * A..(gr + 1) * A]
                        );
                    }
                }
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Batched and single queries, f32 and f16 storage, with and without
        /// exclusions, equal the f64 brute force; fewer than k rows left gives an
        /// invalid tail.
        #[test]
        fn search_equals_brute_force(n in 1usize..3000, dim in 1usize..80, m in 1usize..40, k in 1usize..6,
                                     episodes in 1u32..6, seed: u64, f16: bool, exclude_task: bool) {
            let (index, keys) = random_index(n, dim, episodes, seed);
            let index = if f16 { index.with_f16() } else { index };
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 1);
            let queries: Vec<f32> = (0..m * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let ex: Vec<Exclude> = (0..m)
                .map(|q| Exclude {
                    episode: (q % 2 == 0).then_some(q as u32 % episodes),
                    task: (exclude_task && q % 3 == 0).then_some((q % 3) as i64),
                })
                .collect();
            // Every path: threads split the queries or the keys, or one thread
            // runs SGEMM tiles or (few queries) the dot kernel.
            for threads in [2, 1] {
                check(&index, &keys, &queries, &ex, k, threads)?;
                check(&index, &keys, &queries[..dim], &ex[..1], k, threads)?;
            }
        }
    }

    #[test]
    fn a_query_never_retrieves_its_own_episode() {
        let (index, keys) = random_index(500, 16, 5, 7);
        // Each row's own key as the query: without exclusion it finds itself first.
        let q = &keys[..16];
        let free = index.search(q, &[], 3);
        assert_eq!(free.rows[0], 0);
        assert!((free.scores[0] - 1.0).abs() < 1e-5);
        let ex = Exclude {
            episode: Some(index.episode_code(0)),
            task: None,
        };
        let got = index.search(q, &[ex], 3);
        assert!(got
            .rows
            .iter()
            .all(|r| index.episode_code(*r as usize) != index.episode_code(0)));
        // Excluding every episode leaves nothing valid.
        let (one, _) = random_index(10, 4, 1, 1);
        let got = one.search(
            &[1.0, 0.0, 0.0, 0.0],
            &[Exclude {
                episode: Some(0),
                task: None,
            }],
            3,
        );
        assert_eq!(got.valid, vec![false; 3]);
    }
}
