"""One-off probe: the default TD3 value step (critic loss and its backward) of a recipe
run, eager against ``torch.compile``.

    OMP_NUM_THREADS=1 python benchmarks/ad_hoc/compile_update.py [-- <recipe overrides>]

It builds the recipe's run as ``update_parts.py`` does (``run_profile.compose``:
PickAndPlace's defaults, sub-optimal demos), trains it for ``--steps`` env steps so that
its replay holds transitions, then times ``loss.value_loss(batch)`` plus its backward
pass on the same replay batches, eager and with the loss compiled by inductor
(``torch.compile``), interleaved over ``--rounds`` rounds. It prints dynamo's graph and
graph-break counts with the first break reasons, the compile time and the medians. Timing
only: nothing of the run is changed, and no optimiser steps.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import run_profile  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    argv, extra = run_profile.split_overrides(argv)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="fetch-pick-place")
    parser.add_argument("--steps", type=int, default=800, help="env steps trained first")
    parser.add_argument("--batches", type=int, default=60, help="replay batches per round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    import torch._dynamo as dynamo

    from rlshape.trainers import make_shaping_trainer

    cfg = run_profile.compose(args.env, args.steps, ["demos.quality=suboptimal", *extra])
    run = make_shaping_trainer(cfg, tempfile.mkdtemp(prefix="compile_update_"))
    run.train()
    loss = run.trainer.optimization_stepper.loss
    batches = [run.replay.sample_critic() for _ in range(args.batches)]

    def value(batch):
        return loss.value_loss(batch)[0]

    explained = dynamo.explain(value)(batches[0])
    print(f"dynamo: {explained.graph_count} graphs, {explained.graph_break_count} breaks")
    for reason in explained.break_reasons[:4]:
        where = reason.user_stack[-1] if reason.user_stack else None
        print("  break:", str(reason.reason).splitlines()[0][:120],
              f"({Path(where.filename).name}:{where.lineno})" if where else "")
    compiled = torch.compile(value)

    def step(fn):
        def run_step(batch):
            fn(batch).backward()
        return run_step

    eager_step, compiled_step = step(value), step(compiled)
    start = time.perf_counter()
    compiled_step(batches[0])
    compiled_step(batches[1])
    compile_s = time.perf_counter() - start

    def ms_per_batch(fn) -> float:
        for batch in batches[:5]:
            fn(batch)
        start = time.perf_counter()
        for batch in batches:
            fn(batch)
        return (time.perf_counter() - start) / len(batches) * 1e3

    eager_ms, compiled_ms = [], []
    for _ in range(args.rounds):
        eager_ms.append(ms_per_batch(eager_step))
        compiled_ms.append(ms_per_batch(compiled_step))
    print(f"value loss + backward: eager median {statistics.median(eager_ms):.2f} ms "
          f"{[round(t, 2) for t in eager_ms]}, compiled median {statistics.median(compiled_ms):.2f} ms "
          f"{[round(t, 2) for t in compiled_ms]}; compile {compile_s:.1f} s")


if __name__ == "__main__":
    main()
