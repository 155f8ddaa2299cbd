"""Experiment harness: {task} × {method} × {demo quality} × {seed} through the recipe.

One invocation is ONE hydra multirun of ``recipes/td3_shaping.py`` (the recipe's
own code and config; methods are its ``method`` config group,
``recipes/config/method/*.yaml``), with a launcher plugin running the cells in
parallel processes (joblib locally, ``--jobs`` at a time; submitit on a SLURM
cluster). Every cell writes into its own folder

    <out>/runs/<task>/<quality>/<method>/seed<k>/   (metrics.csv, summary.json, actor.pt, ...)

and runs with ``skip_done=true``: a cell whose ``summary.json`` exists returns at
once; a cell without one (killed earlier) continues from its latest checkpoint
(``--checkpoint-every`` env steps apart, and one written on SIGTERM), or is rerun
from scratch when it has none (or with ``--checkpoint-every 0``). So the same
command resumes an interrupted matrix across sessions, and a larger matrix reuses
the cells of a smaller one. Run long matrices from a fixed commit (e.g. a
``git worktree``), so code edited meanwhile does not leak into running cells; the
commit is recorded. A tqdm bar counts the cells' ``summary.json`` files while the
multirun runs; its output goes to ``<out>/logs/``. Each invocation is recorded in
``<out>/harness.json`` (command, multirun command, git commit, cells, wall time), and
``benchmarks/report.py`` then writes the curves and tables next to ``runs/``.

    python benchmarks/sample_efficiency.py --tasks peg2d --qualities suboptimal \\
        --methods td3 bc shaping_nf --seeds 0 1 2 3 --jobs 2 \\
        --out benchmarks/results/sample_efficiency -- env.total_frames=40000

Arguments after ``--`` are recipe overrides for every cell (they must not sweep).
On a cluster: ``--launcher submitit_slurm -- hydra.launcher.partition=<p>
hydra.launcher.timeout_min=<min> ...`` (pip install hydra-submitit-launcher).

Why the multirun goes through ``--recipe-entry``: joblib (loky) and submitit send
the task function to the workers with cloudpickle, which pickles a ``__main__``
function by value together with the submodules of its globals whose names occur
in its code. The recipe reads ``cfg.logger.backends``, so ``torch.backends`` is
captured, and that is a ``types.ModuleType`` subclass cloudpickle cannot pickle
("cannot pickle 'GenericModule' object"; cloudpipe/cloudpickle#405,
pytorch/pytorch#48832). The entry registers such modules to pickle by name, then
runs the recipe file exactly as ``python recipes/td3_shaping.py <args>`` would.
"""
from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from tqdm.auto import tqdm

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "td3_shaping.py"
METHOD_CONFIGS = ROOT / "recipes" / "config" / "method"
SUBDIR = "${env.name}/${demos.quality}/${method_name}/seed${seed}"
ENTRY_FLAG = "--recipe-entry"


def default_out() -> Path:
    """``$RLSHAPE_RUNS/sample_efficiency`` (``RLSHAPE_RUNS`` defaults to ``~/rlshape_runs``)."""
    return Path(os.environ.get("RLSHAPE_RUNS", Path.home() / "rlshape_runs")).expanduser() / \
        "sample_efficiency"


PICKLE_ERROR = "Could not pickle the task"
Cell = tuple[str, str, str, int]  # (task, quality, method, seed)

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402  (benchmarks/report.py)


def available_methods() -> list[str]:
    """The recipe's ``method`` presets, in the report's table order."""
    return report.method_order(p.stem for p in METHOD_CONFIGS.glob("*.yaml"))


def cell_dir(out: Path, cell: Cell) -> Path:
    """The run folder of one cell (``hydra.sweep.subdir`` = :data:`SUBDIR`)."""
    task, quality, method, seed = cell
    return out / "runs" / task / quality / method / f"seed{seed}"


def is_done(out: Path, cell: Cell) -> bool:
    return (cell_dir(out, cell) / "summary.json").exists()


def choose_launcher(requested: str) -> tuple[str, str]:
    """``(launcher, note)``: ``auto`` is joblib when its hydra plugin is installed,
    else hydra's basic launcher (cells one after another) with a note why."""
    if requested != "auto":
        return requested, ""
    if importlib.util.find_spec("hydra_plugins.hydra_joblib_launcher") is None:
        return "basic", ("hydra-joblib-launcher is not installed (pip install -e '.[bench]'): "
                         "running the cells one after another with hydra's basic launcher")
    return "joblib", ""


def check_overrides(overrides: list[str]) -> None:
    """Refuse extra overrides that sweep: their runs would share one cell folder."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    for override in OverridesParser.create().parse_overrides(overrides):
        if override.is_sweep_override():
            raise SystemExit(f"extra override {override.input_line!r} sweeps; its runs would "
                             "share one cell folder. Run one invocation per value, with its "
                             "own --out.")


def hydra_arguments(out: Path, tasks: list[str], qualities: list[str], methods: list[str],
                    seeds: list[int], launcher: str, jobs: int, extra: list[str],
                    checkpoint_every: int | None = None) -> list[str]:
    """The multirun's command-line arguments for ``recipes/td3_shaping.py``."""
    runs = out / "runs"  # relative to the repo root (the subprocess's cwd) when inside it
    sweep_dir = runs.relative_to(ROOT) if runs.is_relative_to(ROOT) else runs
    args = ["-m", f"hydra/launcher={launcher}"]
    if launcher == "joblib":
        args.append(f"hydra.launcher.n_jobs={jobs}")
    return [*args, f"env={','.join(tasks)}", f"method={','.join(methods)}",
            f"demos.quality={','.join(qualities)}", f"seed={','.join(map(str, seeds))}",
            "skip_done=true", "progress=false", f"hydra.sweep.dir={sweep_dir}",
            f"hydra.sweep.subdir={SUBDIR}", *resume_overrides(checkpoint_every), *extra]


def resume_overrides(checkpoint_every: int | None) -> list[str]:
    """Recipe overrides that make an interrupted cell continue from its latest
    checkpoint (``checkpoint.every`` env steps apart, and on SIGTERM) instead of
    restarting; for ``None``, ``overwrite=true`` (a killed cell is then rerun from
    scratch, deleting what it left, its SIGTERM checkpoint included)."""
    if checkpoint_every is None:
        return ["overwrite=true"]
    return [f"checkpoint.every={int(checkpoint_every)}", "resume=true"]


def git_commit() -> dict:
    """The commit the cells run from, and whether the tree had local changes
    (``{"commit": None}`` outside a git checkout)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, capture_output=True, text=True, check=True).stdout
        return {"commit": commit, "dirty": bool(dirty.strip())}
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None}


def recipe_entry(recipe: str, hydra_args: list[str]) -> None:
    """Run ``recipe`` as ``python <recipe> <hydra_args>`` does, after registering the
    ``types.ModuleType`` subclasses that are loaded (``torch.backends`` & co.) to
    pickle by name (see the module docstring)."""
    import copyreg
    import importlib
    import runpy
    import types

    import torch  # noqa: F401  (loads the module subclasses to register)
    import torchrl  # noqa: F401

    def by_name(module: types.ModuleType):
        return importlib.import_module, (module.__name__,)

    for module in list(sys.modules.values()):
        if isinstance(module, types.ModuleType) and type(module) is not types.ModuleType:
            copyreg.pickle(type(module), by_name)
    sys.argv = [recipe, *hydra_args]
    sys.path[0] = str(Path(recipe).resolve().parent)
    runpy.run_path(recipe, run_name="__main__")


def cell_environment() -> dict[str, str]:
    """The cells' environment: one thread each, and this checkout first on
    ``PYTHONPATH``, so the cells import its ``rlshape`` whatever an editable install
    points at (a matrix run from a ``git worktree`` runs that worktree's library)."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "RL_WARNINGS": "False", "PYTHONUNBUFFERED": "1", "PYTHONPATH": path}


def run_multirun(cmd: list[str], out: Path, cells: list[Cell], log_path: Path,
                 poll_s: float = 1.0) -> int:
    """Run the multirun subprocess (output to ``log_path``) with a progress bar over
    the cells' ``summary.json``; returns its exit code. Ctrl-C stops it (and its
    workers); the same command resumes."""
    env = cell_environment()
    done = lambda: sum(is_done(out, c) for c in cells)  # noqa: E731
    bar = tqdm(total=len(cells), initial=done(), unit="cell", desc="cells", dynamic_ncols=True)
    interactive = sys.stderr.isatty()

    def interrupt(signum, frame):  # SIGTERM stops the multirun as Ctrl-C does
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    with open(log_path, "a") as log:
        log.write(f"\n$ {shlex.join(cmd)}\n")
        log.flush()
        # its own session: the multirun and its workers are stopped as one group
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            while proc.poll() is None:
                time.sleep(poll_s)
                n = done()
                if n != bar.n or interactive:  # a log file gets one line per finished cell
                    bar.n = n
                    bar.refresh()
        except KeyboardInterrupt:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
            bar.close()
            print(f"\ninterrupted: rerun the same command to resume ({done()}/{len(cells)} "
                  "cells done)", file=sys.stderr)
            raise
        finally:
            signal.signal(signal.SIGTERM, previous)
    bar.n = done()
    bar.close()
    return proc.returncode


def record(out: Path, entry: dict) -> None:
    """Append one invocation to ``<out>/harness.json`` (written atomically)."""
    path = out / "harness.json"
    try:
        entries = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        entries = []
    entries.append(entry)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(entries, indent=2))
    os.replace(tmp, path)


def log_tail(path: Path, start: int, lines: int = 40) -> str:
    with open(path) as fh:
        fh.seek(start)
        return "".join(fh.read().splitlines(keepends=True)[-lines:])


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """Harness options, and the recipe overrides after ``--``."""
    extra: list[str] = []
    if "--" in argv:
        extra, argv = argv[argv.index("--") + 1:], argv[:argv.index("--")]
    methods = available_methods()
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["reach2d"],
                        help="env config names (recipes/config/env): reach2d peg2d peg3d ...")
    parser.add_argument("--methods", nargs="+", default=methods, choices=methods,
                        help="method presets (recipes/config/method); default: all")
    parser.add_argument("--qualities", nargs="+", default=["optimal"],
                        help="demos.quality values: optimal suboptimal (pegs: suboptimal-lift)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--jobs", type=int, default=len(os.sched_getaffinity(0)),
                        help="cells in parallel (joblib launcher), one thread each; default: the core "
                             "count (submitit: hydra.launcher.array_parallelism=...)")
    parser.add_argument("--launcher", default="auto",
                        help="hydra launcher: auto (joblib if installed, else basic), joblib, "
                             "basic, submitit_slurm, submitit_local")
    parser.add_argument("--out", type=Path, default=default_out(),
                        help="output folder (runs/ and the reports); default: "
                             "$RLSHAPE_RUNS/sample_efficiency, with RLSHAPE_RUNS=~/rlshape_runs "
                             "unless set: raw run folders (checkpoints, actors) stay outside the "
                             "repository. Pass --out benchmarks/results/<name> for a result you "
                             "commit (only summary.json, metrics.csv and the reports)")
    parser.add_argument("--checkpoint-every", type=int, default=20000, metavar="STEPS",
                        help="each cell checkpoints every STEPS env steps (and on SIGTERM) and "
                             "an interrupted cell resumes from its checkpoint; 0: no checkpoints, "
                             "an interrupted cell restarts (default: 20000)")
    parser.add_argument("--no-report", action="store_true",
                        help="do not run benchmarks/report.py at the end")
    parser.add_argument("--dry-run", action="store_true",
                        help="print the cells and the multirun command, run nothing")
    return parser.parse_args(argv), extra


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == [ENTRY_FLAG]:  # inside the multirun subprocess
        recipe_entry(argv[1], argv[2:])
        return 0
    args, extra = parse_args(argv)
    check_overrides(extra)
    if args.checkpoint_every < 0:
        raise SystemExit(f"--checkpoint-every={args.checkpoint_every} must be >= 0 env steps")
    every = args.checkpoint_every or None
    out = args.out.resolve()
    cells: list[Cell] = [(t, q, m, s) for t in args.tasks for q in args.qualities
                         for m in args.methods for s in args.seeds]
    launcher, note = choose_launcher(args.launcher)
    if note:
        print(note, file=sys.stderr)
    todo = [c for c in cells if not is_done(out, c)]
    print(f"{len(cells)} cells ({len(cells) - len(todo)} already done) -> {out / 'runs'}")

    def hydra_args() -> list[str]:
        return hydra_arguments(out, args.tasks, args.qualities, args.methods, args.seeds,
                               launcher, args.jobs, extra, every)

    if args.dry_run:
        print("cells to run:", *todo, sep="\n  ")
        print("multirun:", shlex.join(["python", str(RECIPE.relative_to(ROOT)), *hydra_args()]))
        return 0
    started, t0 = datetime.datetime.now().isoformat(timespec="seconds"), time.time()
    log_path = out / "logs" / "multirun.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    rc, tail = 0, ""
    while todo:
        cmd = [sys.executable, str(Path(__file__).resolve()), ENTRY_FLAG, str(RECIPE),
               *hydra_args()]
        start = log_path.stat().st_size if log_path.exists() else 0
        print(f"launcher: {launcher} ({args.jobs} jobs); log: {log_path}")
        rc = run_multirun(cmd, out, cells, log_path)
        tail = log_tail(log_path, start) if rc else ""
        if not (rc and launcher == "joblib" and PICKLE_ERROR in tail):
            break
        print(f"the joblib launcher could not send the recipe to its workers ({PICKLE_ERROR!r}, "
              f"see {log_path}); falling back to hydra's basic launcher: the remaining cells "
              "run one after another", file=sys.stderr)
        launcher = "basic"
    missing = [c for c in cells if not is_done(out, c)]
    if todo:
        record(out, {
            "command": shlex.join(["python", "benchmarks/sample_efficiency.py", *argv]),
            "multirun": shlex.join(["python", str(RECIPE.relative_to(ROOT)), *hydra_args()]),
            **git_commit(), "launcher": launcher, "jobs": args.jobs, "started": started,
            "wall_s": round(time.time() - t0, 1), "returncode": rc,
            "cells": [list(c) for c in cells], "unfinished": [list(c) for c in missing]})
    if rc or missing:
        print(f"multirun exit code {rc}; {len(missing)} cell(s) unfinished:",
              *(str(cell_dir(out, c).relative_to(out)) for c in missing), sep="\n  ",
              file=sys.stderr)
        if tail:
            print(f"last lines of {log_path}:\n{tail}", file=sys.stderr)
    if not args.no_report:
        report.write_reports(out)
    return 1 if (rc or missing) else 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
