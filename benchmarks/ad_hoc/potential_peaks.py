"""Where does Φ(s, ·) peak at the demo states? (the potential the recipe would fit)

For each variant and seed — a recipe ``method`` plus overrides, e.g.
``shaping_gan,potential.negatives=0.5`` — the potential is fitted exactly as
``recipes/td3_shaping.py`` fits it with that seed (same config, seeding, demos and
automatic k: the potential of the recipe's run), then
evaluated at up to 300 demo states on a 21 × 21 grid of actions over the first and
third action channels (PegInsertion-2D's x and z; the other channels stay at 0,
as in the demos), and reports:

* ``argmax_dist_median`` — median distance from argmax_a Φ(s_d, a) to the demo action;
* ``frac_argmax_within_0_3`` — share of states where it lies within 0.3;
* ``phi_max_minus_demo`` — mean of max_a Φ(s_d, a) − Φ(s_d, a_d) (k included);
* ``phi_by_dist`` — mean k·Φ over the grid actions binned by distance from a_d.

A potential that pulls the actor towards the demonstrations peaks at the demo action
(distance ≈ 0, max − demo ≈ 0) and falls with distance.

    python benchmarks/ad_hoc/potential_peaks.py --task peg2d --quality suboptimal \\
        shaping_nf shaping_gan shaping_gan,potential.negatives=0.5 --seeds 0 1
Writes benchmarks/results/potential_shape/peaks_<task>_<quality>.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[2]
BINS = [(0.0, 0.15), (0.15, 0.3), (0.3, 0.6), (0.6, 1.0), (1.0, 3.0)]


def fit(task: str, quality: str, variant: str, seed: int):
    """The recipe's potential for ``variant`` (``method[,override,...]``) and its demos."""
    from hydra import compose, initialize_config_dir

    from rlshape.config import rename_overrides
    from rlshape.runtime import seed_everything
    from rlshape.tasks import make_task
    from rlshape.trainers.potential_part import fit_potential_from_config

    method, *overrides = variant.split(",")
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose("td3_shaping", overrides=[f"env={task}", f"demos.quality={quality}",
                                                f"method={method}", "progress=false",
                                                f"seed={seed}", *rename_overrides(overrides)])
    cpu = torch.device("cpu")
    seed_everything(seed)  # as the recipe's builder: the same demos, initial weights and fit
    demos = make_task(cfg, cpu).demos
    t0 = time.time()
    phi = fit_potential_from_config(cfg, demos, demos["observation"].shape[-1],
                                    demos["action"].shape[-1], seed=seed, progress=False,
                                    device=cpu, exploration_noise=cfg.td3.exploration_noise,
                                    gamma=cfg.td3.gamma)
    if phi is None:
        raise SystemExit(f"{variant}: potential.kind=none has no potential")
    return phi, demos, time.time() - t0


@torch.no_grad()
def peaks(phi, demos, channels=(0, 2), num_states: int = 300, points: int = 21) -> dict:
    obs, act = demos["observation"], demos["action"]
    idx = torch.randperm(obs.shape[0], generator=torch.Generator().manual_seed(0))[:num_states]
    obs, act = obs[idx], act[idx]
    lin = torch.linspace(-1, 1, points)
    plane = torch.stack(torch.meshgrid(lin, lin, indexing="ij"), -1).reshape(-1, 2)
    grid = torch.zeros(plane.shape[0], act.shape[-1])
    grid[:, list(channels)] = plane
    n, g = obs.shape[0], grid.shape[0]
    pairs = TensorDict({"observation": obs[:, None].expand(-1, g, -1).reshape(n * g, -1),
                        "action": grid[None].expand(n, -1, -1).reshape(n * g, -1)}, [n * g])
    value = phi(pairs)["potential"].reshape(n, g)
    on = phi(TensorDict({"observation": obs, "action": act}, [n]))["potential"].reshape(n)
    dist = (grid[value.argmax(1)] - act).norm(dim=-1)
    d_all = (grid[None] - act[:, None]).norm(dim=-1)
    by_dist = {f"{lo}-{hi}": round(float(value[(d_all >= lo) & (d_all < hi)].mean()), 2)
               for lo, hi in BINS}
    return dict(k=round(float(phi.scale), 3), phi_demo=round(float(on.mean()), 2),
                argmax_dist_median=round(float(dist.median()), 3),
                frac_argmax_within_0_3=round(float((dist < 0.3).float().mean()), 3),
                phi_max_minus_demo=round(float((value.max(1).values - on).mean()), 2),
                phi_by_dist=by_dist)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("variants", nargs="+", help="method[,override,...]")
    parser.add_argument("--task", default="peg2d")
    parser.add_argument("--quality", default="suboptimal")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "potential_shape")
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = args.out / f"peaks_{args.task}_{args.quality}.json"
    results = json.loads(path.read_text())["variants"] if path.exists() else {}
    for variant in args.variants:
        for seed in args.seeds:
            phi, demos, fit_s = fit(args.task, args.quality, variant, seed)
            key = f"{variant}@seed{seed}"
            results[key] = dict(peaks(phi, demos), fit_s=round(fit_s, 1))
            print(key, json.dumps(results[key]), flush=True)
            args.out.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"task": args.task, "quality": args.quality,
                                        "variants": results}, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
