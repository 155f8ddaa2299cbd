"""Tests of rlshape.potentials (FlowPotential, GANPotential, EnsemblePotential, Φ–σ²)."""
from __future__ import annotations

import math
import os
import time
import warnings

import pytest
import torch
from tensordict import TensorDict

from rlshape.potentials import (
    EnsemblePotential,
    FlowPotential,
    GANPotential,
    NoiseCurve,
    plot_potential_heatmap,
    plot_potential_vs_noise,
    potential_vs_noise,
)
from rlshape.potentials.stacked import StackedMLP

SIGMAS = [0.0, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 1.0, 2.0, 4.0]
# far enough that (nearly) every perturbed input sits on the ±5-std clip box
WIDE_SIGMAS = SIGMAS + [8.0, 16.0, 32.0]


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """One intra-op thread: these nets are small, and two spinning OpenMP threads on a
    shared 2-core machine are many times slower than one."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
# RLSHAPE_TEST_SEED=n re-runs the fitted-model tests with other seeds (flakiness checks)
SEED = int(os.environ.get("RLSHAPE_TEST_SEED", "0"))
SMALL_FLOW = dict(hidden_features=(64, 64))
SMALL_GAN = dict(hidden_features=(64, 64))


def reach_demos(num_episodes: int = 5, horizon: int = 20, jitter: float = 0.01, seed: int = 0) -> TensorDict:
    """Straight-line reach: s from (−0.8, −0.8) to (0, 0) in steps of 0.1, a = (1, 1),
    then a = (0, 0) at the goal; a little per-episode jitter on the states."""
    gen = torch.Generator().manual_seed(seed)
    obs, act = [], []
    for _ in range(num_episodes):
        t = torch.arange(horizon, dtype=torch.float32).clamp_max(8)
        s = (-0.8 + 0.1 * t).unsqueeze(-1).expand(horizon, 2)
        s = s + jitter * torch.randn(horizon, 2, generator=gen)
        a = torch.where((torch.arange(horizon) < 8).unsqueeze(-1), 1.0, 0.0).expand(horizon, 2)
        obs.append(s)
        act.append(a.clone())
    obs, act = torch.cat(obs), torch.cat(act)
    return TensorDict(
        {"observation": obs, "action": act, "episode": torch.arange(obs.shape[0]) // horizon},
        batch_size=[obs.shape[0]],
    )


@pytest.fixture(scope="module")
def demos() -> TensorDict:
    return reach_demos()


@pytest.fixture(scope="module")
def flow(demos) -> FlowPotential:
    torch.manual_seed(SEED)
    phi = FlowPotential(2, 2, **SMALL_FLOW)
    phi.fit(demos, progress=False, seed=SEED)
    return phi


@pytest.fixture(scope="module")
def gan(demos) -> GANPotential:
    torch.manual_seed(SEED)
    phi = GANPotential(2, 2, **SMALL_GAN)
    phi.fit(demos, epochs=200, progress=False, seed=SEED)
    return phi


@pytest.fixture(scope="module")
def ensemble(demos) -> EnsemblePotential:
    torch.manual_seed(SEED + 1)
    return EnsemblePotential.fit_members(
        lambda: FlowPotential(2, 2, **SMALL_FLOW), demos, num_members=2, epochs=60, progress=False
    )


def _perturbed(demos, sigma, seed=0):
    gen = torch.Generator().manual_seed(seed)
    obs, act = demos["observation"], demos["action"]
    return obs + sigma * torch.randn(obs.shape, generator=gen), act + sigma * torch.randn(act.shape, generator=gen)


# ----------------------------------------------------------------------------- contract
@pytest.mark.parametrize("name", ["flow", "gan", "ensemble"])
@pytest.mark.parametrize("batch", [(), (7,), (3, 5)])
def test_keys_and_shapes(request, name, batch):
    phi = request.getfixturevalue(name)
    assert phi.in_keys == ["observation", "action"] and phi.out_keys == ["potential"]
    td = TensorDict({"observation": torch.randn(*batch, 2), "action": torch.randn(*batch, 2)}, batch_size=batch)
    out = phi(td)
    assert out["potential"].shape == (*batch, 1)
    assert torch.equal(out["potential"], phi.potential(td["observation"], td["action"]))


@pytest.mark.parametrize("name", ["flow", "gan", "ensemble"])
def test_scale_settable_and_unscaled(request, name, demos):
    phi = request.getfixturevalue(name)
    obs, act = demos["observation"][:10], demos["action"][:10]
    raw = phi.raw(obs, act)
    assert torch.equal(phi.potential(obs, act, scale=None), raw)
    old = phi.scale
    try:
        phi.scale = 3.0
        torch.testing.assert_close(phi.potential(obs, act), 3.0 * raw)
        k_t = torch.full((10, 1), 0.25)
        torch.testing.assert_close(phi.potential(obs, act, scale=k_t), 0.25 * raw)
    finally:
        phi.scale = old


@pytest.mark.parametrize("name", ["flow", "gan", "ensemble"])
def test_frozen_after_fit(request, name):
    phi = request.getfixturevalue(name)
    params = list(phi.parameters())
    assert params and not any(p.requires_grad for p in params)
    assert not phi.training and not any(m.training for m in phi.modules())
    assert phi.is_fitted


def test_history_and_early_stopping(demos):
    torch.manual_seed(0)
    phi = FlowPotential(2, 2, grad_penalty=1.0, **SMALL_FLOW)  # the thesis's η term (eq 3.30)
    hist = phi.fit(demos, epochs=400, patience=5, lr=3e-3, val_fraction=0.2, progress=False)
    assert {"train_loss", "val_loss", "nll", "grad_penalty", "epoch"} <= set(hist)
    n = len(hist["train_loss"])
    assert len(hist["val_loss"]) == n and 5 < n < 400  # stopped early
    assert all(math.isfinite(v) for v in hist["train_loss"] + hist["val_loss"])
    assert phi.history is hist
    assert min(hist["val_loss"]) < hist["val_loss"][0]


def test_unfitted_forward_warns():
    phi = FlowPotential(2, 2, hidden_features=(8,))
    with pytest.warns(UserWarning, match="before .fit"):
        out = phi.potential(torch.zeros(4, 2), torch.zeros(4, 2))
    assert out.shape == (4, 1)


# ------------------------------------------------------------------------------- shape
@pytest.mark.parametrize("name", ["flow", "gan"])
def test_higher_on_demos_than_perturbed(request, name, demos):
    phi = request.getfixturevalue(name)
    on = phi.potential(demos["observation"], demos["action"]).mean()
    for sigma in (0.1, 0.3, 1.0):
        assert on > phi.potential(*_perturbed(demos, sigma)).mean() + 0.1, sigma


def test_flow_low_far_away(flow, demos):
    on = flow.potential(demos["observation"], demos["action"])
    far = flow.potential(torch.tensor([[0.8, -0.8], [3.0, 3.0]]), torch.tensor([[-1.0, 1.0], [-1.0, -1.0]]))
    assert far.max() < on.min()
    # the floor is log b: far away Φ ≈ k·log(b)
    torch.testing.assert_close(far, torch.full_like(far, math.log(flow.offset)), atol=1e-2, rtol=0)


@pytest.mark.parametrize("name", ["flow", "gan", "ensemble"])
def test_noise_curve_decreases_then_flattens(request, name, demos):
    phi = request.getfixturevalue(name)
    curve = potential_vs_noise(phi, demos, WIDE_SIGMAS, num_samples=512, seed=0)
    assert isinstance(curve, NoiseCurve) and curve["mean"] == curve.mean and "std" in curve.keys()
    assert curve.variances == [s * s for s in WIDE_SIGMAS] and len(curve.mean) == len(curve.std) == len(WIDE_SIGMAS)
    drop = curve.mean[0] - curve.mean[-1]
    assert drop > 0.5
    # decreasing region near the demos ...
    assert all(a >= b - 0.05 * drop for a, b in zip(curve.mean[:6], curve.mean[1:7]))
    assert curve.mean[0] - curve.mean[WIDE_SIGMAS.index(0.5)] > (0.6 if name != "gan" else 0.15) * drop
    # ... then a flat region: the last doubling of σ changes Φ by < 5 % of the drop. (The
    # flow is flat at log b far from the data; a WGAN critic is ~1-Lipschitz, so it only
    # flattens where the inputs are clipped to the ±5 std box.)
    tail = abs(curve.mean[-1] - curve.mean[-2])
    assert tail < 0.05 * drop
    assert 0 < curve.width() < (1.0 if name != "gan" else 4.0)


def test_grad_penalty_widens_decreasing_region(demos):
    widths = {}
    for eta in (0.1, 10.0):
        torch.manual_seed(SEED)
        phi = FlowPotential(2, 2, grad_penalty=eta, **SMALL_FLOW)
        phi.fit(demos, progress=False, seed=SEED)
        widths[eta] = potential_vs_noise(phi, demos, SIGMAS, num_samples=512).width(0.5)
    assert widths[10.0] > 1.4 * widths[0.1], widths


@pytest.mark.parametrize("name", ["flow", "gan", "ensemble"])
def test_finite_everywhere(request, name):
    phi = request.getfixturevalue(name)
    big = torch.tensor([1e6, -1e6, 1e30, -1e30, math.inf, -math.inf, 0.0, 5.0])
    obs = torch.cartesian_prod(big, big)
    act = obs.flip(0)
    out = phi.potential(obs, act)
    assert torch.isfinite(out).all()
    out = phi.potential(100 * torch.randn(2000, 2), 100 * torch.randn(2000, 2))
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("name", ["flow", "gan", "ensemble"])
def test_action_gradient_near_demos(request, name, demos):
    phi = request.getfixturevalue(name)
    obs = demos["observation"][:8]
    act = (demos["action"][:8] + 0.05).requires_grad_(True)
    (grad,) = torch.autograd.grad(phi.potential(obs, act).sum(), act)
    assert torch.isfinite(grad).all() and grad.abs().sum(-1).min() > 0


# ------------------------------------------------------------------------------ ensemble
def test_ensemble_is_exact_mean(ensemble, demos):
    obs, act = _perturbed(demos, 0.2)
    members = [m.potential(obs, act) for m in ensemble.members]
    assert torch.equal(ensemble.potential(obs, act), torch.stack(members).mean(0))
    assert not torch.equal(members[0], members[1])  # independently initialised
    assert torch.equal(ensemble(TensorDict({"observation": obs, "action": act}, [obs.shape[0]]))["potential"],
                       torch.stack(members).mean(0))
    assert len(ensemble.history["members"]) == 2


def test_ensemble_of_mixed_members_fits_sequentially(demos):
    torch.manual_seed(0)
    ens = EnsemblePotential([FlowPotential(2, 2, hidden_features=(16,)), GANPotential(2, 2, hidden_features=(16,))])
    hist = ens.fit(demos, epochs=3, progress=False)
    assert len(hist["members"]) == 2 and ens.is_fitted
    with pytest.raises(ValueError, match="disagree"):
        EnsemblePotential([FlowPotential(2, 2), FlowPotential(3, 2)])


def test_stacked_mlp_matches_members():
    torch.manual_seed(0)
    nets = [torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2)) for _ in range(3)]
    stacked = StackedMLP(nets)
    x = torch.randn(3, 5, 3)
    ref = torch.stack([n(x[k]) for k, n in enumerate(nets)])
    torch.testing.assert_close(stacked(x), ref)
    with torch.no_grad():
        for p in stacked.parameters():
            p.add_(1.0)
    stacked.write_back(nets)
    torch.testing.assert_close(torch.stack([n(x[k]) for k, n in enumerate(nets)]), stacked(x))


# ----------------------------------------------------------------------------- save/load
@pytest.mark.parametrize("name", ["flow", "gan", "ensemble"])
def test_state_dict_round_trip(request, name, demos):
    phi = request.getfixturevalue(name)
    if name == "flow":
        fresh = FlowPotential(2, 2, **SMALL_FLOW)
    elif name == "gan":
        fresh = GANPotential(2, 2, **SMALL_GAN)
        assert phi.offset != 0  # b = mean D over the demos is stored
    else:
        fresh = EnsemblePotential([FlowPotential(2, 2, **SMALL_FLOW) for _ in range(2)])
    fresh.load_state_dict(phi.state_dict())
    fresh.freeze()  # frozen like the fitted one, so both take the same (fused) path
    obs, act = _perturbed(demos, 0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # loaded stats count as fitted: no warning
        assert torch.equal(fresh.potential(obs, act), phi.potential(obs, act))


def test_gan_offset_centres_demos(gan, demos):
    # b^GAN = mean of D over the demos (eq 4.2)
    with torch.no_grad():
        d = gan.critic(gan.normalizer(demos["observation"], demos["action"]))
    assert abs(float(d.mean() - gan.offset)) < 1e-4
    raw = gan.raw(demos["observation"], demos["action"])  # no floor by default: Φ/k = D − b
    assert abs(float(raw.mean())) < 1e-4


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("cls", [FlowPotential, GANPotential])
def test_bad_inputs_raise(cls, demos):
    phi = cls(2, 2, hidden_features=(8,))
    bad = {
        "observation_dim": TensorDict({"observation": torch.zeros(10, 3), "action": torch.zeros(10, 2)}, [10]),
        "action_dim": TensorDict({"observation": torch.zeros(10, 2), "action": torch.zeros(10, 1)}, [10]),
        "NaN": TensorDict({"observation": torch.full((10, 2), math.nan), "action": torch.zeros(10, 2)}, [10]),
        "inf": TensorDict({"observation": torch.zeros(10, 2), "action": torch.full((10, 2), math.inf)}, [10]),
        "empty": TensorDict({"observation": torch.zeros(0, 2), "action": torch.zeros(0, 2)}, [0]),
        "missing": TensorDict({"observation": torch.zeros(10, 2)}, [10]),
    }
    for what, td in bad.items():
        with pytest.raises(ValueError, match=what):
            phi.fit(td, epochs=1, progress=False)
    with pytest.raises(ValueError, match="observation_dim"):
        phi.potential(torch.zeros(4, 3), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="action_dim"):
        phi.potential(torch.zeros(4, 2), torch.zeros(4, 5))
    with pytest.raises(ValueError, match="observation_dim"):
        phi(TensorDict({"observation": torch.zeros(4, 1), "action": torch.zeros(4, 2)}, [4]))
    with pytest.raises(ValueError, match="missing key 'action'"):
        phi(TensorDict({"observation": torch.zeros(4, 2)}, [4]))
    with pytest.raises(ValueError, match="offset|grad_penalty|>= 1"):
        cls(0, 2)


# ----------------------------------------------------------------------------- diagnostics
def test_plots(flow, ensemble, demos, tmp_path):
    curves = {"flow": potential_vs_noise(flow, demos, SIGMAS, num_samples=64),
              "ensemble": potential_vs_noise(ensemble, demos, SIGMAS, num_samples=64, space="normalised")}
    plot_potential_vs_noise(curves, path=tmp_path / "curve.png")
    plot_potential_vs_noise(curves["flow"], path=tmp_path / "one.png")
    ax = plot_potential_heatmap(flow, [1.0, 1.0], xlim=(-1, 1), ylim=(-1, 1), resolution=40,
                                demos=demos, path=tmp_path / "heat.png")
    grid = ax.potential_grid
    assert grid.shape == (40, 40) and torch.isfinite(grid).all()
    # thesis fig 5.2: with a = (1, 1) Φ is high along the demo line, low off it
    on_line, off_line = grid[12, 12], grid[12, 28]  # (−0.4, −0.4) vs (0.4, −0.4)
    assert on_line > off_line + 1.0
    for name in ("curve.png", "one.png", "heat.png"):
        assert (tmp_path / name).stat().st_size > 1000
    with pytest.raises(ValueError, match="2-D states"):
        plot_potential_heatmap(FlowPotential(3, 2, hidden_features=(8,)), [0.0, 0.0])
    with pytest.raises(ValueError, match="sigmas"):
        potential_vs_noise(flow, demos, [-1.0])


# ----------------------------------------------------------------------------- defaults
def test_default_flow_fits_in_seconds(demos):
    torch.manual_seed(SEED)
    phi = FlowPotential(2, 2)  # Appendix A architecture: 4 bijectors of [256, 256]
    start = time.perf_counter()
    phi.fit(demos, progress=False)
    elapsed = time.perf_counter() - start
    assert elapsed < 15.0, elapsed
    on = phi.potential(demos["observation"], demos["action"]).mean()
    assert on > phi.potential(*_perturbed(demos, 0.3)).mean() + 0.5


@pytest.mark.slow
def test_default_gan_fits_in_seconds(demos):
    torch.manual_seed(0)
    phi = GANPotential(2, 2)
    start = time.perf_counter()
    phi.fit(demos, progress=False)
    assert time.perf_counter() - start < 30.0
    on = phi.potential(demos["observation"], demos["action"]).mean()
    assert on > phi.potential(*_perturbed(demos, 0.3)).mean()


# ----------------------------------------------------------------------------- GAN negatives
def test_gan_negatives_are_random_actions_at_demo_and_box_states(demos):
    phi = GANPotential(2, 2, hidden_features=(8,), negatives=0.5, action_bounds=(-1.0, 1.0))
    phi.fit(demos, epochs=1, progress=False)
    trainer = GANPotential._make_trainer([phi], lr=1e-3)
    x = phi.normalizer(demos["observation"], demos["action"]).unsqueeze(0)  # [K=1, N, 4]
    neg = trainer._negatives(x, torch.Generator().manual_seed(0))
    assert neg.shape == x.shape
    half = x.shape[1] // 2
    assert torch.equal(neg[:, :half, :2], x[:, :half, :2])  # first half: the demo states
    box = neg[:, half:, :2]  # second half: uniform on the normaliser's ±clip box
    assert float(box.abs().max()) <= phi.normalizer.clip and float(box.std()) > 2.0
    n = phi.normalizer  # back to raw action units: uniform on the action box
    act = neg[0, :, 2:] * n.act_scale + n.act_loc
    lo, hi = (-5 * n.act_scale + n.act_loc).clamp_min(-1), (5 * n.act_scale + n.act_loc).clamp_max(1)
    assert (act >= lo - 1e-5).all() and (act <= hi + 1e-5).all()
    assert float(act.std()) > 0.2  # spread over the box, not at the demo actions
    for bad in (dict(negatives=1.5), dict(negatives=-0.1),
                dict(action_bounds=(1.0, -1.0))):
        with pytest.raises(ValueError, match="negatives|action_bounds"):
            GANPotential(2, 2, **bad)


def test_gan_with_negatives_peaks_at_the_demo_actions(demos):
    """With random (s, a) pairs among its fakes (and raw action units), argmax_a Φ(s, a)
    at a demo state is the demonstrated action. On these toy demos the same test fails
    with the σ_a-standardised actions of the default normaliser (0.4 of the states);
    without negatives but in raw action units it passes too, so it checks the option's
    outcome, not that negatives are needed for it. (On PegInsertion-2D one unseeded
    thesis GAN missed the demo actions by a median 1.37; the recipe's seeded ones did
    not, benchmarks/ad_hoc/potential_peaks.py.)"""
    torch.manual_seed(SEED)
    phi = GANPotential(2, 2, **SMALL_GAN, negatives=0.5, action_std_floor=1.0)
    phi.fit(demos, epochs=200, progress=False, seed=SEED)
    lin = torch.linspace(-1, 1, 11)
    grid = torch.stack(torch.meshgrid(lin, lin, indexing="ij"), -1).reshape(-1, 2)
    obs, act = demos["observation"], demos["action"]
    with torch.no_grad():
        val = phi.potential(obs[:, None].expand(-1, grid.shape[0], -1), grid[None])[..., 0]
        on = phi.potential(obs, act)[..., 0]
    dist = (grid[val.argmax(1)] - act).norm(dim=-1)
    assert float((dist <= 0.3).float().mean()) >= 0.8, dist
    assert float((val.max(1).values - on).mean()) < 0.1  # the demo action is (nearly) the max


def test_gan_floor_is_a_soft_max_with_minus_the_margin(demos):
    phi = GANPotential(2, 2, hidden_features=(8,), floor_margin=0.5)
    u = torch.tensor([2.0, 0.0, -0.25, -0.5, -1.0, -10.0])
    # m/4 · logaddexp(4u/m, −4), m = 0.5: u above the floor, −m far below it
    expected = torch.logaddexp(8.0 * u, torch.tensor(-4.0)) / 8.0
    assert torch.allclose(phi.floored(u), expected)
    assert torch.allclose(phi.floored(u)[[0, -1]], torch.tensor([2.0, -0.5]), atol=1e-6)
    assert torch.equal(GANPotential(2, 2, hidden_features=(8,), floor_margin=None).floored(u), u)
    assert GANPotential(2, 2, hidden_features=(8,), floor_margin=math.inf).floor_margin is None
    with pytest.raises(ValueError, match="floor_margin"):
        GANPotential(2, 2, floor_margin=0.0)
    # the fitted potential is floored, on the fused path as well as the plain one
    phi.fit(demos, epochs=20, progress=False)
    far = phi.raw(demos["observation"], -demos["action"])
    assert float(far.min()) >= -0.5 - 1e-5
    plain = phi.floored(phi.critic(phi.normalizer(demos["observation"], -demos["action"])) - phi.offset)
    assert torch.allclose(far, plain, atol=1e-5)


@pytest.mark.parametrize("kind", ["gan", "nf"])
def test_recipe_potential_keys_reach_the_members(kind, demos):
    """``potential.negatives`` / ``floor_margin`` (GAN only), ``offset_margin`` (flow
    only) and ``action_std_floor`` (both) go from the recipe config to every member;
    keys of the other kind are not passed (its constructor would refuse them)."""
    from omegaconf import OmegaConf

    from rlshape.runs import fit_potential_from_config

    cfg = OmegaConf.create(dict(kind=kind, ensemble=2, scale=1.0, grad_penalty=None, epochs=1,
                                negatives=0.25, floor_margin=0.5, offset_margin=3.0,
                                action_std_floor=1.0, compute_dtype="bfloat16"))
    phi = fit_potential_from_config(cfg, demos, 2, 2, seed=0, progress=False,
                                    device=torch.device("cpu"))
    assert phi.compute_dtype is torch.bfloat16
    for m in phi.members:
        assert m.normalizer.action_std_floor == 1.0
        if kind == "gan":
            assert (m.negatives, m.floor_margin) == (0.25, 0.5)
        else:
            assert m.offset_margin == 3.0


def test_recipe_scale_auto_uses_the_gradient_rule_by_default(demos):
    """``potential.scale=auto`` in the recipe: with no ``auto_scale_rule`` (and in
    the shipped config) k = auto_scale_gradient / G, G the mean ‖∇ₐΦ/k‖ at the
    noisy demo actions; ``auto_scale_rule=drop`` gives the thesis's §5.4 k instead."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from rlshape.potentials import action_noise_drop, action_noise_gradient
    from rlshape.runs import fit_potential_from_config

    config_dir = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                              "recipes", "config")
    with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
        assert compose("td3_shaping").potential.auto_scale.rule == "gradient"
    sigma, gamma = 0.2, 0.95
    base = dict(kind="gan", ensemble=2, scale="auto", grad_penalty=None, epochs=20)
    ks = {}
    for rule in (None, "drop"):
        cfg = OmegaConf.create(base if rule is None else
                               {**base, "auto_scale_rule": rule, "auto_scale_target": 0.2})
        phi = fit_potential_from_config(cfg, demos, 2, 2, seed=0, progress=False,
                                        device=torch.device("cpu"),
                                        exploration_noise=sigma, gamma=gamma)
        ks[rule] = phi.scale
        if rule is None:
            assert phi.scale == pytest.approx(1.0 / action_noise_gradient(phi, demos, sigma, seed=0))
        else:
            drop = action_noise_drop(phi, demos, sigma, seed=0)
            assert phi.scale == pytest.approx(0.2 / ((1 - gamma) * drop))
    assert ks[None] != pytest.approx(ks["drop"])


def test_recipe_flow_width_reaches_the_members(demos):
    """``potential.flow_hidden`` sets every flow member's MADE hidden sizes (eq 3.25–3.27)."""
    from omegaconf import OmegaConf

    from rlshape.runs import fit_potential_from_config

    cfg = OmegaConf.create({"potential": dict(kind="nf", ensemble=2, scale=1.0,
                                              flow_hidden=[8, 12], fit={"epochs": 1})})
    phi = fit_potential_from_config(cfg, demos, 2, 2, seed=0, progress=False,
                                    device=torch.device("cpu"))

    def widths(member: FlowPotential) -> list[int]:
        linears = [layer for layer in member.flow.transform.transforms[0].hyper
                   if isinstance(layer, torch.nn.Linear)]
        return [layer.out_features for layer in linears[:-1]]

    assert [widths(m) for m in phi.members] == [[8, 12], [8, 12]]
    assert widths(FlowPotential(2, 2)) == [64, 64]


def test_recipe_flow_transforms_reach_the_members(demos):
    """``potential.flow_transforms`` sets the number of MAF bijectors of every flow
    member (eq 3.25–3.27); a config without it keeps Appendix A's 4."""
    from omegaconf import OmegaConf

    from rlshape.runs import fit_potential_from_config

    def counts(**potential) -> list[int]:
        cfg = OmegaConf.create({"potential": dict(kind="nf", ensemble=2, scale=1.0,
                                                  fit={"epochs": 1}, **potential)})
        phi = fit_potential_from_config(cfg, demos, 2, 2, seed=0, progress=False,
                                        device=torch.device("cpu"))
        return [len(m.flow.transform.transforms) for m in phi.members]

    assert counts(flow_transforms=3) == [3, 3]
    assert counts() == [4, 4]
    assert len(FlowPotential(2, 2).flow.transform.transforms) == 2  # the class default
    with pytest.raises(ValueError, match="num_transforms"):
        FlowPotential(2, 2, num_transforms=0)
