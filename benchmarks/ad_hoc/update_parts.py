"""Where one TD3 update of a recipe run goes, phase by phase, against each phase's
matmul FLOPs at the GEMM rate (the floor ``benchmarks/run_profile.py`` uses for the
updates).

    python benchmarks/ad_hoc/update_parts.py --out <folder>             # PickAndPlace
    python benchmarks/ad_hoc/update_parts.py --out <folder> -- method=td3

It builds the recipe's run (``run_profile.compose``: the defaults, sub-optimal demos),
trains it for ``--steps`` env steps so that its replay holds transitions, then repeats
the stepper's update by hand, timing each phase: the critic loss (split into the
networks' layers, Φ and the rest), its backward pass and Adam step, the actor's
states, loss, backward and Adam step (every ``policy_delay`` updates, as in training)
and the target update. Each phase's matmul FLOPs are counted once
(``torch.utils.flop_counter``) and divided by the GEMM rate on the critic's layer
shape ``[width, width] @ [width, rows]``, timed between the rounds. A phase's time over
its floor says how far it is from the machine's matmul speed. Medians over
``--rounds`` rounds of ``--updates`` updates; writes ``update_parts.json`` (or
``--name``) under ``--out``. One torch thread.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import run_profile  # noqa: E402

#: the phases in update order; "critic loss" is split into its three parts
PHASES = ["critic loss: networks", "critic loss: potential", "critic loss: rest",
          "critic backward", "critic adam", "actor states", "actor loss", "actor backward",
          "actor adam", "target update"]


class Update:
    """The stepper's TD3 update, by hand, with each phase timed (``seconds``) and,
    with ``count=True``, its matmul FLOPs counted (``flops``)."""

    def __init__(self, run) -> None:
        self.trainer, self.stepper = run.trainer, run.trainer.optimization_stepper
        self.loss = self.stepper.loss
        self.seconds: dict[str, float] = defaultdict(float)
        self.flops: dict[str, float] = defaultdict(float)
        self.timers = run_profile.ExclusiveTimers()
        self._inside_critic, self._counting = False, False
        plan = self.loss.fused_plan() if hasattr(self.loss, "fused_plan") else None
        if plan is None:
            raise SystemExit("update_parts.py times the fused TD3 update (an MLP actor and "
                             "critic, TD3 or TD3 + shaping)")
        mlp = type(plan[1])  # the critic's layers and the actor's (ActorPlan runs MLPPlans)
        mlp.__call__ = self._in_critic("networks", mlp.__call__)
        if hasattr(self.loss, "_potential_at"):
            self.loss._potential_at = self._in_critic("potential", self.loss._potential_at)

    def _in_critic(self, name: str, fn):
        """``fn`` timed under ``name`` inside the critic loss (and, while FLOPs are
        counted, Φ's FLOPs counted apart); untouched elsewhere."""
        timed = self.timers.wrap(name, fn)

        def call(*args, **kwargs):
            if not self._inside_critic:
                return fn(*args, **kwargs)
            if self._counting and name == "potential":
                with FlopCounterMode(display=False) as counter:  # the outer one counts too
                    out = fn(*args, **kwargs)
                self.flops["critic loss: potential"] += counter.get_total_flops()
                return out
            return timed(*args, **kwargs)
        return call

    def _phase(self, name: str, fn, count: bool):
        if count:
            with FlopCounterMode(display=False) as counter:
                out = fn()
            self.flops[name] += counter.get_total_flops()
            return out
        start = time.perf_counter()
        out = fn()
        self.seconds[name] += time.perf_counter() - start
        return out

    def step(self, batch, count: bool = False) -> None:
        st, optim = self.stepper, self.stepper.optimizers
        self.timers.seconds.clear()
        self._inside_critic, self._counting = True, count
        start = time.perf_counter()
        if count:
            phi = self.flops["critic loss: potential"]
            with FlopCounterMode(display=False) as counter:
                loss_q, _ = self.loss.value_loss(batch)
            phi = self.flops["critic loss: potential"] - phi
            self.flops["critic loss: networks"] += counter.get_total_flops() - phi
        else:
            loss_q, _ = self.loss.value_loss(batch)
            total = time.perf_counter() - start
            parts = self.timers.seconds
            self.seconds["critic loss: networks"] += parts.get("networks", 0.0)
            self.seconds["critic loss: potential"] += parts.get("potential", 0.0)
            self.seconds["critic loss: rest"] += total - sum(parts.values())
        self._inside_critic = self._counting = False
        self._phase("critic backward", lambda: (optim["qvalue"].zero_grad(), loss_q.backward()), count)
        self._phase("critic adam", optim["qvalue"].step, count)
        st.num_updates += 1
        if st.num_updates % st.policy_delay:
            return
        states = self._phase("actor states", lambda: st.actor_states(batch), count)
        loss_a, _ = self._phase("actor loss", lambda: st.actor_objective(states), count)
        self._phase("actor backward", lambda: (optim["actor"].zero_grad(), loss_a.backward()), count)
        self._phase("actor adam", optim["actor"].step, count)
        if st.target_updater is not None:
            self._phase("target update", st.target_updater.step, count)


def run_arguments(doc: str) -> argparse.ArgumentParser:
    """The options every update probe takes: the task and the env steps trained first."""
    parser = argparse.ArgumentParser(description=doc.split("\n")[0])
    parser.add_argument("--env", default="fetch-pick-place")
    parser.add_argument("--steps", type=int, default=800, help="env steps trained first")
    parser.add_argument("--rounds", type=int, default=5)
    return parser


def trained_run(env: str, steps: int, extra: list[str], prefix: str):
    """``(cfg, run)``: the recipe's run of ``env`` (its defaults, sub-optimal demos, the
    ``extra`` overrides) trained for ``steps`` env steps in a scratch folder, one torch
    thread."""
    torch.set_num_threads(1)
    from rlshape.trainers import make_shaping_trainer

    cfg = run_profile.compose(env, steps, ["demos.quality=suboptimal", *extra])
    run = make_shaping_trainer(cfg, tempfile.mkdtemp(prefix=prefix))
    run.train()
    return cfg, run


def main(argv: list[str] | None = None) -> dict:
    argv, extra = run_profile.split_overrides(argv)
    parser = run_arguments(__doc__)
    parser.add_argument("--updates", type=int, default=100, help="updates per round")
    parser.add_argument("--out", required=True)
    parser.add_argument("--name", default="update_parts")
    args = parser.parse_args(argv)
    cfg, run = trained_run(args.env, args.steps, extra, "update_parts_")
    update = Update(run)
    batches = [run.replay.sample_critic() for _ in range(args.updates)]
    operands = run_profile.layer_operands(int(max(cfg.td3.hidden)), int(cfg.td3.batch_size))
    delay = int(update.stepper.policy_delay)
    for batch in batches[:delay]:  # FLOPs of one actor cycle, per update
        update.step(batch, count=True)
    flops = {k: v / delay for k, v in update.flops.items()}
    for batch in batches[:10]:  # warm-up
        update.step(batch)
    rounds, rates = [], []
    for _ in range(args.rounds):
        rates.append(run_profile.matmul_rate(*operands, seconds=0.5))
        update.seconds.clear()
        start = time.perf_counter()
        for batch in batches:
            update.step(batch)
        wall = (time.perf_counter() - start) / len(batches)
        rounds.append({"update_ms": 1e3 * wall,
                       **{k: 1e3 * update.seconds[k] / len(batches) for k in PHASES}})
    rate = statistics.median(rates)
    median = {k: statistics.median(r[k] for r in rounds) for k in ["update_ms", *PHASES]}
    phases = {}
    for k in PHASES:
        floor = 1e3 * flops.get(k, 0.0) / rate
        phases[k] = {"ms": round(median[k], 3), "gflop": round(flops.get(k, 0.0) / 1e9, 4),
                     "floor_ms": round(floor, 3)}
    critic_floor = 1e3 * sum(flops.get(k, 0.0) for k in PHASES[:3]) / rate
    total_floor = 1e3 * sum(flops.values()) / rate
    result = {
        "command": "python benchmarks/ad_hoc/update_parts.py " + " ".join(argv)
                   + (" -- " + " ".join(extra) if extra else ""),
        "env": args.env, "overrides": extra, "updates_per_round": args.updates,
        "rounds": args.rounds, "gemm_gflops": round(rate / 1e9, 2),
        "update_ms": round(median["update_ms"], 3), "update_floor_ms": round(total_floor, 3),
        "update_over_floor": round(median["update_ms"] / total_floor, 2),
        "critic_loss_ms": round(sum(median[k] for k in PHASES[:3]), 3),
        "critic_loss_floor_ms": round(critic_floor, 3),
        "phases": phases, "per_round": [{k: round(v, 3) for k, v in r.items()} for r in rounds],
        "load_average": os.getloadavg()[0],
    }
    print(f"GEMM {result['gemm_gflops']} GFLOP/s; update {result['update_ms']:.2f} ms, floor "
          f"{total_floor:.2f} ms ({result['update_over_floor']}x); critic loss "
          f"{result['critic_loss_ms']:.2f} ms against {critic_floor:.2f} ms of its matmuls")
    for k, p in phases.items():
        ratio = f"{p['ms'] / p['floor_ms']:.2f}x" if p["floor_ms"] > 0.01 else ""
        print(f"  {k:24s} {p['ms']:6.2f} ms  floor {p['floor_ms']:6.2f} ms  {ratio}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
