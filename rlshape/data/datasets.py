"""Demonstration datasets on disk: save / load / validate, Minari import / export.

A demo set is a TensorDict ``[N]`` (DESIGN.md §3) with at least ``"observation"``
``[N, obs_dim]`` and ``"action"`` ``[N, act_dim]`` (float32); the scripted experts
also store ``("next", "observation")``, ``("next", "reward")``, ``("next",
"is_success")``, the done flags, ``"episode"`` and ``"step"``.

* :func:`save_demos` writes a TensorDict memmap directory (plus ``rlshape_demos.json``
  with the format version and the fields). It never overwrites an existing
  dataset unless ``overwrite=True``, and writes into a temporary sibling directory
  first, renamed into place only once complete, so a failure never leaves a
  half-written dataset behind.
* :func:`load_demos` reads it back into memory (read-only, refusing missing,
  truncated or corrupted files: :mod:`rlshape.data.integrity`) and validates it
  (optionally against an env's observation/action sizes and action bounds).
* :func:`export_minari` / :func:`import_minari` convert to and from a Minari
  dataset (``minari`` package, hdf5 backend: ``pip install 'minari[hdf5]'``).
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from rlshape.data.integrity import load_memmap_verified, read_json, record_files

FORMAT_NAME = "rlshape-demos"
FORMAT_VERSION = 1
META_FILE = "rlshape_demos.json"
REQUIRED_KEYS = ("observation", "action")

_Bound = float | Sequence[float] | torch.Tensor | np.ndarray | None


def _key_name(key) -> str:
    return ".".join(key) if isinstance(key, tuple) else str(key)


def _as_bound(bound: _Bound, dim: int, name: str) -> torch.Tensor | None:
    if bound is None:
        return None
    t = torch.as_tensor(np.asarray(bound, dtype=np.float64), dtype=torch.float64)
    if t.ndim == 0:
        t = t.expand(dim)
    if t.shape != (dim,):
        raise ValueError(f"{name} must be a scalar or have shape ({dim},), got {tuple(t.shape)}")
    return t


def validate_demos(
    demos: TensorDictBase,
    *,
    observation_dim: int | None = None,
    action_dim: int | None = None,
    action_low: _Bound = None,
    action_high: _Bound = None,
    atol: float = 1e-5,
) -> TensorDictBase:
    """Check a demo TensorDict and return it unchanged; raise ``ValueError`` naming the field.

    Checks: it is a TensorDict with one batch dimension and ``N > 0`` rows; the
    keys ``"observation"`` and ``"action"`` exist, are floating point, have shape
    ``[N, d]`` (and ``d`` matches ``observation_dim``/``action_dim`` if given) and
    are finite; ``("next", "observation")`` (if present) matches
    ``"observation"``; ``("next", "reward")`` (if present) is finite floating point
    ``[N]`` or ``[N, 1]``; ``"episode"``/``"step"`` (if present) are integer
    ``[N]``; actions lie within ``[action_low, action_high]`` (± ``atol``).
    """
    if not isinstance(demos, TensorDictBase):
        raise ValueError(f"demos must be a TensorDict, got {type(demos).__name__}")
    if demos.batch_dims != 1:
        raise ValueError(
            f"demos must have exactly one batch dimension [N], got batch_size {tuple(demos.batch_size)}"
        )
    n = demos.batch_size[0]
    if n == 0:
        raise ValueError("demos is empty: batch size [0] (no transitions)")
    keys = set(demos.keys(True, True))
    for key in REQUIRED_KEYS:
        if key not in keys:
            raise ValueError(f"demos is missing the required key {key!r}")

    def _check_float(key, expected_dim: int | None, name_dim: str):
        value = demos.get(key)
        name = _key_name(key)
        if not torch.is_floating_point(value):
            raise ValueError(f"demos field {name!r} must be floating point, got dtype {value.dtype}")
        if value.ndim != 2:
            raise ValueError(
                f"demos field {name!r} must have shape [N, {name_dim}], got {tuple(value.shape)}"
            )
        if expected_dim is not None and value.shape[-1] != expected_dim:
            raise ValueError(
                f"demos field {name!r} has {value.shape[-1]} columns, expected "
                f"{name_dim}={expected_dim}"
            )
        if not torch.isfinite(value).all():
            raise ValueError(f"demos field {name!r} contains NaN or inf values")
        return value

    obs = _check_float("observation", observation_dim, "observation_dim")
    action = _check_float("action", action_dim, "action_dim")
    if ("next", "observation") in keys:
        _check_float(("next", "observation"), obs.shape[-1], "observation_dim")
    if ("next", "reward") in keys:
        reward = demos.get(("next", "reward"))
        if not torch.is_floating_point(reward):
            raise ValueError(f"demos field 'next.reward' must be floating point, got {reward.dtype}")
        if tuple(reward.shape) not in ((n,), (n, 1)):
            raise ValueError(f"demos field 'next.reward' must have shape [N, 1], got {tuple(reward.shape)}")
        if not torch.isfinite(reward).all():
            raise ValueError("demos field 'next.reward' contains NaN or inf values")
    for key in ("episode", "step"):
        if key in keys:
            value = demos.get(key)
            if torch.is_floating_point(value) or value.dtype == torch.bool or tuple(value.shape) != (n,):
                raise ValueError(
                    f"demos field {key!r} must be an integer tensor of shape [N], got "
                    f"{value.dtype} {tuple(value.shape)}"
                )
    act_dim = action.shape[-1]
    low = _as_bound(action_low, act_dim, "action_low")
    high = _as_bound(action_high, act_dim, "action_high")
    a64 = action.to(torch.float64)
    if low is not None and (a64 < low - atol).any():
        row = int((a64 < low - atol).any(-1).nonzero()[0])
        raise ValueError(f"demos field 'action' is below action_low (first at row {row})")
    if high is not None and (a64 > high + atol).any():
        row = int((a64 > high + atol).any(-1).nonzero()[0])
        raise ValueError(f"demos field 'action' is above action_high (first at row {row})")
    return demos


def _env_bounds(env) -> dict[str, Any]:
    """``observation_dim``, ``action_dim`` and action bounds read from a TorchRL env."""
    spec = env.action_spec
    out: dict[str, Any] = {
        "observation_dim": env.observation_spec["observation"].shape[-1],
        "action_dim": spec.shape[-1],
    }
    space = getattr(spec, "space", None)
    if space is not None and hasattr(space, "low"):
        out["action_low"] = space.low.reshape(-1, spec.shape[-1])[0].double()
        out["action_high"] = space.high.reshape(-1, spec.shape[-1])[0].double()
    return out


def save_demos(demos: TensorDictBase, path: str | os.PathLike, *, overwrite: bool = False,
               metadata: dict[str, Any] | None = None) -> Path:
    """Save ``demos`` as a TensorDict memmap directory at ``path``; returns the path.

    Raises ``FileExistsError`` if ``path`` exists and ``overwrite`` is false. The
    data are written to a temporary directory beside ``path`` and renamed into
    place only once complete. The metadata key ``"files"`` (reserved) records
    every file's size and SHA-256, which :func:`load_demos` checks.
    """
    validate_demos(demos)
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        demos.detach().to("cpu").memmap(tmp)
        meta = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "num_transitions": int(demos.batch_size[0]),
            "keys": sorted(_key_name(k) for k in demos.keys(True, True)),
            **(metadata or {}),
            "files": record_files(tmp, exclude=(META_FILE,)),
        }
        (tmp / META_FILE).write_text(json.dumps(meta, indent=2))
        if path.exists():  # overwrite: move the old one aside only now
            old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
            path.rename(old)
            tmp.rename(path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return path


def load_demos(
    path: str | os.PathLike,
    *,
    env=None,
    observation_dim: int | None = None,
    action_dim: int | None = None,
    action_low: _Bound = None,
    action_high: _Bound = None,
) -> TensorDictBase:
    """Load a dataset written by :func:`save_demos` into memory and validate it.

    The files are only read. One missing, truncated or with another SHA-256 than
    recorded at save time raises ``ValueError`` naming it; a dataset saved before
    checksums were recorded loads with a warning that it cannot be verified.
    With ``env`` (a TorchRL env), the observation/action sizes and the action
    bounds are read from its specs; explicit arguments take precedence.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"no demo dataset at {path}")
    meta = read_json(path / META_FILE, label="demo dataset")
    if meta is not None and (meta.get("format") != FORMAT_NAME
                             or meta.get("version", 0) > FORMAT_VERSION):
        raise ValueError(f"{path} is not an rlshape demo dataset of a supported version: {meta}")
    meta = meta or {}
    demos = load_memmap_verified(path, meta.get("files"), exclude=(META_FILE,),
                                 expected_keys=meta.get("keys"), label="demo dataset")
    checks = _env_bounds(env) if env is not None else {}
    given = {"observation_dim": observation_dim, "action_dim": action_dim,
             "action_low": action_low, "action_high": action_high}
    checks.update({k: v for k, v in given.items() if v is not None})
    return validate_demos(demos, **checks)


# ---------------------------------------------------------------------------
# Minari
# ---------------------------------------------------------------------------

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


__all__ = ["save_demos", "load_demos", "validate_demos", "export_minari", "import_minari"]
