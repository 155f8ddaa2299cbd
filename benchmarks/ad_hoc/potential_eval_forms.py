"""One-off probe: what the frozen potential's cached stacked weights save.

    OMP_NUM_THREADS=1 python benchmarks/ad_hoc/potential_eval_forms.py [--out results.json]

The default shaped run evaluates Φ, an ensemble of two frozen flows (2 MAF transforms of
[64, 64], fitted here on PickAndPlace's demos for 2 epochs: the weights' values do not
matter for timing), at every update and every acting step. rlshape evaluates it through
``rlshape.potentials.fused``: the members' masked weights stacked into ``[K, in, out]``
tensors once, kept, and rebuilt only when a member's tensors change (a check on their
version counters per call). This probe times, interleaved over five rounds, the unscaled
``[K, N, 1]`` potentials at N = 10 rows (the acting batch: 10 envs) and N = 384 rows
(256 RL states + 128 demo states, the actor step), forward, and forward + backward to the
action as the actor's objective needs, in four forms:

* ``cached``: today's path (stacked weights kept, version check per call);
* ``rebuilt``: the same evaluation with the stacked tensors built anew at every call
  (no cache; only the tensor work: the structural checks and zuko's slope constant,
  which a cache-free design would read once, are done once here);
* ``member_wise``: each member evaluated from its own weights (``F.linear`` on the
  masked weights, the same MAF arithmetic), no stacking and no cache;
* ``zuko``: each member through zuko's own ``flow().log_prob`` (the unfused path).

It prints the median microseconds per call and each form's ratio to ``cached``, and the
largest difference of each form's Φ from ``cached``.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import torch
import torch.nn.functional as F

from rlshape.envs import expert_demos
from rlshape.potentials import EnsemblePotential, FlowPotential
from rlshape.potentials.flow import _zuko_slope
from rlshape.potentials.fused import FusedPotential, fused_raw
from rlshape.potentials.stacked import run_frozen_layers, stack_frozen_layers

#: zuko's MonotonicAffineTransform slope, read once (it is a signature default)
INV_LOG_SLOPE = 1 / abs(math.log(_zuko_slope()))


def stacked_form(members: list[FlowPotential]) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """``(loc, 1/scale, form)``: what :class:`FusedPotential` keeps, built from the
    members' tensors now (``FlowPotential.stack_frozen`` without its structural checks)."""
    norms = [m.normalizer for m in members]
    loc = torch.stack([torch.cat([n.obs_loc, n.act_loc], -1) for n in norms]).unsqueeze(1)
    inv_scale = 1 / torch.stack([torch.cat([n.obs_scale, n.act_scale], -1)
                                 for n in norms]).unsqueeze(1)
    transforms = []
    for i in range(len(members[0].flow.transform.transforms)):
        layers = stack_frozen_layers([m.flow.transform.transforms[i].hyper for m in members])
        w, b = layers[-1]  # the MADE interleaves (shift_j, a_j): make them two halves
        d = w.shape[-1] // 2
        order = torch.cat([torch.arange(0, 2 * d, 2), torch.arange(1, 2 * d, 2)])
        layers[-1] = (w[..., order].contiguous(), b[..., order].contiguous())
        transforms.append(layers)
    form = {"transforms": transforms, "inv_log_slope": INV_LOG_SLOPE,
            "log_offset": torch.stack([m.log_offset for m in members]).view(-1, 1)}
    return loc, inv_scale, form


def member_wise(member: FlowPotential, x: torch.Tensor) -> torch.Tensor:
    """Φ/k of one frozen flow at the normalised ``x [N, D]`` from its own weights."""
    inv_log_slope = INV_LOG_SLOPE
    z, d, log_scales = x, x.shape[-1], None
    for transform in member.flow.transform.transforms:
        h = z
        for layer in transform.hyper:
            if isinstance(layer, torch.nn.Linear):
                mask = getattr(layer, "mask", None)
                h = F.linear(h, layer.weight if mask is None else layer.weight * mask, layer.bias)
            else:
                h = layer(h)
        shift, a = h[..., 0::2], h[..., 1::2]  # the MADE interleaves (shift_j, a_j)
        log_scale = a / a.abs().mul(inv_log_slope).add_(1)
        z = torch.addcmul(shift, z, log_scale.exp())
        log_scales = log_scale if log_scales is None else log_scales + log_scale
    log_p = torch.addcmul(log_scales, z, z, value=-0.5).sum(-1) - 0.5 * d * math.log(2 * math.pi)
    return torch.logaddexp(log_p, member.log_offset).unsqueeze(-1)


def us_per_call(fn, calls: int) -> float:
    for _ in range(20):
        fn()
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=300)
    parser.add_argument("--out", default=None, help="write the medians as JSON here")
    args = parser.parse_args()
    torch.manual_seed(0)
    demos = expert_demos("fetch-pick-place", 5)
    od, ad = demos["observation"].shape[-1], demos["action"].shape[-1]
    ensemble = EnsemblePotential([FlowPotential(od, ad) for _ in range(2)])
    ensemble.fit(demos, epochs=2, progress=False)
    ensemble.requires_grad_(False).eval()
    members = list(ensemble.members)
    assert FusedPotential.build(members) is not None, "the default members should be fusable"

    clip = members[0].normalizer.clip

    def rebuilt(o, a):
        loc, inv_scale, form = stacked_form(members)
        x = ((torch.cat([o, a], -1) - loc) * inv_scale).clamp_(-clip, clip)
        return members[0].stacked_raw(form, x, run_frozen_layers)

    forms = {
        "cached": lambda o, a: fused_raw(ensemble, members, o, a),
        "rebuilt": rebuilt,
        "member_wise": lambda o, a: torch.stack([member_wise(m, m.normalizer(o, a)) for m in members]),
        "zuko": lambda o, a: torch.stack([m._raw(m.normalizer(o, a)) for m in members]),
    }
    result: dict = {"command": "python benchmarks/ad_hoc/potential_eval_forms.py",
                    "torch_threads": torch.get_num_threads(), "cases": {}}
    for rows in (10, 384):
        obs, act = torch.randn(rows, od), torch.randn(rows, ad)
        ref = forms["cached"](obs, act)
        diffs = {k: float((f(obs, act) - ref).abs().max()) for k, f in forms.items()}
        for mode in ("forward", "forward+backward"):
            def call(f, mode=mode):
                if mode == "forward":
                    return lambda: f(obs, act)
                return lambda: f(obs, act.clone().requires_grad_()).sum().backward()
            times: dict = {k: [] for k in forms}
            for _ in range(args.rounds):
                for k, f in forms.items():
                    times[k].append(us_per_call(call(f), args.calls))
            med = {k: statistics.median(v) for k, v in times.items()}
            case = f"{rows} rows, {mode}"
            result["cases"][case] = {k: {"us": round(v, 1), "x_cached": round(v / med["cached"], 2),
                                         "max_abs_diff": diffs[k]} for k, v in med.items()}
            print(case + ": " + ", ".join(f"{k} {v:.0f} us ({v / med['cached']:.2f}x)"
                                          for k, v in med.items()))
    print("largest |Φ/k − cached|:", {k: v for k, v in diffs.items()})
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(result, fh, indent=1)


if __name__ == "__main__":
    main()
