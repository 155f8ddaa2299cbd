"""Reach-2D potentials, as in the thesis's fig 5.2 and 5.3/5.4.

Fits NF and GAN potentials (K=2, defaults) on 10 optimal Reach-2D episodes and
plots (a) Φ over the state plane for the actions v = (1, 1) and v = (0, 0), and
(b) the Φ–σ² curves of NF potentials with two gradient-penalty weights η, whose
decreasing-region widths are reported.

    python benchmarks/reach2d_potentials.py
Writes benchmarks/results/reach2d_potentials/{heatmaps.png, phi_sigma.png, results.json}.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from rlshape.envs import expert_demos  # noqa: E402
from rlshape.models import make_potential  # noqa: E402
from rlshape.potentials import plot_potential_heatmap, plot_potential_vs_noise, potential_vs_noise  # noqa: E402

OUT = Path(__file__).parent / "results" / "reach2d_potentials"
SIGMAS = [0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0]


def fitted(kind: str, **kwargs):
    torch.manual_seed(0)
    potential = make_potential(kind, 2, 2, ensemble=2, **kwargs)
    start = time.perf_counter()
    potential.fit(demos, progress=False, seed=0)
    return potential, time.perf_counter() - start


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    demos = expert_demos("reach2d", 10)
    results: dict = {"command": "python benchmarks/reach2d_potentials.py " + " ".join(sys.argv[1:]),
                     "fit_time_s": {}, "noise_curve_width": {}}
    fig, axes = plt.subplots(2, 2, figsize=(9, 8))
    for row, kind in enumerate(["nf", "gan"]):
        potential, seconds = fitted(kind)
        results["fit_time_s"][kind] = seconds
        for col, action in enumerate([(1.0, 1.0), (0.0, 0.0)]):
            ax = axes[row, col]
            plot_potential_heatmap(potential, torch.tensor(action), xlim=(-1, 1), ylim=(-1, 1),
                                   resolution=80, demos=demos, ax=ax)
            ax.set_title(f"{kind.upper()} potential, v = {action}")
    fig.tight_layout()
    fig.savefig(OUT / "heatmaps.png", dpi=110)
    plt.close(fig)

    curves = {}
    for eta in (1.0, 30.0):
        potential, seconds = fitted("nf", grad_penalty=eta)
        curve = potential_vs_noise(potential, demos, SIGMAS, num_samples=2048, seed=0)
        curves[f"NF η={eta:g}"] = curve
        results["fit_time_s"][f"nf_eta{eta:g}"] = seconds
        results["noise_curve_width"][f"nf_eta{eta:g}"] = curve.width()
        results[f"phi_sigma_nf_eta{eta:g}"] = {"sigmas": SIGMAS, "mean": [float(v) for v in curve.mean],
                                               "std": [float(v) for v in curve.std]}
    ax = plot_potential_vs_noise(curves)
    ax.figure.tight_layout()
    ax.figure.savefig(OUT / "phi_sigma.png", dpi=110)
    (OUT / "results.json").write_text(json.dumps(results, indent=2, default=float))
    print(json.dumps({k: results[k] for k in ("fit_time_s", "noise_curve_width")}, indent=2,
                     default=float))
