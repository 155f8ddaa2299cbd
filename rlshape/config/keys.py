"""The recipes' config layout: key groups, the old flat names, and defaults.

**Layout by concern.** ``potential.fit.*`` are the potential's fitting options,
``potential.auto_scale.*`` how ``potential.scale=auto`` picks k, ``method.*`` the
baselines' options (TD3+BC(λ) and its Q-filter, set by the method presets) and
``experimental.*`` the measured options that are off by default and not in the
thesis. The flat names of earlier versions (``potential.epochs``,
``td3.bc_lambda``, ...) keep working on the command line: the recipes pass their
arguments through :func:`rename_overrides`, which maps each :data:`ALIASES` key to
its new place, and :func:`regroup_config` reads configs those versions recorded.
"""
from __future__ import annotations

import re
from typing import Any, Iterable, Sequence

POTENTIAL_KINDS: tuple[str, ...] = ("nf", "flow", "gan", "none")

#: the keys of ``potential.fit`` (each ``null``: the potential's own default)
FIT_KEYS: tuple[str, ...] = ("epochs", "grad_penalty", "val_fraction", "action_smoothing",
                             "observation_smoothing", "action_std_floor", "offset_margin")

#: the flat key names of earlier versions → their place in the grouped config; the
#: recipes accept the old names on the command line (:func:`rename_overrides`)
ALIASES: dict[str, str] = {
    **{f"potential.{k}": f"potential.fit.{k}" for k in FIT_KEYS},
    **{f"potential.auto_scale_{k}": f"potential.auto_scale.{k}"
       for k in ("rule", "gradient", "target")},
    **{f"potential.{k}": f"experimental.{k}"
       for k in ("negatives", "floor_margin", "compute_dtype", "distill")},
    "td3.bc_lambda": "method.bc_lambda", "td3.q_filter": "method.q_filter",
    "td3.critic_warmup": "experimental.critic_warmup",
    "td3.return_bound": "experimental.return_bound",
    "td3.critic_layer_norm": "experimental.critic_layer_norm",
    "sac.critic_layer_norm": "experimental.critic_layer_norm",
    "experimental.bc_anchor": "td3.bc_anchor",
    "experimental.bc_anchor_until": "td3.bc_anchor_until",
}

#: the value of an optional key where a config lacks it (the values of
#: ``recipes/config/td3_shaping.yaml``, except ``td3.proposal_until``: a config written
#: before that key existed never handed over, and ``potential.flow_hidden``: one written
#: before it existed had [256, 256] flows, so its checkpoints still load, and
#: ``td3.bc_anchor``: one written before it existed ran without the anchor; read through
#: :func:`setting` by the validation and by the code that builds the run alike)
DEFAULTS: dict[str, Any] = {
    "potential.auto_scale.rule": "gradient", "potential.auto_scale.gradient": 1.0,
    "potential.auto_scale.target": 0.2,
    **{f"potential.fit.{k}": None for k in FIT_KEYS},
    "method.bc_lambda": None, "method.q_filter": False,
    "experimental.negatives": None, "experimental.floor_margin": None,
    "experimental.compute_dtype": None, "experimental.distill": False,
    "experimental.critic_warmup": 0, "experimental.critic_layer_norm": False,
    "td3.bc_anchor": None,
    "td3.bc_anchor_until": None, "env.bc_anchor": None, "env.bc_anchor_until": None,
    "env.critic_layer_norm": None, "env.observation_smoothing": None,
    "td3.proposal_until": None,
    "sac.proposal_until": None,
    "potential.flow_hidden": [256, 256], "potential.flow_transforms": 4, "env.num_envs": 1,
    # the SAC recipe had no BC early stopping and never cleared its n-step buffer
    "bc.val_fraction": 0.0, "bc.patience": 50, "sac.nstep_clear": False,
    # SAC's NLL BC was eq 4.14 before the β-NLL option
    "bc.nll_beta": 0.0,
}


#: keys that earlier versions had and this one does not, each with the value that does
#: what the code does now: a recorded config or a command that holds that value reads
#: as if the key were absent; any other value is refused with the reason
REMOVED: dict[str, tuple[Any, str]] = {
    "experimental.return_bound": ("none", "it raised the critic target to the demos' "
                                  "discounted returns and did not help on PickAndPlace"),
}


def setting(cfg: Any, key: str) -> Any:
    """``cfg``'s value at the dotted ``key``, or :data:`DEFAULTS`' where it has none
    (e.g. ``method.bc_lambda`` in the SAC recipe, which has no baselines)."""
    present, value = lookup(cfg, key)
    if present:
        return value
    if key not in DEFAULTS:
        raise KeyError(f"the config has no {key!r} and there is no default for it")
    return DEFAULTS[key]


_OVERRIDE = re.compile(r"^(\+{0,2}|~)([A-Za-z_][\w.]*)(=.*)?$", re.S)


def _put(tree: dict, key: str, value: Any) -> None:
    """Set the dotted ``key`` of the nested dict ``tree`` to ``value`` unless it is
    set already (missing groups are created)."""
    *parents, leaf = key.split(".")
    for part in parents:
        tree = tree.setdefault(part, {})
    tree.setdefault(leaf, value)


def regroup_config(cfg: Any, defaults_for: Iterable[str] = ()) -> Any:
    """A copy of ``cfg`` (a dict or OmegaConf config) with every key at an old flat
    place (:data:`ALIASES`, e.g. ``potential.epochs``, ``td3.bc_lambda``) moved to its
    new one; a config already in the grouped layout comes back unchanged. Reads
    configs written by earlier versions, e.g. a run's ``summary.json``. Each key of
    ``defaults_for`` that has a :data:`DEFAULTS` entry and is still missing gets
    that default (what a run of an earlier version, which lacked it, ran with)."""
    from omegaconf import OmegaConf

    tree = OmegaConf.to_container(cfg, resolve=False) if OmegaConf.is_config(cfg) else \
        OmegaConf.to_container(OmegaConf.create(dict(cfg)), resolve=False)
    for old, new in ALIASES.items():
        head, _, leaf = old.rpartition(".")
        node = tree.get(head)
        if isinstance(node, dict) and leaf in node:
            _put(tree, new, node.pop(leaf))
    for key, (inert, _) in REMOVED.items():
        head, _, leaf = key.rpartition(".")
        node = tree.get(head)
        if isinstance(node, dict) and node.get(leaf, object()) == inert:
            del node[leaf]  # what the run did is what the code does now
    for key in defaults_for:
        if key in DEFAULTS and not lookup(tree, key)[0]:
            _put(tree, key, DEFAULTS[key])
    return OmegaConf.create(tree)


def rename_overrides(overrides: Sequence[str]) -> list[str]:
    """Command-line overrides with every old key name (:data:`ALIASES`) replaced by
    its new one, e.g. ``potential.epochs=50`` → ``potential.fit.epochs=50`` and
    ``+potential.distill=true`` → ``experimental.distill=true`` (the key exists
    now). A removed key (:data:`REMOVED`) set to the value that is now the only
    behaviour is dropped; set to another, it raises ``ValueError`` with the reason.
    Anything else — flags, groups, ``hydra.*`` — is returned unchanged."""
    out = []
    for arg in overrides:
        match = _OVERRIDE.match(arg)
        key = None if match is None else ALIASES.get(match.group(2), match.group(2))
        if key in REMOVED:
            inert, why = REMOVED[key]
            if match.group(1) != "~" and (match.group(3) or "=")[1:] != str(inert):
                raise ValueError(f"{match.group(2)} was removed: {why}; drop {arg!r}")
            continue
        if match is None or match.group(2) not in ALIASES:
            out.append(arg)
            continue
        prefix, key, value = match.group(1), ALIASES[match.group(2)], match.group(3) or ""
        out.append(("~" if prefix == "~" else "") + key + value)
    return out


def lookup(cfg: Any, dotted: str) -> tuple[bool, Any]:
    """``(True, value)`` at the dotted key of a nested config, or ``(False, None)``."""
    node = cfg
    for part in dotted.split("."):
        if node is None or not hasattr(node, "keys") or part not in node:
            return False, None
        node = node[part]
    return True, node


__all__ = ["ALIASES", "DEFAULTS", "FIT_KEYS", "POTENTIAL_KINDS", "REMOVED", "lookup",
           "regroup_config", "rename_overrides", "setting"]
