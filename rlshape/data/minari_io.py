"""Minari import / export of demonstration datasets (``minari`` package, hdf5
backend: ``pip install 'minari[hdf5]'``), split from :mod:`rlshape.data.datasets`.
"""
from __future__ import annotations

import contextlib
import os
import warnings
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from rlshape.data.validation import _Bound, _as_bound, validate_demos


def _require_minari():
    try:
        import minari  # noqa: F401
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError(
            "Minari import/export needs the `minari` package with its hdf5 backend: "
            "pip install 'minari[hdf5]'"
        ) from err
    return minari


@contextlib.contextmanager
def _minari_root(root: str | os.PathLike | None) -> Iterator[None]:
    """Point Minari at ``root`` (it only reads the MINARI_DATASETS_PATH variable)."""
    if root is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _episodes(demos: TensorDictBase) -> list[tuple[int, TensorDictBase]]:
    if "episode" not in demos.keys():
        return [(0, demos)]
    ep = demos["episode"]
    out, start = [], 0
    for i in range(1, ep.shape[0] + 1):
        if i == ep.shape[0] or ep[i] != ep[i - 1]:
            out.append((int(ep[start]), demos[start:i]))
            start = i
    return out


def export_minari(
    demos: TensorDictBase,
    dataset_id: str,
    *,
    root: str | os.PathLike | None = None,
    action_low: _Bound = -1.0,
    action_high: _Bound = 1.0,
    env_id: str | None = None,
    algorithm_name: str = "scripted-expert",
    author: str | None = "rlshape",
    description: str | None = None,
    data_format: str = "hdf5",
):
    """Write ``demos`` as the Minari dataset ``dataset_id`` (e.g. ``"rlshape/mw-hammer/expert-v0"``).

    ``root``: the Minari datasets directory (default: ``$MINARI_DATASETS_PATH`` or
    ``~/.minari/datasets``). Episodes are split on ``"episode"`` (one episode if
    absent); each stores ``observations`` ``[T+1]`` (``observation`` rows then the
    last ``("next", "observation")``), ``actions``, ``rewards``, ``terminations``,
    ``truncations``, and infos ``is_success`` / ``episode`` / ``step`` (``[T+1]``,
    the first row belonging to the reset). Returns the ``MinariDataset``.
    """
    minari = _require_minari()
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    validate_demos(demos, action_low=action_low, action_high=action_high)
    keys = set(demos.keys(True, True))
    if ("next", "observation") not in keys:
        raise ValueError("export_minari needs the field 'next.observation' to rebuild episodes")
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    low = _as_bound(action_low, act_dim, "action_low").numpy().astype(np.float32)
    high = _as_bound(action_high, act_dim, "action_high").numpy().astype(np.float32)
    buffers = []
    for ep_id, ep in _episodes(demos):
        t = ep.shape[0]
        obs = torch.cat([ep["observation"], ep["next", "observation"][-1:]], 0).numpy()

        def flag(key, default_last: bool) -> np.ndarray:
            if key in keys:
                return ep.get(key).reshape(t).numpy().astype(bool)
            out = np.zeros(t, dtype=bool)
            out[-1] = default_last
            return out

        reward = (ep["next", "reward"].reshape(t).numpy().astype(np.float64)
                  if ("next", "reward") in keys else np.zeros(t))
        success_next = flag(("next", "is_success"), False)
        success_first = bool(ep["is_success"].reshape(t)[0]) if "is_success" in keys else False
        steps = ep["step"].numpy() if "step" in keys else np.arange(t)
        infos = {
            "is_success": np.concatenate([[success_first], success_next]),
            "episode": np.full(t + 1, ep_id, dtype=np.int64),
            "step": np.concatenate([steps, [steps[-1] + 1]]).astype(np.int64),
        }
        buffers.append(EpisodeBuffer(
            id=len(buffers),
            observations=obs.astype(np.float32),
            actions=ep["action"].numpy().astype(np.float32),
            rewards=reward,
            terminations=flag(("next", "terminated"), False),
            truncations=flag(("next", "truncated"), True),
            infos=infos,
        ))
    with _minari_root(root), warnings.catch_warnings():
        # Minari warns for every optional metadata field left empty (code link,
        # e-mail, eval env, env spec); they are optional here by design.
        warnings.filterwarnings("ignore", message=r".*(is set to None|env_spec is None)")
        return minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            env=env_id,
            algorithm_name=algorithm_name,
            author=author,
            description=description,
            observation_space=gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
            action_space=gym.spaces.Box(low, high, (act_dim,), np.float32),
            data_format=data_format,
        )


def import_minari(dataset, *, root: str | os.PathLike | None = None) -> TensorDictBase:
    """Read a Minari dataset into the demo TensorDict format.

    ``dataset``: a ``MinariDataset``, a dataset id (looked up under ``root`` or
    Minari's default directory) or a path to a dataset directory (the one that
    holds ``data/``). Produces ``observation``, ``action``, ``("next",
    "observation")``, ``("next", "reward")`` ``[N, 1]``, ``("next",
    "terminated"/"truncated"/"done")``, ``"episode"`` and ``"step"``, plus
    ``("next", "is_success")`` when the episodes' infos carry ``is_success``.
    """
    minari = _require_minari()
    if isinstance(dataset, (str, os.PathLike)):
        as_path = Path(dataset)
        if (as_path / "data").is_dir():
            dataset = minari.MinariDataset(str(as_path / "data"))
        else:
            with _minari_root(root):
                dataset = minari.load_dataset(str(dataset))
    parts = []
    for number, ep in enumerate(dataset.iterate_episodes()):
        obs = torch.as_tensor(np.asarray(ep.observations), dtype=torch.float32)
        t = obs.shape[0] - 1
        infos = ep.infos or {}
        ep_id = int(np.asarray(infos["episode"])[0]) if "episode" in infos else number
        step = (torch.as_tensor(np.asarray(infos["step"])[:t], dtype=torch.int64)
                if "step" in infos else torch.arange(t))
        term = torch.as_tensor(np.asarray(ep.terminations), dtype=torch.bool).reshape(t, 1)
        trunc = torch.as_tensor(np.asarray(ep.truncations), dtype=torch.bool).reshape(t, 1)
        nxt = {
            "observation": obs[1:],
            "reward": torch.as_tensor(np.asarray(ep.rewards), dtype=torch.float32).reshape(t, 1),
            "terminated": term,
            "truncated": trunc,
            "done": term | trunc,
        }
        if "is_success" in infos:
            nxt["is_success"] = torch.as_tensor(
                np.asarray(infos["is_success"])[1:], dtype=torch.bool).reshape(t, 1)
        parts.append(TensorDict({
            "observation": obs[:-1],
            "action": torch.as_tensor(np.asarray(ep.actions), dtype=torch.float32).reshape(t, -1),
            "episode": torch.full((t,), ep_id, dtype=torch.int64),
            "step": step,
            "next": TensorDict(nxt, batch_size=[t]),
        }, batch_size=[t]))
    if not parts:
        raise ValueError("the Minari dataset has no episodes")
    return validate_demos(torch.cat(parts, 0))


__all__ = ["export_minari", "import_minari"]
