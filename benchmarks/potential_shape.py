"""Shape of Φ around the demonstrations (the Φ–σ² diagnostic of §5.4, with gradients).

For each potential variant, fitted (K=2, batched) on a task's demonstrations,
evaluate at every demo state with the demo action plus Gaussian noise σ (raw
action units, clipped to the action box) and report, per σ:

* ``phi``  — mean Φ (k = 1);
* ``grad`` — median ‖∇ₐΦ‖;
* ``flat`` — the fraction of pairs where ∇ₐΦ is exactly 0 (Φ saturated at its floor);
* ``cos``  — mean cosine between ∇ₐΦ and the direction back to the demo action
  (1: Φ pulls the perturbed action back to the demonstration; 0: no pull).

σ = 0.2 is the recipes' exploration noise: a useful Φ is neither flat nor
direction-less there. Variants: ``thesis`` (b = e⁻⁵, η = 1, no input floors, no
smoothing, 20 % held out — the defaults before the gradient rule), ``floors`` (input
std floors only), ``rlshape`` (the current defaults: floors, smoothing, automatic b),
for the NF and GAN potentials.

    python benchmarks/potential_shape.py --task peg2d --quality suboptimal
Writes benchmarks/results/potential_shape/<task>_<quality>.{json,png}.

With ``--seeds N`` it checks instead, for each of N seeds, the library's default
``FlowPotential`` and ``GANPotential`` (one member each, seeded, fitted on the task's
demos with its action box) for the order shaping needs
(:func:`rlshape.potentials.potential_ordering`): mean Φ at the demo pairs > at the demo
states with a + N(0, 0.2²) clamped to the box > with uniform random actions. Per seed it
records the three means, the fit time and the Φ–σ curve (noise on the actions):

    python benchmarks/potential_shape.py --task fetch-pick-place --quality suboptimal --seeds 10

``--flow-transforms N`` fits flows of N MAF bijectors instead of the default 2.
Writes <out>/<task>_<quality>_seeds.{json,csv,png}; seeds already in the JSON are kept,
so an interrupted sweep resumes.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from rlshape.envs import expert_demos
from rlshape.potentials import (EnsemblePotential, FlowPotential, GANPotential, auto_scale,
                                potential_ordering)

OLD = dict(obs_std_floor=0.0, action_std_floor=0.0, action_smoothing=0.0,
           observation_smoothing=0.0)
VARIANTS = {
    "nf/thesis": (FlowPotential, dict(OLD, offset=math.exp(-5.0), grad_penalty=1.0),
                  dict(val_fraction=0.2, patience=20, epochs=500)),
    "nf/floors": (FlowPotential, dict(offset=math.exp(-5.0), grad_penalty=1.0,
                                      action_smoothing=0.0, observation_smoothing=0.0),
                  dict(val_fraction=0.2, patience=20, epochs=500)),
    "nf/rlshape": (FlowPotential, {}, {}),
    "gan/thesis": (GANPotential, OLD, {}),
    "gan/rlshape": (GANPotential, {}, {}),
    # η sensitivity of the current defaults (§5.4: η sets the width of the decreasing region)
    "nf/rlshape-eta1": (FlowPotential, dict(grad_penalty=1.0), {}),
    "nf/rlshape-eta10": (FlowPotential, dict(grad_penalty=10.0), {}),
    "gan/rlshape-eta10": (GANPotential, dict(grad_penalty=10.0), {}),
    "gan/rlshape-eta100": (GANPotential, dict(grad_penalty=100.0), {}),
}
#: the variants run when --variants is not given (the η variants are opt-in)
DEFAULT_VARIANTS = ["nf/thesis", "nf/floors", "nf/rlshape", "gan/thesis", "gan/rlshape"]
SIGMAS = [0.0, 0.05, 0.1, 0.2, 0.4]


def task_config(task: str):
    """``recipes/config/env/<task>.yaml``: the recipe's γ and demo episodes for the task."""
    from omegaconf import OmegaConf

    path = Path(__file__).resolve().parents[1] / "recipes" / "config" / "env" / f"{task}.yaml"
    if not path.exists():
        raise SystemExit(f"unknown task {task!r}: no {path}")
    return OmegaConf.load(path)


def shape(phi, demos: TensorDict, sigmas: list[float], seed: int = 1) -> dict:
    obs, act = demos["observation"], demos["action"]
    gen = torch.Generator().manual_seed(seed)
    out = {}
    for sigma in sigmas:
        a = (act + sigma * torch.randn(act.shape, generator=gen)).clamp(-1, 1).requires_grad_(True)
        value = phi(TensorDict({"observation": obs, "action": a}, [obs.shape[0]]))["potential"]
        (grad,) = torch.autograd.grad(value.sum(), a)
        norm = grad.norm(dim=-1)
        back = act - a.detach()
        moved = back.norm(dim=-1) > 1e-6
        cos = (grad * back).sum(-1) / (norm * back.norm(dim=-1) + 1e-9)
        out[str(sigma)] = {
            "phi": round(value.mean().item(), 3),
            "grad": round(norm.median().item(), 3),
            "flat": round((norm < 1e-6).float().mean().item(), 3),
            "cos": round(cos[moved].mean().item(), 3) if moved.any() else None,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="peg2d")
    parser.add_argument("--quality", default="suboptimal")
    parser.add_argument("--episodes", type=int, default=None,
                        help="demo episodes (default: the task's env config demo_episodes)")
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, choices=list(VARIANTS))
    parser.add_argument("--gamma", type=float, default=None,
                        help="discount for the automatic k (default: the task's env config)")
    parser.add_argument("--exploration-noise", type=float, default=0.2)
    parser.add_argument("--out", default="benchmarks/results/potential_shape")
    parser.add_argument("--seeds", type=int, default=None,
                        help="check the default NF and GAN's Φ ordering on seeds 0..N-1 instead")
    parser.add_argument("--kinds", nargs="+", default=["nf", "gan"], choices=["nf", "gan"])
    parser.add_argument("--flow-transforms", type=int, default=None,
                        help="with --seeds: MAF bijectors per flow (default: FlowPotential's, "
                             "2, as the recipes' potential.flow_transforms)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env_cfg = task_config(args.task)
    episodes = args.episodes if args.episodes is not None else int(env_cfg.demo_episodes)
    demos = expert_demos(args.task, episodes, quality=args.quality, seed=0)
    if args.seeds is not None:
        return seed_sweep(args, demos)
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    gamma = args.gamma if args.gamma is not None else float(env_cfg.gamma)
    results = {"task": args.task, "quality": args.quality, "pairs": demos.shape[0], "episodes": episodes, "gamma": gamma,
               "sigmas": SIGMAS, "variants": {}}
    for name in args.variants:
        cls, kwargs, fit_kwargs = VARIANTS[name]
        torch.manual_seed(0)
        start = time.time()
        phi = EnsemblePotential.fit_members(lambda: cls(obs_dim, act_dim, **kwargs), demos,
                                            num_members=2, progress=False, **fit_kwargs)
        fit_s = time.time() - start
        # the k that potential.scale=auto would choose (k·Δ = 0.2/(1−γ)); Φ–σ² at any other
        # k is this curve times k, so one fit per η gives the whole (k, η) picture
        # (auto_scale warns, and keeps k = 1, where Φ does not fall at the noise)
        k = auto_scale(phi, demos, exploration_noise=args.exploration_noise, gamma=gamma)
        phi.scale = 1.0
        results["variants"][name] = {"fit_s": round(fit_s, 1), "auto_k": round(k, 3),
                                     "curve": shape(phi, demos, SIGMAS)}
        print(name, json.dumps(results["variants"][name]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"{args.task}_{args.quality}"
    stem.with_suffix(".json").write_text(json.dumps(results, indent=2))
    plot(results, stem.with_suffix(".png"))


KINDS = {"nf": FlowPotential, "gan": GANPotential}
ORDER_SIGMAS = [0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0]


def action_box(task: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The task env's action bounds (the box the recipes clamp actions to)."""
    from rlshape.data.datasets import env_bounds
    from rlshape.envs import make_env

    env = make_env(task)
    bounds = env_bounds(env)
    env.close()
    return bounds["action_low"].float(), bounds["action_high"].float()


def order_one(kind: str, seed: int, demos: TensorDict, low, high, **kwargs) -> dict:
    """Fit the default potential of ``kind`` (``kwargs`` to its constructor) on
    ``seed``; its three means and Φ–σ curve."""
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    torch.manual_seed(seed)
    phi = KINDS[kind](obs_dim, act_dim, **kwargs)
    start = time.time()
    phi.fit(demos, progress=False, seed=seed, action_low=low, action_high=high)
    fit_s = time.time() - start
    order = potential_ordering(phi, demos, noise=0.2, action_low=low, action_high=high,
                               seed=1000 + seed)
    obs, act = demos["observation"].float(), demos["action"].float()
    gen = torch.Generator().manual_seed(seed)
    eps = torch.randn(act.shape, generator=gen)
    with torch.no_grad():
        curve = [float(phi.potential(obs, torch.maximum(torch.minimum(act + s * eps, high), low),
                                     scale=None).mean()) for s in ORDER_SIGMAS]
    return {"kind": kind, "seed": seed, **{k: round(v, 4) if isinstance(v, float) else v
                                           for k, v in order.as_dict().items()},
            "fit_s": round(fit_s, 1), "curve": [round(c, 4) for c in curve]}


def seed_sweep(args, demos: TensorDict) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"{args.task}_{args.quality}_seeds"
    path = stem.with_suffix(".json")
    results = json.loads(path.read_text()) if path.exists() else {
        "task": args.task, "quality": args.quality, "pairs": demos.shape[0],
        "episodes": int(demos["episode"].max()) + 1 if "episode" in demos.keys() else None,
        "noise": 0.2, "sigmas": ORDER_SIGMAS, "flow_transforms": args.flow_transforms,
        "rows": []}
    if results.get("flow_transforms") != args.flow_transforms:
        raise SystemExit(f"{path} holds flows with flow_transforms="
                         f"{results.get('flow_transforms')}, not {args.flow_transforms}: "
                         "choose another --out")
    done = {(r["kind"], r["seed"]) for r in results["rows"]}
    low, high = action_box(args.task)
    for kind in args.kinds:
        for seed in range(args.seeds):
            if (kind, seed) in done:
                continue
            extra = ({"num_transforms": args.flow_transforms}
                     if kind == "nf" and args.flow_transforms is not None else {})
            row = order_one(kind, seed, demos, low, high, **extra)
            print(json.dumps({k: v for k, v in row.items() if k != "curve"}), flush=True)
            results["rows"].append(row)
            results["rows"].sort(key=lambda r: (r["kind"], r["seed"]))
            path.write_text(json.dumps(results, indent=1))  # after every fit: resumable
    with open(stem.with_suffix(".csv"), "w") as fh:
        fh.write("kind,seed,demo,noisy,random,ordered,fit_s\n")
        for r in results["rows"]:
            fh.write(f"{r['kind']},{r['seed']},{r['demo']},{r['noisy']},{r['random']},"
                     f"{r['ordered']},{r['fit_s']}\n")
    for kind in sorted({r["kind"] for r in results["rows"]}):
        rows = [r for r in results["rows"] if r["kind"] == kind]
        print(f"{kind}: ordered on {sum(r['ordered'] for r in rows)} of {len(rows)} seeds; "
              f"fit {min(r['fit_s'] for r in rows)}–{max(r['fit_s'] for r in rows)} s")
    plot_seeds(results, stem.with_suffix(".png"))


def plot_seeds(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = sorted({r["kind"] for r in results["rows"]})
    fig, axes = plt.subplots(2, len(kinds), figsize=(5.5 * len(kinds), 7), squeeze=False)
    for col, kind in enumerate(kinds):
        rows = [r for r in results["rows"] if r["kind"] == kind]
        ax = axes[0, col]
        for i, (key, label) in enumerate((("demo", "demo pairs"), ("noisy", "a + N(0, 0.2²)"),
                                          ("random", "uniform a"))):
            ax.scatter([r["seed"] + 0.2 * (i - 1) for r in rows], [r[key] for r in rows],
                       label=label, s=18)
        bad = [r["seed"] for r in rows if not r["ordered"]]
        ax.set_title(f"{kind.upper()}: ordered on {len(rows) - len(bad)}/{len(rows)} seeds"
                     + (f" (not: {bad})" if bad else ""))
        ax.set_xlabel("seed")
        ax.set_ylabel("mean Φ (k = 1)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax = axes[1, col]
        for r in rows:
            ax.plot(results["sigmas"], r["curve"], marker=".", lw=1, alpha=0.7)
        ax.axvline(0.2, color="grey", ls=":", lw=1)
        ax.set_xlabel("action noise σ (raw units, clamped to the box)")
        ax.set_ylabel("mean Φ (k = 1), one line per seed")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Default potentials' order on {results['task']} ({results['quality']}, "
                 f"{results['pairs']} pairs)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for name, res in results["variants"].items():
        curve = res["curve"]
        xs = [float(s) for s in curve]
        for ax, key in zip(axes, ("phi", "grad", "flat")):
            ax.plot(xs, [curve[s][key] for s in curve], marker="o", label=name)
    for ax, label in zip(axes, ("mean Φ (k=1)", "median ‖∇ₐΦ‖", "fraction with ∇ₐΦ = 0")):
        ax.set_xlabel("action noise σ (raw units)")
        ax.set_ylabel(label)
        ax.axvline(0.2, color="grey", ls=":", lw=1)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Φ around the demos: {results['task']} ({results['quality']}, "
                 f"{results['pairs']} pairs); dotted: exploration noise")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
