"""Updates/s of TD3 and SAC with and without shaping, against stock TorchRL.

In one process, on the same fixed random batches (batch 256; with a potential the
actor also sees 128 demo states, §4.4.2), for each observation size (PickAndPlace
obs 25 / act 4 and peg obs 6 / act 4) and the recipes' networks (3×256 actor and
twin critics, policy delay 2, soft update after each actor update):

* TD3: ``torchrl_td3`` (stock ``TD3Loss`` as ``sota-implementations/td3`` writes
  the update: the reference), ``plain_td3`` (hand-written PyTorch), ``rlshape_td3``
  (``FusedTD3Loss``, no potential), ``rlshape_nf1`` / ``rlshape_nf2``
  (``PotentialShapingLoss`` + the default ``FlowPotential``, K=1 / K=2 members of 2
  MAF transforms [64, 64]), ``rlshape_nf2_t4`` (the same with 4 transforms, the
  default before 2), ``rlshape_gan2`` (``GANPotential``, K=2); Φ(s,a) cached
  at insertion as the recipes do. ``appendix_a_td3_nf2``: K=2 flows of 4 × [256, 256]
  (Appendix A, the ``*_thesis`` presets, the default before [64, 64]). Ablations: ``ablation_td3_unfused``
  (``fused=False``: TorchRL's code with make_adam), ``ablation_td3_stock_adam``
  (fused loss, default Adam) and ``ablation_td3_nf2_no_demo_states`` (the default
  shaped update with the actor on the 256 RL states only: what the 128 demo states
  cost), ``ablation_td3_nf2_stock_step`` (the same loss stepped exactly as the stock
  reference, ``torch.optim.Adam`` and TorchRL's ``SoftUpdate``: only the loss differs); opt-in ``optin_td3_nf2_distilled``: the NF K=2
  ensemble distilled into a [256, 256] MLP (``DistilledPotential``, never a default);
  opt-in ``optin_td3_nf2_bf16`` / ``optin_td3_gan2_bf16`` (and ``optin_sac_nf2_bf16``):
  the same potentials with ``compute_dtype=torch.bfloat16`` (Φ's matmuls in bf16);
* SAC: the same list with ``SACLoss`` (``sota-implementations/sac`` update for the
  reference; ``FusedSACLoss`` for rlshape without a potential) and
  ``ablation_sac_unfused`` (TorchRL's vmap, make_adam).

Also measured, interleaved with the variants so the machine's load hits all alike:
the fp32 GEMM rate (``[384, 256] @ [256, 256]``, the update's dominant shape) and,
per variant, the matmul FLOPs of one update counted by
``torch.utils.flop_counter.FlopCounterMode`` (every forward and backward matmul;
elementwise work is not counted), hence the achieved FLOP rate as a fraction of
the GEMM rate. An "update" is one critic step (TD3: plus half an actor step; SAC:
critic, actor and temperature steps).

Run (the committed results; one thread, like the recipes on a shared machine):
    OMP_NUM_THREADS=1 python benchmarks/update_throughput.py
Writes benchmarks/results/update_throughput/{results.json, results.md, updates_per_s.png}.
"""
from __future__ import annotations

import argparse
import copy
import functools
import json
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

sys.path.insert(0, str(Path(__file__).parent))
from _update_variants import (  # noqa: E402
    PlainSAC, PlainTD3, RlshapeSAC, RlshapeTD3, ShapedStockStepTD3, TorchRLSAC, TorchRLTD3,
    fake_batch,
)
from rlshape.data import add_potential  # noqa: E402
from rlshape.models import make_potential  # noqa: E402

OUT = Path(__file__).parent / "results" / "update_throughput"
SIZES = [(25, 4), (6, 4)]
GEMM_SHAPE = (384, 256, 256)


def gemm_rate(seconds: float = 0.5, dtype: torch.dtype = torch.float32) -> float:
    """Measured GEMM FLOP/s (fp32 unless ``dtype``) for the update's dominant shape."""
    m, k, n = GEMM_SHAPE
    a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    out = torch.empty(m, n, dtype=dtype)
    for _ in range(5):
        torch.mm(a, b, out=out)
    count, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for _ in range(20):
            torch.mm(a, b, out=out)
        count += 20
    return 2 * m * k * n * count / elapsed


POTENTIALS = {  # name: (kind, ensemble size, make_potential keywords)
    "nf1": ("nf", 1, {}), "nf2": ("nf", 2, {}), "gan2": ("gan", 2, {}),
    # nf2_t4: the default flows with Appendix A's 4 bijectors (the default before 2)
    "nf2_t4": ("nf", 2, {"num_transforms": 4}),
    "nf2_appendix_a": ("nf", 2, {"hidden_features": (256, 256), "num_transforms": 4}),
}


class Potentials:
    """The potentials the variants use, each fitted on first use (so ``--variants``
    builds only what it times)."""

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.demos = fake_batch(512, obs_dim, act_dim, seed=1)
        self.demo_states = self.demos[:128].select("observation")
        self._fitted: dict = {}

    def __getitem__(self, name: str):
        if name not in self._fitted:
            kind, k, kw = POTENTIALS[name]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pot = make_potential(kind, self.obs_dim, self.act_dim, ensemble=k, **kw)
                pot.fit(self.demos, epochs=2, progress=False)  # weights do not matter for speed
            self._fitted[name] = pot
        return self._fitted[name]


def distill(teacher, obs_dim: int, act_dim: int):
    """The opt-in DistilledPotential of the NF K=2 ensemble (speed only here)."""
    from rlshape.potentials import DistilledPotential

    demos = fake_batch(512, obs_dim, act_dim, seed=1)
    return DistilledPotential.distill(teacher, demos, samples=3000, epochs=2)


def bf16(potential):
    """A copy of ``potential`` whose fused evaluation runs its matmuls in bf16 (opt-in
    ``compute_dtype``, never a default)."""
    low = copy.deepcopy(potential)
    low.compute_dtype = torch.bfloat16
    return low


def variants(obs_dim: int, act_dim: int, algos: list[str], keep: list[str] | None = None) -> dict:
    """``{name: variant}`` for ``algos``; with ``keep``, only those names and the stock
    TorchRL references (unknown names: ``SystemExit`` listing the known ones)."""
    batch = fake_batch(256, obs_dim, act_dim)
    pots = Potentials(obs_dim, act_dim)
    demo_states = pots.demo_states

    def shaped(cls, potential):  # Φ(s, a) cached at insertion, as the recipes do
        return lambda: cls(obs_dim, act_dim, add_potential(potential(), batch.clone()),
                           potential=potential(), demo_states=demo_states)

    once = functools.cache  # a derived potential (bf16 copy, distilled): built at first use

    builders: dict = {}
    if "td3" in algos:
        builders["torchrl_td3"] = lambda: TorchRLTD3(obs_dim, act_dim, batch)
        builders["plain_td3"] = lambda: PlainTD3(obs_dim, act_dim, batch)
        builders["rlshape_td3"] = lambda: RlshapeTD3(obs_dim, act_dim, batch)
        for k in POTENTIALS:
            name = "appendix_a_td3_nf2" if k == "nf2_appendix_a" else f"rlshape_td3_{k}"
            builders[name] = shaped(RlshapeTD3, lambda k=k: pots[k])
        for k in ("nf2", "gan2"):  # opt-in: the frozen potential's matmuls in bf16
            builders[f"optin_td3_{k}_bf16"] = shaped(RlshapeTD3, once(lambda k=k: bf16(pots[k])))
        builders["optin_td3_nf2_distilled"] = shaped(
            RlshapeTD3, once(lambda: distill(pots["nf2"], obs_dim, act_dim)))
        builders["ablation_td3_unfused"] = lambda: RlshapeTD3(obs_dim, act_dim, batch, fused=False)
        builders["ablation_td3_stock_adam"] = lambda: RlshapeTD3(obs_dim, act_dim, batch,
                                                                 fused_adam=False)
        builders["ablation_td3_nf2_no_demo_states"] = lambda: RlshapeTD3(  # RL states only
            obs_dim, act_dim, add_potential(pots["nf2"], batch.clone()), potential=pots["nf2"])
        builders["ablation_td3_nf2_stock_step"] = lambda: ShapedStockStepTD3(
            obs_dim, act_dim, add_potential(pots["nf2"], batch.clone()), potential=pots["nf2"])
        builders["ablation_td3_nf2_unfused"] = lambda: RlshapeTD3(
            obs_dim, act_dim, add_potential(pots["nf2"], batch.clone()), potential=pots["nf2"],
            demo_states=demo_states, fused=False)
    if "sac" in algos:
        builders["torchrl_sac"] = lambda: TorchRLSAC(obs_dim, act_dim, batch)
        builders["plain_sac"] = lambda: PlainSAC(obs_dim, act_dim, batch)
        builders["rlshape_sac"] = lambda: RlshapeSAC(obs_dim, act_dim, batch)
        for k in POTENTIALS:
            if k != "nf2_appendix_a":
                builders[f"rlshape_sac_{k}"] = shaped(RlshapeSAC, lambda k=k: pots[k])
        builders["optin_sac_nf2_bf16"] = shaped(RlshapeSAC, once(lambda: bf16(pots["nf2"])))
        builders["ablation_sac_unfused"] = lambda: RlshapeSAC(obs_dim, act_dim, batch, fused=False)
    if keep:  # the named variants, and the stock references they are divided by
        unknown = sorted(set(keep) - set(builders))
        if unknown:
            raise SystemExit(f"--variants: unknown {unknown}; known: {sorted(builders)}")
        builders = {k: b for k, b in builders.items() if k in keep or k.startswith("torchrl_")}
    return {k: b() for k, b in builders.items()}


class MatmulFlops(TorchDispatchMode):
    """Counts the FLOPs of every matmul-like op dispatched (forward and backward),
    with ``torch.utils.flop_counter``'s formulas (its ``FlopCounterMode`` trips on
    TensorDict modules, hence this small mode)."""

    def __init__(self) -> None:
        super().__init__()
        self.total = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        packet = getattr(func, "overloadpacket", None)
        if packet in flop_registry:
            shapes = torch.utils._pytree.tree_map(
                lambda x: x.shape if isinstance(x, torch.Tensor) else x, (args, kwargs, out))
            self.total += flop_registry[packet](*shapes[0], **shapes[1], out_val=shapes[2])
        return out


def flops_per_update(variant, updates: int = 2) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with MatmulFlops() as counter:
            for _ in range(updates):
                variant.step()
    return counter.total / updates


def measure(variant, seconds: float) -> float:
    count, start = 0, time.perf_counter()
    while True:
        for _ in range(2):
            variant.step()
        count += 2
        elapsed = time.perf_counter() - start
        if elapsed > seconds:
            return count / elapsed


def run_size(obs_dim: int, act_dim: int, algos: list[str], seconds: float, rounds: int,
             keep: list[str] | None = None) -> dict:
    vs = variants(obs_dim, act_dim, algos, keep)
    for v in vs.values():  # warm-up (lazy init, allocator)
        for _ in range(4):
            v.step()
    flops = {k: flops_per_update(v) for k, v in vs.items()}
    rates: dict[str, list[float]] = {k: [] for k in vs}
    gemm: list[float] = []
    for _ in range(rounds):  # interleaved so load changes hit every variant alike
        for k, v in vs.items():
            gemm.append(gemm_rate(0.3))
            rates[k].append(measure(v, seconds / rounds))
        gemm.append(gemm_rate(0.3))
    gemm_mean = sum(gemm) / len(gemm)
    gemm_bf16 = [gemm_rate(0.3, torch.bfloat16) for _ in range(3)]  # for the opt-in bf16 rows
    rows = {}
    for k, r in rates.items():
        ups = sum(r) / len(r)
        algo = "td3" if "td3" in k else "sac"
        ref_rounds = rates[f"torchrl_{algo}"]
        ref = sum(ref_rounds) / rounds
        per_round = [a / b for a, b in zip(r, ref_rounds)]  # round i against round i
        rows[k] = {"updates_per_s": ups, "rounds": r, "ratio_vs_torchrl": ups / ref,
                   "ratio_rounds": per_round, "ratio_median": statistics.median(per_round),
                   "ratio_min": min(per_round), "ratio_max": max(per_round),
                   "gflop_per_update": flops[k] / 1e9,
                   "achieved_gflop_s": ups * flops[k] / 1e9,
                   "fraction_of_gemm": ups * flops[k] / gemm_mean}
    return {"obs_dim": obs_dim, "act_dim": act_dim, "gemm_gflop_s": gemm_mean / 1e9,
            "gemm_gflop_s_samples": [g / 1e9 for g in gemm],
            "gemm_bf16_gflop_s": sum(gemm_bf16) / len(gemm_bf16) / 1e9, "variants": rows}


def markdown(result: dict) -> str:
    lines = [f"# Update throughput\n\nCommand: `{result['command']}`  \n"
             f"Machine: {result['machine']}\n"]
    for size in result["sizes"]:
        lines.append(f"\n## obs {size['obs_dim']} / act {size['act_dim']}: measured fp32 GEMM "
                     f"{size['gemm_gflop_s']:.1f} GFLOP/s (min {min(size['gemm_gflop_s_samples']):.1f}, "
                     f"max {max(size['gemm_gflop_s_samples']):.1f})\n")
        lines.append("| variant | updates/s | × stock TorchRL (same algo) | per round: median "
                     "(min–max) | GFLOP/update | achieved GFLOP/s | % of GEMM rate |")
        lines.append("|---|---:|---:|---:|---:|---:|---:|")
        for k, row in size["variants"].items():
            spread = (f"{row['ratio_median']:.2f} ({row['ratio_min']:.2f}–{row['ratio_max']:.2f})"
                      if "ratio_median" in row else "–")
            lines.append(f"| {k} | {row['updates_per_s']:.1f} | {row['ratio_vs_torchrl']:.2f} | "
                         f"{spread} | "
                         f"{row['gflop_per_update']:.3f} | {row['achieved_gflop_s']:.1f} | "
                         f"{100 * row['fraction_of_gemm']:.0f} % |")
        if "gemm_bf16_gflop_s" in size:
            lines.append(f"\nbf16 GEMM on the same shape: {size['gemm_bf16_gflop_s']:.1f} GFLOP/s. "
                         "The `*_bf16` rows (opt-in `compute_dtype`) run Φ's matmuls in bf16; "
                         "their % is still of the fp32 rate.")
        lines.append(noise_note(size))
        td3 = size["variants"].get("torchrl_td3")
        if td3:
            lines.append("\nShaped TD3 vs *unshaped* stock TorchRL TD3: " + ", ".join(
                f"{k} {row['updates_per_s'] / td3['updates_per_s']:.2f}×"
                for k, row in size["variants"].items()
                if k.startswith(("rlshape_td3_", "optin_td3_", "appendix_a_td3_"))))
    return "\n".join(lines) + "\n"


def noise_note(size: dict) -> str:
    """How far the stock reference's rounds spread: a wide spread means the machine's
    speed drifted during the run, and the ratios need more ``--rounds``."""
    spreads = {k: (max(r["rounds"]) - min(r["rounds"])) / (sum(r["rounds"]) / len(r["rounds"]))
               for k, r in size["variants"].items() if k.startswith("torchrl_")}
    worst = max(spreads.values(), default=0.0)
    note = ("\nThe ratio is of the mean updates/s over the rounds; \"per round\" divides each "
            "round by the stock reference's same round. The stock reference's rounds spread "
            + ", ".join(f"{100 * v:.0f} % ({k})" for k, v in spreads.items()) + " of their mean.")
    rounds = len(next(iter(size["variants"].values()))["rounds"])
    if worst > 0.15 and rounds < 8:
        note += (" **That is wide: this machine's speed drifted during the run; rerun with "
                 "more rounds (e.g. `--rounds 15 --seconds 45` with `--variants`) before "
                 "reading a ratio near 1.0.**")
    elif worst > 0.15:
        note += (f" That is wide (the machine's speed drifted), so read a ratio near 1.0 "
                 f"with its per-round range; over {rounds} rounds the mean is steadier than "
                 "any one round.")
    return note


def plot(result: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = result["sizes"]
    fig, axes = plt.subplots(1, len(sizes), figsize=(6 * len(sizes), 4), squeeze=False)
    for ax, size in zip(axes[0], sizes):
        names = [k for k in size["variants"] if not k.startswith(("ablation", "optin"))]
        rows = [size["variants"][k] for k in names]
        ratios = [row["ratio_vs_torchrl"] for row in rows]
        spread = [[r - row.get("ratio_min", r) for r, row in zip(ratios, rows)],
                  [row.get("ratio_max", r) - r for r, row in zip(ratios, rows)]]
        colors = ["C7" if k.startswith("torchrl") else "C1" if k.startswith("plain") else "C2"
                  for k in names]
        ax.barh(names, ratios, color=colors, xerr=spread, capsize=2,
                error_kw={"lw": 0.8, "ecolor": "0.3"})
        ax.axvline(1.0, color="k", lw=0.8)
        ax.invert_yaxis()
        ax.set_xlabel("updates/s ÷ stock TorchRL; whiskers: per-round range")
        ax.set_title(f"obs {size['obs_dim']} / act {size['act_dim']} "
                     f"(GEMM {size['gemm_gflop_s']:.0f} GFLOP/s)")
    fig.tight_layout()
    fig.savefig(out / "updates_per_s.png", dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # 8 rounds of 1 s: on a 2-core machine whose matmul speed drifts by 2x within
    # seconds, 3 rounds of 2 s (the default before) put the default shaped update at
    # 0.99x in one run and 1.13x in a 15-round run on the same idle machine
    parser.add_argument("--seconds", type=float, default=8.0, help="timed seconds per variant")
    parser.add_argument("--rounds", type=int, default=8, help="interleaved rounds per variant")
    parser.add_argument("--algos", default="td3,sac")
    parser.add_argument("--sizes", default=",".join(f"{o}x{a}" for o, a in SIZES),
                        help="obs x act pairs, e.g. 25x4,6x4")
    parser.add_argument("--variants", default=None,
                        help="comma-separated variants to time (default: all); the stock "
                             "TorchRL references are always timed. With fewer variants, "
                             "more --rounds fit in the same time: on a machine whose speed "
                             "drifts, more rounds give steadier ratios")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    keep = args.variants.split(",") if args.variants else None
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    algos = args.algos.split(",")
    result = {
        "command": "OMP_NUM_THREADS=" + str(torch.get_num_threads()) + " python benchmarks/"
                   + Path(__file__).name + " " + " ".join(sys.argv[1:]),
        "machine": {"torch_threads": torch.get_num_threads(), "platform": platform.platform(),
                    "processor": platform.processor(), "torch": torch.__version__},
        "sizes": [run_size(o, a, algos, args.seconds, args.rounds, keep) for o, a in sizes],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(result, indent=2))
    (args.out / "results.md").write_text(markdown(result))
    plot(result, args.out)
    print(markdown(result))


if __name__ == "__main__":
    main()
