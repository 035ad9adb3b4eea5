"""The closed-loop table of benches/closed_loop.sh: per policy, successes per task,
the pooled rate with its Wilson 95% interval, env steps/s and the policy latency.
A configuration whose eval is missing is listed as not run.

usage: closed_loop_table.py OUT_DIR"""
import json, sys, pathlib
out = pathlib.Path(sys.argv[1])
rows = [("RAID, kNN world model", "raid_knn"), ("direct, kNN world model", "direct_knn"),
        ("kNN, kNN world model", "knn_knn"), ("RAID, forward world model", "raid_forward")]
evals = {}
for _, k in rows:
    p = out / f"{k}.json"
    try:
        evals[k] = json.loads(p.read_text())
    except Exception:
        pass
first = next(iter(evals.values()))
print(f"init states {first['init_states']} per task, step limit {first['max_steps']}\n")
print("| policy | " + " | ".join(f"task {t['task']}" for t in first["tasks"]) + " | all (95% CI) | env steps/s | policy ms/step |")
print("|---" * (len(first["tasks"]) + 4) + "|")
for label, k in rows:
    if k not in evals:
        print(f"| {label} | not run |"); continue
    m = evals[k]
    s = sum(t["successes"] for t in m["tasks"]); n = sum(t["episodes"] for t in m["tasks"])
    z = 1.959963984540054; p = s / n; d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d; h = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / d
    cells = " | ".join(f"{t['successes']}/{t['episodes']}" for t in m["tasks"])
    print(f"| {label} | {cells} | {s}/{n} ({max(0,c-h):.0%}–{min(1,c+h):.0%}) | "
          f"{m['timing']['env_steps_per_second']:.1f} | {m['timing']['policy_ms_mean']:.2f} |")
