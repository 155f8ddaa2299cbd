"""One-off probe: what acting on B envs at once would save per env step.

A robot-task run acts at one state per call: the acting policy (with the default BC
reference: two actors, the twin critics and Φ at both candidates), TorchRL's
exploration modules and the collector's bookkeeping are paid once per env step, and
evaluation plays its 10 episodes one after the other. This probe builds the default
PickAndPlace run (the recipe's config and builder, a short BC pre-training, since
only time is measured), then times, per env step:

* collection: TorchRL's ``Collector`` with the run's exploration policy on
  the run's env (B = 1), on ``SerialEnv(B, make_env)`` for B = 2, 4, and on TorchRL's
  ``GymWrapper`` around one gymnasium ``SyncVectorEnv`` of B Fetch envs (same-step
  auto-reset, the 40-step horizon as gymnasium's time limit) for B = 1, 2, 4, 8;
* evaluation: :func:`rlshape.evaluation.evaluate` for 10 episodes on one env and on
  ``SerialEnv(10)`` (one batched rollout).

Nothing here changes the library; it sizes the lever before anyone builds it::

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


def gym_vector_env(num_envs: int):
    """TorchRL's ``GymWrapper`` around a gymnasium ``SyncVectorEnv`` of ``num_envs``
    fixed-goal PickAndPlace envs: one TorchRL step for all of them."""
    import gymnasium as gym
    from torchrl.envs.libs.gym import GymWrapper

    from rlshape.envs.fetch import ENV_ID, GOAL, HORIZON, FixedGoalWrapper
    from rlshape.envs.gym_utils import SelectObservation

    def one():
        env = gym.make(ENV_ID, disable_env_checker=True, max_episode_steps=HORIZON)
        return SelectObservation(FixedGoalWrapper(env, GOAL), key="observation")

    vector = gym.vector.SyncVectorEnv([one] * num_envs,
                                      autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    return GymWrapper(vector)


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

    cfg = compose("fetch-pick-place", 400, ["demos.quality=suboptimal", "bc.epochs=20"])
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
    for b in (1, 2, 4, 8):
        env = gym_vector_env(b)
        env.set_seed(0)
        per_step = collect_seconds_per_step(env, explore, args.steps)
        rows.append({"part": "collection, gym vector env", "envs": b,
                     "ms_per_env_step": round(per_step * 1e3, 3)})
        print(rows[-1], flush=True)
    for b in (1, 10):
        env = make() if b == 1 else SerialEnv(b, make)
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
