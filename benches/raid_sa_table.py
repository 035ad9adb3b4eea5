"""Tables of benches/raid_sa.sh.

usage:
  raid_sa_table.py --short COLLECT_TXT            tasks with fewer than 10 solved demos, as TASK:MISSING
  raid_sa_table.py --offline K3_SWEEP_JSON SA_K_SWEEP_JSON
                                                  the honest N-sweep: mean ± sd over seeds per model,
                                                  raid-sa at its best k, both protocols
  raid_sa_table.py --closed-loop-runs K3 SA_K     shell assignments of the seed-42 runs (honest N = 100)
  raid_sa_table.py --closed-loop OUT_DIR          success per task with Wilson 95% intervals
"""
import json, pathlib, re, statistics, sys

SEED = 42


def short(path):
    solved = {}
    for line in pathlib.Path(path).read_text().splitlines():
        m = re.match(r"\s*task\s+(\d+): (\d+)/(\d+) solved", line)
        if m:
            t = int(m.group(1))
            solved[t] = solved.get(t, 0) + int(m.group(2))
    for t in sorted(solved):
        if solved[t] < 10:
            print(f"{t}:{10 - solved[t]}")


def cells(*paths):
    out = []
    for p in paths:
        out += json.loads(pathlib.Path(p).read_text())["cells"]
    return out


def stats(values):
    mean = statistics.fmean(values)
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return mean, sd


def group(cs):
    """(protocol, model, k, N) -> [val MSE over seeds]"""
    g = {}
    for c in cs:
        g.setdefault((c["protocol"], c["model"], c["k"], c["demos"]), []).append(c["val_mse"])
    return g


def best_k(g, protocol, n):
    """raid-sa's lowest-mean k at N (chosen on the validation MSE it reports)."""
    ks = [(statistics.fmean(v), k) for (p, m, k, d), v in g.items()
          if p == protocol and m == "raid-sa" and d == n]
    return min(ks)[1] if ks else None


def offline(a, b):
    g = group(cells(a, b))
    demos = sorted({k[3] for k in g})
    for protocol in ["honest", "paper"]:
        label = "honest" if protocol == "honest" else "PAPER (leaky: validation rows in the bank)"
        print(f"\n### {label}\n")
        print("| model | " + " | ".join(f"N={n}" for n in demos) + " |")
        print("|---" * (len(demos) + 1) + "|")
        rows = [("direct", "direct", 3), ("knn (k=3)", "knn", 3), ("raid (k=3)", "raid", 3),
                ("raid-sa (k=3)", "raid-sa", 3)]
        for name, model, k in rows:
            vals = []
            for n in demos:
                v = g.get((protocol, model, k, n))
                vals.append("–" if not v else "%.3f ± %.3f" % stats(v))
            print(f"| {name} | " + " | ".join(vals) + " |")
        vals = []
        for n in demos:
            k = best_k(g, protocol, n)
            v = g.get((protocol, "raid-sa", k, n))
            vals.append("–" if not v else ("%.3f ± %.3f" % stats(v)) + f" (k={k})")
        print("| raid-sa (best k) | " + " | ".join(vals) + " |")
        print()
        for n in demos:
            per_k = ", ".join(
                f"k={k} %.3f" % statistics.fmean(g[(protocol, 'raid-sa', k, n)])
                for k in sorted(k for (p, m, k, d) in g if p == protocol and m == "raid-sa" and d == n))
            print(f"- N={n}: raid-sa by k: {per_k}")
        print()
        for n in demos:
            d = g.get((protocol, "direct", 3, n)) or []
            best = best_k(g, protocol, n)
            variants = [("raid k=3", "raid", 3), ("raid-sa k=3", "raid-sa", 3)]
            if best != 3:
                variants.append((f"raid-sa k={best} (best)", "raid-sa", best))
            for name, model, k in variants:
                v = g.get((protocol, model, k, n)) or []
                if d and v:
                    diff = statistics.fmean(v) - statistics.fmean(d)
                    wins = sum(x < y for x, y in zip(v, d))
                    print(f"- N={n}: {name} − direct = {diff:+.3f} (lower in {wins}/{len(v)} seeds)")


def closed_loop_runs(a, b):
    cs = [c for c in cells(a, b) if c["protocol"] == "honest" and c["seed"] == SEED]
    n = max(c["demos"] for c in cs)
    g = group(cells(a, b))
    k = best_k(g, "honest", n)
    pick = lambda m, kk: next(c["run_id"] for c in cs if c["demos"] == n and c["model"] == m and c["k"] == kk)
    print(f"SA_K={k}")
    print(f"SA_RUN={pick('raid-sa', k)}")
    print(f"RAID_RUN={pick('raid', 3)}")
    print(f"DIRECT_RUN={pick('direct', 3)}")


def wilson(s, n, z=1.959963984540054):
    p = s / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / d
    return max(0.0, c - h), min(1.0, c + h)


def closed_loop(out):
    out = pathlib.Path(out)
    runs = (out / "runs.txt").read_text().strip() if (out / "runs.txt").exists() else ""
    rows = [("raid-sa (best k)", "raid_sa"), ("raid (k=3)", "raid"), ("direct", "direct")]
    evals = {}
    for _, name in rows:
        p = out / f"{name}.json"
        if p.exists():
            evals[name] = json.loads(p.read_text())
    if not evals:
        print("no eval finished")
        return
    first = next(iter(evals.values()))
    print(f"{runs}\n\ninit states {first['init_states']} per task, step limit {first['max_steps']}\n")
    print("| policy | " + " | ".join(f"task {t['task']}" for t in first["tasks"]) + " | all (95% CI) |")
    print("|---" * (len(first["tasks"]) + 2) + "|")
    for label, name in rows:
        if name not in evals:
            print(f"| {label} | not run |")
            continue
        m = evals[name]
        s = sum(t["successes"] for t in m["tasks"])
        n = sum(t["episodes"] for t in m["tasks"])
        lo, hi = wilson(s, n)
        cells_ = " | ".join(f"{t['successes']}/{t['episodes']}" for t in m["tasks"])
        print(f"| {label} | {cells_} | {s}/{n} ({lo:.0%}–{hi:.0%}) |")


if __name__ == "__main__":
    mode, args = sys.argv[1], sys.argv[2:]
    {"--short": short, "--offline": offline, "--closed-loop-runs": closed_loop_runs,
     "--closed-loop": closed_loop}[mode](*args)
