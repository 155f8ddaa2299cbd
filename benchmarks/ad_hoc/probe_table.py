"""Summarise short recipe runs (probes) into one markdown table and a plot.

    python benchmarks/ad_hoc/probe_table.py RUN_DIR [RUN_DIR ...] --out benchmarks/results/<name>

For each run folder (a ``recipes/td3_shaping.py`` output with ``metrics.csv`` and
``.hydra/``, or a probe's run folder whose ``summary.json`` holds the config) it copies ``metrics.csv`` and the resolved config to
``<out>/<run>.csv`` / ``<out>/<run>.config.yaml``, and writes ``<out>/probes.md``:
the task, the options that the probes vary (those of :data:`OPTIONS` whose value
differs between the runs, read from the resolved config, so a row says what actually
ran), the eval success at every evaluation and its mean after step 0, the last
return, the drift ‖π(s_d) − a_d‖ at the last evaluation and the share of states
where the reference proposal acted. ``<out>/probes.png`` shows the success curves.
"""
from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

import yaml

#: config entries that tell the probes apart (dotted paths; missing = not in that commit)
OPTIONS = ["potential.kind", "bc.epochs", "td3.proposal", "td3.proposal_rule",
           "td3.proposal_margin", "td3.critic_init", "td3.return_bound",
           "experimental.return_bound", "td3.calibration", "td3.target_update",
           "td3.actor_lr", "potential.observation_smoothing", "potential.auto_scale.gradient",
           "td3.bc_lambda", "method.bc_lambda", "experimental.bc_anchor",
           "experimental.bc_anchor_until", "td3.bc_anchor", "td3.bc_anchor_until",
           "experimental.critic_layer_norm", "potential.fit.observation_smoothing",
           "potential.fit.offset_margin", "td3.demo_critic_fraction"]


def _get(cfg: dict, dotted: str):
    node = cfg
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return "–"
        node = node[part]
    return node


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def summarise(run: Path, out: Path) -> dict:
    shutil.copy(run / "metrics.csv", out / f"{run.name}.csv")
    hydra, copy = run / ".hydra" / "config.yaml", out / f"{run.name}.config.yaml"
    if hydra.exists():  # the recipe's resolved config
        cfg = yaml.safe_load(hydra.read_text())
        shutil.copy(hydra, copy)
    else:  # a probe's run folder: the config is in summary.json
        cfg = json.loads((run / "summary.json").read_text())["config"]
        copy.write_text(yaml.safe_dump(cfg, sort_keys=False))
    rows = _rows(run / "metrics.csv")
    last = rows[-1]
    return {
        "run": run.name, "task": cfg["env"]["name"], "seed": cfg["seed"],
        **{k: _get(cfg, k) for k in OPTIONS},
        "success": " ".join(f"{float(r['eval_success']):.1f}" for r in rows),
        "steps": [int(float(r["step"])) for r in rows],
        "curve": [float(r["eval_success"]) for r in rows],
        "mean_after_0": (sum(float(r["eval_success"]) for r in rows[1:]) / (len(rows) - 1)
                         if len(rows) > 1 else float("nan")),
        "last_step": int(float(last["step"])), "last_return": float(last["eval_return"]),
        "drift": last.get("diag/demo/drift") or "–",
        "reference_share": last.get("proposal/reference_share") or "–",
    }


def varying(entries: list[dict]) -> list[str]:
    """The :data:`OPTIONS` whose value is not the same in every entry (all of them for
    one entry)."""
    if len(entries) < 2:
        return list(OPTIONS)
    return [k for k in OPTIONS if len({str(e[k]) for e in entries}) > 1]


def write_table(entries: list[dict], out: Path) -> Path:
    options = varying(entries)
    heads = ["run", "task", "seed", *options, "eval success at each evaluation",
             "mean after step 0", "last step", "last return", "drift", "π_ref share"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for e in entries:
        cells = [e["run"], e["task"], e["seed"], *[e[k] for k in options], e["success"],
                 f"{e['mean_after_0']:.2f}", e["last_step"], f"{e['last_return']:.1f}",
                 e["drift"], e["reference_share"]]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    path = out / "probes.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def plot(entries: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({e["task"] for e in entries})
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for e in entries:
            if e["task"] == task:
                ax.plot(e["steps"], e["curve"], marker=".", label=e["run"])
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.set_ylabel("eval success")
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=6)
    fig.tight_layout()
    path = out / "probes.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="recipe run folders")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    missing = [r for r in args.runs if not (r / "metrics.csv").exists() or not (
        (r / ".hydra" / "config.yaml").exists() or (r / "summary.json").exists())]
    if missing:
        raise SystemExit(f"not recipe run folders (no metrics.csv, or neither "
                         f".hydra/config.yaml nor summary.json): "
                         f"{', '.join(map(str, missing))}")
    entries = [summarise(r, args.out) for r in args.runs]
    print(write_table(entries, args.out).read_text())
    print(plot(entries, args.out))


if __name__ == "__main__":
    main()
