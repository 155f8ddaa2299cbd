"""What SAC's BC reference proposal costs per update, with and without the reference's
action and Φ at s' stored with the transitions (``SACProposal.bootstrap_cache``).

One SAC update as the recipe runs it (``_update_variants.RlshapeSAC``: critic, actor on
RL + demo states, α, soft update) with the default potential (two ``FlowPotential`` s,
Φ(s, a) cached in the batch), at obs 25 / act 4, 3 × 256 networks, batch 256, in three
variants timed in turn in one process: no proposal; the proposal computed per update;
the proposal read from the batch. Prints milliseconds per update (median of the rounds)
and the ratios, and writes them as JSON::

    OMP_NUM_THREADS=1 python benchmarks/ad_hoc/sac_proposal_cost.py --out /tmp/sac_cost.json
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _update_variants import RlshapeSAC, fake_batch  # noqa: E402
from update_throughput import Potentials  # noqa: E402

from rlshape.data import add_potential  # noqa: E402
from rlshape.models import ReferenceProposal  # noqa: E402


def build(pots: Potentials, obs_dim: int, act_dim: int, mode: str) -> RlshapeSAC:
    batch = add_potential(pots["nf2"], fake_batch(256, obs_dim, act_dim))
    variant = RlshapeSAC(obs_dim, act_dim, batch, potential=pots["nf2"],
                         demo_states=pots.demo_states)
    if mode != "none":
        variant.loss.set_bootstrap_proposal(ReferenceProposal(variant.loss.actor_network))
    if mode == "cached":
        variant.batch = batch.clone(False).update(variant.loss.bootstrap_cache(batch))
    return variant


def per_update_ms(variant: RlshapeSAC, updates: int) -> float:
    start = time.perf_counter()
    for _ in range(updates):
        variant.step()
    return 1e3 * (time.perf_counter() - start) / updates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    modes = ("none", "computed", "cached")
    pots = Potentials(25, 4)  # one fitted potential, shared by the three variants
    variants = {m: build(pots, 25, 4, m) for m in modes}
    for v in variants.values():
        per_update_ms(v, 5)  # warm-up
    times: dict[str, list[float]] = {m: [] for m in modes}
    for _ in range(args.rounds):
        for m in modes:
            times[m].append(per_update_ms(variants[m], args.updates))
    median = {m: statistics.median(t) for m, t in times.items()}
    result = {"obs_dim": 25, "act_dim": 4, "batch": 256, "threads": 1,
              "ms_per_update": median, "rounds": times,
              "computed_over_none": median["computed"] / median["none"],
              "cached_over_none": median["cached"] / median["none"],
              "cached_over_computed": median["cached"] / median["computed"]}
    for m in modes:
        print(f"{m:>9}: {median[m]:6.2f} ms per update")
    print(f"computed / none {result['computed_over_none']:.2f}x, cached / none "
          f"{result['cached_over_none']:.2f}x, cached / computed "
          f"{result['cached_over_computed']:.2f}x")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
