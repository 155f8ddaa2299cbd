"""A recipe's task: its training and evaluation envs and its demonstrations, with
where they came from (the scripted expert, a saved dataset or a Minari dataset)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from rlshape.config import setting


@dataclass
class Task:
    """A recipe's training env, evaluation env and demonstrations."""

    env: Any
    eval_env: Any
    action_spec: Any
    observation_dim: int
    action_dim: int
    demos: Any
    #: where the demos came from and how many there are (written to summary.json)
    demo_source: dict[str, Any] | None = None


def _episode_count(demos: Any) -> int | None:
    if "episode" in demos.keys():
        return int(demos.get("episode").unique().numel())
    if ("next", "done") in demos.keys(True):
        return int(demos.get(("next", "done")).sum())
    return None


def load_task_demos(cfg: Any, env: Any) -> tuple[Any, dict[str, Any]]:
    """The demos of a recipe config and a description of their source.

    ``demos.path`` (a dataset saved by :func:`rlshape.data.save_demos` or
    ``python -m rlshape.demos make``) or ``demos.minari`` (a Minari dataset id or
    directory) are read and validated against ``env``'s observation width, action
    width and action box (:func:`rlshape.data.validate_demos`); otherwise the
    task's scripted expert rolls ``demos.episodes`` episodes of ``demos.quality``.
    """
    from rlshape.data import import_minari, load_demos, validate_demos
    from rlshape.data.datasets import env_bounds

    section = cfg.demos
    path, minari = section.get("path"), section.get("minari")
    if path is not None and minari is not None:
        raise ValueError(f"demos.path={path!r} and demos.minari={minari!r}: give one source")
    if path is not None:
        demos = load_demos(Path(str(path)).expanduser(), env=env)
        source = {"source": "path", "path": str(path)}
    elif minari is not None:
        demos = validate_demos(import_minari(str(minari)), **env_bounds(env),
                               where=f"demos.minari={minari}")
        source = {"source": "minari", "dataset": str(minari)}
    else:
        from rlshape.envs import expert_demos

        demos = expert_demos(cfg.env.name, section.episodes, quality=section.quality,
                             noise=section.noise, seed=cfg.seed, **cfg.env.kwargs)
        source = {"source": "expert", "quality": str(section.quality),
                  "noise": float(section.noise)}
    source.update(pairs=int(demos.shape[0]), episodes=_episode_count(demos))
    return demos, source


def describe_demos(task_name: str, source: dict[str, Any]) -> str:
    """One line for the run's log: the demos' source and counts."""
    where = {"path": lambda: f"saved dataset {source.get('path')}",
             "minari": lambda: f"Minari dataset {source.get('dataset')}",
             "expert": lambda: f"{source.get('quality')} scripted expert"}[source["source"]]()
    episodes = source.get("episodes")
    return (f"{task_name}: {source['pairs']} demo pairs"
            + (f" from {episodes} episodes" if episodes is not None else "") + f" ({where})")


def make_task(cfg: Any, device: torch.device) -> Task:
    """Build the envs of ``cfg.env`` (seeded from ``cfg.seed``; the evaluation env
    with a different seed) and the demos of ``cfg.demos`` (:func:`load_task_demos`).

    With ``env.num_envs > 1`` both envs step that many copies of the task at once
    (batch size ``[num_envs]``): the collector gathers ``frames_per_batch`` steps
    across them, and an evaluation plays ``num_envs`` episodes per rollout.
    """
    from rlshape.envs import make_env

    kwargs = dict(cfg.env.kwargs)
    if (num_envs := setting(cfg, "env.num_envs")) != 1:
        kwargs["num_envs"] = num_envs
    try:
        env = make_env(cfg.env.name, **kwargs)
    except TypeError as err:  # an argument the task does not take
        shown = f"env.kwargs={dict(cfg.env.kwargs)}" + (
            f", env.num_envs={num_envs}" if num_envs != 1 else "")
        raise ValueError(f"{shown} refused by {cfg.env.name}: {err}") from err
    env.set_seed(cfg.seed)
    eval_env = make_env(cfg.env.name, **kwargs)
    eval_env.set_seed(cfg.seed + 10_000)
    action_spec = env.action_spec_unbatched.to(device)
    demos, source = load_task_demos(cfg, env)
    print(describe_demos(cfg.env.name, source))
    return Task(env, eval_env, action_spec, env.observation_spec["observation"].shape[-1],
                action_spec.shape[-1], demos, source)


__all__ = ["Task", "describe_demos", "load_task_demos", "make_task"]
