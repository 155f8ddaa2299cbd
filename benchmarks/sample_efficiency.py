"""Sample efficiency on one task: TD3+shaping against the thesis's baselines (§5.1).

Runs ``recipes/td3_shaping.py`` once per (method, seed) — every method with the
same exploration settings (Gaussian 0.2 + 20 % uniform random actions), budget
and networks — and plots mean ± std eval return against env steps.

Methods (recipe overrides):
  td3            potential.kind=none bc.epochs=0
  td3_bc_init    potential.kind=none
  td3_bc         potential.kind=none td3.bc_lambda=0.01
  td3_bc_qfilter potential.kind=none td3.bc_lambda=0.01 td3.q_filter=true
  shaping_nf     potential.kind=nf        (the recipe's default)
  shaping_gan    potential.kind=gan

    python benchmarks/sample_efficiency.py --env reach2d --seeds 0 1 --jobs 2
Writes benchmarks/results/sample_efficiency/<env>/{runs.csv, summary.json, curves.png}.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
METHODS = {
    "td3": ["potential.kind=none", "bc.epochs=0"],
    "td3_bc_init": ["potential.kind=none"],
    "td3_bc": ["potential.kind=none", "td3.bc_lambda=0.01"],
    "td3_bc_qfilter": ["potential.kind=none", "td3.bc_lambda=0.01", "td3.q_filter=true"],
    "shaping_nf": ["potential.kind=nf"],
    "shaping_gan": ["potential.kind=gan"],
}


def run(method: str, seed: int, env: str, out: Path, extra: list[str]) -> Path:
    run_dir = out / "runs" / f"{method}_seed{seed}"
    cmd = [sys.executable, str(ROOT / "recipes" / "td3_shaping.py"), "progress=false",
           f"env={env}", f"seed={seed}", f"hydra.run.dir={run_dir}", *METHODS[method], *extra]
    environ = {**os.environ, "OMP_NUM_THREADS": "1", "RL_WARNINGS": "False"}
    proc = subprocess.run(cmd, cwd=ROOT, env=environ, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{method} seed {seed} failed:\n{proc.stderr[-2000:]}")
    print(f"done: {method} seed {seed}", flush=True)
    return run_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="reach2d")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (one thread each)")
    parser.add_argument("overrides", nargs="*", help="extra recipe overrides for every run")
    args = parser.parse_args()
    out = ROOT / "benchmarks" / "results" / "sample_efficiency" / args.env
    jobs = [(m, s) for m in args.methods for s in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        dirs = list(pool.map(lambda ms: run(*ms, args.env, out, args.overrides), jobs))

    rows, summary = [], {"command": "python benchmarks/sample_efficiency.py " + " ".join(sys.argv[1:]),
                         "methods": {}}
    for (method, seed), run_dir in zip(jobs, dirs):
        with open(run_dir / "metrics.csv") as fh:
            for r in csv.DictReader(fh):
                rows.append({"method": method, "seed": seed, "step": int(r["step"]),
                             "eval_return": float(r["eval_return"]),
                             "eval_success": float(r["eval_success"])})
        s = json.loads((run_dir / "summary.json").read_text())
        entry = summary["methods"].setdefault(method, {"final_return": [], "steps_to_optimal": [],
                                                        "wall_time_s": []})
        entry["final_return"].append(s["final_eval_return"])
        entry["steps_to_optimal"].append(s["steps_to_optimal"])
        entry["wall_time_s"].append(round(s["wall_time_s"], 1))
    with open(out / "runs.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for method in args.methods:
        steps = sorted({r["step"] for r in rows if r["method"] == method})
        values = np.array([[next(r["eval_return"] for r in rows if r["method"] == method
                                 and r["seed"] == s and r["step"] == t) for t in steps]
                           for s in args.seeds])
        mean, std = values.mean(0), values.std(0)
        (line,) = ax.plot(steps, mean, label=method)
        ax.fill_between(steps, mean - std, mean + std, alpha=0.15, color=line.get_color())
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval return (mean ± std over seeds)")
    ax.set_title(f"{args.env}: {len(args.seeds)} seeds, identical exploration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)
    for method, entry in summary["methods"].items():
        print(f"{method:>15}: final return {entry['final_return']}, "
              f"steps to optimal {entry['steps_to_optimal']}")


if __name__ == "__main__":
    main()
