"""PotentialShapingLoss is a drop-in for TorchRL's TD3Loss and SACLoss.

With Φ ≡ 0 the shaped loss must *be* the stock loss: every output, every
``loss_*`` gradient, for TD3 and SAC (v1 and v2), 1-D and 2-D batches, every value
estimator, keyword-tensor calls and ``select_out_keys``, ``set_keys``, lists of
critics, ``num_qvalue_nets`` > 2. Written against TorchRL's public API (our own
tests, not TorchRL's). The last tests pin the private TorchRL attributes that the
evaluate-Φ-once-outside-vmap optimisation relies on: if TorchRL renames them,
these fail.
"""
from __future__ import annotations

import copy
import functools
import warnings

import pytest
import torch
from tensordict import TensorDict, is_batchedtensor
from tensordict.nn import (
    CompositeDistribution,
    NormalParamExtractor,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
    set_composite_lp_aggregate,
)
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss, ValueEstimators

from rlshape.objectives import PotentialShapingLoss
from rlshape.objectives.shaped_critic import PotentialOutsideVmap
from rlshape.objectives.shaping import VMAPPED_CRITIC_CALLS

from helpers import linear_potential

OBS, ACT = 3, 2
SPEC = Bounded(-1.0, 1.0, (ACT,))
DEFAULT = dict(obs="observation", act="action", rew="reward", done="done", term="terminated",
               sav="state_action_value")
CUSTOM = dict(obs="obs", act="act", rew="rew", done="dn", term=("term", "flag"), sav="sav")
ESTIMATORS = [None, ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda]


def zero_potential() -> TensorDictModule:
    """Φ(s, a) = 0·s + 0·a: reads its inputs like a real potential, returns 0."""
    return linear_potential([0.0] * (OBS + ACT), 0.0)


def make_nets(kind: str, keys: dict = DEFAULT, seed: int = 0):
    torch.manual_seed(seed)
    if kind == "td3":
        actor = TensorDictModule(nn.Sequential(MLP(OBS, ACT, num_cells=[8]), nn.Tanh()),
                                 [keys["obs"]], [keys["act"]])
    else:
        net = TensorDictModule(nn.Sequential(MLP(OBS, 2 * ACT, num_cells=[8]), NormalParamExtractor()),
                               [keys["obs"]], ["loc", "scale"])
        actor = ProbabilisticActor(net, in_keys=["loc", "scale"], out_keys=[keys["act"]],
                                   distribution_class=TanhNormal, spec=SPEC)
    critic = ValueOperator(MLP(OBS + ACT, 1, num_cells=[8]), [keys["obs"], keys["act"]], [keys["sav"]])
    return actor, critic


def base_kwargs(kind: str, num_q: int = 2, version: int = 2, keys: dict = DEFAULT, **kw) -> dict:
    out = dict(num_qvalue_nets=num_q, loss_function="l2", **kw)
    if kind == "td3":
        out["action_spec"] = SPEC
    elif version == 1:
        out["value_network"] = ValueOperator(MLP(OBS, 1, num_cells=[8]), [keys["obs"]])
    return out


def build_pair(kind: str, *, keys: dict = DEFAULT, estimator=None, critics: int = 0,
               potential=None, fused: bool = False, **kw):
    """(stock, shaped) with the same actor and the same critic weights. The exact
    (atol=0) tests run the wrapper over TorchRL's own TD3 code (``fused=False``);
    the fused TD3 update is compared to float tolerance in test_fused_update.py."""
    base = TD3Loss if kind == "td3" else SACLoss
    actor, critic = make_nets(kind, keys)
    if critics:  # a list of distinct critics
        critic = [make_nets(kind, keys, seed=10 + i)[1] for i in range(critics)]
        kw["num_q"] = critics
    kwargs = base_kwargs(kind, keys=keys, **kw)
    stock = base(actor_network=actor, qvalue_network=critic, **kwargs)
    pkeys = {} if keys["obs"] == "observation" else {"observation": keys["obs"]}
    shaped = PotentialShapingLoss(base, actor_network=actor, qvalue_network=critic,
                                  potential=potential or zero_potential(), potential_keys=pkeys,
                                  fused=fused, **kwargs)
    for name in ("qvalue_network_params", "target_qvalue_network_params"):
        src, dst = getattr(stock, name), getattr(shaped, name)["critic"]
        for k, v in src.items(True, True):
            dst.get(k).data.copy_(v.data)
    for loss in (stock, shaped):
        if keys is not DEFAULT:
            loss.set_keys(action=keys["act"], reward=keys["rew"], done=keys["done"],
                          terminated=keys["term"], state_action_value=keys["sav"])
        hp = {"lmbda": 0.8} if estimator is ValueEstimators.TDLambda else {}
        loss.make_value_estimator(estimator, gamma=0.9, **hp)
    return stock, shaped


def make_data(batch=(12,), keys: dict = DEFAULT, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(*batch, 1, generator=g) < 0.2
    term = done & (torch.rand(*batch, 1, generator=g) < 0.5)
    return TensorDict({
        keys["obs"]: torch.randn(*batch, OBS, generator=g),
        keys["act"]: torch.rand(*batch, ACT, generator=g) * 2 - 1,
        "next": {keys["obs"]: torch.randn(*batch, OBS, generator=g),
                 keys["rew"]: torch.randn(*batch, 1, generator=g),
                 keys["done"]: done, keys["term"]: term},
    }, list(batch))


def _param_names(loss) -> list[tuple[str, torch.Tensor]]:
    return [(n.replace("qvalue_network_params.critic.", "qvalue_network_params."), p)
            for n, p in loss.named_parameters()]


def run(loss, td: TensorDict, seed: int = 0):
    """Outputs and, for each loss_* key, the gradient of every parameter."""
    torch.manual_seed(seed)
    out = loss(td)
    names, params = zip(*_param_names(loss))
    grads = {}
    for key in sorted(k for k in out.keys() if k.startswith("loss_")):
        g = torch.autograd.grad(out[key].sum(), params, retain_graph=True, allow_unused=True)
        grads[key] = {n: torch.zeros_like(p) if d is None else d for n, p, d in zip(names, params, g)}
    return out.detach(), grads


def assert_same(stock, shaped, td: TensorDict) -> None:
    td_stock, td_shaped = td.clone(), td.clone()
    out_s, grads_s = run(stock, td_stock)
    out_w, grads_w = run(shaped, td_shaped)
    assert set(out_s.keys()) == set(out_w.keys())
    for key in out_s.keys():
        torch.testing.assert_close(out_w[key], out_s[key], rtol=0, atol=0, msg=key)
    assert grads_s.keys() == grads_w.keys() and grads_s
    for key, g in grads_s.items():
        assert g.keys() == grads_w[key].keys()
        for name in g:
            torch.testing.assert_close(grads_w[key][name], g[name], rtol=0, atol=0,
                                       msg=f"d {key} / d {name}")
    prio = stock.tensor_keys.priority  # the priority written into the batch
    torch.testing.assert_close(td_shaped[prio], td_stock[prio], rtol=0, atol=0)


CASES = [("td3", 2), ("td3", 3), ("sac", 2), ("sac", 3), ("sac-v1", 2), ("sac-v1", 3)]


@pytest.mark.parametrize("kind,num_q", CASES)
@pytest.mark.parametrize("batch", [(12,), (6, 5)], ids=["1d", "2d"])
@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: getattr(e, "name", "default"))
def test_zero_potential_gives_the_stock_loss(kind, num_q, batch, estimator):
    version = 1 if kind == "sac-v1" else 2
    stock, shaped = build_pair(kind[:3], estimator=estimator, num_q=num_q, version=version)
    assert_same(stock, shaped, make_data(batch))


@pytest.mark.parametrize("kind", ["td3", "sac"])
@pytest.mark.parametrize("estimator", ESTIMATORS, ids=lambda e: getattr(e, "name", "default"))
def test_set_keys_parity(kind, estimator):
    stock, shaped = build_pair(kind, keys=CUSTOM, estimator=estimator)
    assert shaped.tensor_keys.action == "act"
    assert_same(stock, shaped, make_data((6, 5), keys=CUSTOM))


@pytest.mark.parametrize("kind", ["td3", "sac"])
@pytest.mark.parametrize("extra", [{}, {"critics": 2}, {"critics": 3}, {"deactivate_vmap": True},
                                   {"reduction": "none"}, {"reduction": "sum"}],
                         ids=["plain", "list2", "list3", "no-vmap", "red-none", "red-sum"])
def test_constructor_variants_parity(kind, extra):
    extra = dict(extra)
    if kind == "sac" and extra.get("reduction") == "none":
        extra["scalar_output_mode"] = "exclude"
    stock, shaped = build_pair(kind, **extra)
    assert_same(stock, shaped, make_data((6, 4)))


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_keyword_tensor_calls_and_select_out_keys(kind):
    stock, shaped = build_pair(kind, keys=CUSTOM)
    td = make_data((8,), keys=CUSTOM)
    kwargs = {"_".join((k,) if isinstance(k, str) else k): v for k, v in td.items(True, True)}
    for selected in (None, ("loss_actor", "loss_qvalue")):
        outs = []
        for loss in (stock, shaped):
            if selected:
                loss.select_out_keys(*selected)
            torch.manual_seed(0)
            outs.append(loss(**kwargs))
        assert isinstance(outs[1], tuple) and len(outs[1]) == len(outs[0])
        assert len(outs[1]) == (2 if selected else len(stock.out_keys))
        for a, b in zip(*outs):
            torch.testing.assert_close(b, a, rtol=0, atol=0)
    assert shaped.cache_key not in shaped.in_keys


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_potential_follows_set_keys(kind):
    """A non-zero Φ reads the configured action key (and the mapped observation)."""
    w = [0.3, -0.2, 0.5, 0.1, 0.7]
    _, default = build_pair(kind, potential=linear_potential(w, 0.1))
    _, custom = build_pair(kind, keys=CUSTOM, potential=linear_potential(w, 0.1))
    td = make_data((10,))
    renamed = make_data((10,), keys=CUSTOM)
    out_d, grads_d = run(default, td)
    out_c, grads_c = run(custom, renamed)
    for key in ("loss_actor", "loss_qvalue"):
        torch.testing.assert_close(out_c[key], out_d[key])
        for name, g in grads_d[key].items():
            torch.testing.assert_close(grads_c[key][name], g)
    custom.set_keys(action="other")  # Φ's action moves with set_keys
    assert custom.qvalue_network.potential_sources()[1] == ("action", "other")


def test_critic_without_action_still_sees_phi_of_the_action():
    """A SAC critic reading only s: Q_total(s, a) = Q̃(s) + Φ(s, a) is still shaped."""
    actor, _ = make_nets("sac")
    critic = ValueOperator(MLP(OBS, 1, num_cells=[8]), ["observation"], ["state_action_value"])
    stock = SACLoss(actor_network=actor, qvalue_network=critic)
    zero = PotentialShapingLoss(SACLoss, actor_network=actor, qvalue_network=critic,
                                potential=zero_potential(), fused=False)  # exact: TorchRL's code
    with torch.no_grad():
        for name in ("qvalue_network_params", "target_qvalue_network_params"):
            getattr(zero, name)["critic"].update_(getattr(stock, name))
    assert_same(stock, zero, make_data((8,)))
    shaped = PotentialShapingLoss(SACLoss, actor_network=actor, qvalue_network=critic,
                                  potential=linear_potential([0.0] * OBS + [1.0, -1.0]),
                                  fused=False)
    with torch.no_grad():
        shaped.qvalue_network_params.update_(zero.qvalue_network_params)
    grads = []
    for loss in (zero, shaped):  # same critic, same sampled actions: only Φ differs
        torch.manual_seed(0)
        grads.append(torch.autograd.grad(loss(make_data((8,)))["loss_actor"],
                                         list(actor.parameters())))
    assert any(not torch.allclose(a, b) for a, b in zip(*grads))


def test_unreadable_potential_input_is_refused_with_a_hint():
    actor, critic = make_nets("td3", CUSTOM)
    with pytest.raises(ValueError, match=r"reads 'observation'.*potential_keys=\{'observation': 'obs'\}"):
        PotentialShapingLoss(TD3Loss, actor_network=actor, qvalue_network=critic,
                             potential=zero_potential(), action_spec=SPEC)


class _CompositeCritic(nn.Module):
    def __init__(self, leaves: int) -> None:
        super().__init__()
        self.lin = nn.Linear(OBS + leaves * ACT, 1)

    def forward(self, observation, action):
        return self.lin(torch.cat([observation, *action.values(True, True)], -1))


def _composite_sac(leaves: int):
    """A SAC actor whose action is a TensorDict {"a0": ..[, "a1": ..]} (CompositeDistribution)."""
    names = [f"a{i}" for i in range(leaves)]

    class Split(nn.Module):
        def forward(self, loc, scale):
            return (*loc.split(ACT, -1), *scale.split(ACT, -1))

    torch.manual_seed(0)
    net = TensorDictModule(nn.Sequential(MLP(OBS, 2 * leaves * ACT, num_cells=[8]), NormalParamExtractor()),
                           ["observation"], ["loc", "scale"])
    split = TensorDictModule(Split(), ["loc", "scale"], [*[("params", n, "loc") for n in names],
                                                           *[("params", n, "scale") for n in names]])
    dist = functools.partial(CompositeDistribution, distribution_map={n: TanhNormal for n in names})
    actor = ProbabilisticActor(TensorDictSequential(net, split), in_keys=["params"],
                               out_keys=["action"], distribution_class=dist)
    spec = Composite({"action": {n: SPEC.clone() for n in names}})
    critic = ValueOperator(_CompositeCritic(leaves), ["observation", "action"])
    data = make_data((8,))
    data["action"] = TensorDict({n: data["action"] for n in names}, [8])
    return actor, critic, spec, data


def test_composite_actions():
    """One leaf: Φ reads it (parity with Φ ≡ 0); several: a clear error, or a map."""
    with set_composite_lp_aggregate(False):
        actor, critic, spec, td = _composite_sac(1)
        stock = SACLoss(actor_network=actor, qvalue_network=critic, action_spec=spec)
        zero = PotentialShapingLoss(SACLoss, actor_network=actor, qvalue_network=critic,
                                    potential=zero_potential(), action_spec=spec, fused=False)
        with torch.no_grad():
            for name in ("qvalue_network_params", "target_qvalue_network_params"):
                getattr(zero, name)["critic"].update_(getattr(stock, name))
        assert_same(stock, zero, td)
        actor, critic, spec, td = _composite_sac(2)
        kw = dict(actor_network=actor, qvalue_network=critic, potential=zero_potential())
        with pytest.raises(ValueError, match=r"composite with the leaves.*potential_keys"):
            PotentialShapingLoss(SACLoss, action_spec=spec, **kw)  # refused at construction
        loss = PotentialShapingLoss(SACLoss, target_entropy=-4.0, **kw)  # no spec: at the call
        with pytest.raises(ValueError, match=r"\('action', 'a1'\)"):
            loss(td.clone())
        mapped = PotentialShapingLoss(SACLoss, action_spec=spec, potential_keys={
            "action": ("action", "a0")}, **kw)
        assert torch.isfinite(mapped(td.clone())["loss_actor"])


class WidePotential(TensorDictModuleBase):
    """A broken potential: Φ of shape [*batch, 3]."""

    in_keys, out_keys = ["observation", "action"], ["potential"]

    def forward(self, td):
        return td.set("potential", torch.zeros(*td.batch_size, 3))


def test_potential_of_the_wrong_shape_is_refused():
    actor, critic = make_nets("td3")
    kw = dict(actor_network=actor, qvalue_network=critic, action_spec=SPEC)
    declared = WidePotential()
    declared.observation_dim, declared.action_dim = OBS, ACT
    msg = r"WidePotential returned a tensor of shape \(2, 3, 3\)"
    with pytest.raises(ValueError, match=msg):  # dims declared: checked at construction
        PotentialShapingLoss(TD3Loss, potential=declared, **kw)
    with pytest.raises(ValueError, match=r"WidePotential returned a tensor of shape \(4, 3\)"):
        PotentialShapingLoss(TD3Loss, potential=WidePotential(), example_data=make_data((4,)), **kw)
    loss = PotentialShapingLoss(TD3Loss, potential=WidePotential(), **kw)  # no probe possible
    with pytest.raises(ValueError, match=r"WidePotential returned a tensor of shape \(12, 3\)"):
        loss(make_data())


def test_state_dict_target_updates_and_deepcopy():
    stock, shaped = build_pair("sac", critics=2)
    other = build_pair("sac", critics=2)[1]
    other.load_state_dict(shaped.state_dict())
    assert_same(stock, other, make_data((8,)))
    updater = SoftUpdate(shaped, tau=0.5)
    before = shaped.target_qvalue_network_params.clone()
    with torch.no_grad():
        for p in shaped.qvalue_network_params.values(True, True):
            p.add_(1.0)
    updater.step()
    for k, v in shaped.target_qvalue_network_params.items(True, True):
        torch.testing.assert_close(v, before[k] + 0.5)
    twin = copy.deepcopy(shaped)
    twin.set_keys(action="elsewhere")
    assert twin.qvalue_network.action_key == "elsewhere" and shaped.tensor_keys.action == "action"
    assert twin.potential is shaped.potential  # never copied


def test_sac_never_reads_a_cached_potential_at_the_next_state():
    stock, shaped = build_pair("sac")
    td = make_data((8,))
    td["next", shaped.cache_key] = torch.full((8, 1), 1e3)  # stale: must be ignored
    torch.manual_seed(0)
    polluted = shaped(td.clone())
    torch.manual_seed(0)
    clean = shaped(td.exclude(("next", shaped.cache_key)))
    for key in ("loss_actor", "loss_qvalue"):
        torch.testing.assert_close(polluted[key], clean[key], rtol=0, atol=0)


# -- the private TorchRL attributes behind "Φ once outside the vmap" -------------------
def _stock_and_shaped(kind: str):
    version = 1 if kind == "sac-v1" else 2
    return build_pair(kind[:3], version=version, num_q=3)


@pytest.mark.parametrize("kind", ["td3", "sac", "sac-v1"])
def test_torchrl_vmap_attributes_are_the_ones_we_wrap(kind):
    """Fails loudly if TorchRL renames, adds or drops its cached vmapped calls."""
    stock, shaped = _stock_and_shaped(kind)
    vmapped = {k for k, v in vars(stock).items() if k.startswith("_vmap_") and callable(v)}
    expected = {"td3": {"_vmap_qvalue_network00", "_vmap_actor_network00"},
                "sac": {"_vmap_qnetworkN0"},
                "sac-v1": {"_vmap_qnetworkN0", "_vmap_qnetwork00"}}[kind]
    assert vmapped == expected, f"TorchRL's vmapped calls changed: {sorted(vmapped)}"
    base = TD3Loss if kind == "td3" else SACLoss
    ours = {name for name, _ in VMAPPED_CRITIC_CALLS[base]}
    for name in expected - {"_vmap_actor_network00"}:
        assert name in ours and isinstance(vars(shaped)[name], PotentialOutsideVmap)
    shaped.set_vmap_randomness("different")  # rebuilds the vmapped calls: re-wrapped
    assert all(isinstance(vars(shaped)[n], PotentialOutsideVmap) for n in expected & ours)


class RecordingPotential(TensorDictModuleBase):
    """Φ ≡ 0 that records its batch shapes and whether it ran inside a vmap."""

    in_keys, out_keys = ["observation", "action"], ["potential"]

    def __init__(self):
        super().__init__()
        self.calls: list[tuple[tuple, bool]] = []

    def forward(self, td):
        obs = td.get("observation")
        self.calls.append((tuple(td.batch_size), is_batchedtensor(obs)))
        return td.set("potential", obs.sum(-1, keepdim=True) * 0.0)


@pytest.mark.parametrize("kind", ["td3", "sac", "sac-v1"])
@pytest.mark.parametrize("cached", [False, True])
def test_phi_is_evaluated_once_per_critic_call_and_never_inside_vmap(kind, cached):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # "evaluates Φ inside the vmap"
        _, shaped = build_pair(kind[:3], version=1 if kind == "sac-v1" else 2, num_q=3,
                               potential=(recorder := RecordingPotential()))
    td = make_data((6, 4))
    if cached:
        td[shaped.cache_key] = torch.zeros(6, 4, 1)
    recorder.calls.clear()
    shaped(td)
    assert not any(batched for _, batched in recorder.calls), recorder.calls
    # TD3 / SAC v2: actor, next state, current (unless cached); SAC v1: actor, V target, current
    assert len(recorder.calls) == (2 if cached else 3), recorder.calls
    if kind != "sac-v1":  # v1 splits the batch over the critic copies
        assert all(shape == (6, 4) for shape, _ in recorder.calls), recorder.calls
