"""One-off probe: does ``torch.compile`` speed up the critic's forward + backward?

    OMP_NUM_THREADS=1 python benchmarks/ad_hoc/compile_critic.py [--no-layer-norm]

The critic of a default PickAndPlace update, as the fused TD3 path runs it: two stacked
copies, 256 rows of 29 inputs (obs 25 + act 4), three hidden layers of 256 with (or
without) LayerNorm, row-major ``baddbmm`` layers, the gradients of an MSE loss with
respect to every parameter. Times eager against inductor-compiled code, interleaved over
six rounds of 300 calls, and prints the medians, the compile time and the largest relative
difference between the two gradients. Standalone: it builds its own tensors and does not
import rlshape.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch


def ms_per_call(fn, inputs: list, warm: int) -> float:
    """Milliseconds per ``fn(i, inputs[i])`` over ``inputs``, after ``warm`` untimed calls."""
    for i, item in enumerate(inputs[:warm]):
        fn(i, item)
    start = time.perf_counter()
    for i, item in enumerate(inputs):
        fn(i, item)
    return (time.perf_counter() - start) / len(inputs) * 1e3


def interleaved(timers: dict, rounds: int) -> str:
    """Each of ``timers`` (name → a function returning ms) once per round, in turn, for
    ``rounds`` rounds; their medians and rounds as one line."""
    times: dict[str, list[float]] = {name: [] for name in timers}
    for _ in range(rounds):
        for name, timer in timers.items():
            times[name].append(timer())
    return "; ".join(f"{name} median {statistics.median(t):.2f} ms {[round(x, 2) for x in t]}"
                     for name, t in times.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-layer-norm", action="store_true", help="plain Linear → ReLU layers")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--calls", type=int, default=300)
    args = parser.parse_args()
    torch.manual_seed(0)
    copies, rows, inputs, width = 2, 256, 29, 256
    layer_norm = not args.no_layer_norm
    weights = [torch.randn(copies, inputs, width) * 0.1] + [torch.randn(copies, width, width) * 0.06
                                                            for _ in range(2)] + [torch.randn(copies, width, 1) * 0.06]
    biases = [torch.zeros(copies, 1, width) for _ in range(3)] + [torch.zeros(copies, 1, 1)]
    gains = [torch.ones(copies, 1, width) for _ in range(3)]
    shifts = [torch.zeros(copies, 1, width) for _ in range(3)]
    params = weights + biases + (gains + shifts if layer_norm else [])
    for p in params:
        p.requires_grad_(True)
    x, y = torch.randn(copies, rows, inputs), torch.randn(copies, rows, 1)

    def step(x: torch.Tensor, y: torch.Tensor) -> tuple:
        h = x
        for i in range(3):
            h = torch.baddbmm(biases[i], h, weights[i])
            if layer_norm:
                h = torch.addcmul(shifts[i], torch.nn.functional.layer_norm(h, (width,)), gains[i])
            h = torch.relu(h)
        q = torch.baddbmm(biases[3], h, weights[3])
        return torch.autograd.grad(((q - y) ** 2).mean(), params)

    def ms(f) -> float:
        return ms_per_call(lambda i, xy: f(*xy), [(x, y)] * args.calls, warm=20)

    start = time.perf_counter()
    compiled = torch.compile(step)
    compiled(x, y)
    compile_s = time.perf_counter() - start
    diff = max(float((a - b).abs().max() / (a.abs().max() + 1e-12))
               for a, b in zip(step(x, y), compiled(x, y)))
    line = interleaved({"eager": lambda: ms(step), "compiled": lambda: ms(compiled)}, args.rounds)
    print(f"threads {torch.get_num_threads()}, layer norm {layer_norm}: {line}; compile "
          f"{compile_s:.1f} s, largest relative gradient difference {diff:.1e}")


if __name__ == "__main__":
    main()
