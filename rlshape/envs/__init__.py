"""Tasks as TorchRL environments, and scripted experts that produce demonstrations.

``make_env(name, **kwargs)`` and ``expert_demos(name, num_episodes, ...)`` dispatch
on the task name (thesis Table 5.1):

=====================  ======  ======  =======
name                   dim S   dim A   horizon
=====================  ======  ======  =======
``reach2d``            2       2       20
``peg2d``              6       4       40
``peg3d``              6       4       40
``fetch-pick-place``   25      4       40
``mw-button-press``    9/39    4       150
``mw-drawer-close``    9/39    4       150
``mw-hammer``          9/39    4       150
=====================  ======  ======  =======

Every env reports ``("next", "reward")`` in {-1, 0} and ``("next", "is_success")``.
Simulator back-ends (MuJoCo, gymnasium-robotics, MetaWorld) are imported lazily,
only when their task is requested.
"""
from __future__ import annotations

import importlib
from typing import Any

from tensordict import TensorDictBase
from torchrl.envs import EnvBase

# name -> (module, keyword arguments bound for that task). Each module defines
# ``make(**kwargs) -> EnvBase`` and ``expert_demos(num_episodes, *, quality,
# noise, seed, **kwargs) -> TensorDict``.
_TASKS: dict[str, tuple[str, dict[str, Any]]] = {
    "reach2d": ("rlshape.envs.reach2d", {}),
    "peg2d": ("rlshape.envs.peg_expert", {"planar": True}),  # its make is peg.make
    "peg3d": ("rlshape.envs.peg_expert", {"planar": False}),
    "fetch-pick-place": ("rlshape.envs.fetch", {}),
    "mw-button-press": ("rlshape.envs.metaworld", {"task": "button-press-v3"}),
    "mw-drawer-close": ("rlshape.envs.metaworld", {"task": "drawer-close-v3"}),
    "mw-hammer": ("rlshape.envs.metaworld", {"task": "hammer-v3"}),
}

TASK_NAMES: tuple[str, ...] = tuple(_TASKS)
# demo qualities beyond "optimal" / "suboptimal" (the pegs: the lift-only set of §5.5)
_QUALITIES = {name: ("optimal", "suboptimal", "suboptimal-lift") for name in ("peg2d", "peg3d")}


def _task_module(name: str):
    if name not in _TASKS:
        raise ValueError(
            f"unknown task name {name!r}; known tasks: {', '.join(TASK_NAMES)}"
        )
    module_name, bound = _TASKS[name]
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:  # a simulator back-end is missing
        raise ImportError(
            f"task {name!r} needs an optional dependency that is not installed "
            f"({err}); install it with `pip install -e '.[robotics]'`"
        ) from err
    return module, bound


def make_env(name: str, **kwargs: Any) -> EnvBase:
    """Build the TorchRL env of task ``name``; ``kwargs`` go to its factory.

    Examples:
        >>> import torch
        >>> env = make_env("reach2d")
        >>> td = env.reset()
        >>> td["observation"].shape, env.action_spec.shape
        (torch.Size([2]), torch.Size([2]))
        >>> td = env.step(td.set("action", torch.ones(2)))  # away from the goal set
        >>> td["next", "reward"], td["next", "is_success"]
        (tensor([-1.]), tensor([False]))
        >>> make_env("reach2d", batch_size=[4]).reset()["observation"].shape
        torch.Size([4, 2])

        ``num_envs`` copies stepped together (the robot tasks: one gymnasium vector
        env; copy ``i`` of an env seeded ``s`` is the env seeded ``s + i``):

        >>> make_env("reach2d", num_envs=3).batch_size
        torch.Size([3])
    """
    module, bound = _task_module(name)
    return module.make(**{**bound, **kwargs})


def expert_demos(
    name: str,
    num_episodes: int,
    *,
    quality: str = "optimal",
    noise: float = 0.0,
    seed: int = 0,
    **kwargs: Any,
) -> TensorDictBase:
    """Roll out task ``name``'s scripted expert and return a demo TensorDict.

    Args:
        name: task name (see module docstring).
        num_episodes: number of (successful, unless the task's ``only_success=False``
            is passed) episodes to return.
        quality: ``"optimal"`` or ``"suboptimal"`` (slower / detouring experts,
            thesis §5.3); the pegs also take ``"suboptimal-lift"`` (their
            ``"suboptimal"`` set adds push-away demos, §5.5).
        noise: std of Gaussian noise added to the expert's actions (thesis §5.3).
        seed: random seed of the rollouts.

    Returns:
        A TensorDict with batch size ``[N]`` and keys ``"observation"``,
        ``"action"``, ``("next", "observation")``, ``("next", "reward")``,
        ``("next", "is_success")``, ``"episode"`` and ``"step"``.

    Examples:
        Three optimal Reach-2D episodes of the 20-step horizon, each at the goal
        after 7 steps of reward −1:

        >>> demos = expert_demos("reach2d", 3)
        >>> demos.shape, demos["observation"].shape, demos["action"].shape
        (torch.Size([60]), torch.Size([60, 2]), torch.Size([60, 2]))
        >>> demos["episode"].unique().tolist()
        [0, 1, 2]
        >>> float(demos["next", "reward"].sum()) / 3
        -7.0
        >>> bool(demos["next", "is_success"][demos["step"] == 19].all())
        True
    """
    qualities = _QUALITIES.get(name, ("optimal", "suboptimal"))
    if name in _TASKS and quality not in qualities:
        raise ValueError(
            f"unknown demo quality {quality!r} for {name!r}; expected one of {qualities}"
        )
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    if not noise >= 0:  # NaN too
        raise ValueError(f"noise (the std of the action noise) must be >= 0, got {noise}")
    module, bound = _task_module(name)
    return module.expert_demos(
        num_episodes, quality=quality, noise=noise, seed=seed, **{**bound, **kwargs}
    )


__all__ = ["make_env", "expert_demos", "TASK_NAMES"]
