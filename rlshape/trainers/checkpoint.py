"""Checkpoints of a shaping Trainer: atomic, checksummed, refused when corrupted.

A checkpoint is a :class:`torchrl.checkpoint.Checkpoint` directory holding
every component the Trainer registered on it (loss module: actor, critics,
targets and potentials; the stepper: optimisers and update count; collector;
Trainer counters; the rlshape hooks' state: replay buffers via
``ReplayBuffer.dump`` as TensorDict memmap storage, evaluation rows, BC done)
plus the process RNG states (``torchrl.checkpoint.GlobalRNGState``), with the
size and SHA-256 of each of its files in ``checksums.json``
(:func:`rlshape.data.integrity.record_files`).

Layout under ``<run_dir>/checkpoints/``::

    step_000001200/       one checkpoint (TorchRL manifest + components + checksums.json)
    step_000001600/
    latest.json           {"name": "step_000001600", "step": 1600, "checksums_sha256": ...}

A missing or broken ``latest.json`` is not fatal: :func:`latest_checkpoint` then
takes the newest step checkpoint whose files all verify.

Writing is atomic: a checkpoint is built in a hidden staging directory, its
checksums are recorded, it is renamed into place, and only then is
``latest.json`` replaced (temp file + ``os.replace``). A kill at any moment
leaves ``latest.json`` naming a complete checkpoint; stale staging
directories are removed by the next save. Loading copies every recorded file
into a private directory, reading each one read-only and checking its size and
checksum (the files on disk are never written to); a mismatch raises
``ValueError`` naming the file.

Not in a checkpoint: the envs' internal state (a resumed run starts new
episodes, and its evaluation env restarts from its seed) and the last frames
the n-step transform holds back until the next ``extend``. A resumed run thus
continues from the checkpoint but is not bit-identical to an uninterrupted one.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import tempfile
import threading
import uuid
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator

from torchrl.checkpoint import GlobalRNGState
from torchrl.trainers import TrainerHookBase

from rlshape._torchrl import optim_count
from rlshape.data.integrity import copy_verified, read_json, record_files

CHECKSUMS = "checksums.json"
LATEST = "latest.json"


def _atomic_write_json(path: Path, value: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex}")
    with open(tmp, "w") as fh:
        json.dump(value, fh, indent=2)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def save_checkpoint(trainer: Any, directory: str | Path, *, keep: int = 2,
                    extras: Callable[[Path], None] | None = None) -> Path:
    """Write the Trainer's checkpoint for its current env-step count under
    ``directory`` and point ``latest.json`` at it; keep the ``keep`` newest.
    ``extras(stage)`` may add files to the checkpoint before it is checksummed
    (the recipes add the run's config and its fitted potential)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for stale in directory.glob(".step_*"):  # left by a save that was killed
        shutil.rmtree(stale, ignore_errors=True)
    step = int(trainer.collected_frames)
    name = f"step_{step:09d}"
    stage = directory / f".{name}.stage-{uuid.uuid4().hex}"
    trainer.checkpoint.save(stage, metadata={"collected_frames": step,
                                             "optim_steps": optim_count(trainer)})
    if extras is not None:
        extras(stage)
    checksums = record_files(stage)
    _atomic_write_json(stage / CHECKSUMS, checksums)
    final = directory / name
    if final.exists():
        shutil.rmtree(final)
    os.replace(stage, final)
    digest = hashlib.sha256((final / CHECKSUMS).read_bytes()).hexdigest()
    _atomic_write_json(directory / LATEST, {"name": name, "step": step,
                                            "checksums_sha256": digest})
    names = checkpoint_names(directory)
    for old in names[:-keep] if keep > 0 else []:
        if old != name:
            shutil.rmtree(directory / old, ignore_errors=True)
    return final


def checkpoint_names(directory: str | Path) -> list[str]:
    """The step checkpoints' folder names under ``directory``, oldest first."""
    directory = Path(directory)
    return sorted(p.name for p in directory.glob("step_*") if p.is_dir()) \
        if directory.is_dir() else []


def _recorded(path: Path) -> dict[str, Any]:
    """The checkpoint's ``checksums.json`` record; ``ValueError`` if there is none."""
    recorded = read_json(path / CHECKSUMS, label="checkpoint")
    if not isinstance(recorded, dict):
        raise ValueError(f"checkpoint {path} has no valid {CHECKSUMS}: it was not written "
                         "completely, or not by rlshape")
    return recorded


def verify_checkpoint(path: str | Path) -> dict[str, Any]:
    """Check every file of the checkpoint at ``path`` against its
    ``checksums.json`` (read-only; nothing is copied); return the record.
    Raises ``ValueError`` naming the first missing, truncated or corrupted file."""
    path = Path(path)
    recorded = _recorded(path)
    copy_verified(path, recorded, None, label="checkpoint")
    return recorded


def _pointer(directory: Path) -> tuple[Path, dict[str, Any]] | None:
    """The checkpoint ``latest.json`` names and that file's content, or ``None`` if
    it is missing, unreadable, malformed or names a folder that does not exist."""
    try:
        pointer = read_json(directory / LATEST, label="checkpoint")
    except ValueError:
        return None
    name = pointer.get("name") if isinstance(pointer, dict) else None
    if not isinstance(name, str) or not name.startswith("step_") or "/" in name:
        return None
    return (directory / name, pointer) if (directory / name).is_dir() else None


def latest_checkpoint(directory: str | Path) -> Path | None:
    """The checkpoint to resume from under ``directory``: the one ``latest.json``
    names; when that file is missing or broken, the newest ``step_*`` checkpoint
    whose files all verify (with a warning naming it). ``None`` when there is no
    checkpoint at all; ``ValueError`` when there are some but none verifies."""
    directory = Path(directory)
    if (named := _pointer(directory)) is not None:
        return named[0]
    names = checkpoint_names(directory)
    if not names:
        return None
    problems = []
    for name in reversed(names):
        try:
            verify_checkpoint(directory / name)
        except ValueError as err:
            problems.append(str(err))
            continue
        warnings.warn(f"{directory / LATEST} is missing or broken; using the newest checkpoint "
                      f"that verifies, {directory / name}", UserWarning, stacklevel=2)
        return directory / name
    raise ValueError(f"{directory} holds checkpoints ({', '.join(names)}) but none verifies:\n  "
                     + "\n  ".join(problems))


@contextlib.contextmanager
def open_checkpoint(path: str | Path) -> Iterator[Path]:
    """A verified private copy of the checkpoint at ``path``, for the ``with`` block.

    Every recorded file is read once, read-only, and checked (size and SHA-256)
    while it is copied, so what is loaded is exactly what was verified and the
    files on disk are never written to. ``ValueError`` names the first bad file."""
    path = Path(path)
    recorded = _recorded(path)
    if (named := _pointer(path.parent)) is not None and named[0].name == path.name:
        pointer = named[1]
        digest = hashlib.sha256((path / CHECKSUMS).read_bytes()).hexdigest()
        if digest != pointer.get("checksums_sha256"):
            raise ValueError(f"checkpoint file {path / CHECKSUMS} is corrupted: its SHA-256 "
                             f"differs from the one recorded in {path.parent / LATEST}")
    with tempfile.TemporaryDirectory(prefix="rlshape-ckpt-", ignore_cleanup_errors=True) as tmp:
        copy = Path(tmp) / path.name
        copy_verified(path, recorded, copy, label="checkpoint")
        yield copy


def load_checkpoint(trainer: Any, path: str | Path) -> Path:
    """Verify the checkpoint at ``path`` (read-only, sizes + SHA-256 of every
    file) and load it into ``trainer``. Raises ``ValueError`` naming the first
    file that is missing, truncated or corrupted; nothing on disk is changed."""
    with open_checkpoint(path) as copy:
        trainer.load_from_file(copy)
    return Path(path)


class CheckpointHook(TrainerHookBase):
    """Saves a checkpoint every ``every`` env steps and on SIGINT / SIGTERM.

    Registered at ``post_steps`` (after the batch's updates, target update and
    n-step clearing), with the process RNG states as a Trainer module. From the
    Trainer's ``setup`` to its ``shutdown`` the two signals are caught: the
    first one makes the hook save a checkpoint at the end of the current batch
    and stop the Trainer (:attr:`signal_received` tells the recipe to exit
    without writing ``summary.json``); a second one interrupts at once.

    Args:
        directory: where the checkpoints go (``<run_dir>/checkpoints``).
        every: env steps between checkpoints; ``None`` saves on signals only.
        keep: number of checkpoints kept.
        on_signal: catch SIGINT / SIGTERM (default) or leave them alone.
        extras: ``extras(stage)`` adds files to each checkpoint before it is
            checksummed (:func:`save_checkpoint`).

    Examples:
        Where it plugs into a Trainer (``every`` counts env steps):

        >>> from types import SimpleNamespace
        >>> trainer = SimpleNamespace(register_op=lambda stage, op: print(stage),
        ...                           register_module=lambda name, module: print(name))
        >>> hook = CheckpointHook("runs/demo/checkpoints", every=4000, keep=2)
        >>> hook.register(trainer)
        setup
        post_steps
        shutdown
        rng
        checkpointing
        >>> CheckpointHook("runs/demo/checkpoints", every=0)
        Traceback (most recent call last):
        ...
        ValueError: checkpoint.every must be a positive number of env steps, got 0
    """

    def __init__(self, directory: str | Path, *, every: int | None = None, keep: int = 2,
                 on_signal: bool = True, extras: Callable[[Path], None] | None = None) -> None:
        if every is not None and every <= 0:
            raise ValueError(f"checkpoint.every must be a positive number of env steps, "
                             f"got {every}")
        self.directory = Path(directory)
        self.every = every
        self.keep = keep
        self.on_signal = on_signal
        self.extras = extras
        self.signal_received: int | None = None
        self.last_saved: Path | None = None
        self._last_step = 0
        self._previous: dict[int, Any] = {}
        self._trainer: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signal_received is not None:  # a second signal: stop now
            self.restore_signals()
            raise KeyboardInterrupt
        self.signal_received = signum
        print(f"\n{signal.Signals(signum).name}: saving a checkpoint after this batch, then "
              "stopping (resume=true continues)", flush=True)

    def _install_signals(self) -> None:
        # signal handlers can only be set from the main thread (not in a worker thread)
        if self.on_signal and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handler)

    def restore_signals(self) -> None:
        """Put back the SIGINT / SIGTERM handlers found at setup (idempotent)."""
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    def save(self) -> Path:
        self.last_saved = save_checkpoint(self._trainer, self.directory, keep=self.keep,
                                          extras=self.extras)
        self._last_step = int(self._trainer.collected_frames)
        return self.last_saved

    def __call__(self) -> None:
        frames = int(self._trainer.collected_frames)
        if self.signal_received is not None:
            self.save()
            self._trainer.request_stop(f"signal {self.signal_received}")
        elif self.every is not None and frames - self._last_step >= self.every \
                and frames < self._trainer.total_frames:
            self.save()

    def state_dict(self) -> dict[str, Any]:
        return {"last_step": self._last_step}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._last_step = int(state_dict["last_step"])

    def register(self, trainer: Any, name: str = "checkpointing") -> None:
        self._trainer = trainer
        trainer.register_op("setup", self._install_signals)
        trainer.register_op("post_steps", self)
        trainer.register_op("shutdown", self.restore_signals)
        trainer.register_module("rng", GlobalRNGState())
        trainer.register_module(name, self)


__all__ = ["CheckpointHook", "checkpoint_names", "latest_checkpoint", "load_checkpoint",
           "open_checkpoint", "save_checkpoint", "verify_checkpoint"]
