"""The table of benches/closed_loop_policies.sh: per policy, successes per task,
the pooled rate with its Wilson 95% interval, and exact McNemar tests of RAID
against direct and against kNN on the paired episodes (same task, same init
state). Episodes a worker fault cut short twice are left out of the rates and of
the pairs, and counted. A policy whose eval is missing is listed as not run.

usage: closed_loop_policies.py OUT_DIR"""
import json
import math
import pathlib
import sys

POLICIES = [("RAID", "raid"), ("RAID-SA", "raid_sa"), ("direct", "direct"), ("kNN", "knn")]
PAIRS = [("raid", "direct"), ("raid", "knn")]


def wilson(s, n, z=1.959963984540054):
    if n == 0:
        return 0.0, 1.0
    p, d = s / n, 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def mcnemar_exact(b, c):
    """Two-sided exact McNemar p-value: the discordant pairs against Binomial(b + c, 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2**n
    return min(1.0, 2 * tail)


def outcomes(m):
    """(task, init state) -> success, for the episodes that ran to an answer."""
    return {(e["task"], e["init_state"]): e["success"] for e in m["episodes"] if not e.get("failure")}


def pooled_rate(m):
    """An eval's successes over all tasks, as "s/n = r% (Wilson 95% interval)"."""
    s = sum(t["successes"] for t in m["tasks"])
    n = sum(t["episodes"] for t in m["tasks"])
    lo, hi = wilson(s, n)
    return f"{s}/{n} = {s / max(n, 1):.0%} ({lo:.0%}–{hi:.0%})"


def paired_counts(a, b):
    """Of the episodes both evals answered: (pairs, both solved, only a, only b,
    neither, exact McNemar p)."""
    oa, ob = outcomes(a), outcomes(b)
    keys = sorted(set(oa) & set(ob))
    both = sum(oa[k] and ob[k] for k in keys)
    only_a = sum(oa[k] and not ob[k] for k in keys)
    only_b = sum(ob[k] and not oa[k] for k in keys)
    neither = len(keys) - both - only_a - only_b
    return len(keys), both, only_a, only_b, neither, mcnemar_exact(only_a, only_b)


def load_evals(out):
    """Policy key -> its eval report, for the policies whose OUT/<key>.json reads."""
    evals = {}
    for _, key in POLICIES:
        try:
            evals[key] = json.loads((out / f"{key}.json").read_text())
        except (OSError, ValueError):
            pass
    return evals


def main():
    out = pathlib.Path(sys.argv[1])
    evals = load_evals(out)
    if not evals:
        sys.exit(f"no evals in {out}")
    first = next(iter(evals.values()))
    render = first.get("render", {}).get("mode", "faithful")
    print(f"init states {first['init_states']} of every task, step limit {first['max_steps']}, "
          f"frames {render}, world model {first['subject']['world_model']}\n")
    print("| policy | " + " | ".join(f"task {t['task']}" for t in first["tasks"])
          + " | all (Wilson 95%) | faulted | env steps/s |")
    print("|---" * (len(first["tasks"]) + 4) + "|")
    for label, key in POLICIES:
        if key not in evals:
            print(f"| {label} | not run |")
            continue
        m = evals[key]
        faulted = sum(t.get("faulted", 0) for t in m["tasks"])
        cells = " | ".join(f"{t['successes']}/{t['episodes']}" for t in m["tasks"])
        print(f"| {label} | {cells} | {pooled_rate(m)} | {faulted} | "
              f"{m['timing']['env_steps_per_second']:.1f} |")
    print()
    print("| paired test | both solved | only the first | only the second | neither | exact McNemar p |")
    print("|---|---|---|---|---|---|")
    for a, b in PAIRS:
        if a not in evals or b not in evals:
            continue
        pairs, both, only_a, only_b, neither, p = paired_counts(evals[a], evals[b])
        print(f"| {a} vs {b} ({pairs} pairs) | {both} | {only_a} | {only_b} | {neither} | {p:.3g} |")


if __name__ == "__main__":
    main()
