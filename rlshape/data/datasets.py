"""Demonstration datasets on disk: save / load / validate, Minari import / export.

A demo set is a TensorDict ``[N]`` with at least ``"observation"``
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
  re-exported here) convert to and from a Minari dataset (``minari``
  package, hdf5 backend: ``pip install 'minari[hdf5]'``).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any

from tensordict import TensorDictBase

from rlshape.data.integrity import load_memmap_verified, read_json, record_files
from rlshape.data.minari_io import export_minari, import_minari
from rlshape.data.validation import _Bound, _key_name, validate_demos

FORMAT_NAME = "rlshape-demos"
FORMAT_VERSION = 1
META_FILE = "rlshape_demos.json"
META_DIGEST = "metadata_sha256"


def env_bounds(env) -> dict[str, Any]:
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


def is_demo_dataset(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a directory holding an rlshape demo dataset (its
    ``rlshape_demos.json`` names the format); the only kind of folder
    ``overwrite=True`` may replace."""
    path = Path(path)
    try:
        meta = read_json(path / META_FILE, label="demo dataset") if path.is_dir() else None
    except ValueError:
        return False
    return isinstance(meta, dict) and meta.get("format") == FORMAT_NAME


def _meta_digest(meta: dict[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != META_DIGEST}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def save_demos(demos: TensorDictBase, path: str | os.PathLike, *, overwrite: bool = False,
               metadata: dict[str, Any] | None = None) -> Path:
    """Save ``demos`` as a TensorDict memmap directory at ``path``; returns the path.

    Raises ``FileExistsError`` if ``path`` exists and ``overwrite`` is false. The
    data are written to a temporary directory beside ``path`` and renamed into
    place only once complete. The metadata key ``"files"`` (reserved) records
    every file's size and SHA-256, which :func:`load_demos` checks.

    Examples:
        >>> import os, tempfile
        >>> from rlshape.envs import expert_demos
        >>> demos = expert_demos("reach2d", 2)
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = save_demos(demos, os.path.join(tmp, "reach2d"),
        ...                       metadata={"task": "reach2d"})
        ...     written = sorted(os.listdir(path))
        ...     try:
        ...         save_demos(demos, path)
        ...     except FileExistsError:
        ...         print("not overwritten")
        not overwritten
        >>> META_FILE in written, "observation.memmap" in written
        (True, True)
    """
    validate_demos(demos)
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True to replace it")
    if path.exists() and not is_demo_dataset(path):
        raise FileExistsError(f"{path} exists and is not an rlshape demo dataset (no "
                              f"{META_FILE}): overwrite=True only ever replaces a demo "
                              "dataset; choose another path")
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
        meta[META_DIGEST] = _meta_digest(meta)  # an edited metadata file is detected on load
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

    Examples:
        >>> import os, tempfile
        >>> from rlshape.envs import expert_demos, make_env
        >>> demos = expert_demos("reach2d", 2)
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = save_demos(demos, os.path.join(tmp, "reach2d"))
        ...     loaded = load_demos(path, env=make_env("reach2d"))  # sizes, action box
        >>> loaded.shape, sorted(loaded.keys()) == sorted(demos.keys())
        (torch.Size([40]), True)
        >>> bool((loaded["action"] == demos["action"]).all())
        True
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"no demo dataset at {path}")
    meta = read_json(path / META_FILE, label="demo dataset")
    if meta is not None and (meta.get("format") != FORMAT_NAME
                             or meta.get("version", 0) > FORMAT_VERSION):
        raise ValueError(f"{path} is not an rlshape demo dataset of a supported version: {meta}")
    meta = meta or {}
    if META_DIGEST in meta and meta[META_DIGEST] != _meta_digest(meta):
        raise ValueError(f"demo dataset file {path / META_FILE} was edited after saving: its "
                         f"content no longer matches the {META_DIGEST} recorded in it (the "
                         "dataset's description cannot be trusted; save the demos again)")
    demos = load_memmap_verified(path, meta.get("files"), exclude=(META_FILE,),
                                 expected_keys=meta.get("keys"), label="demo dataset")
    if "num_transitions" in meta and int(meta["num_transitions"]) != demos.shape[0]:
        raise ValueError(f"{path / META_FILE} records {meta['num_transitions']} transitions but "
                         f"the data hold {demos.shape[0]}")
    checks = env_bounds(env) if env is not None else {}
    given = {"observation_dim": observation_dim, "action_dim": action_dim,
             "action_low": action_low, "action_high": action_high}
    checks.update({k: v for k, v in given.items() if v is not None})
    return validate_demos(demos, **checks)


__all__ = ["is_demo_dataset", "save_demos", "load_demos", "validate_demos", "export_minari", "import_minari"]
