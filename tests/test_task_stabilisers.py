"""The per-task stabilisers that ride on the BC anchor: a LayerNorm critic
(``experimental.critic_layer_norm=auto``) and Φ fitted on smoothed demo states
(``potential.fit.observation_smoothing`` unset), taken from the task's env config on
anchored runs with a flow potential (Fetch PickAndPlace), off everywhere else.

Checked: what ``auto`` resolves to per task and method, that the recipe's critic and
potential are built with it, resuming across the keys' introduction, and the config
checks.
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch
from torch import nn
from torchrl.data import Bounded

from rlshape.runs import validate_config
from rlshape.trainers.options import critic_layer_norm, observation_smoothing


@pytest.mark.parametrize("overrides, layer_norm, smoothing", [
    (["env=fetch-pick-place"], True, 0.5),  # the task's default: anchored, flow potential
    (["env=fetch-pick-place", "method=shaping_gan"], False, None),  # measured with the flow only
    (["env=fetch-pick-place", "td3.bc_anchor=null"], False, None),  # rides on the anchor
    (["env=fetch-pick-place", "td3.proposal=none"], False, None),  # (which needs the reference)
    (["env=fetch-pick-place", "method=td3"], False, None),  # baselines: never
    (["env=fetch-pick-place", "method=td3_bc_1e-4"], False, None),
    (["env=fetch-pick-place", "experimental.critic_layer_norm=false"], False, 0.5),  # explicit wins
    (["env=fetch-pick-place", "potential.fit.observation_smoothing=0.2"], True, 0.2),
    (["env=fetch-pick-place", "env.observation_smoothing=null"], True, None),
    (["env=peg3d"], True, 0.5),  # the same pair on PegInsertion
    (["env=peg3d", "method=shaping_gan"], False, None),
    ([], False, None),  # no task default
    (["experimental.critic_layer_norm=true"], True, None),
    (["td3.critic_layer_norm=true"], True, None),  # the old name
])
def test_auto_is_the_tasks_stabilisers_on_anchored_flow_runs(overrides, layer_norm, smoothing):
    from test_trainers import compose

    cfg = compose(*overrides)
    validate_config(cfg, 2000)
    assert critic_layer_norm(cfg) is layer_norm
    assert observation_smoothing(cfg) == smoothing


def test_the_recipe_builds_the_layernorm_critic_and_the_smoothed_potential():
    from test_trainers import TINY, compose

    from rlshape.trainers.parts import make_networks
    from rlshape.trainers.potential_part import fit_potential_from_config

    task = SimpleNamespace(observation_dim=5, action_dim=2, action_spec=Bounded(-1.0, 1.0, shape=(2,)),
                           demos={"observation": torch.randn(20, 5)})
    for env, on in (("fetch-pick-place", True), ("reach2d", False)):
        cfg = compose(*TINY, f"env={env}", "potential.scale=1.0")
        critic = make_networks(cfg, task, torch.device("cpu")).critic
        assert any(isinstance(m, nn.LayerNorm) for m in critic.modules()) is on
        phi = fit_potential_from_config(cfg, None, 5, 2, seed=0, progress=False,
                                        device=torch.device("cpu"), fit=False)
        members = getattr(phi, "members", [phi])
        assert {m.observation_smoothing for m in members} == ({0.5} if on else {0.1})


def test_a_checkpoint_from_before_the_keys_is_refused_where_auto_turns_them_on(tmp_path):
    """A PickAndPlace checkpoint recorded before these defaults (critic_layer_norm false,
    no env keys) is refused with the key named, since its critic has no LayerNorm; one
    that set both by hand (the runs that measured them) resumes under the defaults."""
    from omegaconf import OmegaConf

    from test_trainers import compose

    from rlshape.trainers.run_folder import RUN_CONFIG, RunFolderError, check_resume_config

    current = OmegaConf.to_container(compose("env=fetch-pick-place"), resolve=True)
    old = json.loads(json.dumps(current))
    old["experimental"]["critic_layer_norm"] = False
    old["env"].pop("critic_layer_norm"), old["env"].pop("observation_smoothing")
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    with pytest.raises(RunFolderError, match="critic_layer_norm: False in the checkpoint, True"):
        check_resume_config(tmp_path, current)
    # the overrides the docs give for the default of before resume it
    before = OmegaConf.to_container(compose("env=fetch-pick-place", "env.critic_layer_norm=false",
                                            "env.observation_smoothing=null"), resolve=True)
    check_resume_config(tmp_path, before)
    old["experimental"]["critic_layer_norm"] = True
    old["potential"]["fit"]["observation_smoothing"] = 0.5
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    check_resume_config(tmp_path, current)
    # on a task without them the old layout resumes as before
    reach = OmegaConf.to_container(compose("env=reach2d"), resolve=True)
    old = json.loads(json.dumps(reach))
    old["experimental"]["critic_layer_norm"] = False
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    check_resume_config(tmp_path, reach)


@pytest.mark.parametrize("override, message", [
    (["experimental.critic_layer_norm=maybe"], "experimental.critic_layer_norm='maybe' must be true "
                                               "or false, or auto"),
    (["env=fetch-pick-place", "env.observation_smoothing=-1"], "env.observation_smoothing=-1"),
    (["env=fetch-pick-place", "env.critic_layer_norm=3"], "env.critic_layer_norm=3"),
])
def test_config_refuses_bad_stabiliser_values(override, message):
    from test_trainers import TINY, compose

    with pytest.raises(ValueError, match=message):
        validate_config(compose(*TINY, *override), 100)
