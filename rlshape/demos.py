"""Command line for demonstration datasets (the ``rlshape-demos`` script).

Examples::

    python -m rlshape.demos make --env mw-hammer --episodes 10 --quality suboptimal --out demos/
    python -m rlshape.demos make --env peg2d --episodes 40 --noise 0.05 --out demos/ --minari rlshape/peg2d/noisy-v0
    python -m rlshape.demos info demos/mw-hammer_suboptimal_10ep_seed0
    python -m rlshape.demos export-minari demos/peg2d_optimal_40ep_seed0 rlshape/peg2d/expert-v0

``make`` rolls the task's scripted expert (tqdm bar over attempted episodes),
prints the expert's success rate, and saves the successful episodes (all of
them with ``--keep-failures``) with :func:`rlshape.data.datasets.save_demos` in
``<out>/<env>_<quality>_<N>ep_seed<seed>`` (or ``<out>/<name>`` with ``--name``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch


def _env_kwargs_problem(env: str, env_kwargs: dict) -> str | None:
    """Why ``make_env(env, **env_kwargs)`` refuses the kwargs, or ``None``."""
    from rlshape.envs import make_env

    try:
        made = make_env(env, **env_kwargs)
    except (TypeError, ValueError) as err:
        return f"--env-kwargs {json.dumps(env_kwargs)} refused by {env}: {err}"
    made.close()
    return None


def _make(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from rlshape.data.datasets import export_minari, is_demo_dataset, save_demos
    from rlshape.envs import TASK_NAMES, expert_demos

    if args.env not in TASK_NAMES:
        print(f"unknown --env {args.env!r}; choose from {', '.join(TASK_NAMES)}", file=sys.stderr)
        return 2
    name = args.name or f"{args.env}_{args.quality}_{args.episodes}ep_seed{args.seed}"
    path = Path(args.out) / name
    if path.exists() and not args.overwrite:
        print(f"{path} exists; pass --overwrite to replace it", file=sys.stderr)
        return 1
    if path.exists() and not is_demo_dataset(path):  # checked before the expert rolls
        print(f"{path} exists and is not an rlshape demo dataset: --overwrite only ever "
              "replaces a demo dataset; choose another --out or --name", file=sys.stderr)
        return 1
    if args.episodes < 1:
        print(f"--episodes={args.episodes} must be >= 1", file=sys.stderr)
        return 2
    try:
        env_kwargs = json.loads(args.env_kwargs) if args.env_kwargs else {}
    except json.JSONDecodeError as err:
        print(f"--env-kwargs is not valid JSON ({err}): {args.env_kwargs!r}; e.g. "
              '\'{"start_noise": 0.02}\'', file=sys.stderr)
        return 2
    if not isinstance(env_kwargs, dict):
        print(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}", file=sys.stderr)
        return 2
    if problem := _env_kwargs_problem(args.env, env_kwargs):
        print(problem, file=sys.stderr)
        return 2
    bar = tqdm(total=args.episodes, desc=f"{args.env} ({args.quality})", unit="ep",
               disable=args.no_progress)
    state = {"attempts": 0}

    def progress() -> None:
        state["attempts"] += 1
        if bar.n < bar.total:
            bar.update(1)

    kwargs = dict(quality=args.quality, noise=args.noise, seed=args.seed,
                  only_success=not args.keep_failures, return_success_rate=True, **env_kwargs)
    if args.obs_noise:
        kwargs["obs_noise"] = args.obs_noise
    start = time.perf_counter()
    try:
        demos, rate = expert_demos(args.env, args.episodes, progress=progress, **kwargs)
    except TypeError as err:  # a task module without the progress hook (reach2d)
        if "progress" not in str(err):
            raise
        demos, rate = expert_demos(args.env, args.episodes, **kwargs)
    finally:
        bar.close()
    elapsed = time.perf_counter() - start
    n_eps = int(demos["episode"].max()) + 1
    returns = torch.zeros(n_eps).index_add_(0, demos["episode"], demos["next", "reward"].reshape(-1))
    save_demos(demos, path, overwrite=args.overwrite, metadata={
        "env": args.env, "quality": args.quality, "noise": args.noise,
        "obs_noise": args.obs_noise, "seed": args.seed, "episodes": n_eps,
        "expert_success_rate": rate, "env_kwargs": env_kwargs,
        "command": " ".join(["python -m rlshape.demos", *sys.argv[1:]]),
    })
    print(f"expert success rate: {rate:.1%}  ({n_eps} episodes kept, {demos.shape[0]} "
          f"transitions, mean return {returns.mean():.2f}, {elapsed:.1f}s)")
    print(f"saved {path}")
    if args.minari:
        export_minari(demos, args.minari, root=args.minari_root,
                      description=f"rlshape scripted expert, {args.env} ({args.quality})")
        print(f"exported Minari dataset {args.minari}")
    return 0


def _info(args: argparse.Namespace) -> int:
    from rlshape.data.datasets import META_DIGEST, META_FILE, load_demos

    demos = load_demos(args.path)
    meta_file = Path(args.path) / META_FILE
    meta = json.loads(meta_file.read_text()) if meta_file.exists() else {}
    n_eps = int(demos["episode"].unique().numel()) if "episode" in demos.keys() else None
    print(json.dumps({  # the counts come from the data, the rest from the (verified) metadata
        **{k: v for k, v in meta.items() if k not in ("keys", "files", META_DIGEST)},
        "path": str(args.path), "transitions": demos.shape[0], "episodes": n_eps,
        "observation_dim": demos["observation"].shape[-1],
        "action_dim": demos["action"].shape[-1],
    }, indent=2))
    return 0


def _export(args: argparse.Namespace) -> int:
    from rlshape.data.datasets import export_minari, load_demos

    export_minari(load_demos(args.path), args.dataset_id, root=args.minari_root)
    print(f"exported Minari dataset {args.dataset_id}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rlshape-demos", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    mk = sub.add_parser("make", help="roll a scripted expert and save its demonstrations")
    mk.add_argument("--env", required=True, help="task name (rlshape.envs.TASK_NAMES)")
    mk.add_argument("--episodes", type=int, default=10)
    mk.add_argument("--quality", choices=("optimal", "suboptimal"), default="optimal")
    mk.add_argument("--noise", type=float, default=0.0, help="std of Gaussian action noise")
    mk.add_argument("--obs-noise", type=float, default=0.0,
                    help="std of Gaussian noise on the expert's inputs (robotics tasks)")
    mk.add_argument("--seed", type=int, default=0)
    mk.add_argument("--out", default="demos", help="parent directory of the dataset")
    mk.add_argument("--name", default=None, help="dataset directory name")
    mk.add_argument("--overwrite", action="store_true")
    mk.add_argument("--keep-failures", action="store_true",
                    help="keep unsuccessful episodes too (only_success=False)")
    mk.add_argument("--env-kwargs", default=None,
                    help='JSON dict of extra task kwargs, e.g. \'{"obs": "full"}\'')
    mk.add_argument("--minari", default=None, metavar="DATASET_ID",
                    help="also export as this Minari dataset id")
    mk.add_argument("--minari-root", default=None, help="Minari datasets directory")
    mk.add_argument("--no-progress", action="store_true")
    mk.set_defaults(func=_make)
    info = sub.add_parser("info", help="summarise a saved dataset")
    info.add_argument("path")
    info.set_defaults(func=_info)
    ex = sub.add_parser("export-minari", help="convert a saved dataset to Minari")
    ex.add_argument("path")
    ex.add_argument("dataset_id")
    ex.add_argument("--minari-root", default=None)
    ex.set_defaults(func=_export)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError) as err:  # bad input, named
        print(f"rlshape-demos {args.command}: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
