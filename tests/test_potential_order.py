"""The order shaping needs from a learned potential (thesis §5.4, fig 5.3): with the
library's defaults, mean Φ at the demo pairs > at the demo states with the exploration
noise on the demo actions (a + N(0, 0.2²), clamped to the box) > with uniform random
actions (:func:`rlshape.potentials.potential_ordering`).

Fast: three independently initialised members of each kind, fitted side by side, on a
small 2-D reach set. Slow: ten seeds, one potential each, on that set and on the
PegInsertion-2D and Fetch PickAndPlace sub-optimal demos
(``benchmarks/potential_shape.py --seeds 10`` writes the same numbers per task)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from rlshape.potentials import (EnsemblePotential, FlowPotential, GANPotential,
                                potential_ordering)

KINDS = {"nf": FlowPotential, "gan": GANPotential}


def reach_set() -> TensorDict:
    """20 episodes of 8 straight-line steps from (−0.8, −0.8) to the origin (dt 0.1),
    actions clamped to [−1, 1]: 160 pairs."""
    s, a = [], []
    for _ in range(20):
        p = torch.tensor([-0.8, -0.8])
        for t in range(8):
            act = ((torch.zeros(2) - p) / 0.1 / (8 - t)).clamp(-1, 1)
            s.append(p.clone())
            a.append(act)
            p = p + 0.1 * act
    return TensorDict({"observation": torch.stack(s), "action": torch.stack(a)}, [len(s)])


def test_ordering_of_a_hand_made_potential():
    """Demo actions 0 and Φ(s, a) = −‖a‖²: the three means are 0, −E‖ε‖² = −2σ² = −0.08
    (clamping at ±1 is 5σ away) and −E‖u‖² = −2/3 for u uniform on [−1, 1]²."""
    obs = reach_set()["observation"]
    demos = TensorDict({"observation": obs, "action": torch.zeros_like(obs)}, obs.shape[:1])

    class Quadratic(FlowPotential):
        sign = 1.0

        def potential(self, observation, action, scale=None):
            return -self.sign * action.square().sum(-1, keepdim=True)

    r = potential_ordering(Quadratic(2, 2), demos, noise=0.2, seed=0)
    assert r.demo == 0.0 and r.ordered and r.noise == 0.2
    assert r.noisy == pytest.approx(-0.08, rel=0.25)  # 160 pairs: ~8 % sampling error
    assert r.random == pytest.approx(-2 / 3, abs=0.12)
    assert r.as_dict()["ordered"] is True
    flipped = Quadratic(2, 2)
    flipped.sign = -1.0  # highest away from the demos: what shaping must not get
    assert not potential_ordering(flipped, demos).ordered
    with pytest.raises(ValueError, match="noise must be > 0"):
        potential_ordering(Quadratic(2, 2), demos, noise=0.0)
    with pytest.raises(ValueError, match="action_high must be above action_low"):
        potential_ordering(Quadratic(2, 2), demos, action_low=1.0, action_high=-1.0)


@pytest.mark.parametrize("kind", ["nf", pytest.param("gan", marks=pytest.mark.slow)])
def test_default_potentials_are_ordered_on_three_members(kind):
    """NF: about 7 s; the GAN's 300 adversarial epochs take 1–3 minutes, so it is slow."""
    demos = reach_set()
    torch.manual_seed(0)
    ens = EnsemblePotential.fit_members(lambda: KINDS[kind](2, 2), demos, num_members=3,
                                        progress=False, seed=0)
    rows = [potential_ordering(m, demos, seed=i) for i, m in enumerate(ens.members)]
    assert all(r.ordered for r in rows), [r.as_dict() for r in rows]


def _task_demos(name: str) -> tuple[TensorDict, torch.Tensor, torch.Tensor]:
    if name == "reach-set":
        return reach_set(), torch.full((2,), -1.0), torch.full((2,), 1.0)
    from omegaconf import OmegaConf

    from rlshape.data.datasets import env_bounds
    from rlshape.envs import expert_demos, make_env
    from test_recipes import ROOT

    cfg = OmegaConf.load(ROOT / "recipes" / "config" / "env" / f"{name}.yaml")
    demos = expert_demos(name, int(cfg.demo_episodes), quality="suboptimal", seed=0)
    bounds = env_bounds(make_env(name))
    return demos, bounds["action_low"].float(), bounds["action_high"].float()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["nf", "gan"])
@pytest.mark.parametrize("task", ["reach-set", "peg2d", "fetch-pick-place"])
def test_default_potentials_are_ordered_on_ten_seeds(task, kind):
    if task == "fetch-pick-place":
        pytest.importorskip("mujoco")
    demos, low, high = _task_demos(task)
    rows = []
    for seed in range(10):
        torch.manual_seed(seed)
        phi = KINDS[kind](demos["observation"].shape[-1], demos["action"].shape[-1])
        phi.fit(demos, progress=False, seed=seed, action_low=low, action_high=high)
        rows.append(potential_ordering(phi, demos, action_low=low, action_high=high,
                                       seed=1000 + seed))
        print(task, kind, seed, rows[-1].as_dict())
    assert all(r.ordered for r in rows), [(i, r.as_dict()) for i, r in enumerate(rows)]
