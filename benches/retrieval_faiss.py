"""FAISS IndexFlatIP (faiss-cpu) on the vectors `retrieval_bench` wrote: the peer a
user would otherwise pick for exact inner-product top-k.

Times one batched search of all M queries (FAISS's default threads: every core,
BLAS SGEMM for batches), and S single-query searches with one thread (FAISS's
single-query path), on the same keys and queries. Prints JSON lines, and the
agreement of FAISS's top-k rows with ours_top.i64 (same rows, ties aside).

Usage: retrieval_faiss.py DIR N M S [D] [K]
"""
import json
import os
import sys
import time

import faiss
import numpy as np


def main():
    d_ = sys.argv[1]
    n, m, singles = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    d = int(sys.argv[5]) if len(sys.argv) > 5 else 768
    k = int(sys.argv[6]) if len(sys.argv) > 6 else 3
    keys = np.fromfile(os.path.join(d_, "keys.f32"), dtype="<f4").reshape(n, d)
    queries = np.fromfile(os.path.join(d_, "queries.f32"), dtype="<f4").reshape(m, d)
    index = faiss.IndexFlatIP(d)
    index.add(keys)
    threads = faiss.omp_get_max_threads()
    gflop = lambda count, s: 2.0 * n * d * count / s / 1e9
    index.search(queries[:64], k)
    t = time.perf_counter()
    _, rows = index.search(queries, k)
    s = time.perf_counter() - t
    print(json.dumps({"impl": "faiss", "mode": "batched", "threads": threads, "n": n, "d": d, "m": m, "k": k,
                      "seconds": round(s, 4), "qps": round(m / s, 1), "gflops": round(gflop(m, s), 1)}))
    ours = np.fromfile(os.path.join(d_, "ours_top.i64"), dtype="<i8").reshape(m, k)
    print(json.dumps({"agreement_top1": float((ours[:, 0] == rows[:, 0]).mean()),
                      "agreement_topk_sets": float(np.mean([set(a) == set(b) for a, b in zip(ours, rows)]))}))
    faiss.omp_set_num_threads(1)
    index.search(queries[:1], k)
    t = time.perf_counter()
    for i in range(singles):
        index.search(queries[i % m:i % m + 1], k)
    s = time.perf_counter() - t
    print(json.dumps({"impl": "faiss", "mode": "single", "threads": 1, "n": n, "d": d, "queries": singles, "k": k,
                      "ms_per_query": round(s * 1e3 / singles, 3), "gflops": round(gflop(singles, s), 1)}))


if __name__ == "__main__":
    main()
