"""Mean eval success of probe runs against their baseline runs, seed by seed.

    python benchmarks/ad_hoc/probe_mean_curves.py --out <file.png> \
        --probe "<label>|<metrics.csv pattern with {seed}>" \
        --base "<label>|<metrics.csv pattern with {seed}>" --seeds 0 1 2 3

For every seed it reads the probe's ``metrics.csv`` and the baseline's, cuts the
baseline at the probe's last step (the probes are shorter runs from the same commit,
so their shared steps are the same evaluations), and plots each run's success faintly
and the mean over seeds boldly, success above and return below. Prints one markdown
row per seed: success at every evaluation (baseline, probe), the lowest and the mean
success after step 0, and the return at the last step; then the means.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_curves import read as read_rows  # noqa: E402  (this folder's run reader)


def read(path: str, upto: int | None = None) -> dict[str, list[float]]:
    """Columns ``step``, ``eval_success``, ``eval_return`` of a ``metrics.csv`` (or a run
    folder's), up to step ``upto``."""
    rows = [r for r in read_rows(path) if upto is None or r["step"] <= upto]
    if not rows:
        raise ValueError(f"{path} has no evaluation rows")
    return {k: [float(r[k]) for r in rows] for k in ("step", "eval_success", "eval_return")}


def summary(run: dict[str, list[float]]) -> tuple[float, float, float]:
    """(lowest success after step 0, mean success after step 0, last return)."""
    after = run["eval_success"][1:] or run["eval_success"]
    return min(after), sum(after) / len(after), run["eval_return"][-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="the PNG to write")
    parser.add_argument("--probe", required=True, help="label|metrics.csv pattern ({seed})")
    parser.add_argument("--base", required=True, help="label|metrics.csv pattern ({seed})")
    parser.add_argument("--seeds", nargs="+", type=int, required=True)
    args = parser.parse_args()
    (probe_label, probe_pat), (base_label, base_pat) = (
        a.split("|", 1) for a in (args.probe, args.base))
    fig, (ax_s, ax_r) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    totals = {base_label: [], probe_label: []}
    print(f"| seed | success: {base_label} | {probe_label} | lowest | mean success | last return |")
    print("|---|---|---|---|---|---|")
    for seed in args.seeds:
        probe = read(probe_pat.format(seed=seed))
        base = read(base_pat.format(seed=seed), upto=int(probe["step"][-1]))
        if base["step"] != probe["step"]:
            raise ValueError(f"seed {seed}: the runs' evaluation steps differ")
        for label, run, color in ((base_label, base, "tab:blue"), (probe_label, probe, "tab:red")):
            ax_s.plot(run["step"], run["eval_success"], color=color, alpha=0.2, lw=1)
            ax_r.plot(run["step"], run["eval_return"], color=color, alpha=0.2, lw=1)
            totals[label].append(run)
        b, p = summary(base), summary(probe)
        cells = [" ".join(f"{x:.1f}" for x in r["eval_success"]) for r in (base, probe)]
        print(f"| {seed} | {cells[0]} | {cells[1]} | {b[0]:.1f} → {p[0]:.1f} | "
              f"{b[1]:.3f} → {p[1]:.3f} | {b[2]:.1f} → {p[2]:.1f} |")
    means = {}
    for (label, runs), color in zip(totals.items(), ("tab:blue", "tab:red")):
        n = min(len(r["step"]) for r in runs)  # a longer seed is cut to the shortest
        steps = runs[0]["step"][:n]
        for ax, key in ((ax_s, "eval_success"), (ax_r, "eval_return")):
            ax.plot(steps, [sum(r[key][i] for r in runs) / len(runs) for i in range(n)],
                    color=color, lw=2.5, label=f"{label} (mean of {len(runs)})")
        means[label] = [sum(col) / len(col) for col in zip(*(summary(r) for r in runs))]
    b, p = means[base_label], means[probe_label]
    print(f"| mean | | | {b[0]:.2f} → {p[0]:.2f} | {b[1]:.3f} → {p[1]:.3f} | "
          f"{b[2]:.1f} → {p[2]:.1f} |")
    ax_s.set_ylabel("eval success")
    ax_r.set_ylabel("eval return")
    ax_r.set_xlabel("env steps")
    ax_s.legend(loc="lower left")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
