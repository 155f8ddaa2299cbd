"""Run-folder outputs of the recipes: ``metrics.csv`` (one row per evaluation),
``summary.json``, a learning-curve PNG, and scalar logging through TorchRL's
loggers (CSV always; TensorBoard / wandb when installed and asked for).
"""
from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import torch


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


def clear_partial_run(run_dir: str | Path) -> None:
    """Remove what an interrupted run left in ``run_dir`` (``metrics.csv``, its
    logs, the curve, the actor and its checkpoints), so a restarted run starts clean. A finished
    run (one with ``summary.json``) is never touched."""
    run_dir = Path(run_dir)
    if (run_dir / "summary.json").exists():
        return
    for name in ("metrics.csv", "learning_curve.png", "actor.pt", "summary.json.tmp"):
        (run_dir / name).unlink(missing_ok=True)
    shutil.rmtree(run_dir / "logs", ignore_errors=True)
    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)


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


@dataclass
class Task:
    """A recipe's training env, evaluation env and demonstrations."""

    env: Any
    eval_env: Any
    action_spec: Any
    observation_dim: int
    action_dim: int
    demos: Any


def make_task(cfg: Any, device: torch.device) -> Task:
    """Build the envs of ``cfg.env`` (seeded from ``cfg.seed``; the evaluation env
    with a different seed) and roll the scripted expert for ``cfg.demos``."""
    from rlshape.envs import expert_demos, make_env

    env = make_env(cfg.env.name, **cfg.env.kwargs)
    env.set_seed(cfg.seed)
    eval_env = make_env(cfg.env.name, **cfg.env.kwargs)
    eval_env.set_seed(cfg.seed + 10_000)
    action_spec = env.action_spec_unbatched.to(device)
    demos = expert_demos(cfg.env.name, cfg.demos.episodes, quality=cfg.demos.quality,
                         noise=cfg.demos.noise, seed=cfg.seed, **cfg.env.kwargs)
    print(f"{cfg.env.name}: {demos.shape[0]} demo pairs from {cfg.demos.episodes} "
          f"{cfg.demos.quality} episodes")
    return Task(env, eval_env, action_spec, env.observation_spec["observation"].shape[-1],
                action_spec.shape[-1], demos)


POTENTIAL_KINDS: tuple[str, ...] = ("nf", "flow", "gan", "none")
#: what ``potential.scale=auto`` uses where a config lacks the key (the values of
#: ``recipes/config/td3_shaping.yaml``; read by validation and by the fit alike)
AUTO_SCALE_DEFAULTS: dict[str, Any] = {"auto_scale_rule": "gradient",
                                       "auto_scale_gradient": 1.0, "auto_scale_target": 0.2}


def validate_config(cfg: Any, num_demo_pairs: int) -> None:
    """Refuse a recipe config whose values contradict each other or the task.

    Called by the recipes once the demos are built, before anything is fitted.
    ``cfg`` holds ``env``, ``potential`` and one algorithm section, ``td3`` or
    ``sac``. Checks: ``env.name`` is a task and ``potential.kind`` a potential
    (the valid names are listed); ``1 <= nstep <= env.horizon``; the demo batch
    of the actor update (used with a potential or ``td3.bc_lambda``) is not above
    ``num_demo_pairs``; ``td3.demo_critic_fraction`` lies in ``[0, 1)``;
    ``td3.target_update`` is ``epoch`` or ``step``; ``potential.auto_scale_rule`` is
    ``drop`` or ``gradient`` and ``auto_scale_gradient`` > 0; ``obs_norm`` and
    ``critic_layer_norm`` are booleans; ``bc.only`` has BC epochs;
    ``checkpoint.every`` is a positive number of env steps or null. The env
    and method *config groups* are checked by Hydra itself, which lists the
    available options. Raises ``ValueError`` listing every problem found.
    """
    from rlshape.envs import TASK_NAMES

    problems = []
    if cfg.env.name not in TASK_NAMES:
        problems.append(f"env.name={cfg.env.name!r} is not a known task; valid: "
                        f"{', '.join(TASK_NAMES)}")
    kind = cfg.potential.kind
    if kind is not None and kind not in POTENTIAL_KINDS:
        problems.append(f"potential.kind={kind!r} is not a potential; valid: "
                        f"{', '.join(POTENTIAL_KINDS)}")
    from rlshape.potentials.autoscale import AUTO_SCALE_RULES

    rule = cfg.potential.get("auto_scale_rule", AUTO_SCALE_DEFAULTS["auto_scale_rule"])
    if rule not in AUTO_SCALE_RULES:
        problems.append(f"potential.auto_scale_rule={rule!r} must be "
                        + " or ".join(repr(r) for r in AUTO_SCALE_RULES))
    slope = cfg.potential.get("auto_scale_gradient", AUTO_SCALE_DEFAULTS["auto_scale_gradient"])
    if isinstance(slope, bool) or not isinstance(slope, (int, float)) or not slope > 0:
        problems.append(f"potential.auto_scale_gradient={slope!r} must be a number > 0")
    algo = "td3" if "td3" in cfg else "sac"
    section = cfg[algo]
    if not 1 <= section.nstep <= cfg.env.horizon:
        problems.append(f"{algo}.nstep={section.nstep} must be between 1 and the episode "
                        f"length env.horizon={cfg.env.horizon}")
    uses_demos = kind not in (None, "none") or section.get("bc_lambda") is not None
    batch = section.demo_batch_size
    if batch < 0 or (uses_demos and batch > num_demo_pairs):
        problems.append(f"{algo}.demo_batch_size={batch} must be between 0 and the "
                        f"{num_demo_pairs} demo pairs (raise demos.episodes or lower it)")
    fraction = section.get("demo_critic_fraction")
    if fraction is not None and not 0.0 <= fraction < 1.0:
        problems.append(f"{algo}.demo_critic_fraction={fraction} must be in [0, 1)")
    target_update = section.get("target_update")
    if target_update is not None and target_update not in ("epoch", "step"):
        problems.append(f"{algo}.target_update={target_update!r} must be 'epoch' or 'step'")
    for key in ("obs_norm", "critic_layer_norm"):  # a string such as "demos" is refused
        if not isinstance(section.get(key, False), bool):
            problems.append(f"{algo}.{key}={section.get(key)!r} must be true or false")
    bc = cfg.get("bc")
    from rlshape.objectives.proposals import PROPOSALS, SELECTION_RULES

    init = section.get("critic_init", "default")
    if init not in ("auto", "default", "pessimistic"):
        problems.append(f"{algo}.critic_init={init!r} must be 'auto', 'default' or 'pessimistic'")
    bound = section.get("return_bound", "none")
    if bound not in ("auto", "demos", "none"):
        problems.append(f"{algo}.return_bound={bound!r} must be 'auto', 'demos' or 'none'")
    elif bound == "demos" and not section.get("demo_critic_fraction"):
        problems.append(f"{algo}.return_bound=demos needs demo transitions in the critic "
                        f"batches ({algo}.demo_critic_fraction > 0)")
    proposal = section.get("proposal", "none") if algo == "td3" else "none"
    if proposal not in PROPOSALS:
        problems.append(f"td3.proposal={proposal!r} must be one of {', '.join(PROPOSALS)}")
    elif section.get("proposal_rule", "confident") not in SELECTION_RULES:
        problems.append(f"td3.proposal_rule={section.get('proposal_rule')!r} must be one of "
                        f"{', '.join(SELECTION_RULES)}")
    elif proposal == "bc" and (bc is None or bc.epochs <= 0):
        problems.append("td3.proposal=bc needs bc.epochs > 0 (the reference is the BC actor)")
    if bc is not None and bc.get("only") and bc.epochs <= 0:
        problems.append("bc.only=true needs bc.epochs > 0 (it evaluates the BC-trained actor)")
    every = (cfg.get("checkpoint") or {}).get("every")
    if every is not None and (isinstance(every, bool) or not isinstance(every, int) or every <= 0):
        problems.append(f"checkpoint.every={every!r} must be a positive number of env steps "
                        "(or null: checkpoints on SIGINT/SIGTERM only)")
    if problems:
        raise ValueError("inconsistent config:\n  " + "\n  ".join(problems))


def fit_potential_from_config(cfg: Any, demos, observation_dim: int, action_dim: int, *,
                              seed: int, progress: bool, device: torch.device,
                              exploration_noise: float | None = None,
                              gamma: float | None = None):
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
    (opt-in, e.g. ``bfloat16``) sets :attr:`PotentialBase.compute_dtype`."""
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
        if cfg.get("distill"):  # opt-in (issue 10): a small MLP Φ_d ≈ Φ replaces Φ
            from rlshape.potentials import DistilledPotential

            potential = DistilledPotential.distill(potential, demos, seed=seed,
                                                   exploration_noise=exploration_noise or 0.2)
            h = potential.history
            print(f"potential.distill: held-out RMSE {h['val_rmse'][-1]:.3g} "
                  f"(std of Φ {h['teacher_std']:.3g})")
        if cfg.get("compute_dtype"):  # opt-in (issue 10): the frozen Φ's matmuls in bf16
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


__all__ = ["RunRecorder", "Task", "clear_partial_run", "seed_everything", "finished_summary", "make_task", "plot_learning_curve", "select_device",
           "fit_potential_from_config", "schedule_from_config", "validate_config",
           "POTENTIAL_KINDS"]
