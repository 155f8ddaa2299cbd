"""Learning curves and tables from an experiment-harness output folder.

Reads the run folders that ``benchmarks/sample_efficiency.py`` (one hydra
multirun of ``recipes/td3_shaping.py``) writes,
``<out>/runs/<task>/<quality>/<method>/seed<k>/{metrics.csv, summary.json}``, and
writes, per task and demo quality, next to ``runs/``:

* ``<task>_<quality>.png``: eval return and eval success against env steps, mean ±
  std over seeds, one line per method (methods without RL, i.e. ``bc``, as a
  dashed flat line over the whole x range);
* ``<task>_<quality>.md``: per method the seeds, env steps to 90 % eval success
  per seed (the first evaluation with ``eval_success >= 0.9``; "not reached"
  otherwise), final eval success and return (mean ± std and per seed), the mean
  (and lowest) eval success over all of each run's evaluations, the dip after step 0
  and the first evaluation back at ≥ 0.9, and the mean wall time;
* ``<task>_<quality>.json`` (the same, aggregated) and ``<task>_<quality>.csv``
  (one row per cell).

Only finished cells (``summary.json`` present) enter the statistics; cells that
are missing or unfinished (a partial ``metrics.csv`` only) are listed as such.
The expected cells are those of the harness invocations recorded in
``<out>/harness.json`` plus every cell folder found.

    python benchmarks/report.py benchmarks/results/sample_efficiency
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

#: the methods of ``recipes/config/method`` in the order of the tables, with labels
METHOD_LABELS = {
    "td3": "TD3",
    "bc": "BC",
    "td3_bc_init": "TD3+BC-init",
    "td3_bc_1e-1": "TD3+BC(λ=0.1)",
    "td3_bc_1e-3": "TD3+BC(λ=1e-3)",
    "td3_bc_1e-4": "TD3+BC(λ=1e-4)",
    "td3_bc_qfilter": "TD3+BC+Q-filter",
    "shaping_nf": "TD3+Shaping(NF)",
    "shaping_gan": "TD3+Shaping(GAN)",
    "shaping_nf_ref": "TD3+Shaping(NF)+BC reference",
    "shaping_gan_ref": "TD3+Shaping(GAN)+BC reference",
    "shaping_nf_thesis": "TD3+Shaping(NF), Algorithm 2",
    "shaping_gan_thesis": "TD3+Shaping(GAN), Algorithm 2",
}
METHOD_COLORS = {"td3": "tab:blue", "bc": "tab:orange", "td3_bc_init": "tab:cyan",
                 "td3_bc_1e-1": "tab:purple", "td3_bc_1e-3": "tab:pink",
                 "td3_bc_1e-4": "tab:brown", "td3_bc_qfilter": "tab:gray",
                 "shaping_nf": "tab:green", "shaping_gan": "tab:red",
                 "shaping_nf_ref": "tab:olive", "shaping_gan_ref": "darkred"}
SUCCESS_THRESHOLD = 0.9
_SEED_DIR = re.compile(r"^seed(\d+)$")


@dataclass
class Cell:
    """One run folder of the matrix: its metrics rows and, if finished, its summary."""

    task: str
    quality: str
    method: str
    seed: int
    path: Path
    rows: list[dict[str, float]] = field(default_factory=list)
    summary: dict[str, Any] | None = None

    @property
    def finished(self) -> bool:
        return self.summary is not None


def read_metrics(path: Path) -> list[dict[str, float]]:
    """The rows of a ``metrics.csv`` as floats (empty cells dropped); ``[]`` if absent."""
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)}
                for row in csv.DictReader(fh)]


def steps_to_success(rows: Iterable[dict[str, float]],
                     threshold: float = SUCCESS_THRESHOLD) -> int | None:
    """Env steps of the first evaluation with ``eval_success >= threshold``, or
    ``None`` when no evaluation reaches it."""
    for row in rows:
        if row.get("eval_success", -math.inf) >= threshold - 1e-9:
            return int(row["step"])
    return None


def dip_and_recovery(rows: Iterable[dict[str, float]], threshold: float = SUCCESS_THRESHOLD
                     ) -> dict[str, float | int | None] | None:
    """The lowest eval success after step 0 (RL's evaluations; step 0 is the BC actor
    in BC-initialised runs), the step of its first occurrence, and the first later
    evaluation with ``eval_success >= threshold`` (``None``: not regained; ``0`` steps
    when the lowest is itself ≥ ``threshold``, i.e. no dip). ``None`` without an
    evaluation after step 0.

    >>> rows = [{"step": 0, "eval_success": 1.0}, {"step": 4000, "eval_success": 0.5},
    ...         {"step": 8000, "eval_success": 0.0}, {"step": 12000, "eval_success": 1.0}]
    >>> dip_and_recovery(rows)
    {'min': 0.0, 'min_step': 8000, 'back_step': 12000}
    """
    rl = [r for r in rows if r.get("step", 0) > 0 and "eval_success" in r]
    if not rl:
        return None
    low = min(r["eval_success"] for r in rl)
    at = next(i for i, r in enumerate(rl) if r["eval_success"] == low)
    if low >= threshold - 1e-9:
        return {"min": low, "min_step": int(rl[at]["step"]), "back_step": 0}
    return {"min": low, "min_step": int(rl[at]["step"]),
            "back_step": steps_to_success(rl[at + 1:], threshold)}


def _fmt_dip(dip: dict[str, Any] | None) -> str:
    if dip is None:
        return "–"
    if dip["back_step"] == 0:
        return f"no dip (≥ {dip['min']:.1f})"
    back = "not regained" if dip["back_step"] is None else f"{dip['back_step'] / 1000:g}k"
    return f"{dip['min']:.1f} at {dip['min_step'] / 1000:g}k → {back}"


def discover(out: Path) -> list[Cell]:
    """All cell folders ``<out>/runs/<task>/<quality>/<method>/seed<k>``."""
    cells = []
    for seed_dir in sorted((out / "runs").glob("*/*/*/seed*")):
        match = _SEED_DIR.match(seed_dir.name)
        if not match or not seed_dir.is_dir():
            continue
        method_dir = seed_dir.parent
        summary = None
        try:
            summary = json.loads((seed_dir / "summary.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            pass
        cells.append(Cell(method_dir.parent.parent.name, method_dir.parent.name,
                          method_dir.name, int(match.group(1)), seed_dir,
                          read_metrics(seed_dir / "metrics.csv"), summary))
    return cells


def expected_cells(out: Path) -> set[tuple[str, str, str, int]]:
    """(task, quality, method, seed) of every cell the harness was asked to run."""
    try:
        invocations = json.loads((out / "harness.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return set()
    return {tuple(c) for inv in invocations for c in inv.get("cells", [])}


def method_order(methods: Iterable[str]) -> list[str]:
    """Known methods in table order, then the others alphabetically."""
    methods = set(methods)
    return [m for m in METHOD_LABELS if m in methods] + sorted(methods - set(METHOD_LABELS))


def _mean_std(values: list[float]) -> dict[str, float] | None:
    """Mean and (population) std, or ``None`` for no values."""
    if not values:
        return None
    mean = sum(values) / len(values)
    return {"mean": mean, "std": math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))}


def _fmt(stat: dict[str, float] | None, digits: int = 2) -> str:
    return "–" if stat is None else f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def summarize(cells: list[Cell], expected: set[tuple[str, str, str, int]] = frozenset()
              ) -> dict[tuple[str, str], dict[str, Any]]:
    """Per (task, quality): per method the finished seeds' results and the
    missing / unfinished seeds."""
    groups: dict[tuple[str, str], dict[str, Any]] = {}
    by_key = {(c.task, c.quality, c.method, c.seed): c for c in cells}
    for key in sorted(set(by_key) | set(expected), key=str):
        task, quality, method, seed = key
        group = groups.setdefault((task, quality), {"task": task, "quality": quality,
                                                    "methods": {}})
        entry = group["methods"].setdefault(method, {
            "label": METHOD_LABELS.get(method, method), "seeds": [], "unfinished": [],
            "missing": [], "per_seed": {}})
        cell = by_key.get(key)
        if cell is None:
            entry["missing"].append(seed)
        elif not cell.finished:
            last = int(cell.rows[-1]["step"]) if cell.rows else None
            entry["unfinished"].append({"seed": seed, "last_eval_step": last})
        else:
            s = cell.summary
            entry["seeds"].append(seed)
            successes = [r["eval_success"] for r in cell.rows if "eval_success" in r]
            entry["per_seed"][seed] = {
                "steps_to_90": steps_to_success(cell.rows),
                # no RL (BC): its rows repeat the cloned actor's score, nothing to dip
                "dip": None if s.get("env_steps") == 0 else dip_and_recovery(cell.rows),
                # the run's competence throughout, not only at its end: the mean and the
                # lowest eval success over all of its evaluations (step 0 included)
                "mean_eval_success": sum(successes) / len(successes) if successes else None,
                "min_eval_success": min(successes) if successes else None,
                "final_eval_success": s.get("final_eval_success"),
                "final_eval_return": s.get("final_eval_return"),
                "env_steps": s.get("env_steps"),
                "wall_time_s": s.get("wall_time_s"),
            }
    for group in groups.values():
        group["methods"] = {m: group["methods"][m] for m in method_order(group["methods"])}
        walls = [p["wall_time_s"] or 0.0 for e in group["methods"].values()
                 for p in e["per_seed"].values()]
        group["finished_cells"], group["total_wall_time_s"] = len(walls), sum(walls)
        for entry in group["methods"].values():
            per_seed = [entry["per_seed"][s] for s in entry["seeds"]]

            def stat(name: str, per_seed=per_seed) -> dict[str, float] | None:
                return _mean_std([p[name] for p in per_seed if p[name] is not None])

            entry["final_eval_success"] = stat("final_eval_success")
            entry["mean_eval_success"] = stat("mean_eval_success")
            entry["final_eval_return"] = stat("final_eval_return")
            wall = stat("wall_time_s")
            entry["wall_time_s_mean"] = None if wall is None else wall["mean"]
            entry["reached_90"] = sum(p["steps_to_90"] is not None for p in per_seed)
    return groups


def markdown_table(group: dict[str, Any]) -> str:
    """The markdown report of one (task, quality) group."""
    lines = [f"# {group['task']}, {group['quality']} demonstrations", "",
             f"Env steps to {SUCCESS_THRESHOLD:.0%} eval success: the first evaluation "
             f"with eval_success ≥ {SUCCESS_THRESHOLD}. Mean success over the run: the mean "
             f"eval success over all of a run's evaluations (its lowest in brackets). "
             f"Dip → back: the lowest eval success after step 0 (where a BC-initialised "
             f"run's BC actor is evaluated), its first step, and the first later "
             f"evaluation at ≥ {SUCCESS_THRESHOLD}. "
             f"Mean ± std over the finished seeds. "
             f"Compute: {group['finished_cells']} finished cells, "
             f"{group['total_wall_time_s'] / 3600:.2f} h wall time summed over cells.",
             "", "| method | seeds | steps to 90 % success (per seed) | final success "
             "| final success per seed | final return | final return per seed "
             "| mean success over the run per seed (min) | dip → back at ≥ 0.9 (per seed) "
             "| wall time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for method, e in group["methods"].items():
        ps = [e["per_seed"][s] for s in e["seeds"]]
        steps = ", ".join("not reached" if p["steps_to_90"] is None else str(p["steps_to_90"])
                          for p in ps) or "–"
        succ = ", ".join(f"{p['final_eval_success']:.2f}" for p in ps) or "–"
        ret = ", ".join(f"{p['final_eval_return']:.1f}" for p in ps) or "–"
        run = ", ".join("–" if p["mean_eval_success"] is None else
                        f"{p['mean_eval_success']:.2f} ({p['min_eval_success']:.1f})"
                        for p in ps) or "–"
        dips = "; ".join(_fmt_dip(p["dip"]) for p in ps) or "–"
        wall = "–" if e["wall_time_s_mean"] is None else f"{e['wall_time_s_mean']:.0f}"
        seeds = ",".join(map(str, e["seeds"])) or "none"
        lines.append(f"| {e['label']} (`{method}`) | {seeds} | {steps} | "
                     f"{_fmt(e['final_eval_success'])} | {succ} | "
                     f"{_fmt(e['final_eval_return'], 1)} | {ret} | {run} | {dips} | {wall} |")
        if e["missing"]:
            notes.append(f"- `{method}`: no run folder for seed(s) "
                         f"{', '.join(map(str, e['missing']))}")
        for u in e["unfinished"]:
            notes.append(f"- `{method}` seed {u['seed']}: unfinished (no summary.json; "
                         f"last evaluation at step {u['last_eval_step']})")
    if notes:
        lines += ["", "Missing or unfinished cells (not in the statistics):", "", *notes]
    return "\n".join(lines) + "\n"


def plot_group(group: dict[str, Any], cells: list[Cell], path: Path) -> None:
    """Eval return and success against env steps, mean ± std over finished seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    finished = [c for c in cells if c.finished and c.rows]
    x_max = max((r["step"] for c in finished for r in c.rows), default=1.0)
    for i, (method, entry) in enumerate(group["methods"].items()):
        runs = [c for c in finished if c.method == method]
        if not runs:
            continue
        color = METHOD_COLORS.get(method, f"C{i % 10}")
        no_rl = all((c.summary or {}).get("env_steps") == 0 for c in runs)
        label = f"{entry['label']} (n={len(runs)})"
        for ax, key in zip(axes, ("eval_return", "eval_success")):
            if no_rl:  # BC: the cloned actor's score, flat over the whole budget
                finals = np.array([c.rows[-1][key] for c in runs])
                ax.axhline(finals.mean(), ls="--", color=color, label=label)
                ax.axhspan(finals.mean() - finals.std(), finals.mean() + finals.std(),
                           alpha=0.1, color=color)
                continue
            steps = sorted({r["step"] for c in runs for r in c.rows})
            per_step = [[r[key] for c in runs for r in c.rows if r["step"] == t and key in r]
                        for t in steps]
            mean = np.array([np.mean(v) for v in per_step])
            std = np.array([np.std(v) for v in per_step])
            ax.plot(steps, mean, color=color, label=label)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.15, color=color)
    for ax, name in zip(axes, ("eval return", "eval success")):
        ax.set_xlabel("environment steps")
        ax.set_ylabel(f"{name} (mean ± std over seeds)")
        ax.set_xlim(0, x_max)
        ax.grid(alpha=0.3)
    axes[1].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize="small")
    fig.suptitle(f"{group['task']}, {group['quality']} demonstrations")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_csv(group: dict[str, Any], path: Path) -> None:
    """One row per finished, unfinished or missing cell."""
    fields = ["task", "quality", "method", "seed", "status", "steps_to_90",
              "final_eval_success", "final_eval_return", "mean_eval_success",
              "min_eval_success", "dip_min", "dip_min_step", "dip_back_step", "env_steps",
              "wall_time_s"]
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, restval="")
        writer.writeheader()
        for method, e in group["methods"].items():
            base = {"task": group["task"], "quality": group["quality"], "method": method}
            for seed in e["seeds"]:
                per_seed = dict(e["per_seed"][seed])
                dip = per_seed.pop("dip") or {}
                per_seed.update({f"dip_{k}": v for k, v in dip.items()})
                writer.writerow({**base, "seed": seed, "status": "finished",
                                 **{k: ("" if v is None else v) for k, v in per_seed.items()}})
            for u in e["unfinished"]:
                writer.writerow({**base, "seed": u["seed"], "status": "unfinished"})
            for seed in e["missing"]:
                writer.writerow({**base, "seed": seed, "status": "missing"})


def write_reports(out: str | Path, *, quiet: bool = False) -> list[Path]:
    """Write the PNG, markdown, JSON and CSV of every (task, quality) under ``out``;
    returns the markdown paths."""
    out = Path(out)
    cells = discover(out)
    groups = summarize(cells, expected_cells(out))
    written = []
    for (task, quality), group in groups.items():
        stem = out / f"{task}_{quality}"
        group_cells = [c for c in cells if (c.task, c.quality) == (task, quality)]
        plot_group(group, group_cells, stem.with_suffix(".png"))
        table = markdown_table(group)
        stem.with_suffix(".md").write_text(table)
        stem.with_suffix(".json").write_text(json.dumps(group, indent=2, default=str))
        write_csv(group, stem.with_suffix(".csv"))
        written.append(stem.with_suffix(".md"))
        if not quiet:
            print(table)
    if not groups and not quiet:
        print(f"no run folders under {out / 'runs'}")
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", nargs="?", default="benchmarks/results/sample_efficiency",
                        help="harness output folder (the one holding runs/)")
    parser.add_argument("--quiet", action="store_true", help="do not print the tables")
    args = parser.parse_args(argv)
    for path in write_reports(args.out, quiet=args.quiet):
        print(f"wrote {path.with_suffix('')}.{{md,png,json,csv}}")


if __name__ == "__main__":
    main()
