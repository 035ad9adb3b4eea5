"""The tables of benches/effnet_science.sh.

  effnet_table.py --runs WORK
      one row per encoder and model of WORK/<encoder>_<model>.json (`train --json`):
      validation MSE, and the retrieval diagnostics (top-1 similarity of train and
      validation queries: median, 5% and 95% quantiles, mean; the validation MSE of
      the least and most similar deciles next to the kNN prior's).
  effnet_table.py --diagnostics WORK
      the top-1 similarity of train and validation queries per encoder and bank size,
      from WORK/<encoder>_knn_n<N>.json and (all demos) WORK/<encoder>_knn.json.
  effnet_table.py --closed-loop BUILTIN_DIR EFFNET_DIR
      per policy, the pooled success rate with its Wilson 95% interval for each
      encoder, and the exact McNemar test of effnet-lite0 against the built-in encoder
      on the paired episodes (same task, same init state); then the tests of RAID
      against direct and kNN within effnet-lite0. A missing eval is listed as not run.
  effnet_table.py --sweep RESULTS
      the N-sweeps of RESULTS/sweep_<encoder>.json side by side: per protocol, model
      and N the validation MSE (mean ± sd over seeds) of each encoder; then, per
      encoder, N and protocol, each trained head's seed-paired difference to
      `direct` (same bank, same seed) and in how many seeds it is lower; then
      effnet-lite0-384 against effnet-lite0 cell by cell.
"""
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from closed_loop_policies import POLICIES, load_evals, paired_counts, pooled_rate  # noqa: E402

ENCODERS = ["builtin", "effnet-lite0"]
SWEEP_ENCODERS = ["builtin", "effnet-lite0", "effnet-lite0-384"]
MODELS = ["raid", "raid-sa", "direct", "knn"]


def similarity(s):
    """Median (5%–95%) of a split's top-1 similarity distribution."""
    return f"{s['quantiles'][3]:.3f} ({s['quantiles'][1]:.3f}–{s['quantiles'][5]:.3f})"


def diagnostics(work):
    print("| encoder | demos | train / val queries | top-1 sim train: median (5%–95%) | val: median (5%–95%) | "
          "mean train − val | kNN val MSE |")
    print("|---|---|---|---|---|---|---|")
    for enc in ENCODERS:
        for n, name in [(20, f"{enc}_knn_n20"), (50, f"{enc}_knn_n50"), ("all", f"{enc}_knn")]:
            path = work / f"{name}.json"
            if not path.exists():
                print(f"| {enc} | {n} | not run |")
                continue
            m = json.loads(path.read_text())
            d = m["retrieval"]["diagnostics"]
            gap = d["train_top1"]["mean"] - d["val_top1"]["mean"]
            print(f"| {enc} | {n} | {d['train_top1']['queries']} / {d['val_top1']['queries']} | "
                  f"{similarity(d['train_top1'])} | {similarity(d['val_top1'])} | {gap:+.4f} | "
                  f"{m['metrics']['best_val_mse']:.4f} |")


def runs(work):
    print("| encoder | model | val MSE | train / val transitions | top-1 sim train: median (5%–95%) | "
          "val: median (5%–95%) | val MSE least / most similar decile (kNN prior) |")
    print("|---|---|---|---|---|---|---|")
    for enc in ENCODERS:
        for model in MODELS:
            path = work / f"{enc}_{model}.json"
            if not path.exists():
                print(f"| {enc} | {model} | not run |")
                continue
            m = json.loads(path.read_text())
            met, d = m["metrics"], m["retrieval"].get("diagnostics")
            row = f"| {enc} | {model} | {met['best_val_mse']:.4f} | {met['train_transitions']} / {met['val_transitions']} |"
            if d:
                lo, hi = d["val_by_decile"][0], d["val_by_decile"][-1]
                row += (f" {similarity(d['train_top1'])} | {similarity(d['val_top1'])} | "
                        f"{lo['val_mse']:.3f} ({lo['knn_mse']:.3f}) / {hi['val_mse']:.3f} ({hi['knn_mse']:.3f}) |")
            else:
                row += " — | — | — |"
            print(row)


def paired(a, b):
    """The paired test's table cells."""
    pairs, both, only_a, only_b, neither, p = paired_counts(a, b)
    return f"{pairs} | {both} | {only_a} | {only_b} | {neither} | {p:.3g}"


def closed_loop(builtin_dir, effnet_dir):
    builtin, effnet = load_evals(builtin_dir), load_evals(effnet_dir)
    first = next(iter(effnet.values()), None) or next(iter(builtin.values()))
    print(f"init states {first['init_states']} of every task, step limit {first['max_steps']}, "
          f"world model {first['subject']['world_model']}\n")
    print("| policy | built-in (Wilson 95%) | effnet-lite0 (Wilson 95%) | effnet-lite0 env steps/s |")
    print("|---|---|---|---|")
    for label, key in POLICIES:
        b = pooled_rate(builtin[key]) if key in builtin else "not run"
        e = pooled_rate(effnet[key]) if key in effnet else "not run"
        sps = f"{effnet[key]['timing']['env_steps_per_second']:.1f}" if key in effnet else "—"
        print(f"| {label} | {b} | {e} | {sps} |")
    print()
    print("| paired test (first vs second) | pairs | both solved | only the first | only the second | neither | exact McNemar p |")
    print("|---|---|---|---|---|---|---|")
    for label, key in POLICIES:
        if key in builtin and key in effnet:
            print(f"| {label}: effnet-lite0 vs built-in | {paired(effnet[key], builtin[key])} |")
    for a, b in [("raid", "direct"), ("raid", "knn"), ("raid_sa", "raid")]:
        if a in effnet and b in effnet:
            print(f"| effnet-lite0: {a} vs {b} | {paired(effnet[a], effnet[b])} |")


def load_sweeps(results):
    """encoder -> its sweep.json, for the encoders whose sweep has finished."""
    sweeps = {}
    for enc in SWEEP_ENCODERS:
        path = results / f"sweep_{enc}.json"
        if path.exists():
            sweeps[enc] = json.loads(path.read_text())
    return sweeps


def at_k3(entry, protocol, model, n):
    """Whether a sweep table row or cell is (protocol, model, N) at k = 3 (`direct`
    reads no neighbours: any k)."""
    return (entry["protocol"], entry["model"], entry["demos"]) == (protocol, model, n) and (
        model == "direct" or entry["k"] == 3
    )


def sweep_cell(sweep, protocol, model, n):
    """'mean ± sd' of one (protocol, model, N) at k = 3, or — when absent."""
    for row in sweep["table"]:
        if at_k3(row, protocol, model, n):
            return f"{row['mean']:.3f} ± {row['sd']:.3f}"
    return "—"


def seed_mse(sweep, protocol, model, n):
    """seed -> val MSE of one (protocol, model, N) at k = 3."""
    return {c["seed"]: c["val_mse"] for c in sweep["cells"] if at_k3(c, protocol, model, n)}


def paired_to(a, b):
    """'mean difference (lower in i of n seeds)' of a − b over their shared seeds."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return "—"
    d = [a[s] - b[s] for s in seeds]
    lower = sum(x < 0 for x in d)
    return f"{sum(d) / len(d):+.3f} ({lower}/{len(d)})"


def sweep_side_by_side(sweeps):
    first = next(iter(sweeps.values()))
    ns, protocols = first["spec"]["demos"], first["spec"]["protocols"]
    encs = list(sweeps)
    print(f"val MSE, mean ± sd over seeds {first['spec']['seeds']}, k = 3, "
          f"{first['spec']['train']['epochs']} epochs; columns: {' / '.join(encs)}\n")
    print("| protocol | model | " + " | ".join(f"N={n} {e}" for n in ns for e in encs) + " |")
    print("|---|---|" + "---|" * (len(ns) * len(encs)))
    for p in protocols:
        for m in MODELS:
            cells = [sweep_cell(sweeps[e], p, m, n) for n in ns for e in encs]
            label = p if p == "honest" else "PAPER (leaky)"
            print(f"| {label} | {m} | " + " | ".join(cells) + " |")
    print()
    print("| encoder | protocol | N | raid − direct (seeds lower) | raid-sa − direct | knn − direct |")
    print("|---|---|---|---|---|---|")
    for e in encs:
        for p in protocols:
            for n in ns:
                direct = seed_mse(sweeps[e], p, "direct", n)
                diffs = [paired_to(seed_mse(sweeps[e], p, m, n), direct) for m in ("raid", "raid-sa", "knn")]
                print(f"| {e} | {p} | {n} | " + " | ".join(diffs) + " |")
    if "effnet-lite0" in sweeps and "effnet-lite0-384" in sweeps:
        print()
        print("| protocol | model | " + " | ".join(f"N={n}: 384 − 1280 (seeds lower)" for n in ns) + " |")
        print("|---|---|" + "---|" * len(ns))
        for p in protocols:
            for m in MODELS:
                diffs = [paired_to(seed_mse(sweeps["effnet-lite0-384"], p, m, n),
                                   seed_mse(sweeps["effnet-lite0"], p, m, n)) for n in ns]
                print(f"| {p} | {m} | " + " | ".join(diffs) + " |")


def main():
    if sys.argv[1:2] == ["--runs"] and len(sys.argv) == 3:
        runs(pathlib.Path(sys.argv[2]))
    elif sys.argv[1:2] == ["--diagnostics"] and len(sys.argv) == 3:
        diagnostics(pathlib.Path(sys.argv[2]))
    elif sys.argv[1:2] == ["--sweep"] and len(sys.argv) == 3:
        sweeps = load_sweeps(pathlib.Path(sys.argv[2]))
        if not sweeps:
            sys.exit(f"no sweep_<encoder>.json in {sys.argv[2]}")
        sweep_side_by_side(sweeps)
    elif sys.argv[1:2] == ["--closed-loop"] and len(sys.argv) == 4:
        closed_loop(pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3]))
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
