"""Small hand-checkable modules shared by the tests."""
from __future__ import annotations

import hashlib
import importlib.util
import json
import sys
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn


class LinearPotentialNet(nn.Module):
    """Φ(s, a) = w · [s, a] (+ c), frozen."""

    def __init__(self, w, c: float = 0.0) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.as_tensor(w, dtype=torch.float32), requires_grad=False)
        self.c = nn.Parameter(torch.tensor(float(c)), requires_grad=False)

    def forward(self, observation, action):
        return (torch.cat([observation, action], -1) * self.w).sum(-1, keepdim=True) + self.c


def linear_potential(w, c: float = 0.0) -> TensorDictModule:
    return TensorDictModule(LinearPotentialNet(w, c), ["observation", "action"], ["potential"])


class ZeroCritic(nn.Module):
    """Q̃ ≡ 0 with trainable parameters (weights and bias start at zero)."""

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.lin = nn.Linear(obs_dim + act_dim, 1)
        nn.init.zeros_(self.lin.weight)
        nn.init.zeros_(self.lin.bias)

    def forward(self, observation, action):
        return self.lin(torch.cat([observation, action], -1))


class ScaledActor(nn.Module):
    """π(s) = tanh(m·s) with a trainable m (m starts at ``m0``)."""

    def __init__(self, m0: float = 0.5) -> None:
        super().__init__()
        self.m = nn.Parameter(torch.tensor(m0))

    def forward(self, observation):
        return torch.tanh(self.m * observation)


def zero_critic(obs_dim: int = 2, act_dim: int = 2) -> TensorDictModule:
    return TensorDictModule(ZeroCritic(obs_dim, act_dim), ["observation", "action"],
                            ["state_action_value"])


def scaled_actor(m0: float = 0.5) -> TensorDictModule:
    return TensorDictModule(ScaledActor(m0), ["observation"], ["action"])


def transitions(n: int = 6, seed: int = 0, obs_dim: int = 2, act_dim: int = 2) -> TensorDict:
    """Random transitions; row 1 terminated, row 2 truncated (done, not terminated)."""
    g = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    truncated = torch.zeros(n, 1, dtype=torch.bool)
    terminated[1] = True
    truncated[2] = True
    return TensorDict(
        {
            "observation": torch.rand(n, obs_dim, generator=g) * 2 - 1,
            "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
            "next": {
                "observation": torch.rand(n, obs_dim, generator=g) * 2 - 1,
                "reward": -(torch.rand(n, 1, generator=g) < 0.7).float(),
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            },
        },
        [n],
    )


BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str):
    """Import ``benchmarks/<name>.py``, e.g. ``"report"`` or ``"ad_hoc/probe_table"``
    (benchmarks/ is not a package); the module is kept under its file's stem."""
    stem = Path(name).stem
    if stem in sys.modules:
        return sys.modules[stem]
    spec = importlib.util.spec_from_file_location(stem, BENCH / f"{name}.py")
    module = sys.modules[stem] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def point_latest_at(checkpoints: Path, step: int) -> str:
    """Make ``checkpoints/latest.json`` name the checkpoint at ``step`` env steps, with
    its checksum as :func:`rlshape.trainers.checkpoint.save_checkpoint` records it (a
    run stopped right after that checkpoint); returns the checkpoint's name."""
    name = f"step_{step:09d}"
    digest = hashlib.sha256((checkpoints / name / "checksums.json").read_bytes()).hexdigest()
    (checkpoints / "latest.json").write_text(json.dumps(
        {"name": name, "step": step, "checksums_sha256": digest}))
    return name
