"""A run's records: ``metrics.csv`` (one row per evaluation), ``summary.json``, the
learning-curve PNG and per-update scalars through TorchRL's loggers (CSV always;
TensorBoard / wandb when installed and asked for); and what an interrupted run leaves
behind (:data:`PARTIAL_OUTPUTS`, :func:`clear_partial_run`).
"""
from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterable


def _available_backends(requested: str | Iterable[str]) -> list[str]:
    if requested == "auto":
        backends = ["csv"]
        if importlib.util.find_spec("tensorboard") is not None:
            backends.append("tensorboard")
        if importlib.util.find_spec("wandb") is not None and (
            os.environ.get("WANDB_API_KEY") or os.environ.get("WANDB_MODE")
        ):
            backends.append("wandb")
        return backends
    return [requested] if isinstance(requested, str) else list(requested)


class RunRecorder:
    """Writes a recipe's run folder.

    Args:
        run_dir: the folder (created if needed).
        config: the resolved config, stored in ``summary.json``.
        backends: ``"auto"`` or a list of TorchRL logger names (``"csv"``,
            ``"tensorboard"``, ``"wandb"``) for per-update scalars.
        exp_name: experiment name given to TorchRL's loggers.
        optimal_return: the task's known optimal return, if any (see
            :attr:`steps_to_optimal`).
    """

    def __init__(
        self,
        run_dir: str | Path,
        config: dict[str, Any],
        *,
        backends: str | Iterable[str] = "auto",
        exp_name: str = "rlshape",
        optimal_return: float | None = None,
    ) -> None:
        from torchrl.record.loggers import get_logger

        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.config = config
        self.optimal_return = optimal_return
        self.rows: list[dict[str, float]] = []
        self.loggers = [
            get_logger(name, logger_name=str(self.run_dir / "logs"), experiment_name=exp_name)
            for name in _available_backends(backends)
        ]

    @property
    def steps_to_optimal(self) -> int | None:
        """First evaluation step from which every later evaluation (the last one
        included) is optimal: success 1 and return ≥ ``optimal_return``; ``None``
        if the last one is not, or no optimum is known."""
        if self.optimal_return is None:
            return None
        first = None
        for row in self.rows:
            optimal = (row["eval_success"] == 1.0
                       and row["eval_return"] >= self.optimal_return - 1e-6)
            first = (row["step"] if first is None else first) if optimal else None
        return None if first is None else int(first)

    def log_scalars(self, values: dict[str, float], step: int) -> None:
        """Per-update scalars (losses, …) to TorchRL's loggers."""
        for logger in self.loggers:
            for name, value in values.items():
                logger.log_scalar(name, float(value), step=step)

    def log_eval(self, row: dict[str, float]) -> None:
        """Append one evaluation row (must contain ``step``) to ``metrics.csv``."""
        self.rows.append(dict(row))
        self.log_scalars({k: v for k, v in row.items() if k != "step"}, int(row["step"]))
        self._write_metrics()

    def restore_rows(self, rows: Iterable[dict[str, float]]) -> None:
        """Replace the evaluation rows by ``rows`` (a resumed run's rows up to its
        checkpoint) and rewrite ``metrics.csv`` with exactly those."""
        self.rows = [dict(r) for r in rows]
        if self.rows:
            self._write_metrics()
        else:
            (self.run_dir / "metrics.csv").unlink(missing_ok=True)

    def _write_metrics(self) -> None:
        path = self.run_dir / "metrics.csv"
        fields = list(dict.fromkeys(k for r in self.rows for k in r))  # columns may appear later
        tmp = path.with_name("metrics.csv.tmp")
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=fields, restval="")
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, path)

    def finish(self, summary: dict[str, Any], title: str = "") -> dict[str, Any]:
        """Write ``summary.json`` (``summary``, the last evaluation as
        ``final_eval_success`` / ``final_eval_return``, ``steps_to_optimal``, the run
        folder and the config) and ``learning_curve.png``; print a one-line result."""
        last = self.rows[-1] if self.rows else {}
        summary = {"final_eval_success": last.get("eval_success"),
                   "final_eval_return": last.get("eval_return"), **summary,
                   "steps_to_optimal": self.steps_to_optimal, "run_dir": str(self.run_dir),
                   "config": self.config}
        # written atomically: a cell killed mid-write never leaves a partial
        # summary.json, which the harness would take for a finished run
        tmp = self.run_dir / "summary.json.tmp"
        with open(tmp, "w") as fh:
            json.dump(summary, fh, indent=2, default=str)
        os.replace(tmp, self.run_dir / "summary.json")
        if self.rows:
            plot_learning_curve(self.rows, self.run_dir / "learning_curve.png", title=title)
        wall = summary.get("wall_time_s")
        print(f"final eval: success {summary['final_eval_success']}, return "
              f"{summary['final_eval_return']}; {summary.get('env_steps')} env steps"
              f"{f' in {wall:.0f} s' if wall is not None else ''} -> {self.run_dir}")
        return summary


def finished_summary(run_dir: str | Path) -> dict[str, Any] | None:
    """The ``summary.json`` of a finished run in ``run_dir``, or ``None`` when the
    run has not finished (no file, or an unreadable one)."""
    path = Path(run_dir) / "summary.json"
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


#: what a run writes into its folder before it finishes (``summary.json`` comes last)
PARTIAL_OUTPUTS: tuple[str, ...] = ("metrics.csv", "learning_curve.png", "actor.pt", "logs")


def clear_partial_run(run_dir: str | Path) -> None:
    """Remove what an interrupted run left in ``run_dir`` (``metrics.csv``, its
    logs, the curve, the actor and its checkpoints), so a restarted run starts clean. A finished
    run (one with ``summary.json``) is never touched."""
    run_dir = Path(run_dir)
    if (run_dir / "summary.json").exists():
        return
    for name in (*PARTIAL_OUTPUTS, "summary.json.tmp", "checkpoints"):
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)


def plot_learning_curve(rows: list[dict[str, float]], path: str | Path, title: str = "") -> None:
    """Eval return and success rate against environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in rows]
    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(9, 3.5))
    ax_r.plot(steps, [r["eval_return"] for r in rows], marker="o", ms=3)
    ax_r.set_xlabel("environment steps")
    ax_r.set_ylabel("eval return")
    ax_s.plot(steps, [r["eval_success"] for r in rows], marker="o", ms=3, color="C2")
    ax_s.set_xlabel("environment steps")
    ax_s.set_ylabel("eval success rate")
    ax_s.set_ylim(-0.05, 1.05)
    for ax in (ax_r, ax_s):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


__all__ = ["PARTIAL_OUTPUTS", "RunRecorder", "clear_partial_run", "finished_summary",
           "plot_learning_curve"]
