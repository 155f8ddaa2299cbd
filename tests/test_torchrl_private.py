"""The private TorchRL names rlshape relies on (all behind ``rlshape._torchrl``) still
exist and mean what rlshape takes them to mean. A failure here names the attribute an
installed TorchRL renamed or dropped."""
from __future__ import annotations

import inspect
import pathlib
import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictParams
from torchrl.data import Bounded
from torchrl.data.postprocs import postprocs
from torchrl.envs.transforms import MultiStepTransform
from torchrl.modules import MLP, TanhModule
from torchrl.objectives import LossModule, SACLoss, TD3Loss
from torchrl.trainers import Trainer

from rlshape import _torchrl
from rlshape.models import make_critic, make_td3_actor

ROOT = pathlib.Path(__file__).resolve().parents[1] / "rlshape"


@pytest.mark.parametrize("owner, name", [
    (LossModule, "_maybe_get_priority_weight"), (LossModule, "_reduce_loss"),
    (TD3Loss, "_make_vmap"), (SACLoss, "_make_vmap"),
    (TD3Loss, "_set_in_keys"), (SACLoss, "_set_in_keys"),
    (MultiStepTransform, "_inv_call"), (MultiStepTransform, "_validate"),
    (MultiStepTransform, "_append_tensordict"), (postprocs, "_multi_step_func"),
])
def test_private_attribute_exists(owner, name):
    assert hasattr(owner, name), f"TorchRL no longer has {owner.__name__}.{name}"


def td3_loss():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    loss = TD3Loss(actor_network=make_td3_actor(3, spec, [8]), qvalue_network=make_critic(3, 2, [8]),
                   action_spec=spec)
    return loss, spec


def test_loss_helpers_do_what_the_fused_update_assumes():
    loss, _ = td3_loss()
    td = TensorDict({"observation": torch.randn(4, 3)}, [4])
    assert _torchrl.priority_weight(loss, td) is None  # no priority key: no weights
    value = torch.arange(4.0)
    torch.testing.assert_close(_torchrl.reduce_loss(loss, value, td), value.mean())
    assert [n for n, _ in _torchrl.vmapped_critic_calls(loss)] == ["_vmap_qvalue_network00"]
    assert _torchrl.critic_call(loss, "_vmap_qvalue_network00") is not None, (
        "TD3Loss no longer caches its vmapped critic call as _vmap_qvalue_network00")


def test_loss_hooks_run_after_the_base_steps():
    class Hooked(_torchrl.LossHooks, TD3Loss):
        def after_make_vmap(self):
            object.__setattr__(self, "made", getattr(self, "made", 0) + 1)

        def filter_in_keys(self, keys):
            return [k for k in keys if k != "observation"]

    _torchrl.keys_as_properties_on_bases(Hooked)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    loss = Hooked(actor_network=make_td3_actor(3, spec, [8]),
                  qvalue_network=make_critic(3, 2, [8]), action_spec=spec)
    assert loss.made == 1 and "observation" not in loss.in_keys and "action" in loss.in_keys
    loss.set_vmap_randomness("different")  # TorchRL rebuilds its vmapped calls
    assert loss.made == 2


def test_sac_vmapped_calls_are_cached_where_we_look():
    from rlshape.models import make_sac_actor

    spec = Bounded(-1.0, 1.0, shape=(2,))
    loss = SACLoss(actor_network=make_sac_actor(3, spec, [8]), qvalue_network=make_critic(3, 2, [8]),
                   action_spec=spec)
    assert hasattr(loss, "_version"), "SACLoss no longer records its version in _version"
    for name, _ in _torchrl.vmapped_critic_calls(loss):
        assert _torchrl.critic_call(loss, name) is not None, f"SACLoss has no {name}"


def test_mlp_reshape_flag():
    assert not _torchrl.mlp_reshapes_output(MLP(in_features=3, out_features=4, num_cells=[8]))
    assert _torchrl.mlp_reshapes_output(MLP(in_features=3, out_features=(2, 2), num_cells=[8]))


@pytest.mark.parametrize("clamp", [False, True])
def test_tanh_squash_is_tanh_module(clamp):
    spec = Bounded(torch.tensor([-1.0, 0.0]), torch.tensor([2.0, 0.5]), shape=(2,))
    module = TanhModule(in_keys=["raw"], out_keys=["action"], spec=spec, clamp=clamp)
    x = torch.randn(5, 2) * 3
    expected = module(TensorDict({"raw": x}, [5]))["action"]
    torch.testing.assert_close(_torchrl.tanh_squash(module, "action", x), expected)


def test_own_tensor_dicts_hold_the_leaves():
    params = TensorDictParams(TensorDict({"w": torch.nn.Parameter(torch.ones(2)),
                                          "b": torch.zeros(2)}, []))
    parameters, buffers = _torchrl.own_tensor_dicts(params)
    assert {**parameters, **buffers}.keys() == {"w", "b"}
    module = TensorDictModule(torch.nn.Linear(2, 1), ["x"], ["y"])
    assert "weight" in _torchrl.own_tensor_dicts(module.module)[0]


def test_trainer_counts_optim_steps_where_we_read_it():
    assert "self._optim_count" in inspect.getsource(Trainer), (
        "torchrl.trainers.Trainer no longer counts its optimisation steps in _optim_count")


def test_multistep_window_default_is_torchrl_transform():
    T = 6
    td = TensorDict({"observation": torch.arange(T).float().unsqueeze(-1),
                     "next": {"observation": torch.arange(1, T + 1).float().unsqueeze(-1),
                              "reward": torch.ones(T, 1),
                              "done": torch.zeros(T, 1, dtype=torch.bool),
                              "terminated": torch.zeros(T, 1, dtype=torch.bool),
                              "truncated": torch.zeros(T, 1, dtype=torch.bool)}}, [T])
    ours = _torchrl.MultiStepWindow(2, 0.9).inv(td.clone())
    stock = MultiStepTransform(2, 0.9).inv(td.clone())
    assert (ours == stock).all()


def test_no_other_module_uses_private_torchrl_names():
    """Every private TorchRL name of PRIVATE_NAMES appears in rlshape/_torchrl.py only."""
    names = {"_maybe_get_priority_weight", "_reduce_loss", "_make_vmap", "_set_in_keys",
             "_cached_detach_qvalue_network_params", "_vmap_qvalue_network00",
             "_vmap_qnetworkN0", "_vmap_qnetwork00", "_reshape_out", "_multi_step_func",
             "_append_tensordict", "_inv_call", "_optim_count", "non_trivial",
             "_compute_target_v2"}
    offenders = []
    for path in ROOT.rglob("*.py"):
        if path.name == "_torchrl.py":
            continue
        code = re.sub(r'"""[\s\S]*?"""|#.*', "", path.read_text())  # docs may name them
        offenders += [f"{path.relative_to(ROOT)}: {n}" for n in names
                      if re.search(rf"\b{n}\b", code)]
    assert not offenders, offenders
