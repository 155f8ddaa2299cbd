"""The fused TD3 update, the fused potential evaluation and make_adam.

The fused code must compute TorchRL's TD3 losses (and the shaped ones) to float
rounding: outputs, metadata and every parameter gradient, for the cases of
``test_torchrl_parity.py``; networks it does not cover run TorchRL's code.
"""
from __future__ import annotations

import copy
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import TD3Loss, ValueEstimators

from rlshape.data import add_potential
from rlshape.objectives import FusedTD3Loss, PotentialShapingLoss
from rlshape.optim import make_adam
from rlshape.potentials import EnsemblePotential, FlowPotential, GANPotential
from rlshape.potentials.fused import FusedPotential

from helpers import linear_potential
from test_torchrl_parity import (
    ACT, CUSTOM, DEFAULT, ESTIMATORS, OBS, SPEC, base_kwargs, build_pair, make_data, make_nets,
    run,
)

TOL = dict(rtol=1e-5, atol=1e-6)


def assert_close_runs(a, b, td: TensorDict) -> None:
    out_a, grads_a = run(a, td.clone())
    out_b, grads_b = run(b, td.clone())
    assert set(out_a.keys()) == set(out_b.keys())
    for key in out_a.keys():
        torch.testing.assert_close(out_b[key], out_a[key], msg=key, **TOL)
    assert grads_a.keys() == grads_b.keys() and grads_a
    for key, g in grads_a.items():
        for name in g:
            torch.testing.assert_close(grads_b[key][name], g[name], msg=f"d {key}/d {name}", **TOL)


def stock_and_fused(stock_cls, fused_cls, actor, critic, spec):
    """The stock TorchRL loss and its fused twin on the same networks and state."""
    kw = dict(action_spec=spec, loss_function="l2", num_qvalue_nets=2)
    stock = stock_cls(actor_network=actor, qvalue_network=critic, **kw)
    fused = fused_cls(actor_network=actor, qvalue_network=critic, **kw)
    fused.load_state_dict(stock.state_dict())
    for loss in (stock, fused):
        loss.make_value_estimator(gamma=0.9)
    return stock, fused


@pytest.mark.parametrize("num_q", [2, 3])
@pytest.mark.parametrize("batch", [(12,), (6, 5)], ids=["1d", "2d"])
@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: getattr(e, "name", "default"))
def test_fused_td3_with_zero_potential_is_the_stock_loss(num_q, batch, estimator):
    stock, shaped = build_pair("td3", num_q=num_q, estimator=estimator, fused=True)
    assert shaped.fused_plan() is not None  # the fused code runs, not the fallback
    assert_close_runs(stock, shaped, make_data(batch))


@pytest.mark.parametrize("keys", [DEFAULT, CUSTOM], ids=["default_keys", "custom_keys"])
@pytest.mark.parametrize("critics", [0, 2])
def test_fused_td3_keys_and_lists_of_critics(keys, critics):
    stock, shaped = build_pair("td3", keys=keys, critics=critics, fused=True)
    assert shaped.fused_plan() is not None
    assert_close_runs(stock, shaped, make_data((8,), keys=keys))


@pytest.mark.parametrize("cached", [False, True])
def test_fused_matches_unfused_with_a_real_potential(cached):
    """Φ ≠ 0 (a linear potential): fused and TorchRL-code paths agree."""
    potential = linear_potential([0.3, -0.2, 0.5, 1.0, -0.7], 0.1)
    _, unfused = build_pair("td3", potential=potential, fused=False)
    _, fused = build_pair("td3", potential=potential, fused=True)
    td = make_data((10,))
    if cached:
        td = add_potential(potential, td, "potential")
    assert_close_runs(unfused, fused, td)


def test_fused_evaluates_phi_once_per_call_and_reads_the_cache():
    from test_torchrl_parity import RecordingPotential

    _, shaped = build_pair("td3", potential=(recorder := RecordingPotential()), fused=True)
    td = make_data((6, 4))
    recorder.calls.clear()
    shaped(td)
    assert [shape for shape, _ in recorder.calls] == [(6, 4)] * 3  # actor, s', s
    td["potential"] = torch.zeros(6, 4, 1)
    recorder.calls.clear()
    shaped(td)
    assert len(recorder.calls) == 2


def test_fused_td3_loss_without_potential_matches_torchrl():
    actor, critic = make_nets("td3")
    stock = TD3Loss(actor_network=actor, qvalue_network=critic, **base_kwargs("td3"))
    fused = FusedTD3Loss(actor_network=actor, qvalue_network=critic, **base_kwargs("td3"))
    fused.load_state_dict(stock.state_dict())
    for loss in (stock, fused):
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    assert fused.fused_plan() is not None
    assert FusedTD3Loss(actor_network=actor, qvalue_network=critic, fused=False,
                        **base_kwargs("td3")).fused_plan() is None
    assert_close_runs(stock, fused, make_data((9,)))


def test_uncovered_critic_falls_back_to_torchrl_code_exactly():
    """A critic with a layer the plan does not know (Softplus) is not an MLP plan:
    TorchRL's code runs (atol=0)."""
    actor, _ = make_nets("td3")
    torch.manual_seed(3)
    critic = ValueOperator(MLP(OBS + ACT, 1, num_cells=[8], activation_class=nn.Softplus),
                           ["observation", "action"])
    stock = TD3Loss(actor_network=actor, qvalue_network=critic, **base_kwargs("td3"))
    fused = FusedTD3Loss(actor_network=actor, qvalue_network=critic, **base_kwargs("td3"))
    fused.load_state_dict(stock.state_dict())
    assert fused.fused_plan() is None
    for loss in (stock, fused):
        loss.make_value_estimator(gamma=0.9)
    td = make_data((7,))
    torch.manual_seed(0)
    a = stock(td.clone())
    torch.manual_seed(0)
    b = fused(td.clone())
    for key in a.keys():
        torch.testing.assert_close(b[key], a[key], rtol=0, atol=0)


@pytest.mark.parametrize("kind,num_q", [("sac", 2), ("sac", 3), ("sac-v1", 2)])
@pytest.mark.parametrize("batch", [(12,), (6, 5)], ids=["1d", "2d"])
def test_fused_sac_critic_calls_match_the_stock_loss(kind, num_q, batch):
    from rlshape.objectives.fused_sac import FusedCriticCall

    stock, shaped = build_pair("sac", version=1 if kind == "sac-v1" else 2, num_q=num_q,
                               fused=True)
    assert isinstance(shaped.__dict__["_vmap_qnetworkN0"].fn, FusedCriticCall)
    assert_close_runs(stock, shaped, make_data(batch))


def test_fused_sac_with_a_real_potential_and_without_one():
    from torchrl.objectives import SACLoss

    from rlshape.objectives import FusedSACLoss

    potential = linear_potential([0.3, -0.2, 0.5, 1.0, -0.7], 0.1)
    _, unfused = build_pair("sac", potential=potential, fused=False)
    _, fused = build_pair("sac", potential=potential, fused=True)
    assert_close_runs(unfused, fused, make_data((10,)))
    actor, critic = make_nets("sac")
    stock = SACLoss(actor_network=actor, qvalue_network=critic, **base_kwargs("sac"))
    mine = FusedSACLoss(actor_network=actor, qvalue_network=critic, **base_kwargs("sac"))
    mine.load_state_dict(stock.state_dict())
    for loss in (stock, mine):
        loss.make_value_estimator(gamma=0.9)
    assert_close_runs(stock, mine, make_data((9,)))


def test_fused_option_is_refused_for_other_losses():
    from torchrl.objectives import DDPGLoss

    actor, critic = make_nets("td3")
    with pytest.raises(ValueError, match="TD3Loss and SACLoss"):
        PotentialShapingLoss(DDPGLoss, actor_network=actor, value_network=critic,
                             qvalue_network=critic, potential=linear_potential([0.0] * 5, 0.0),
                             fused=True)


# ------------------------------------------------------------------ potentials
def _demos(n: int = 64, obs: int = 3, act: int = 2) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict({"observation": torch.randn(n, obs, generator=g),
                       "action": torch.rand(n, act, generator=g) * 2 - 1}, [n])


def _members(kind: str, k: int):
    cls, kw = ((FlowPotential, dict(num_transforms=2, hidden_features=(16, 16))) if kind == "flow"
               else (GANPotential, dict(hidden_features=(16, 16))))
    torch.manual_seed(0)
    ens = EnsemblePotential([cls(3, 2, scale=1.5, **kw) for _ in range(k)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ens.fit(_demos(), epochs=2, progress=False)
    return ens


@pytest.mark.parametrize("kind", ["flow", "gan"])
def test_fused_potential_matches_member_by_member_values_and_input_gradients(kind):
    ens = _members(kind, 2)
    obs, act = torch.randn(2, 5, 3) * 3, (torch.rand(2, 5, 2) * 2 - 1).requires_grad_(True)
    fused = ens.potential(obs, act)
    assert ens.__dict__["_fused_cache"][0] is not None  # the fused path ran
    (g_fused,) = torch.autograd.grad(fused.sum(), act)
    ref = torch.stack([m._raw(m.normalizer(obs, act).reshape(-1, 5)).reshape(2, 5, 1) * m.scale
                       for m in ens.members]).mean(0)
    (g_ref,) = torch.autograd.grad(ref.sum(), act)
    torch.testing.assert_close(fused, ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(g_fused, g_ref, rtol=1e-4, atol=1e-5)


def test_fused_potential_follows_weight_changes_and_trainable_members():
    ens = _members("flow", 2)
    obs, act = torch.randn(4, 3), torch.rand(4, 2)
    before = ens.potential(obs, act)
    with torch.no_grad():  # e.g. load_state_dict: the stacked copy is rebuilt
        ens.members[0].flow.transform.transforms[0].hyper[0].bias.add_(1.0)
    after = ens.potential(obs, act)
    ref = torch.stack([m.potential(obs, act) for m in ens.members]).mean(0)
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, ref, rtol=1e-5, atol=1e-5)
    layer = ens.members[1].flow.transform.transforms[1].hyper[0]
    layer.weight = nn.Parameter(layer.weight.detach() * 0.5, requires_grad=False)  # replaced
    replaced = ens.potential(obs, act)
    ref = torch.stack([m.potential(obs, act) for m in ens.members]).mean(0)
    assert not torch.allclose(after, replaced)
    torch.testing.assert_close(replaced, ref, rtol=1e-5, atol=1e-5)
    ens.members[0].requires_grad_(True)  # trainable: never through a detached copy
    out = ens.potential(obs, act)
    assert out.requires_grad


def test_fused_potential_broadcasts_states_against_several_actions():
    """One state set, several actions per state (the acting policy's candidates):
    the fused path broadcasts them as the members do."""
    ens = _members("flow", 2)
    obs, act = torch.randn(5, 3), torch.rand(2, 5, 2) * 2 - 1
    out = ens.potential(obs, act)
    assert out.shape == (2, 5, 1) and ens.__dict__["_fused_cache"][0] is not None
    ref = torch.stack([ens.potential(obs, a) for a in act])
    torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("kind", ["flow", "gan"])
def test_bf16_compute_dtype_is_opt_in_close_and_differentiable(kind):
    """Opt-in ``compute_dtype``: the fused matmuls in bf16, Φ and ∇ₐΦ within bf16
    rounding of the fp32 evaluation, the output in fp32; ``None`` restores fp32."""
    ens = _members(kind, 2)
    assert ens.compute_dtype is None  # never a default
    obs, act = torch.randn(40, 3), torch.rand(40, 2) * 2 - 1
    a32 = act.clone().requires_grad_(True)
    ref = ens.potential(obs, a32)
    (g32,) = torch.autograd.grad(ref.sum(), a32)
    ens.compute_dtype = "bfloat16"
    fused = ens.__dict__["_fused_cache"]
    a16 = act.clone().requires_grad_(True)
    low = ens.potential(obs, a16)
    assert ens.__dict__["_fused_cache"] is not fused  # rebuilt for the new dtype
    assert ens.__dict__["_fused_cache"][0] is not None  # and it is fused
    (g16,) = torch.autograd.grad(low.sum(), a16)
    assert low.dtype == torch.float32 and low.shape == ref.shape
    scale = 1 + float(ref.detach().abs().max())
    assert not torch.equal(low, ref)  # the matmuls did run in bf16
    torch.testing.assert_close(low, ref, rtol=5e-2, atol=5e-2 * scale)
    cos = torch.nn.functional.cosine_similarity(g16, g32, dim=-1)
    assert cos.mean() > 0.98, cos
    ens.compute_dtype = None
    torch.testing.assert_close(ens.potential(obs, act), ref.detach(), rtol=1e-6, atol=1e-6)


def test_compute_dtype_rejects_non_float_types_and_unknown_names():
    ens = _members("flow", 1)
    for bad in ("int32", "bfloat17", torch.int64, 3):
        with pytest.raises(ValueError, match="compute_dtype"):
            ens.compute_dtype = bad
    ens.compute_dtype = torch.float16
    assert ens.compute_dtype is torch.float16


def test_fused_potential_is_not_built_for_other_classes():
    assert FusedPotential.build([linear_potential([0.0] * 5, 0.0)]) is None


@pytest.mark.parametrize("kind", ["flow", "gan"])
def test_each_kind_owns_its_stacked_form(kind):
    """``stack_frozen`` / ``stacked_raw`` of the kind give its members' Φ/k; a
    subclass that changes Φ without its own ``stack_frozen`` is not fused."""
    ens = _members(kind, 2)
    cls = type(ens.members[0])
    obs, act = torch.randn(6, 3), torch.rand(6, 2) * 2 - 1
    x = torch.stack([m.normalizer(obs, act) for m in ens.members])  # [K, N, D]
    from rlshape.potentials.stacked import run_frozen_layers

    with torch.no_grad():
        mine = ens.members[0].stacked_raw(cls.stack_frozen(ens.members), x, run_frozen_layers)
        theirs = torch.stack([m._raw(x[i]) for i, m in enumerate(ens.members)])
    torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-5)

    class Doubled(cls):
        def _raw(self, x):
            return 2 * super()._raw(x)

    kw = dict(num_transforms=2, hidden_features=(16, 16)) if kind == "flow" else dict(
        hidden_features=(16, 16))
    twin = Doubled(3, 2, scale=1.5, **kw)
    twin.load_state_dict(ens.members[0].state_dict())
    twin.requires_grad_(False)
    assert FusedPotential.build([twin]) is None
    torch.testing.assert_close(twin.raw(obs, act), 2 * ens.members[0].raw(obs, act))


# ------------------------------------------------------------------ make_adam
def test_make_adam_picks_a_multi_tensor_kernel_and_refuses_nothing_to_train():
    w = nn.Parameter(torch.randn(3, 3))
    optim = make_adam([w, torch.zeros(2)], lr=1e-3)
    assert optim.defaults["fused"] or optim.defaults["foreach"]
    assert make_adam([w], lr=1e-3, foreach=True).defaults["foreach"]
    with pytest.raises(ValueError, match="requires grad"):
        make_adam([torch.zeros(2)], lr=1e-3)


# ------------------------------------------------------------------ distilled potential
def test_distilled_potential_approximates_its_teacher_and_is_opt_in():
    from rlshape.potentials import DistilledPotential

    teacher = _members("gan", 2)  # an ensemble (members own the normalisers)
    demos = _demos()
    student = DistilledPotential.distill(teacher, demos, samples=600, epochs=40,
                                         hidden_features=(32, 32))
    h = student.history
    assert h["val_rmse"][-1] < 0.5 * h["teacher_std"]  # learns most of Φ's variation
    assert not any(p.requires_grad for p in student.parameters())
    out = student(demos[:5].clone())["potential"]
    assert out.shape == (5, 1)
    with pytest.raises(TypeError, match="distill"):
        student.fit(demos)
    with pytest.raises(ValueError, match="fitted"):
        DistilledPotential.distill(GANPotential(3, 2), demos)


def test_fused_losses_follow_optimiser_target_and_state_dict_updates():
    """The fused update reads the loss's parameters by direct reference, kept between
    calls: optimiser steps, SoftUpdate and load_state_dict must all show in the next
    losses exactly as in TorchRL's."""
    from torchrl.objectives import SoftUpdate

    actor, critic = make_nets("td3")  # two copies: TD3Loss shares the actor's weights
    stock = TD3Loss(actor_network=actor, qvalue_network=critic, **base_kwargs("td3"))
    fused = FusedTD3Loss(actor_network=copy.deepcopy(actor), qvalue_network=critic,
                         **base_kwargs("td3"))
    fused.load_state_dict(stock.state_dict())
    td = make_data((9,))
    for loss in (stock, fused):
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
        optim = torch.optim.Adam(loss.parameters(), lr=0.01)
        updater = SoftUpdate(loss, tau=0.5)
        for _ in range(2):  # the second pass reads the references the first one kept
            torch.manual_seed(0)
            (loss.value_loss(td.clone())[0] + loss.actor_loss(td.clone())[0]).backward()
            optim.step()
            optim.zero_grad()
            updater.step()
    assert_close_runs(stock, fused, td)
    with torch.no_grad():  # a new state dict, e.g. a checkpoint
        state = {k: v + 0.1 if v.is_floating_point() else v for k, v in stock.state_dict().items()}
    stock.load_state_dict(state)
    fused.load_state_dict(state)
    assert_close_runs(stock, fused, td)


def test_lazy_actor_metadata_is_the_value_at_call_time():
    stock, shaped = build_pair("td3", fused=True)
    td = make_data((8,))
    _, meta_stock = stock.actor_loss(td.clone())
    _, meta = shaped.actor_loss(td.clone())
    with torch.no_grad():  # an optimiser step before the metadata is read
        for p in shaped.qvalue_network_params.values(True, True):
            p.add_(1.0)
    assert list(meta) == ["state_action_value_actor"]
    torch.testing.assert_close(meta["state_action_value_actor"],
                               meta_stock["state_action_value_actor"], **TOL)


def test_fused_td3_with_the_recipe_networks_and_asymmetric_bounds():
    from torchrl.data import Bounded

    from rlshape.models import make_critic, make_td3_actor

    spec = Bounded(torch.tensor([-2.0, 0.0]), torch.tensor([1.0, 0.5]), (2,))
    torch.manual_seed(0)
    actor, critic = make_td3_actor(OBS, spec, (16, 16)), make_critic(OBS, ACT, (16, 16))
    stock, fused = stock_and_fused(TD3Loss, FusedTD3Loss, actor, critic, spec)
    assert fused.fused_plan() is not None
    assert_close_runs(stock, fused, make_data((9,)))


def test_fused_sac_critic_without_the_action():
    """A critic reading only s still gets Φ(s, a) (fused = unfused to rounding). (A
    composite action, which the plan cannot concatenate, runs TorchRL's vmapped call:
    test_torchrl_parity.py::test_composite_actions builds those losses fused.)"""
    from torchrl.objectives import SACLoss

    actor, _ = make_nets("sac")
    critic = ValueOperator(MLP(OBS, 1, num_cells=[8]), ["observation"], ["state_action_value"])
    kw = dict(actor_network=actor, qvalue_network=critic,
              potential=linear_potential([0.0] * OBS + [1.0, -1.0]))
    unfused = PotentialShapingLoss(SACLoss, fused=False, **kw)
    fused = PotentialShapingLoss(SACLoss, **kw)
    fused.load_state_dict(unfused.state_dict())
    assert_close_runs(unfused, fused, make_data((8,)))


def test_standardized_inputs_by_hand_and_bad_statistics():
    """(x − loc)/scale clipped to ±5 on the concatenated inputs; actions pass."""
    from rlshape.models import Standardized, make_critic, observation_stats

    seen = []
    net = Standardized(lambda x: seen.append(x) or x, torch.tensor([1.0, 2.0, 0.0]),
                       torch.tensor([0.5, 4.0, 1.0]))
    net(torch.tensor([[2.0, 30.0]]), torch.tensor([[-0.3]]))
    torch.testing.assert_close(seen[0], torch.tensor([[2.0, 5.0, -0.3]]))  # 28/4 = 7 → 5
    loc, scale = observation_stats(torch.tensor([[1.0, 5.0], [3.0, 5.0]]))
    torch.testing.assert_close(loc, torch.tensor([2.0, 5.0]))
    torch.testing.assert_close(scale, torch.tensor([2.0 ** 0.5, 0.01]))  # constant: the floor
    critic = make_critic(2, 1, (4,), obs_stats=(loc, scale))
    torch.testing.assert_close(critic.module.loc, torch.tensor([2.0, 5.0, 0.0]))
    torch.testing.assert_close(critic.module.scale, torch.tensor([2.0 ** 0.5, 0.01, 1.0]))
    with pytest.raises(ValueError, match="NaN"):
        observation_stats(torch.tensor([[1.0, float("nan")], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="3-d observations"):
        make_critic(2, 1, (4,), obs_stats=(torch.zeros(3), torch.ones(3)))
    with pytest.raises(ValueError, match="scale > 0"):
        Standardized(nn.Identity(), torch.zeros(2), torch.tensor([1.0, 0.0]))


@pytest.mark.parametrize("layer_norm", [False, True], ids=["mlp", "layernorm"])
@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_fused_update_with_normalised_observations_matches_torchrl(kind, layer_norm):
    """The fused plan reads Standardized's loc/scale and the LayerNorm weights from
    the loss's parameters: same losses and gradients as TorchRL's own code."""
    from torchrl.data import Bounded
    from torchrl.objectives import SACLoss

    from rlshape.models import make_critic, make_sac_actor, make_td3_actor
    from rlshape.objectives import FusedSACLoss
    from rlshape.objectives.fused_sac import FusedCriticCall

    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
    stats = (torch.tensor([0.5, -1.0, 2.0]), torch.tensor([0.1, 2.0, 0.01]))  # clip is hit
    torch.manual_seed(0)
    make_actor = make_td3_actor if kind == "td3" else make_sac_actor
    actor = make_actor(OBS, spec, (16, 16), obs_stats=stats)
    critic = make_critic(OBS, ACT, (16, 16), obs_stats=stats, layer_norm=layer_norm)
    with torch.no_grad():  # LayerNorm weights away from their 1/0 init
        for name, p in critic.named_parameters():
            if "weight" in name and p.ndim == 1 or "bias" in name:
                p.add_(torch.randn_like(p) * 0.3)
    stock_cls, fused_cls = (TD3Loss, FusedTD3Loss) if kind == "td3" else (SACLoss, FusedSACLoss)
    stock, fused = stock_and_fused(stock_cls, fused_cls, actor, critic, spec)
    if kind == "td3":
        assert fused.fused_plan() is not None and fused.fused_plan()[1].norm is not None
        phi = linear_potential([0.3, -0.2, 0.5, 1.0, -0.7], 0.1)
        shaped = PotentialShapingLoss(TD3Loss, potential=phi, actor_network=actor,
                                      qvalue_network=critic, action_spec=spec,
                                      loss_function="l2", num_qvalue_nets=2)
        assert shaped.fused_plan() is not None  # the recipe's shaped update stays fused
    else:
        call = fused.__dict__["_vmap_qnetworkN0"]
        assert isinstance(call, FusedCriticCall) and call.plan.norm is not None
    assert_close_runs(stock, fused, make_data((9,)))


@pytest.mark.parametrize("layer_norm", [False, True], ids=["mlp", "layernorm"])
@pytest.mark.parametrize("rows", [1, 3, 64, 65], ids=lambda n: f"{n}rows")
def test_small_batches_run_row_major_and_match_torchrl(rows, layer_norm):
    """Up to ROWS_MAX rows a plan runs x·Wᵀ + b (the acting path's layout), above
    it W·x + b: both give TorchRL's losses and gradients, Standardized and
    LayerNorm included."""
    from torchrl.data import Bounded

    from rlshape.models import make_critic, make_td3_actor
    from rlshape.models.plans import ROWS_MAX

    assert ROWS_MAX == 64  # the parametrisation straddles it
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
    stats = (torch.tensor([0.5, -1.0, 2.0]), torch.tensor([0.1, 2.0, 0.01]))
    torch.manual_seed(1)
    actor = make_td3_actor(OBS, spec, (16, 16), obs_stats=stats)
    critic = make_critic(OBS, ACT, (16, 16), obs_stats=stats, layer_norm=layer_norm)
    with torch.no_grad():
        for name, p in critic.named_parameters():
            if "weight" in name and p.ndim == 1 or "bias" in name:
                p.add_(torch.randn_like(p) * 0.3)
    stock, fused = stock_and_fused(TD3Loss, FusedTD3Loss, actor, critic, spec)
    assert fused.fused_plan() is not None
    assert_close_runs(stock, fused, make_data((rows,)))


def test_plain_params_read_the_current_tensors():
    """PlainParams gives a plan the module's own tensors: the TensorDict's values,
    in-place updates, a replaced parameter and a TensorDictParams' state dict."""
    from tensordict.nn import TensorDictParams

    from rlshape.models import make_critic
    from rlshape.models.plans import PlainParams

    critic = make_critic(OBS, ACT, (8,), obs_stats=(torch.zeros(OBS), torch.ones(OBS)))
    plain, td = PlainParams(critic), TensorDict.from_module(critic)
    for key, value in td.items(True, True):
        assert plain.get(key) is value
    layer = critic.module.net[0]
    layer.weight = nn.Parameter(torch.zeros_like(layer.weight))  # replaced
    assert plain.get(("module", "net", "0", "weight")) is layer.weight
    with pytest.raises(KeyError, match="neither a parameter nor a buffer"):
        plain.get(("module", "net", "0", "nothing"))

    stacked = TensorDictParams(td.expand(2).clone())  # the loss's stacked critic copies
    plain = PlainParams(stacked, ("module",))
    w = plain.get(("net", "0", "weight"))
    assert w is stacked.get(("module", "net", "0", "weight")) and w.shape[0] == 2
    assert plain.get(("loc",)) is stacked.get(("module", "loc"))  # a buffer
    state = {k: v + 1 for k, v in stacked.state_dict().items()}
    stacked.load_state_dict(state)
    torch.testing.assert_close(plain.get(("net", "0", "weight")), state["module.net.0.weight"])


def test_soft_update_is_torchrls_bit_for_bit_and_follows_replaced_tensors():
    """rlshape.optim.SoftUpdate: TorchRL's update exactly, also after the loss's
    tensors are replaced (``.to(dtype)``) or their data swapped in place."""
    from torchrl.objectives import SoftUpdate as TorchRLSoftUpdate

    from rlshape.optim import SoftUpdate

    actor, critic = make_nets("td3")
    ours = TD3Loss(actor_network=actor, qvalue_network=critic, **base_kwargs("td3"))
    theirs = copy.deepcopy(ours)
    u_ours, u_theirs = SoftUpdate(ours, tau=0.3), TorchRLSoftUpdate(theirs, tau=0.3)

    def move(fn):
        with torch.no_grad():
            for loss in (ours, theirs):
                for p in loss.parameters():
                    fn(p)

    for step in range(3):
        move(lambda p: p.mul_(1.1).add_(0.01))
        u_ours.step()
        u_theirs.step()
        if step == 1:  # swap a source's data behind the kept tensors' back
            for loss in (ours, theirs):
                w = next(iter(loss.qvalue_network_params.values(True, True)))
                w.data = w.data + 1.0
    for loss in (ours, theirs):
        loss.double()  # replaced tensors: rebuilt
    move(lambda p: p.add_(0.5))
    u_ours.step()
    u_theirs.step()
    a, b = ours.state_dict(), theirs.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert a["target_qvalue_network_params.module.0.weight"].dtype == torch.float64
