"""Mean ± std learning curves of several methods over seeds, one column per task.

    python benchmarks/ad_hoc/method_curves.py --out <file.png> --seeds 0 1 2 3 \
        --panel "<task title>" "<label>|<metrics.csv pattern with {seed}>" ... \
        [--panel "<task title>" ...]

Each ``--panel`` is a task: its title, then one ``label|pattern`` per method, the
pattern naming a run's ``metrics.csv`` (or its folder) with ``{seed}`` for the seed.
Eval success (top row) and eval return (bottom row) against env steps: the mean over
the seeds as a line, ± one standard deviation as a band. Seeds whose run is missing
are skipped and counted in the legend. Prints, per panel and method, the number of
seeds, the mean final success and return, and the mean success over the run.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from probe_mean_curves import read  # noqa: E402  (step, eval_success, eval_return)


def method_runs(pattern: str, seeds: list[int]) -> list[dict[str, list[float]]]:
    """The runs of one method that exist, cut to the steps all of them share."""
    runs = []
    for seed in seeds:
        path = Path(pattern.format(seed=seed))
        if (path / "metrics.csv").exists() or path.is_file():
            runs.append(read(str(path)))
    if not runs:
        return []
    n = min(len(r["step"]) for r in runs)
    return [{k: v[:n] for k, v in r.items()} for r in runs]


def band(values: list[list[float]]) -> tuple[list[float], list[float], list[float]]:
    mean = [statistics.mean(col) for col in zip(*values)]
    std = [statistics.stdev(col) if len(col) > 1 else 0.0 for col in zip(*values)]
    return mean, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="the PNG to write")
    parser.add_argument("--seeds", nargs="+", type=int, required=True)
    parser.add_argument("--panel", nargs="+", action="append", required=True,
                        metavar="TITLE LABEL|PATTERN", help="a task title, then its methods")
    args = parser.parse_args(argv)
    fig, axes = plt.subplots(2, len(args.panel), figsize=(6.5 * len(args.panel), 7),
                             squeeze=False, sharex="col")
    # one colour per method label across the panels, so the one legend fits them all
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colours: dict[str, str] = {}
    lines: dict[str, object] = {}
    for col, (title, *methods) in enumerate(args.panel):
        print(f"## {title}")
        for spec in methods:
            label, pattern = spec.split("|", 1)
            runs = method_runs(pattern, args.seeds)
            if not runs:
                print(f"{label}: no runs")
                continue
            steps = [s / 1000 for s in runs[0]["step"]]
            colour = colours.setdefault(label, cycle[len(colours) % len(cycle)])
            for row, key in enumerate(("eval_success", "eval_return")):
                mean, low, high = band([r[key] for r in runs])
                lines[label], = axes[row][col].plot(steps, mean, color=colour, label=label)
                axes[row][col].fill_between(steps, low, high, color=colour, alpha=0.15)
            finals = [(r["eval_success"][-1], r["eval_return"][-1]) for r in runs]
            over = statistics.mean(statistics.mean(r["eval_success"]) for r in runs)
            print(f"{label}: {len(runs)} seeds, final success {statistics.mean(f[0] for f in finals):.2f}, "
                  f"final return {statistics.mean(f[1] for f in finals):.1f}, "
                  f"mean success over the run {over:.2f}")
        axes[0][col].set_title(title)
        axes[0][col].set_ylabel("eval success")
        axes[0][col].set_ylim(-0.05, 1.05)
        axes[1][col].set_ylabel("eval return")
        axes[1][col].set_xlabel("env steps (k)")
    fig.legend(list(lines.values()), list(lines), loc="lower center", ncol=min(len(lines), 6),
               fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
