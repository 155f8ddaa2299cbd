"""Env step throughput (steps/s) of every task: single env and ParallelEnv(2).

    python benchmarks/env_throughput.py                 # all tasks, 2000 steps each
    python benchmarks/env_throughput.py --steps 500 --tasks peg2d mw-hammer

Random actions (``env.rollout`` with the action spec's ``rand``), auto-reset at the
horizon, timed after one warm-up rollout. A ``ParallelEnv(2)`` step advances 2
envs; its figure counts both (env transitions per second). One run per setting.
Writes ``results.json`` (with the command and machine), ``results.csv`` and
``throughput.png`` under ``benchmarks/results/env_throughput/``.
"""
from __future__ import annotations

import argparse
import csv
import functools
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from rlshape.envs import TASK_NAMES, make_env

OUT = Path(__file__).resolve().parent / "results" / "env_throughput"


def measure(name: str, steps: int, workers: int) -> dict:
    if workers == 1:
        env = make_env(name)
    else:
        from torchrl.envs import ParallelEnv

        env = ParallelEnv(workers, functools.partial(make_env, name), mp_start_method="spawn")
    try:
        env.set_seed(0)
        env.rollout(50, break_when_any_done=False)  # warm-up (and worker start)
        n = max(steps // workers, 1)
        start = time.perf_counter()
        env.rollout(n, break_when_any_done=False)
        elapsed = time.perf_counter() - start
    finally:
        env.close()
    transitions = n * workers
    return {"task": name, "workers": workers, "transitions": transitions,
            "seconds": round(elapsed, 4), "steps_per_s": round(transitions / elapsed, 1)}


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(r["task"] for r in rows))
    fig, ax = plt.subplots(figsize=(8, 4))
    width = 0.38
    for k, workers in enumerate(sorted({r["workers"] for r in rows})):
        vals = [next((r["steps_per_s"] for r in rows
                      if r["task"] == t and r["workers"] == workers), 0) for t in tasks]
        xs = [i + (k - 0.5) * width for i in range(len(tasks))]
        label = "single env" if workers == 1 else f"ParallelEnv({workers})"
        bars = ax.bar(xs, vals, width, label=label)
        ax.bar_label(bars, fmt="%.0f", fontsize=7)
    ax.set_xticks(range(len(tasks)), tasks, rotation=20)
    ax.set_ylabel("env transitions / s")
    ax.set_title(f"TorchRL env throughput, random actions ({os.cpu_count()} CPU cores)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASK_NAMES))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for name in args.tasks:
        for workers in args.workers:
            try:
                row = measure(name, args.steps, workers)
            except ImportError as err:
                print(f"{name}: skipped ({err})")
                break
            rows.append(row)
            print(f"{name:18s} workers={workers}  {row['steps_per_s']:9.1f} steps/s "
                  f"({row['transitions']} transitions in {row['seconds']:.2f}s)")
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {
        "command": " ".join(["python", "benchmarks/env_throughput.py", *sys.argv[1:]]),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "torch": torch.__version__},
        "settings": {"steps": args.steps, "workers": args.workers, "actions": "random",
                     "runs": 1, "torch_threads": 1},
        "results": rows,
    }
    (args.out / "results.json").write_text(json.dumps(meta, indent=2))
    with open(args.out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["task"])
        writer.writeheader()
        writer.writerows(rows)
    if rows:
        plot(rows, args.out / "throughput.png")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
