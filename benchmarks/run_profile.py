"""Where a recipe run's wall time goes, and how far it is from the machine's floor.

Runs a slice of a real ``recipes/td3_shaping.py`` run in-process (the recipe's own
config and builder; default: 16k env steps of Fetch PickAndPlace with sub-optimal
demos) and splits its wall time, exclusively (a nested call's time is not counted
twice), into:

* ``env step``: the training env's ``_step`` (physics, reward, TorchRL wrapping);
* ``env transforms``: TorchRL's transforms around that env (their own time);
* ``policy``: the acting policy's forward in the collector (the actor, or with the BC
  reference the two actors, the twin critics and Φ at both candidate actions);
* ``exploration noise``: TorchRL's Gaussian and ε-random action modules after it;
* ``replay extend``: storing collected batches, Φ(s, a) cached at insertion included;
* ``replay sample``: drawing the critic batches;
* ``updates``: the TD3 steps (losses, backward, optimisers, target updates);
* ``evaluation``: the deterministic evaluation episodes (their env and policy);
* ``other``: the rest (collector bookkeeping, hooks, logging).

Beside that it prints a floor: the raw ``gymnasium`` env's time for the same number of
steps (random actions; the task's simulator package's own code, e.g. Fetch with
gymnasium-robotics' own observations, ``fast_obs=False``) plus the updates' matmul
FLOPs (``torch.utils.flop_counter`` on one update) at the GEMM rate on the critic's
layer shape. Both rates are measured during the run, in equal chunks just before each
evaluation (on a separate env of the same task, with its own random streams, so the
run itself is unchanged), so that the run and its floor see the same machine: on a
shared host the speed drifts by tens of percent within minutes, and a floor taken once
after the run could divide a slow run by a fast floor, or the reverse. The chunks'
time is left out of the run's wall time; each chunk's rates are in the JSON
(``floor.chunks``). Where rlshape's env differs from the package's own (Fetch: its
joint-address cache), the chunks also time the gymnasium env inside rlshape's env, and
the JSON gives the ratio against that floor too (``wall_over_floor_rlshape_env``). The
run's wall time excludes the demo and potential fits and the BC pre-training at the
Trainer's setup (reported beside it as ``bc_pretraining_s``).

    python benchmarks/run_profile.py                       # PickAndPlace, 16k steps
    python benchmarks/run_profile.py --env reach2d --steps 4000 -- td3.proposal=none
Writes benchmarks/results/run_profile/<env or --name>.{json,png} (or --out). One thread, like
the recipes' ``threads=auto``; report the machine's load with the numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import torch
from torchrl.modules import AdditiveGaussianModule, EGreedyModule

ROOT = Path(__file__).resolve().parents[1]


class ExclusiveTimers:
    """Wall time per name, a nested timed call's time taken out of its caller's."""

    #: names whose nested timed calls are counted as their own time
    ABSORB = ("evaluation", "bc pretraining")

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list] = []

    def wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            # evaluation and BC pre-training keep what runs inside them (their policy
            # calls, env steps): BC's is left out of the slice, as a whole
            outer = next((frame[0] for frame in self._stack if frame[0] in self.ABSORB), None)
            label = outer or name
            start = time.perf_counter()
            self._stack.append([label, 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                _, children = self._stack.pop()
                self.seconds[label] += elapsed - children
                self.calls[name] += 1
                if self._stack:
                    self._stack[-1][1] += elapsed
        return timed


def compose(env: str, steps: int, extra: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from rlshape.config import rename_overrides

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base="1.3"):
        return hydra_compose("td3_shaping", overrides=[
            f"env={env}", f"env.total_frames={steps}", "progress=false",
            "logger.backends=csv", "overwrite=true", *rename_overrides(extra)])


def innermost_env(env: Any) -> Any:
    """The TorchRL env under ``env``'s transforms (``env`` itself when it has none)."""
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


def raw_gym_env(env: Any) -> Any | None:
    """The gymnasium env under a TorchRL env's wrappers (one copy of a vector env),
    or ``None`` where there is none."""
    raw = getattr(innermost_env(env), "_env", None)
    raw = getattr(raw, "envs", [raw])[0]  # gymnasium's SyncVectorEnv holds its copies
    return raw if raw is not None and hasattr(raw, "step") else None


#: keyword arguments of a task's env that run its simulator package's own code
STOCK_ENV_KWARGS = {"fetch-pick-place": {"fast_obs": False}}


def layer_operands(width: int, rows: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The critic's layer product's operands, ``[width, width]`` and ``[width, rows]``,
    drawn from a private generator (the run's torch random stream is not read)."""
    g = torch.Generator().manual_seed(0)
    return torch.randn(width, width, generator=g), torch.randn(width, rows, generator=g)


def matmul_rate(a: torch.Tensor, b: torch.Tensor, seconds: float) -> float:
    """FLOP/s of ``a @ b``, repeated for ``seconds`` after five warm-up products."""
    for _ in range(5):
        a @ b
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        n += 1
    return 2.0 * a.shape[0] * a.shape[1] * b.shape[1] * n / (time.perf_counter() - t0)


class FloorProbe:
    """The floor's two rates, measured in chunks spread over the run.

    Each :meth:`chunk` steps ``env_steps`` random actions of ``env`` (a raw env of the
    probe's own, not the run's; also of ``own``, rlshape's env of the task, where it
    differs) and times the critic's layer product
    ``[width, width] @ [width, rows]`` for ``gemm_s`` seconds, on operands drawn
    once from a private generator (the run's torch random stream is not read).
    :attr:`spent` is the seconds the chunks took.
    """

    def __init__(self, env: Any, env_steps: int, width: int, rows: int,
                 gemm_s: float = 0.25, own: Any | None = None) -> None:
        self.env, self.env_steps, self.gemm_s = env, int(env_steps), float(gemm_s)
        self.raw = raw_gym_env(env)
        self.own = None if own is None else raw_gym_env(own)
        self.a, self.b = layer_operands(width, rows)
        self.chunks: list[dict] = []
        self.spent = 0.0
        self._td = None
        for raw in (self.raw, self.own):
            if raw is not None:
                raw.reset(seed=0)
                raw.action_space.seed(0)

    @property
    def name(self) -> str:
        if self.raw is not None:
            return type(self.raw.unwrapped).__name__
        return f"{type(innermost_env(self.env)).__name__} (no gymnasium env inside)"

    def _step_raw(self, raw: Any) -> float:
        start = time.perf_counter()
        for _ in range(self.env_steps):
            _, _, terminated, truncated, _ = raw.step(raw.action_space.sample())
            if terminated or truncated:
                raw.reset()
        return time.perf_counter() - start

    def chunk(self) -> None:
        start = time.perf_counter()
        own_s = None if self.own is None else self._step_raw(self.own)
        env_start = time.perf_counter()
        if self.raw is not None:
            self._step_raw(self.raw)
        else:  # no gymnasium env inside: the TorchRL env itself, random actions
            with torch.random.fork_rng():  # its random actions: not from the run's stream
                torch.manual_seed(len(self.chunks))
                td = self.env.reset() if self._td is None else self._td
                for _ in range(self.env_steps):
                    td = self.env.rand_step(td)
                    td = self.env.reset() if bool(td["next", "done"].any()) else td["next"]
            self._td = td
        env_s = time.perf_counter() - env_start
        gemm = matmul_rate(self.a, self.b, self.gemm_s)
        self.chunks.append({"env_steps": self.env_steps, "env_s": env_s, "gemm_gflops": gemm / 1e9,
                            **({} if own_s is None else {"rlshape_env_s": own_s})})
        self.spent += time.perf_counter() - start

    def raw_env_seconds(self, steps: int, key: str = "env_s") -> float:
        """The raw env's seconds for ``steps`` steps at the chunks' mean rate
        (``key="rlshape_env_s"``: the gymnasium env inside rlshape's env)."""
        measured = sum(c["env_steps"] for c in self.chunks)
        return steps * sum(c[key] for c in self.chunks) / measured

    def gemm_rate(self) -> float:
        """FLOP/s of the layer product: the mean over the chunks."""
        return 1e9 * sum(c["gemm_gflops"] for c in self.chunks) / len(self.chunks)


def make_probe(cfg: Any, steps: int) -> FloorProbe:
    """A :class:`FloorProbe` on a fresh single env of ``cfg``'s task, its chunks sized
    so that they add up to ``steps`` env steps over the run's evaluations. One env,
    also where the run steps ``env.num_envs`` copies together: the floor is the
    physics of every step, not what batching saves."""
    from rlshape.envs import make_env

    evaluations = steps // int(cfg.env.eval_every) + 1  # at 0, every, 2·every, …, the end
    if steps % int(cfg.env.eval_every):
        evaluations += 1
    kwargs, stock = dict(cfg.env.kwargs), STOCK_ENV_KWARGS.get(cfg.env.name)
    with torch.random.fork_rng():  # building the env reads nothing of the run's stream
        env = make_env(cfg.env.name, **kwargs, **(stock or {}))
        own = None if stock is None else make_env(cfg.env.name, **kwargs)
    return FloorProbe(env, -(-steps // evaluations), int(max(cfg.td3.hidden)),
                      int(cfg.td3.batch_size), own=own)


def update_flops(run, batch) -> float:
    """Mean matmul FLOPs (forward and backward) of an update on ``batch``: counted over
    ``policy_delay`` more updates, so the actor's update is in its share, after the
    timed slice (the run is over, so the extra updates change nothing measured)."""
    from torch.utils.flop_counter import FlopCounterMode

    stepper = run.trainer.optimization_stepper
    n = int(getattr(stepper, "policy_delay", 1))
    with FlopCounterMode(display=False) as counter:
        for _ in range(n):
            stepper.step(run.trainer, batch)
    return float(counter.get_total_flops()) / n


def split_overrides(argv: list[str] | None) -> tuple[list[str], list[str]]:
    """``(script arguments, recipe overrides)``: the overrides follow a ``--``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--" not in argv:
        return argv, []
    return argv[:argv.index("--")], argv[argv.index("--") + 1:]


def main(argv: list[str] | None = None) -> dict:
    argv, extra = split_overrides(argv)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="fetch-pick-place")
    parser.add_argument("--quality", default="suboptimal")
    parser.add_argument("--steps", type=int, default=16000)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "run_profile"))
    parser.add_argument("--name", default=None, help="output file stem (default: the env)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    from rlshape.trainers import make_shaping_trainer

    cfg = compose(args.env, args.steps, [f"demos.quality={args.quality}", *extra])
    run = make_shaping_trainer(cfg, tempfile.mkdtemp(prefix="run_profile_"))
    timers = ExclusiveTimers()
    env = run.env
    base = innermost_env(env)
    base._step = timers.wrap("env step", base._step)
    if base is not env:  # TorchRL's transforms around the base env (their own time)
        env._step = timers.wrap("env transforms", env._step)
    policy = run.policy
    policy.forward = timers.wrap("policy", policy.forward)
    for module in run.trainer.collector.policy.modules():  # TorchRL's noise modules
        if isinstance(module, (AdditiveGaussianModule, EGreedyModule)):
            module.forward = timers.wrap("exploration noise", module.forward)
    if run.bc is not None:  # BC pre-training runs at the Trainer's setup: not in the slice
        run.bc.pretrain = timers.wrap("bc pretraining", run.bc.pretrain)
    run.replay.extend = timers.wrap("replay extend", run.replay.extend)
    run.replay.sample_critic = timers.wrap("replay sample", run.replay.sample_critic)
    stepper = run.trainer.optimization_stepper
    stepper.step = timers.wrap("updates", stepper.step)
    evaluate = timers.wrap("evaluation", run.evaluation.evaluate)
    probe = make_probe(cfg, args.steps)

    def probe_then_evaluate(*a, **k):  # a floor chunk before each evaluation
        probe.chunk()
        return evaluate(*a, **k)

    run.evaluation.evaluate = probe_then_evaluate
    start = time.perf_counter()
    summary = run.train()
    wall = time.perf_counter() - start - probe.spent
    parts, calls = dict(timers.seconds), dict(timers.calls)
    bc_s = parts.pop("bc pretraining", 0.0)
    wall -= bc_s
    parts["other"] = wall - sum(parts.values())
    updates = int(summary["updates"])
    batch = run.replay.sample_critic()
    if int(batch.shape[0]) != probe.b.shape[1]:
        raise RuntimeError(f"the critic batch has {batch.shape[0]} rows, the GEMM probe "
                           f"timed {probe.b.shape[1]} (td3.batch_size)")
    flops = update_flops(run, batch)
    rate, raw_s, raw_name = probe.gemm_rate(), probe.raw_env_seconds(args.steps), probe.name
    own_s = None if probe.own is None else probe.raw_env_seconds(args.steps, "rlshape_env_s")
    floor = raw_s + updates * flops / rate
    result = {
        "command": "python benchmarks/run_profile.py " + " ".join(argv)
                   + (" -- " + " ".join(extra) if extra else ""),
        "env": args.env, "quality": args.quality, "steps": args.steps, "updates": updates,
        "overrides": extra, "wall_s": round(wall, 1), "bc_pretraining_s": round(bc_s, 1),
        "parts_s": {k: round(v, 1) for k, v in sorted(parts.items(), key=lambda kv: -kv[1])},
        "calls": calls,
        "floor": {"raw_env": raw_name, "raw_env_s": round(raw_s, 1),
                  "update_gflop": round(flops / 1e9, 3), "gemm_gflops": round(rate / 1e9, 2),
                  "updates_s": round(updates * flops / rate, 1), "total_s": round(floor, 1),
                  "chunks": [{k: round(v, 3) for k, v in c.items()} for c in probe.chunks],
                  "probe_s": round(probe.spent, 1)},
        "wall_over_floor": round(wall / floor, 2),
        **({} if own_s is None else {
            "raw_env_rlshape_s": round(own_s, 1),
            "wall_over_floor_rlshape_env": round(wall / (floor - raw_s + own_s), 2)}),
        "final_eval_success": summary["final_eval_success"],
        "load_average": os.getloadavg()[0], "torch_threads": torch.get_num_threads(),
    }
    print(json.dumps(result, indent=1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / (args.name or args.env)
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1))
    plot(result, stem.with_suffix(".png"))
    return result


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = result["parts_s"]
    fig, ax = plt.subplots(figsize=(8, 3.2))
    left = 0.0
    for name, seconds in parts.items():
        ax.barh(["run"], [seconds], left=left, label=f"{name} {seconds:.0f} s")
        left += seconds
    floor = result["floor"]
    ax.barh(["floor"], [floor["raw_env_s"]], label=f"raw env {floor['raw_env_s']:.0f} s")
    ax.barh(["floor"], [floor["updates_s"]], left=floor["raw_env_s"],
            label=f"update FLOPs at GEMM rate {floor['updates_s']:.0f} s")
    ax.set_xlabel("seconds")
    ax.set_title(f"{result['env']} ({result['quality']}), {result['steps']} env steps: "
                 f"wall {result['wall_s']:.0f} s = {result['wall_over_floor']}× the floor "
                 f"(load {result['load_average']:.1f})", fontsize=9)
    ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.25))
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


if __name__ == "__main__":
    main()
