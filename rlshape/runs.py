"""The recipes' start-up and run-folder outputs: device and thread choice, seeding,
the potential fitted from a config, the k_t schedule, and ``metrics.csv`` (one row per
evaluation), ``summary.json``, a learning-curve PNG and scalar logging through
TorchRL's loggers (CSV always; TensorBoard / wandb when installed and asked for).
Config validation lives in :mod:`rlshape.config`, the task (envs and demos) in
:mod:`rlshape.tasks`; both are re-exported here.
"""
from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterable

import torch

from rlshape.config import AUTO_SCALE_DEFAULTS, POTENTIAL_KINDS, validate_config  # noqa: F401
from rlshape.tasks import Task, describe_demos, load_task_demos, make_task  # noqa: F401


def select_device(spec: str = "auto") -> torch.device:
    """``"auto"`` → CUDA when available, else CPU; anything else is passed to torch."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(spec)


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


def apply_threads(spec: Any = "auto") -> int:
    """Set torch's intra-op thread count for this process and return it.

    ``"auto"`` (the recipes' default) is one thread: the networks here are small
    (3×256, batch 256), and two threads on a pair of cores shared with any other
    job spin against each other (measured on the 2-core machine: the default
    Reach-2D recipe took 144 s with one thread beside another job, and was about
    6× slower with torch's default of two). A number sets that many threads.
    """
    threads = 1 if spec in (None, "auto") else int(spec)
    if threads < 1:
        raise ValueError(f"threads={spec!r} must be auto or an integer >= 1")
    torch.set_num_threads(threads)
    return threads


def seed_everything(seed: int, *, deterministic: bool = False) -> None:
    """Seed torch, numpy and ``random`` from ``seed``.

    On CPU, a run is then reproducible (identical ``metrics.csv`` apart from the
    ``wall_time_s`` column) for the same config, seed, thread count
    (``OMP_NUM_THREADS`` / ``torch.set_num_threads``), hardware and library
    versions: float reductions are summed in an order that depends on those.
    ``deterministic=True`` also makes torch refuse kernels without a
    deterministic implementation (``torch.use_deterministic_algorithms``) and
    sets ``CUBLAS_WORKSPACE_CONFIG``, which CUDA runs need to be reproducible;
    it can raise on an op that has no deterministic version.
    """
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True)


def fit_potential_from_config(cfg: Any, demos, observation_dim: int, action_dim: int, *,
                              seed: int, progress: bool, device: torch.device,
                              exploration_noise: float | None = None,
                              gamma: float | None = None, fit: bool = True):
    """Build, fit (batched over the ensemble) and freeze the potential described by
    a recipe's ``potential`` config; ``None`` when ``cfg.kind == "none"``.

    A flow's ``action_smoothing`` left at ``null`` is set to ``exploration_noise``
    (when given): Φ then keeps its slope towards the demonstrated actions out to
    the noise the exploring policy adds (see ``PotentialBase.smoothing_std``).
    ``scale: auto`` chooses k after fitting with
    :func:`rlshape.potentials.auto_scale` (needs ``exploration_noise`` and
    ``gamma``), by ``auto_scale_rule`` (missing: ``gradient``, k from Φ's slope
    with target ``auto_scale_gradient``; ``drop``: the thesis's §5.4 rule with
    target ``auto_scale_target``), and prints it. ``distill: true``
    (opt-in, e.g. ``+potential.distill=true``) then replaces the fitted potential by
    a :class:`~rlshape.potentials.DistilledPotential` fitted to it. ``compute_dtype``
    (opt-in, e.g. ``bfloat16``) sets :attr:`PotentialBase.compute_dtype`.
    ``fit=False`` returns the potential unfitted (a resumed run loads its fitted
    weights and k from the checkpoint)."""
    from rlshape.models import make_potential

    # options every potential takes, then those of one kind only (the others' constructors
    # do not accept them); null means the potential's own default
    own = {"nf": ("offset_margin",), "flow": ("offset_margin",),
           "gan": ("negatives", "floor_margin")}.get(cfg.kind, ())
    extra = {k: float(cfg[k]) for k in ("action_smoothing", "observation_smoothing",
                                        "action_std_floor", *own) if cfg.get(k) is not None}
    if cfg.kind in ("nf", "flow") and "action_smoothing" not in extra and exploration_noise:
        extra["action_smoothing"] = float(exploration_noise)
    auto = cfg.scale == "auto"
    if auto and (exploration_noise is None or gamma is None):
        raise ValueError("potential.scale=auto needs the exploration noise and gamma")
    potential = make_potential(cfg.kind, observation_dim, action_dim, ensemble=cfg.ensemble,
                               scale=1.0 if auto else float(cfg.scale),
                               grad_penalty=cfg.grad_penalty, **extra)
    if potential is not None and not fit:
        if cfg.get("distill"):
            from rlshape.potentials import DistilledPotential

            potential = DistilledPotential(observation_dim, action_dim)
        if cfg.get("compute_dtype"):
            potential.compute_dtype = str(cfg.compute_dtype)
        return potential.to(device)
    if potential is not None:
        fit_kwargs = {} if cfg.epochs is None else {"epochs": cfg.epochs}
        if cfg.get("val_fraction") is not None:  # 0: fit on every demo pair (Algorithm 2)
            fit_kwargs["val_fraction"] = cfg.val_fraction
        potential.fit(demos, progress=progress, seed=seed, **fit_kwargs)
        if auto:
            from rlshape.potentials import auto_scale

            opts = {key: cfg.get(key, value) for key, value in AUTO_SCALE_DEFAULTS.items()}
            k = auto_scale(potential, demos, exploration_noise=exploration_noise, gamma=gamma,
                           target=float(opts["auto_scale_target"]), seed=seed,
                           rule=str(opts["auto_scale_rule"]),
                           gradient_target=float(opts["auto_scale_gradient"]))
            print(f"potential.scale=auto: k = {k:.3g}")
        if cfg.get("distill"):  # opt-in: a small MLP Φ_d ≈ Φ replaces Φ
            from rlshape.potentials import DistilledPotential

            potential = DistilledPotential.distill(potential, demos, seed=seed,
                                                   exploration_noise=exploration_noise or 0.2)
            h = potential.history
            print(f"potential.distill: held-out RMSE {h['val_rmse'][-1]:.3g} "
                  f"(std of Φ {h['teacher_std']:.3g})")
        if cfg.get("compute_dtype"):  # opt-in: the frozen Φ's matmuls in bf16
            potential.compute_dtype = str(cfg.compute_dtype)
        potential.to(device)
    return potential


def schedule_from_config(cfg: Any):
    """Constant k, or linear decay to 0 from ``decay_start`` over ``decay_window``."""
    from rlshape.schedules import ConstantSchedule, LinearDecaySchedule

    if cfg.decay_start is None:
        return ConstantSchedule(1.0)
    return LinearDecaySchedule(1.0, int(cfg.decay_start), int(cfg.decay_window))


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


__all__ = ["RunRecorder", "Task", "apply_threads", "clear_partial_run", "describe_demos", "load_task_demos", "seed_everything", "finished_summary", "make_task", "plot_learning_curve", "select_device",
           "fit_potential_from_config", "schedule_from_config", "validate_config",
           "POTENTIAL_KINDS"]
