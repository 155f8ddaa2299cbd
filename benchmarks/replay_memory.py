"""Resident memory of a full 1M-transition PickAndPlace replay buffer with cached Φ.

The recipes' replay path (:class:`rlshape.data.ShapingReplay`, capacity 1e6, Φ(s,a)
of every transition cached at insertion by the default frozen NF ensemble, K=2; the
potential's size does not enter the buffer's memory) is filled with real Fetch PickAndPlace transitions: one
batch is collected from ``make_env("fetch-pick-place")`` with a TorchRL
``Collector`` (random actions), so the stored keys and dtypes are exactly the
recipe's (observation 25, action 4, reward, done/terminated/truncated,
is_success, step_count, the collector's trajectory ids, and the cached
``"potential"``), then that batch is inserted again and again through
``ShapingReplay.extend`` until the buffer holds 1,000,000 transitions.

Reported: the process's resident set size (``/proc/self/status`` VmRSS) before the
buffer exists and once it is full, the peak (VmHWM), and the bytes held by the
storage's tensors (per transition too).

Run:  OMP_NUM_THREADS=1 python benchmarks/replay_memory.py [--capacity 1000000]
Writes benchmarks/results/replay_memory/results.json and README-ready results.md.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings
from pathlib import Path

import torch

OUT = Path(__file__).resolve().parent / "results" / "replay_memory"


def proc_status(field: str) -> int:
    """A ``/proc/self/status`` field in bytes (Linux)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise KeyError(field)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--chunk", type=int, default=10_000, help="transitions per extend")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    from torchrl.collectors import Collector

    from rlshape.data import ShapingReplay
    from rlshape.envs import make_env
    from rlshape.models import make_potential

    env = make_env("fetch-pick-place")
    collector = Collector(env, None, frames_per_batch=400, total_frames=400)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    potential = make_potential("nf", obs_dim, act_dim, ensemble=2)
    potential.fit(data.select("observation", "action"), epochs=2, progress=False)
    reps = -(-args.chunk // data.shape[0])
    chunk = torch.cat([data] * reps, 0)[: args.chunk].contiguous()

    rss_before = proc_status("VmRSS")
    replay = ShapingReplay(args.capacity, 256, gamma=0.95, potential=potential)
    start, inserted = time.perf_counter(), 0
    while inserted < args.capacity:
        part = chunk[: min(args.chunk, args.capacity - inserted)]
        replay.extend(part)
        inserted += part.shape[0]
    fill_s = time.perf_counter() - start
    replay.sample_critic()  # the buffer works when full
    rss_full = proc_status("VmRSS")
    storage = replay.buffer.storage._storage
    nbytes = sum(t.numel() * t.element_size() for t in storage.values(True, True))
    keys = {"/".join(k) if isinstance(k, tuple) else k: [list(v.shape[1:]), str(v.dtype)]
            for k, v in storage.items(True, True)}
    result = {
        "command": "OMP_NUM_THREADS=" + str(torch.get_num_threads()) + " python benchmarks/"
                   + Path(__file__).name + " " + " ".join(sys.argv[1:]),
        "machine": {"platform": platform.platform(), "torch": torch.__version__},
        "transitions": len(replay),
        "stored_keys": keys,
        "storage_bytes": nbytes,
        "bytes_per_transition": nbytes / len(replay),
        "rss_before_buffer_bytes": rss_before,
        "rss_full_bytes": rss_full,
        "rss_growth_bytes": rss_full - rss_before,
        "peak_rss_bytes": proc_status("VmHWM"),
        "fill_seconds": fill_s,
        "target_bytes": 1 << 30,
        "meets_target": rss_full - rss_before <= (1 << 30),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(result, indent=2))
    mib = 1 << 20
    md = (f"# Replay memory: {len(replay):,} PickAndPlace transitions with cached Φ\n\n"
          f"Command: `{result['command']}`\n\n"
          f"| quantity | value |\n|---|---:|\n"
          f"| storage tensors | {nbytes / mib:.0f} MiB ({result['bytes_per_transition']:.0f} B/transition) |\n"
          f"| RSS before the buffer | {rss_before / mib:.0f} MiB |\n"
          f"| RSS with the full buffer | {rss_full / mib:.0f} MiB |\n"
          f"| growth (the buffer) | {(rss_full - rss_before) / mib:.0f} MiB (target ≤ 1024 MiB) |\n"
          f"| peak RSS of the process | {result['peak_rss_bytes'] / mib:.0f} MiB |\n"
          f"| fill time (Φ cached for every transition) | {fill_s:.0f} s |\n\n"
          "Stored keys: " + ", ".join(f"`{k}` {s} {d.removeprefix('torch.')}"
                                      for k, (s, d) in keys.items()) + "\n")
    (args.out / "results.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
