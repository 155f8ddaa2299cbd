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
* :func:`export_minari` / :func:`import_minari` (in :mod:`rlshape.data.minari_io`,
  also reachable from here) convert to and from a Minari dataset (``minari``
  package, hdf5 backend: ``pip install 'minari[hdf5]'``).
"""
from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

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

def __getattr__(name: str):
    """``export_minari`` / ``import_minari`` live in :mod:`rlshape.data.minari_io`
    (which imports this module); they resolve there lazily, without an import cycle."""
    if name in ("export_minari", "import_minari"):
        from rlshape.data import minari_io

        return getattr(minari_io, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["save_demos", "load_demos", "validate_demos", "export_minari", "import_minari"]
