"""Fit-time benchmark of the learned potentials (thesis Appendix A configuration).

Fits ensembles of K = 2 FlowPotential (4 MAF bijectors of [256, 256]) and
GANPotential (critic/generator [256, 256, 256], latent = dim S + dim A) on a
synthetic demo set of 40 episodes × 40 steps with 6-d states and 4-d actions
(smooth point-mass reaches: state = position + velocity, action = PD command +
a gripper channel), with a fixed epoch budget (no early stopping), twice:

* batched: ``EnsemblePotential.fit(..., batched=True)`` — both members in one
  stacked network (batched matmuls);
* sequential: ``batched=False`` — one member after the other.

Writes ``benchmarks/results/potential_fit/results.json`` (timings, the
batched/sequential ratio, final losses, Φ–σ² curves, the command line) and
``potential_fit.png`` (fit times and Φ–σ² curves).

    python benchmarks/potential_fit.py               # full run (~minutes on 2 cores)
    python benchmarks/potential_fit.py --epochs 2    # smoke run
"""
from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from tensordict import TensorDict

from rlshape.potentials import (
    EnsemblePotential,
    FlowPotential,
    GANPotential,
    plot_potential_vs_noise,
    potential_vs_noise,
)

OUT = Path(__file__).resolve().parent / "results" / "potential_fit"
SIGMAS = [0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0]


def synthetic_demos(num_episodes: int = 40, horizon: int = 40, seed: int = 0) -> TensorDict:
    """Smooth 3-D point-mass reaches to the origin: s = (p, v) ∈ R⁶, a = (u, g) ∈ R⁴."""
    gen = torch.Generator().manual_seed(seed)
    p = torch.rand(num_episodes, 3, generator=gen) * 2 - 1
    v = torch.zeros(num_episodes, 3)
    gain = 0.5 + torch.rand(num_episodes, 1, generator=gen)  # per-episode "style"
    obs, act = [], []
    for t in range(horizon):
        u = (-gain * p - 0.8 * v).clamp(-1, 1)
        grip = torch.full((num_episodes, 1), 1.0 if t < horizon // 2 else -1.0)
        obs.append(torch.cat([p, v], -1))
        act.append(torch.cat([u, grip], -1))
        v = 0.9 * v + 0.1 * u
        p = p + 0.1 * v
    obs = torch.stack(obs, 1).reshape(-1, 6)
    act = torch.stack(act, 1).reshape(-1, 4)
    episode = torch.arange(num_episodes).repeat_interleave(horizon)
    return TensorDict({"observation": obs, "action": act, "episode": episode}, [obs.shape[0]])


def make_members(kind: str, k: int, seed: int) -> list:
    torch.manual_seed(seed)
    if kind == "flow":  # Appendix A
        return [FlowPotential(6, 4, num_transforms=4, hidden_features=(256, 256)) for _ in range(k)]
    return [GANPotential(6, 4, hidden_features=(256, 256, 256)) for _ in range(k)]


def time_fit(kind: str, demos: TensorDict, *, batched: bool, epochs: int, k: int, seed: int):
    ens = EnsemblePotential(make_members(kind, k, seed))
    start = time.perf_counter()
    hist = ens.fit(demos, batched=batched, epochs=epochs, batch_size=128, patience=None,
                   progress=False, seed=seed)
    return ens, time.perf_counter() - start, hist


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--epochs", type=int, default=20, help="epochs per fit (fixed budget)")
    parser.add_argument("--members", type=int, default=2, help="ensemble size K")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=1,
                        help="time each fit this many times and keep the fastest (shared machines are noisy)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    demos = synthetic_demos(seed=args.seed)
    n = demos.shape[0]
    n_train = n - round(0.2 * n)
    results: dict = {
        "command": "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "data": {"episodes": 40, "steps": 40, "pairs": n, "obs_dim": 6, "act_dim": 4},
        "budget": {"epochs": args.epochs, "repeats": args.repeats, "timing": "fastest of repeats", "batch_size": 128, "train_pairs": n_train,
                   "steps_per_epoch": {"flow": n_train // 128, "gan": max(5, n_train // 128)},
                   "early_stopping": False, "members": args.members},
        "configs": {"flow": "FlowPotential(6, 4): MAF 4 x [256, 256], eta=1, lr 1e-3",
                    "gan": "GANPotential(6, 4): critic/generator [256]*3, latent 10, n_critic 5, "
                           "eta=1, gp 1, lr 1e-3, betas (0.5, 0.9)"},
    }
    # warm-up (first-call allocations, lazy inits) so neither order is penalised
    for kind in ("flow", "gan"):
        for batched in (True, False):
            time_fit(kind, demos[:256], batched=batched, epochs=1, k=args.members, seed=args.seed)
    curves = {}
    for kind in ("flow", "gan"):
        times_b, times_s = [], []
        for _ in range(args.repeats):  # alternate the two modes so drifts in load hit both
            ens_b, t_b, hist_b = time_fit(kind, demos, batched=True, epochs=args.epochs, k=args.members, seed=args.seed)
            _, t_s, hist_s = time_fit(kind, demos, batched=False, epochs=args.epochs, k=args.members, seed=args.seed)
            times_b.append(round(t_b, 3))
            times_s.append(round(t_s, 3))
        t_b, t_s = min(times_b), min(times_s)
        curve = potential_vs_noise(ens_b, demos, SIGMAS, num_samples=2048, space="normalised")
        curves[f"{kind} K={args.members}"] = curve
        results[kind] = {
            "batched_fit_s": round(t_b, 3),
            "sequential_fit_s": round(t_s, 3),
            "batched_over_sequential": round(t_b / t_s, 3),
            "all_batched_s": times_b,
            "all_sequential_s": times_s,
            "final_val_loss_batched": [h["val_loss"][-1] for h in hist_b["members"]],
            "final_val_loss_sequential": [h["val_loss"][-1] for h in hist_s["members"]],
            "phi_vs_noise_normalised": curve.to_dict(),
            "decreasing_region_half_width_sigma": curve.width(0.5),
        }
        print(f"{kind:4s} K={args.members}: batched {t_b:7.2f} s  sequential {t_s:7.2f} s  "
              f"ratio {t_b / t_s:.2f}  half-width σ {curve.width(0.5):.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    fig = Figure(figsize=(10, 3.8))
    FigureCanvasAgg(fig)
    ax0, ax1 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    kinds = ["flow", "gan"]
    xs = torch.arange(len(kinds), dtype=torch.float32)
    ax0.bar(xs - 0.2, [results[k]["batched_fit_s"] for k in kinds], 0.4, label="batched")
    ax0.bar(xs + 0.2, [results[k]["sequential_fit_s"] for k in kinds], 0.4, label="sequential")
    ax0.set_xticks(xs.tolist(), [f"{k} K={args.members}" for k in kinds])
    ax0.set_ylabel("fit wall time [s]")
    ax0.set_title(f"{args.epochs} epochs, 1600 pairs (6-d s, 4-d a), {results['threads']} thread(s)")
    ax0.legend()
    plot_potential_vs_noise(curves, ax=ax1)
    ax1.set_xlabel("σ² of the perturbation (demo-std units)")
    ax1.set_title("Φ–σ² (unscaled, normalised-space noise)")
    fig.tight_layout()
    fig.savefig(args.out / "potential_fit.png", dpi=110)
    print(f"wrote {args.out / 'results.json'} and {args.out / 'potential_fit.png'}")
    return results


if __name__ == "__main__":
    main()
