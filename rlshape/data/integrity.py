"""Integrity of TensorDict memmap directories on disk: sizes and SHA-256 checksums.

A memmap directory written by ``TensorDict.memmap`` holds one ``.memmap`` file per
tensor and a ``meta.json`` per (nested) TensorDict. Loading it with
``TensorDict.load_memmap`` trusts those files blindly: it opens them read-write,
silently *grows* a truncated file back to its expected size (the missing bytes
read as zeros) and silently drops a field whose file is missing.

This module records every file's size and SHA-256 at save time
(:func:`record_files`) and loads a directory without ever writing to it
(:func:`load_memmap_verified`): each file is opened read-only, hashed while it
is copied into a private temporary directory, compared with the record, and only
the verified copy is handed to ``TensorDict.load_memmap``. The loaded tensors are
thus exactly the bytes that were checked. A mismatch raises ``ValueError`` naming
the file. Nothing here is specific to demonstrations; checkpoints can use it too.

The checksums detect corruption (truncation, bit flips, lost files), not
deliberate tampering: whoever can edit the files can edit the record as well.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import tempfile
import warnings
from pathlib import Path, PurePosixPath
from typing import Any, Collection, Mapping

from tensordict import TensorDict, TensorDictBase

_CHUNK = 1 << 20  # bytes read at a time


def _files(root: Path, exclude: Collection[str]) -> list[str]:
    """Regular files under ``root`` as sorted POSIX paths relative to it."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*")
                  if p.is_file() and p.relative_to(root).as_posix() not in exclude)


def _copy_hashing(src: Path, dst: Path | None) -> tuple[int, str]:
    """Read ``src`` (opened read-only), copying it to ``dst`` unless ``None``;
    return its size in bytes and its SHA-256 hex digest."""
    digest, size = hashlib.sha256(), 0
    if dst is not None:
        dst.parent.mkdir(parents=True, exist_ok=True)
    with open(src, "rb") as fin, contextlib.ExitStack() as stack:
        fout = stack.enter_context(open(dst, "wb")) if dst is not None else None
        while chunk := fin.read(_CHUNK):
            digest.update(chunk)
            size += len(chunk)
            if fout is not None:
                fout.write(chunk)
    return size, digest.hexdigest()


def record_files(root: str | Path, *, exclude: Collection[str] = ()) -> dict[str, dict[str, Any]]:
    """``{relative path: {"size": bytes, "sha256": hex digest}}`` for every file
    under ``root`` (paths relative to ``root``, ``/``-separated) except ``exclude``."""
    root = Path(root)
    out = {}
    for rel in _files(root, exclude):
        size, sha = _copy_hashing(root / rel, None)
        out[rel] = {"size": size, "sha256": sha}
    return out


def read_json(path: str | Path, *, label: str = "dataset") -> Any:
    """The JSON content of ``path``, ``None`` if there is no such file; a file
    that is not valid JSON raises ``ValueError`` naming it."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{label} file {path} is corrupted: {err}") from err


def _checked_rel(rel: str, root: Path) -> str:
    """Refuse a recorded path that would leave ``root`` (absolute, or with ``..``)."""
    parts = PurePosixPath(rel).parts
    if not parts or PurePosixPath(rel).is_absolute() or ".." in parts:
        raise ValueError(f"{root}: the recorded file name {rel!r} is not a path inside "
                         "the directory")
    return rel


def copy_verified(
    root: str | Path,
    recorded: Mapping[str, Mapping[str, Any]] | None,
    dest: str | Path | None,
    *,
    exclude: Collection[str] = (),
    label: str = "dataset",
) -> dict[str, int]:
    """Copy the recorded files of ``root`` into ``dest``, verifying each one
    (``dest=None``: only verify, copying nothing).

    Every file is opened read-only and hashed while it is copied, so ``root`` is
    never written to and the copy holds exactly the bytes that were checked.
    ``recorded`` is the output of :func:`record_files` (``None``: every file under
    ``root`` but ``exclude`` is copied unverified). Returns ``{relative path: size}``.

    Raises:
        ValueError: naming the file, when it is missing or its size or SHA-256
            differs from the record.
    """
    root = Path(root)
    dest = None if dest is None else Path(dest)
    if dest is not None:
        dest.mkdir(parents=True, exist_ok=True)
    names = _files(root, exclude) if recorded is None else sorted(recorded)
    sizes = {}
    for rel in names:
        src = root / _checked_rel(rel, root)
        if not src.is_file():
            raise ValueError(f"{label} file {src} is missing")
        size, sha = _copy_hashing(src, None if dest is None else dest / rel)
        sizes[rel] = size
        if recorded is None:
            continue
        try:
            want_size, want_sha = int(recorded[rel]["size"]), str(recorded[rel]["sha256"])
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{label} {root}: malformed record for {rel!r}: "
                             f"{recorded[rel]!r}") from err
        if size != want_size:
            what = "truncated" if size < want_size else "longer than saved"
            raise ValueError(f"{label} file {src} is {what}: {size} bytes, "
                             f"{want_size} recorded at save time")
        if sha != want_sha:
            raise ValueError(f"{label} file {src} is corrupted: its SHA-256 {sha[:16]}… "
                             f"differs from the {want_sha[:16]}… recorded at save time")
    return sizes


def load_memmap_verified(
    root: str | Path,
    recorded: Mapping[str, Mapping[str, Any]] | None,
    *,
    exclude: Collection[str] = (),
    expected_keys: Collection[str] | None = None,
    label: str = "dataset",
) -> TensorDictBase:
    """Load the TensorDict memmap directory ``root`` into memory without writing to it.

    Args:
        root: the directory written by ``TensorDict.memmap``.
        recorded: the output of :func:`record_files` saved with it. Every recorded
            file must exist with the recorded size and SHA-256; files not
            recorded are ignored. ``None`` (data saved before checksums were
            recorded): all files are loaded unverified, with a warning; a
            truncated ``.memmap`` file is still detected.
        exclude: files under ``root`` that are not part of the TensorDict (e.g.
            an own metadata file).
        expected_keys: the leaf keys (``"next.reward"`` style) the result must
            have; a field whose file is missing is otherwise dropped silently
            by ``TensorDict.load_memmap``.
        label: what ``root`` is, for the messages (``"demo dataset"``, …).

    Raises:
        ValueError: naming the file, when it is missing, has another size than
            recorded (truncated or extended), another checksum (e.g. a bit
            flip), or is too short for the tensor ``meta.json`` describes.
    """
    root = Path(root)
    if recorded is None:
        warnings.warn(f"{label} {root} has no recorded checksums (saved before they were "
                      "recorded): its files cannot be verified; save it again to record them",
                      UserWarning, stacklevel=3)
    with tempfile.TemporaryDirectory(prefix="rlshape-verified-", ignore_cleanup_errors=True) as tmp:
        copy = Path(tmp) / "data"
        sizes = copy_verified(root, recorded, copy, exclude=exclude, label=label)
        try:
            loaded = TensorDict.load_memmap(copy).to_tensordict()
        except (OSError, RuntimeError, KeyError, ValueError) as err:  # e.g. a bad meta.json
            raise ValueError(f"{label} {root} cannot be read: {err}") from err
        for rel, size in sizes.items():  # load_memmap grows a file shorter than its tensor
            if (copy / rel).stat().st_size != size:
                raise ValueError(f"{label} file {root / rel} is truncated: {size} bytes, "
                                 f"{(copy / rel).stat().st_size} expected from its meta.json")
    if expected_keys is not None:
        got = {".".join(k) if isinstance(k, tuple) else k for k in loaded.keys(True, True)}
        if lost := sorted(set(expected_keys) - got):
            raise ValueError(f"{label} {root}: the fields {lost} were not loaded "
                             "(their .memmap files are missing)")
    return loaded
