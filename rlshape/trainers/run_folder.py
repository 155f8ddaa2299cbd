"""A recipe's run folder: start, resume or start over, and never lose a saved run by accident.

:func:`prepare_run_folder` decides, before anything in the folder changes:

=====================================  ===========================================
the folder holds                       what happens
=====================================  ===========================================
nothing of a run                       a fresh start
``summary.json`` (a finished run)      refused, unless ``overwrite=true`` (the
                                       recipes return it at once for
                                       ``skip_done=true`` or ``resume=true``)
checkpoints                            ``resume=true`` continues from the newest one
                                       that verifies, if its config matches this
                                       command's; ``overwrite=true`` deletes them and
                                       starts over; neither: refused
outputs of a run killed before its     ``skip_done=true`` (the harness) or
first checkpoint (``metrics.csv``)     ``overwrite=true`` restart it; neither: refused
=====================================  ===========================================

A refusal raises :class:`RunFolderError` naming the folder, what it holds and the
override that does what the user wants; no file is changed. Every checkpoint
holds the run's resolved config (:data:`RUN_CONFIG`) and its fitted potential
(:data:`POTENTIAL_FILE`: weights and k), so a resume is checked against the
command and never refits the potential.
"""
from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from rlshape.config import regroup_config
from rlshape.trainers.recorder import PARTIAL_OUTPUTS, clear_partial_run
from rlshape.trainers.checkpoint import LATEST, checkpoint_names, latest_checkpoint
from rlshape.trainers.options import (bc_anchor_end, bc_anchor_weight, critic_layer_norm,
                                      observation_smoothing)

RUN_CONFIG = "run_config.json"
POTENTIAL_FILE = "potential.pt"
#: config keys a resumed run may change: they steer the process, not what it learns
RUN_CONTROL_KEYS: tuple[str, ...] = (
    "resume", "overwrite", "skip_done", "progress", "checkpoint", "logger", "device",
    "diagnostics", "deterministic", "threads", "env.total_frames",
)


class RunFolderError(RuntimeError):
    """The run folder holds a run that this command would overwrite or contradict."""


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


def config_differences(saved: dict, current: dict) -> list[tuple[str, Any, Any]]:
    """``(key, saved value, current value)`` for every dotted key whose value differs
    between two resolved configs, except :data:`RUN_CONTROL_KEYS` (and the keys
    under them); a key only one of them has counts as a difference (``<absent>``)."""
    old, new = _flatten(saved), _flatten(current)

    def controlled(key: str) -> bool:
        return any(key == c or key.startswith(c + ".") for c in RUN_CONTROL_KEYS)

    missing = "<absent>"
    return [(k, old.get(k, missing), new.get(k, missing))
            for k in sorted(set(old) | set(new))
            if not controlled(k) and old.get(k, missing) != new.get(k, missing)]


def _holds_checkpoints(directory: Path) -> bool:
    return bool(checkpoint_names(directory)) or (directory / LATEST).exists()


def clear_run(run_dir: str | Path) -> None:
    """Delete what a run wrote in ``run_dir`` (``overwrite=true``): ``summary.json``,
    ``metrics.csv``, the logs, the curve, the actor and the checkpoints. Other files
    (and the folder itself) stay."""
    run_dir = Path(run_dir)
    for name in ("summary.json", "summary.json.tmp"):
        (run_dir / name).unlink(missing_ok=True)
    clear_partial_run(run_dir)


def prepare_run_folder(run_dir: str | Path, config: dict[str, Any]) -> Path | None:
    """Check ``run_dir`` against the command's resolved ``config`` and make it ready.

    Returns the checkpoint to resume from, or ``None`` for a fresh start (the
    folder then holds none of a previous run's outputs). Raises
    :class:`RunFolderError` (nothing changed) where the table in this module's
    docstring says refused, and when ``resume=true`` meets a checkpoint written
    with another config: every differing key is named with both values.
    """
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    resume, overwrite = bool(config.get("resume")), bool(config.get("overwrite"))
    if overwrite:
        clear_run(run_dir)
        return None
    if (run_dir / "summary.json").exists():
        raise RunFolderError(
            f"{run_dir} holds a finished run (summary.json). Pass overwrite=true to replace "
            "it, skip_done=true to keep it, or choose another hydra.run.dir.")
    if _holds_checkpoints(ckpt_dir):
        names = ", ".join(checkpoint_names(ckpt_dir)) or LATEST
        if not resume:
            raise RunFolderError(
                f"{run_dir} holds checkpoints of an unfinished run ({names}). Pass resume=true "
                "to continue it, or overwrite=true to delete them and start over.")
        try:
            path = latest_checkpoint(ckpt_dir)
        except ValueError as err:
            raise RunFolderError(f"{err}\nPass overwrite=true to delete them and start over."
                                 ) from err
        if path is None:  # only a latest.json naming nothing
            raise RunFolderError(f"{ckpt_dir / LATEST} names no checkpoint that exists. Pass "
                                 "overwrite=true to start over.")
        check_resume_config(path, config)
        return path
    if resume:
        print(f"resume=true: no checkpoint in {ckpt_dir}, starting fresh")
    left = [name for name in PARTIAL_OUTPUTS if (run_dir / name).exists()]
    if left and not config.get("skip_done"):
        raise RunFolderError(
            f"{run_dir} holds the outputs of an unfinished run without a checkpoint "
            f"({', '.join(left)}). Pass overwrite=true to replace them, or choose another "
            "hydra.run.dir.")
    clear_partial_run(run_dir)
    return None


def _current_layout(saved: dict, current: dict) -> dict:
    """A recorded config in today's grouped layout (:func:`rlshape.config.regroup_config`),
    with the optional keys of ``current`` that did not exist yet at their defaults."""
    return OmegaConf.to_container(regroup_config(saved, defaults_for=_flatten(current)),
                                  resolve=False)


def check_resume_config(path: Path, config: dict[str, Any]) -> None:
    """Refuse to resume the checkpoint at ``path`` with a config that changes the run
    (:func:`config_differences` against the config recorded in it)."""
    recorded = path / RUN_CONFIG
    if not recorded.exists():
        warnings.warn(f"{path} records no config (written by an older rlshape): the resumed "
                      "command cannot be checked against it", UserWarning, stacklevel=3)
        return
    diffs = config_differences(_resolved(_current_layout(json.loads(recorded.read_text()), config)),
                               _resolved(config))
    if diffs:
        lines = "\n  ".join(f"{key}: {old!r} in the checkpoint, {new!r} in this command"
                            for key, old, new in diffs)
        raise RunFolderError(
            f"resume=true: the checkpoint {path} was written by a run with another config:\n  "
            f"{lines}\nA resumed run must keep its config. Rerun with the checkpoint's values, "
            "pass overwrite=true to delete the checkpoints and start over, or choose another "
            "hydra.run.dir.")


def _resolved(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` with the BC anchor's ``auto`` resolved to what the run does
    (:func:`~rlshape.trainers.options.bc_anchor_weight`), so that a checkpoint written
    before ``td3.bc_anchor`` existed resumes where ``auto`` leaves it off, and not where it
    turns it on; the same for the task's stabilisers that ride on the anchor
    (:func:`~rlshape.trainers.options.task_stabilisers`)."""
    if not all(key in config for key in ("td3", "env", "potential", "bc")):
        return config
    cfg = OmegaConf.create(config)
    weight = bc_anchor_weight(cfg)
    out = copy.deepcopy(config)
    out["td3"]["bc_anchor"] = weight
    out["td3"]["bc_anchor_until"] = bc_anchor_end(cfg) if weight > 0 else None
    out.setdefault("experimental", {})["critic_layer_norm"] = critic_layer_norm(cfg)
    out["potential"].setdefault("fit", {})["observation_smoothing"] = observation_smoothing(cfg)
    for key in ("bc_anchor", "bc_anchor_until", "critic_layer_norm", "observation_smoothing"):
        out["env"].pop(key, None)  # read through the auto values above
    return out


def checkpoint_extras(config: dict[str, Any], potential: torch.nn.Module | None):
    """The ``extras`` of the recipes' checkpoints: the resolved config, and the
    fitted potential's state dict with its k (``scale``)."""
    def write(stage: Path) -> None:
        (stage / RUN_CONFIG).write_text(json.dumps(config, indent=2, default=str))
        if potential is not None:
            torch.save({"state_dict": potential.state_dict(),
                        "scale": float(potential.scale)}, stage / POTENTIAL_FILE)
    return write


def restore_potential(potential: torch.nn.Module, checkpoint: Path) -> bool:
    """Load the fitted potential (weights and k) saved in a verified ``checkpoint``
    copy into ``potential``; ``False`` when the checkpoint has none."""
    path = Path(checkpoint) / POTENTIAL_FILE
    if not path.exists():
        return False
    saved = torch.load(path, map_location="cpu", weights_only=True)
    potential.load_state_dict(saved["state_dict"])
    potential.scale = saved["scale"]
    potential.freeze()
    return True


__all__ = ["POTENTIAL_FILE", "RUN_CONFIG", "RUN_CONTROL_KEYS", "RunFolderError",
           "check_resume_config", "checkpoint_extras", "clear_run", "config_differences",
           "prepare_run_folder", "restore_potential"]
