"""Updates/s of TD3 + shaping against the same TD3 loop without shaping (issue item 7).

One process, one batch of fake Reach-2D-sized transitions, the recipe's networks
(3x256 actor/critic, batch 256 + 128 demo states for the actor, policy delay 2),
and an NF ensemble potential (K=2, 4 MAF transforms of [256, 256]). Variants:

* ``td3``: stock TorchRL TD3Loss;
* ``shaping_naive``: Φ evaluated inside every critic copy and at (s, a) each update;
* ``shaping``: Φ(s, a) cached at insertion and Φ evaluated once for all copies
  (the library's default).

Run:  python benchmarks/update_throughput.py [--obs-dim 6 --act-dim 4 --seconds 20]
Writes benchmarks/results/update_throughput/results.json and .png.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SoftUpdate, TD3Loss

from rlshape.data import actor_states, add_potential
from rlshape.models import make_critic, make_potential, make_td3_actor
from rlshape.objectives import PotentialShapingLoss

OUT = Path(__file__).parent / "results" / "update_throughput"


def fake_batch(n: int, obs_dim: int, act_dim: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    done = torch.rand(n, 1, generator=g) < 0.05
    return TensorDict({
        "observation": torch.randn(n, obs_dim, generator=g),
        "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
        "next": {"observation": torch.randn(n, obs_dim, generator=g),
                 "reward": -torch.ones(n, 1), "done": done, "terminated": done.clone(),
                 "truncated": torch.zeros_like(done)},
    }, [n])


def build(kind: str, potential, obs_dim: int, act_dim: int):
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, (act_dim,))
    kwargs = dict(actor_network=make_td3_actor(obs_dim, spec), qvalue_network=make_critic(obs_dim, act_dim),
                  action_spec=spec, loss_function="l2")
    if kind == "td3":
        loss = TD3Loss(**kwargs)
    else:
        loss = PotentialShapingLoss(TD3Loss, potential=potential, **kwargs)
        if kind == "shaping_naive":  # undo the once-for-all-copies wrapper
            object.__setattr__(loss, "_vmap_qvalue_network00", loss._vmap_qvalue_network00.fn)
    loss.make_value_estimator(gamma=0.95)
    return loss


def measure(loss, batch, demo_states, seconds: float) -> float:
    optim_c = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=1e-3)
    optim_a = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=1e-3)
    updater = SoftUpdate(loss, tau=0.05)
    count, start = 0, time.perf_counter()
    while True:
        lq, _ = loss.value_loss(batch)
        optim_c.zero_grad()
        lq.backward()
        optim_c.step()
        count += 1
        if count % 2 == 0:
            la, _ = loss.actor_loss(actor_states(batch, demo_states, ["observation"]))
            optim_a.zero_grad()
            la.backward()
            optim_a.step()
            updater.step()
        elapsed = time.perf_counter() - start
        if elapsed > seconds and count % 2 == 0:
            return count / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--obs-dim", type=int, default=2)
    parser.add_argument("--act-dim", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds per variant")
    args = parser.parse_args()
    potential = make_potential("nf", args.obs_dim, args.act_dim, ensemble=2)
    demos = fake_batch(512, args.obs_dim, args.act_dim)
    potential.fit(demos, epochs=3, progress=False)  # weights do not matter for speed
    batch = fake_batch(256, args.obs_dim, args.act_dim)
    cached = add_potential(potential, batch.clone())
    demo_states = demos[:128].select("observation")
    variants = {"td3": batch, "shaping_naive": batch, "shaping": cached}
    losses = {k: build(k, potential, args.obs_dim, args.act_dim) for k in variants}
    rates: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):  # interleave so machine noise hits all variants alike
        for k, data in variants.items():
            rates[k].append(measure(losses[k], data, demo_states, args.seconds / args.rounds))
    result = {
        "command": "python benchmarks/" + Path(__file__).name + " " + " ".join(sys.argv[1:]),
        "machine": {"cpu_threads": torch.get_num_threads(), "platform": platform.platform(),
                    "torch": torch.__version__},
        "updates_per_s": {k: sum(v) / len(v) for k, v in rates.items()},
        "rounds": rates,
    }
    ups = result["updates_per_s"]
    result["ratio_shaping_vs_td3"] = ups["shaping"] / ups["td3"]
    result["ratio_naive_vs_td3"] = ups["shaping_naive"] / ups["td3"]
    result["speedup_vs_naive"] = ups["shaping"] / ups["shaping_naive"]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "results.json").write_text(json.dumps(result, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3))
    ax.bar(list(ups), list(ups.values()), color=["C0", "C3", "C2"])
    ax.set_ylabel("critic updates / s")
    ax.set_title(f"TD3 update throughput (obs {args.obs_dim}, act {args.act_dim}, NF K=2)")
    fig.tight_layout()
    fig.savefig(OUT / "updates_per_s.png", dpi=120)
    for k, v in ups.items():
        print(f"{k:>14}: {v:7.1f} updates/s")
    print(f"shaping / td3 = {result['ratio_shaping_vs_td3']:.2f}; naive / td3 = "
          f"{result['ratio_naive_vs_td3']:.2f}; speed-up over naive = {result['speedup_vs_naive']:.2f}")


if __name__ == "__main__":
    main()
