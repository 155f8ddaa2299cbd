"""Learning curves of several recipe runs side by side, and their summary rows.

    python benchmarks/ad_hoc/compare_curves.py --out <file.png> --csv <file.csv> \
        "<panel>|<label>|<run folder or metrics.csv>" ...

Each argument names a panel (one per task, say), a curve label and a run. The PNG has
one column per panel (eval success above, eval return below); the CSV one row per run:
the success at step 0, the lowest success after it up to 40k env steps, the first step
from which success stays >= 0.9, the mean success over all evaluations, and the final
success and return.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read(path: str) -> list[dict]:
    path = Path(path)
    with open(path / "metrics.csv" if path.is_dir() else path) as fh:
        return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(fh)]


def summary(rows: list[dict]) -> dict:
    steps = [int(r["step"]) for r in rows]
    success = [r["eval_success"] for r in rows]
    held = next((steps[i] for i in range(len(rows)) if min(success[i:]) >= 0.9), None)
    early = [s for t, s in zip(steps[1:], success[1:]) if t <= 40000]
    return {"evaluations": len(rows), "last_step": steps[-1], "success_at_0": success[0],
            "lowest_to_40k": min(early) if early else None, "held_0.9_from": held,
            "mean_success": round(sum(success) / len(success), 3),
            "final_success": success[-1], "final_return": rows[-1]["eval_return"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help='"<panel>|<label>|<run folder or metrics.csv>"')
    parser.add_argument("--out", required=True, help="the PNG to write")
    parser.add_argument("--csv", help="the summary CSV to write")
    args = parser.parse_args()
    runs = [r.split("|", 2) for r in args.runs]
    panels = list(dict.fromkeys(p for p, _, _ in runs))
    fig, axes = plt.subplots(2, len(panels), figsize=(5 * len(panels), 6), squeeze=False,
                             sharex="col")
    table = []
    for panel, label, path in runs:
        rows = read(path)
        col = panels.index(panel)
        steps = [r["step"] / 1000 for r in rows]
        axes[0, col].plot(steps, [r["eval_success"] for r in rows], label=label)
        axes[1, col].plot(steps, [r["eval_return"] for r in rows], label=label)
        table.append({"panel": panel, "run": label, **summary(rows)})
    for col, panel in enumerate(panels):
        axes[0, col].set_title(panel)
        axes[0, col].set_ylabel("eval success")
        axes[1, col].set_ylabel("eval return")
        axes[1, col].set_xlabel("env steps (k)")
        axes[0, col].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(table[0]))
            writer.writeheader()
            writer.writerows(table)
    for row in table:
        print(row)


if __name__ == "__main__":
    main()
