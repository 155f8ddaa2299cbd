"""One-off probe: what acting on B envs at once saves per env step.

A robot-task run acts at one state per call: the acting policy (with the default BC
reference: two actors, the twin critics and Φ at both candidates), TorchRL's
exploration modules and the collector's bookkeeping are paid once per env step, and
evaluation plays its 10 episodes one after the other. This probe builds the default
PickAndPlace run (the recipe's config and builder, a short BC pre-training, since
only time is measured), then times, per env step:

* collection: TorchRL's ``Collector`` with the run's exploration policy on one env
  (``env.num_envs=1``), on ``SerialEnv(B, make_env)`` for B = 2, 4, and on
  ``make_env("fetch-pick-place", num_envs=B)`` (one gymnasium ``SyncVectorEnv`` under
  TorchRL's ``GymWrapper``: one TorchRL step for all B copies) for B = 2, 4, 8, 10;
* evaluation: :func:`rlshape.evaluation.evaluate` for 10 episodes on one env, on
  ``SerialEnv(10)`` and on ``num_envs=10`` (one batched rollout each).

It sized the ``env.num_envs`` lever before it was built, and measures it since::

    OMP_NUM_THREADS=1 python benchmarks/ad_hoc/batched_acting.py --out <folder>
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))


def collect_seconds_per_step(env, policy, steps: int) -> float:
    from torchrl.collectors import Collector

    collector = Collector(env, policy, frames_per_batch=400, total_frames=steps + 400)
    batches = iter(collector)
    next(batches)  # warm-up batch
    start = time.perf_counter()
    for _ in range(steps // 400):
        next(batches)
    seconds = time.perf_counter() - start
    collector.shutdown()
    return seconds / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=4000, help="collected env steps per B")
    parser.add_argument("--out", default=None, help="folder for batched_acting.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from torchrl.envs import SerialEnv

    from rlshape.envs import make_env
    from rlshape.evaluation import evaluate
    from rlshape.trainers import make_shaping_trainer
    from run_profile import compose

    cfg = compose("fetch-pick-place", 400, ["demos.quality=suboptimal", "bc.epochs=20",
                                            "env.num_envs=1"])
    run = make_shaping_trainer(cfg, tempfile.mkdtemp(prefix="batched_acting_"))
    explore = run.trainer.collector.policy
    make = functools.partial(make_env, "fetch-pick-place")
    rows = []
    for b in (1, 2, 4):
        env = run.env if b == 1 else SerialEnv(b, make)
        env.set_seed(0)
        per_step = collect_seconds_per_step(env, explore, args.steps)
        rows.append({"part": "collection", "envs": b, "ms_per_env_step": round(per_step * 1e3, 3)})
        print(rows[-1], flush=True)
    for b in (2, 4, 8, 10):
        env = make(num_envs=b)
        env.set_seed(0)
        per_step = collect_seconds_per_step(env, explore, args.steps)
        rows.append({"part": "collection, env.num_envs", "envs": b,
                     "ms_per_env_step": round(per_step * 1e3, 3)})
        print(rows[-1], flush=True)
    for b, env in ((1, make()), (10, SerialEnv(10, make)), ("num_envs=10", make(num_envs=10))):
        env.set_seed(0)
        evaluate(env, run.policy, num_episodes=10, max_steps=40)  # warm-up
        start = time.perf_counter()
        for _ in range(3):
            evaluate(env, run.policy, num_episodes=10, max_steps=40)
        per_step = (time.perf_counter() - start) / (3 * 10 * 40)
        rows.append({"part": "evaluation", "envs": b, "ms_per_env_step": round(per_step * 1e3, 3)})
        print(rows[-1], flush=True)
    result = {"command": "python benchmarks/ad_hoc/batched_acting.py " + " ".join(sys.argv[1:]),
              "torch_threads": torch.get_num_threads(), "rows": rows}
    print(json.dumps(result, indent=1))
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "batched_acting.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
