"""SAC's NLL behaviour cloning on Fetch PickAndPlace, eq 4.14 against the β-NLL.

    python benchmarks/ad_hoc/sac_bc_probe.py --beta 0 --seeds 0 1 2 3 --out <file.json>
    python benchmarks/ad_hoc/sac_bc_probe.py --beta 0.5 --seeds 0 1 2 3 --out <file.json>

For each seed: sub-optimal scripted demos (50 episodes, that seed), the SAC recipe's
actor on PickAndPlace (3×256, states standardised by the demos, as
``recipes/config/sac_env/fetch-pick-place.yaml``), ``pretrain_bc`` with the NLL criterion
for 200 epochs (the SAC recipe's default) and ``nll_beta=β``. Then, with the
deterministic action tanh(μ): the mean absolute error per action dimension on the demo
states, the share of demo states where the gripper command has the demonstrated sign,
the median σ per dimension, the gripper's σ and sign at the states where the
demonstrated command switches to closing, and ``--episodes`` rollouts (env seeds 1000, 1001, …):
success, the lowest gripper command of each episode (−1 closes the fingers) and
whether the object was lifted by more than 2 cm. One torch thread; about a minute
per seed on a 2-core machine.
"""
from __future__ import annotations

import argparse
import json
import time

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from rlshape.envs import expert_demos, make_env
from rlshape.envs.fetch import HORIZON
from rlshape.models import make_sac_actor
from rlshape.models.networks import observation_stats
from rlshape.objectives import pretrain_bc


def probe(beta: float, seed: int, episodes: int, epochs: int) -> dict:
    torch.manual_seed(seed)
    demos = expert_demos("fetch-pick-place", 50, quality="suboptimal", seed=seed)
    env = make_env("fetch-pick-place")
    actor = make_sac_actor(demos["observation"].shape[-1], env.action_spec, [256, 256, 256],
                           obs_stats=observation_stats(demos["observation"]))
    start = time.perf_counter()
    pretrain_bc(actor, demos, epochs=epochs, criterion="nll", nll_beta=beta, progress=False,
                seed=seed)
    out = {"beta": beta, "seed": seed, "bc_s": round(time.perf_counter() - start, 1)}
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        states = demos.select("observation").clone()
        pred, action = actor(states)["action"], demos["action"]
        out["abs_error_per_dim"] = (pred - action).abs().mean(0).tolist()
        agrees = (pred[:, 3] > 0) == (action[:, 3] > 0)  # the gripper command's sign
        out["gripper_sign_agreement"] = float(agrees.float().mean())
        scale = actor.get_dist(states).scale
        out["scale_median_per_dim"] = scale.median(0).values.tolist()
        # the gripper's σ where the demonstrated command switches to closing: a −1 after a
        # +1 (the demo pairs run episode after episode, each ending closed, starting open)
        grip = action[:, 3]
        switch = torch.zeros_like(grip, dtype=torch.bool)
        switch[1:] = (grip[1:] < 0) & (grip[:-1] > 0)
        out["gripper_switches"] = int(switch.sum())
        out["gripper_scale_at_switch_median"] = float(scale[switch, 3].median())
        out["gripper_sign_agreement_at_switch"] = float(agrees[switch].float().mean())
        success, lowest_grip, lifted = [], [], []
        for episode in range(episodes):
            env.set_seed(1000 + episode)
            td, done, grip, height = env.reset(), False, [], []
            for _ in range(HORIZON):
                td = env.step(actor(td))
                grip.append(float(td["action"][3]))
                done = done or bool(td["next", "is_success"])
                height.append(float(td["next", "observation"][5]))  # the object's z
                td = td["next"]
                if bool(td.get("done", torch.tensor(False)).any()):
                    break
            success.append(done)
            lowest_grip.append(min(grip))
            lifted.append(max(height) - height[0] > 0.02)
    out.update(success=sum(success) / episodes, lowest_gripper_mean=sum(lowest_grip) / episodes,
               lifted=sum(lifted) / episodes)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--beta", type=float, default=0.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--epochs", type=int, default=200)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for seed in args.seeds:
        rows.append(probe(args.beta, seed, args.episodes, args.epochs))
        print(json.dumps(rows[-1]), flush=True)
    with open(args.out, "w") as f:
        json.dump({"command": "python benchmarks/ad_hoc/sac_bc_probe.py --beta "
                   f"{args.beta} --seeds {' '.join(map(str, args.seeds))}", "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
