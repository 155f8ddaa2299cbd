"""Fetch PickAndPlace steps/s with rlshape's joint-address cache against
gymnasium-robotics' own observation code, alternated in one process.

    python benchmarks/fetch_obs.py                       # 10 envs, 4 rounds of 300 steps
    python benchmarks/fetch_obs.py --num-envs 1 --rounds 6

Both envs are ``make_env("fetch-pick-place", num_envs=N)``; the second with
``fast_obs=False``. Each round steps both with the same random actions (one torch
thread); the observations are compared at every step (they must be equal). Prints
the per-round seconds and the ratio of the medians, and writes
``benchmarks/results/fetch_obs/<name>.{json,png}`` (or ``--out``).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from rlshape.envs import make_env

OUT = Path(__file__).resolve().parent / "results" / "fetch_obs"


def step_seconds(env, actions: torch.Tensor) -> tuple[float, list]:
    td, seen = env.reset(), []
    start = time.perf_counter()
    for action in actions:
        td = env.step(td.set("action", action))
        seen.append(td["next", "observation"])
        td = env.reset() if bool(td["next", "done"].any()) else td["next"]
    return time.perf_counter() - start, seen


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=300, help="env steps (of all copies) per round")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--name", default="compare")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    envs = {"cached": make_env("fetch-pick-place", num_envs=args.num_envs, seed=0),
            "gymnasium-robotics": make_env("fetch-pick-place", num_envs=args.num_envs, seed=0,
                                           fast_obs=False)}
    g = torch.Generator().manual_seed(0)
    shape = envs["cached"].action_spec.shape
    seconds: dict[str, list[float]] = {k: [] for k in envs}
    for r in range(args.rounds):
        actions = torch.rand(args.steps, *shape, generator=g) * 2 - 1
        obs = {}
        for name in (envs if r % 2 == 0 else reversed(list(envs))):
            envs[name].set_seed(r)
            s, obs[name] = step_seconds(envs[name], actions)
            seconds[name].append(s)
        if not all(torch.equal(a, b) for a, b in zip(*obs.values())):
            raise RuntimeError("the two envs' observations differ")
    med = {k: statistics.median(v) for k, v in seconds.items()}
    transitions = args.steps * args.num_envs
    result = {
        "command": "python benchmarks/fetch_obs.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "num_envs": args.num_envs, "steps_per_round": args.steps, "rounds": args.rounds,
        "seconds": {k: [round(x, 3) for x in v] for k, v in seconds.items()},
        "transitions_per_s": {k: round(transitions / m, 1) for k, m in med.items()},
        "speedup": round(med["gymnasium-robotics"] / med["cached"], 3),
        "observations_equal": True,
    }
    print(json.dumps(result, indent=1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps(result, indent=1))
    plot(result, out / f"{args.name}.png")
    return result


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["transitions_per_s"])
    fig, ax = plt.subplots(figsize=(5, 2.6))
    ax.barh(names, [result["transitions_per_s"][n] for n in names], color=["C0", "C7"])
    ax.set_xlabel("env transitions / s (median round)")
    ax.set_title(f"Fetch PickAndPlace, {result['num_envs']} envs: {result['speedup']}x", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
