"""Wall time of a recipe run against its torch thread count, on a shared machine.

Runs ``recipes/td3_shaping.py`` (default task unless overridden) once per thread
count in ``--threads``, each in a fresh process with ``threads=<n>``, and, with
``--competitor``, beside one other single-threaded CPU job (a process multiplying
256×256 matrices), which stands for whatever else a user runs. Prints the wall time
of each and its ratio to the fastest, with the machine's load average, and writes
``threads.json`` and ``threads.png`` into ``--out``::

    python benchmarks/threads.py --threads 1 2 --competitor -- env.total_frames=4000

With ``--compare`` each thread count runs twice, alone and beside the competitor, and
the script prints the ratio of the two (``busy_over_idle``): how much a second job on
the machine slows the recipe down. Run it on an otherwise idle machine::

    python benchmarks/threads.py --threads auto --compare      # the default recipe

The recipes' ``threads=auto`` is one thread; this script is the measurement behind it.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPETITOR = ("import torch; torch.set_num_threads(1); a = torch.randn(256, 256)\n"
              "while True: a = (a @ a).tanh()")


def run_once(threads: int | str, overrides: list[str], competitor: bool) -> float:
    """Seconds for one recipe run with ``threads=<threads>``."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    other = subprocess.Popen([sys.executable, "-c", COMPETITOR]) if competitor else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            subprocess.run([sys.executable, str(ROOT / "recipes" / "td3_shaping.py"),
                            f"threads={threads}", "progress=false", f"hydra.run.dir={tmp}",
                            *overrides], cwd=ROOT, env=env, check=True,
                           stdout=subprocess.DEVNULL)
            return time.perf_counter() - start
    finally:
        if other is not None:
            other.kill()
            other.wait()


def _threads(value: str) -> int | str:
    """A ``--threads`` entry: a positive integer or ``auto``."""
    if value == "auto":
        return value
    try:
        number = int(value)
    except ValueError:
        number = 0
    if number < 1:
        raise argparse.ArgumentTypeError(f"{value!r} is not a positive integer or 'auto'")
    return number


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else argv
    split = argv.index("--") if "--" in argv else len(argv)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=_threads, nargs="+", default=[1, 2],
                        help="thread counts to run: integers or auto (the recipes' default)")
    parser.add_argument("--competitor", action="store_true",
                        help="run each beside one other single-threaded CPU job")
    parser.add_argument("--compare", action="store_true",
                        help="run each both alone and beside the competitor, and print the "
                             "ratio (busy_over_idle)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "threads"))
    args = parser.parse_args(argv[:split])
    args.threads = list(dict.fromkeys(args.threads))  # each count once
    overrides = argv[split + 1:]
    conditions = [False, True] if args.compare else [args.competitor]
    rows = []
    for threads in args.threads:
        for busy in conditions:
            load = os.getloadavg()[0]
            seconds = run_once(threads, overrides, busy)
            rows.append({"threads": threads, "competitor": busy, "wall_s": round(seconds, 1),
                         "load_avg_1min_before": round(load, 2)})
            print(f"threads={threads}{' beside the competitor' if busy else ''}: "
                  f"{seconds:.1f} s (load average before: {load:.2f})", flush=True)
    best = min(r["wall_s"] for r in rows)
    for r in rows:
        r["ratio_to_fastest"] = round(r["wall_s"] / best, 2)
    if args.compare:
        for threads in args.threads:
            idle, busy = (r["wall_s"] for r in rows if r["threads"] == threads)
            ratio = round(busy / idle, 2)
            for r in rows:
                if r["threads"] == threads:
                    r["busy_over_idle"] = ratio
            print(f"threads={threads}: beside one busy process / alone = {ratio:.2f}")
    result = {"command": " ".join(["python benchmarks/threads.py", *argv]),
              "cpu_count": os.cpu_count(), "competitor": args.competitor,
              "compare": args.compare, "overrides": overrides, "rows": rows}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = ("threads_compare" if args.compare else
            "threads_shared" if args.competitor else "threads")
    (out / f"{name}.json").write_text(json.dumps(result, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3))
    labels = [f"{r['threads']}{' +job' if r['competitor'] else ''}" for r in rows]
    ax.bar(labels, [r["wall_s"] for r in rows],
           color=["C1" if r["competitor"] else "C0" for r in rows])
    ax.set_xlabel("torch threads (+job: beside one busy process)")
    ax.set_ylabel("wall time (s)")
    ax.set_title("alone and beside one other job" if args.compare else
                 "beside one other job" if args.competitor else "as found")
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=120)
    print(json.dumps(rows))
    return result


if __name__ == "__main__":
    main()
