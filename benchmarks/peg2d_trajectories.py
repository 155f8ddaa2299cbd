"""Learned PegInsertion-2D trajectories over the demonstrations (thesis fig 5.6, middle).

Loads the final actors (``actor.pt``) of chosen run folders of the experiment
harness — by default TD3+Shaping (NF, GAN) and TD3+BC (λ = 0.1, 1e-4) at seed 0,
``<root>/runs/peg2d/<quality>/<method>/seed<k>/`` — rolls each out
deterministically from the nominal start (``make_env("peg2d", start_noise=0.0)``,
one episode of 40 steps) and draws the peg tip (or the gripper) in the x–z plane
over the demonstration episodes (``expert_demos("peg2d", 40, quality=...)``) and
the walls of the hole. Writes ``<root>/peg2d_<quality>_trajectories.png`` and a
``.json`` with each rollout's return, success and points.

    python benchmarks/peg2d_trajectories.py --root benchmarks/results/sample_efficiency
    python benchmarks/peg2d_trajectories.py --run-dirs path/to/runA path/to/runB
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import METHOD_COLORS, METHOD_LABELS  # noqa: E402  (benchmarks/report.py)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_METHODS = ["shaping_nf", "shaping_gan", "td3_bc_1e-1", "td3_bc_1e-4"]
HOLE_HALF_WIDTH = 0.025  # inner half-width of the hole (assets/peg_fetch.xml)
WALL_THICKNESS = 0.035   # x extent of the hole's walls (assets/peg_fetch.xml)


def peg_geometry() -> dict[str, float]:
    """Hole centre x, wall top z, table z and peg-tip offset from ``rlshape.envs.peg``."""
    from rlshape.envs import peg

    return {"hole_x": float(peg.HOLE_XY[0]), "wall_top": float(peg.WALL_TOP),
            "table_z": float(peg.GOAL[2]), "tip_offset": float(peg.PEG_TIP_OFFSET)}


def load_actor(run_dir: Path, env) -> tuple[Any, dict]:
    """The run's final actor (``actor.pt``, built as the recipe builds it from the
    config in ``summary.json``) and that config."""
    from rlshape.models import make_td3_actor

    config = json.loads((run_dir / "summary.json").read_text())["config"]
    obs_dim = env.observation_spec["observation"].shape[-1]
    stats = ((torch.zeros(obs_dim), torch.ones(obs_dim))  # placeholders: loaded below
             if config["td3"].get("obs_norm") else None)
    actor = make_td3_actor(obs_dim, env.action_spec_unbatched, config["td3"]["hidden"],
                           obs_stats=stats)
    actor.load_state_dict(torch.load(run_dir / "actor.pt", map_location="cpu"))
    return actor.eval(), config


@torch.no_grad()
def rollout(actor, env, max_steps: int) -> dict[str, Any]:
    """One deterministic episode: observations (start + every next), return, success."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from rlshape.evaluation import reached_and_stayed

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(max_steps, actor)
    obs = torch.cat([td["observation"][:1], td["next", "observation"]], 0)
    return {"observation": obs, "return": float(td["next", "reward"].sum()),
            "success": bool(reached_and_stayed(td["next", "is_success"])),
            "steps": int(td.shape[0])}


def xz(obs: torch.Tensor, point: str, tip_offset: float) -> tuple[list[float], list[float]]:
    """x and z of the gripper (``obs[:, 0]``, ``obs[:, 2]``) or of the peg tip below it."""
    z = obs[:, 2] - (tip_offset if point == "tip" else 0.0)
    return obs[:, 0].tolist(), z.tolist()


def plot(demos, results: dict[str, dict], geometry: dict[str, float], point: str,
         path: Path, title: str) -> None:
    """Demo episodes (grey), learned rollouts (colours) and the hole's walls."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, ax = plt.subplots(figsize=(7, 5))
    episodes = demos["episode"]
    for i, ep in enumerate(episodes.unique().tolist()):
        d = demos[episodes == ep]
        obs = torch.cat([d["observation"], d["next", "observation"][-1:]], 0)
        x, z = xz(obs, point, geometry["tip_offset"])
        ax.plot(x, z, color="0.6", lw=0.8, alpha=0.6, label="demonstrations" if i == 0 else None)
    for name, r in results.items():
        x, z = r["x"], r["z"]
        ax.plot(x, z, marker=".", ms=4, lw=1.8, color=METHOD_COLORS.get(r["method"]),
                label=f"{r['label']}: return {r['return']:.0f}{'' if r['success'] else ' (fail)'}")
    offset = 0.0 if point == "tip" else geometry["tip_offset"]  # walls in the plotted frame
    for side in (-1, 1):
        inner = geometry["hole_x"] + side * HOLE_HALF_WIDTH
        left = inner if side > 0 else inner - WALL_THICKNESS
        ax.add_patch(Rectangle((left, geometry["table_z"] + offset), WALL_THICKNESS,
                               geometry["wall_top"] - geometry["table_z"], color="tab:blue",
                               alpha=0.7, label="hole walls" if side < 0 else None))
    ax.axhline(geometry["table_z"] + offset, color="k", lw=1)
    ax.set_xlabel("x (m)")
    ax.set_ylabel(f"{'peg tip' if point == 'tip' else 'gripper'} z (m)")
    ax.set_title(title)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path,
                        default=ROOT / "benchmarks" / "results" / "sample_efficiency",
                        help="harness output folder (holding runs/)")
    parser.add_argument("--quality", default="suboptimal", help="demo quality of the runs and demos")
    parser.add_argument("--methods", nargs="+", default=DEFAULT_METHODS)
    parser.add_argument("--seed", type=int, default=0, help="seed of the runs to draw")
    parser.add_argument("--run-dirs", nargs="+", type=Path, default=None,
                        help="explicit run folders (instead of --root/--methods/--seed)")
    parser.add_argument("--demo-episodes", type=int, default=40)
    parser.add_argument("--point", choices=["tip", "gripper"], default="tip")
    parser.add_argument("--max-steps", type=int, default=40)
    parser.add_argument("--out", type=Path, default=None,
                        help="PNG path (default <root>/peg2d_<quality>_trajectories.png)")
    args = parser.parse_args(argv)

    from rlshape.envs import expert_demos, make_env

    if args.run_dirs:
        runs = {p.parent.name if p.name.startswith("seed") else p.name: p for p in args.run_dirs}
    else:
        runs = {m: args.root / "runs" / "peg2d" / args.quality / m / f"seed{args.seed}"
                for m in args.methods}
    geometry = peg_geometry()
    env = make_env("peg2d", start_noise=0.0)
    env.set_seed(0)
    results, missing = {}, {}
    for name, run_dir in runs.items():
        if not (run_dir / "actor.pt").exists() or not (run_dir / "summary.json").exists():
            missing[name] = str(run_dir)
            print(f"skipping {name}: no actor.pt / summary.json in {run_dir}")
            continue
        actor, config = load_actor(run_dir, env)
        r = rollout(actor, env, args.max_steps)
        x, z = xz(r.pop("observation"), args.point, geometry["tip_offset"])
        method = config.get("method_name", name)
        results[name] = {"method": method, "label": METHOD_LABELS.get(method, method),
                         "run_dir": str(run_dir), **r, "x": x, "z": z}
        print(f"{name:>14}: return {r['return']:.0f}, success {r['success']}")
    env.close()
    demos = expert_demos("peg2d", args.demo_episodes, quality=args.quality, seed=0)
    out = args.out or args.root / f"peg2d_{args.quality}_trajectories.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    plot(demos, results, geometry, args.point, out,
         f"PegInsertion-2D, {args.quality} demos: deterministic rollouts (seed {args.seed})")
    record = {"point": args.point, "quality": args.quality, "seed": args.seed,
              "geometry": geometry, "runs": results, "missing": missing,
              "demo_returns": [  # per demo episode, over its kept pairs
                               float(demos["next", "reward"][demos["episode"] == e].sum())
                               for e in demos["episode"].unique().tolist()]}
    out.with_suffix(".json").write_text(json.dumps(record, indent=1))
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return record


if __name__ == "__main__":
    main()
