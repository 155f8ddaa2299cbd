"""How much noise does Φ put into the shaped critic's target?

TD3's target (eq 4.6) evaluates Φ at the *smoothed* target action
a' = π'(s') + ε, ε ~ clip(N(0, σ_TD3²), ±c_TD3). A Φ that changes a lot within
the reach of ε makes each target a noisy sample: the critic Q̃ has to average it
out before the −1-per-step rewards show, and the twin critics' min over noisy fits
biases Q_total. For the potential each recipe seed fits (same config and seeding as
``recipes/td3_shaping.py``, via :func:`potential_peaks.fit`), at demo states s_d
and actions a = a_d + d (a random direction, ‖d‖ = ``drift``), this reports

* ``std_eps`` — mean over states of std_ε k·Φ(s_d, clip(a + ε)) (64 draws of ε,
  the recipe's σ_TD3 = policy_noise and c_TD3 = noise_clip), in reward units (a
  step of the sparse task costs 1);
* ``mean`` — mean k·Φ there; ``flat`` — share of draws with ∇ₐΦ = 0 (the floor).

    python benchmarks/ad_hoc/target_noise.py --task reach2d shaping_nf shaping_gan --seeds 0 1
Writes benchmarks/results/potential_shape/target_noise_<task>_<quality>.json.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from potential_peaks import ROOT, fit  # noqa: E402

DRIFTS = (0.0, 0.2, 0.5, 1.0)


def target_noise(phi, demos, *, sigma: float, clip: float, num_states: int = 256,
                 draws: int = 64, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    obs, act = demos["observation"], demos["action"]
    idx = torch.randint(obs.shape[0], (num_states,), generator=g)
    obs, act = obs[idx], act[idx]
    out = {}
    for drift in DRIFTS:
        d = torch.randn(act.shape, generator=g)
        base = (act + d / d.norm(dim=-1, keepdim=True) * drift).clamp(-1, 1)
        eps = (torch.randn(draws, *act.shape, generator=g) * sigma).clamp(-clip, clip)
        a = (base + eps).clamp(-1, 1).requires_grad_(True)
        vals = phi.potential(obs.expand(draws, *obs.shape), a)  # [draws, N, 1]
        (grad,) = torch.autograd.grad(vals.sum(), a)
        out[str(drift)] = {"std_eps": float(vals.detach().std(0).mean()),
                           "mean": float(vals.detach().mean()),
                           "flat": float((grad.abs().amax(-1) == 0).float().mean())}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("variants", nargs="+", help="method[,override,...]")
    parser.add_argument("--task", default="reach2d")
    parser.add_argument("--quality", default="suboptimal")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--sigma", type=float, default=0.2, help="TD3 target policy noise")
    parser.add_argument("--clip", type=float, default=0.5, help="TD3 target noise clip")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "potential_shape")
    args = parser.parse_args()
    result = {"command": "python benchmarks/ad_hoc/target_noise.py " + " ".join(sys.argv[1:]),
              "task": args.task, "quality": args.quality, "sigma": args.sigma,
              "clip": args.clip, "runs": {}}
    for variant in args.variants:
        for seed in args.seeds:
            phi, demos, fit_s = fit(args.task, args.quality, variant, seed)
            row = {"k": float(phi.scale), "fit_s": fit_s,
                   "by_drift": target_noise(phi, demos, sigma=args.sigma, clip=args.clip)}
            result["runs"][f"{variant}/seed{seed}"] = row
            print(variant, seed, f"k={row['k']:.3g}", "  ".join(
                f"drift {d}: std {v['std_eps']:.2f} mean {v['mean']:.1f} flat {v['flat']:.2f}"
                for d, v in row["by_drift"].items()), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"target_noise_{args.task}_{args.quality}.json"
    path.write_text(json.dumps(result, indent=2))
    print("->", path)


if __name__ == "__main__":
    main()
