"""One-off probe: the default TD3 value step (critic loss and its backward) of a recipe
run, eager against ``torch.compile``.

    OMP_NUM_THREADS=1 python benchmarks/ad_hoc/compile_update.py [-- <recipe overrides>]

It builds the recipe's run as ``update_parts.py`` does (``run_profile.compose``:
PickAndPlace's defaults, sub-optimal demos), trains it for ``--steps`` env steps so that
its replay holds transitions, then times ``loss.value_loss(batch)`` plus its backward
pass on the same replay batches, eager and with the loss compiled by inductor
(``torch.compile``), interleaved over ``--rounds`` rounds. Then it times whole updates
through the stepper's own ``step`` (value step, Adam, and every ``policy_delay``
updates the actor step, Adam and the target update) eager, with the value loss compiled,
and with the actor objective compiled too. It prints dynamo's graph and graph-break counts with the first
break reasons, the compile time and the medians. Timing only: the run's own settings are
unchanged (its parameters do move with the timed updates).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import run_profile  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from compile_critic import interleaved, ms_per_call  # noqa: E402
from update_parts import run_arguments, trained_run  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    argv, extra = run_profile.split_overrides(argv)
    parser = run_arguments(__doc__)
    parser.add_argument("--batches", type=int, default=60, help="replay batches per round")
    args = parser.parse_args(argv)
    import torch._dynamo as dynamo

    _, run = trained_run(args.env, args.steps, extra, "compile_update_")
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
        def run_step(i, batch):
            fn(batch).backward()
        return run_step

    eager_step, compiled_step = step(value), step(compiled)
    start = time.perf_counter()
    compiled_step(0, batches[0])
    compiled_step(1, batches[1])
    compile_s = time.perf_counter() - start

    def ms_per_batch(fn, warm: int = 5) -> float:
        return ms_per_call(fn, batches, warm)

    line = interleaved({"eager": lambda: ms_per_batch(eager_step),
                        "compiled": lambda: ms_per_batch(compiled_step)}, args.rounds)
    print(f"value loss + backward: {line}; compile {compile_s:.1f} s")

    # whole updates through the stepper's own step, with its loss's value_loss and its
    # actor objective swapped for compiled versions (the stepper reads nothing else of them)
    stepper = run.trainer.optimization_stepper
    eager_loss, eager_actor = stepper.loss, stepper.actor_objective
    compiled_loss = SimpleNamespace(value_loss=lambda batch: (compiled(batch), {}))
    compiled_actor_loss = torch.compile(lambda states: eager_actor(states)[0])

    def compiled_actor(states):
        return compiled_actor_loss(states), {}

    def updates(loss_part, actor_part):
        def run_update(i, batch):
            stepper.loss, stepper.actor_objective = loss_part, actor_part
            stepper.step(run.trainer, batch)
        return run_update

    delay = int(stepper.policy_delay)
    for i, batch in enumerate(batches[:2 * delay]):  # compile the actor step
        updates(compiled_loss, compiled_actor)(i, batch)
    variants = {"eager": updates(eager_loss, eager_actor),
                "value compiled": updates(compiled_loss, eager_actor),
                "value and actor compiled": updates(compiled_loss, compiled_actor)}
    print("whole update: " + interleaved(
        {name: lambda fn=fn: ms_per_batch(fn, warm=0) for name, fn in variants.items()},
        args.rounds))
    stepper.loss, stepper.actor_objective = eager_loss, eager_actor


if __name__ == "__main__":
    main()
