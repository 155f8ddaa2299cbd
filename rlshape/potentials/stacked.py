"""Stacked training of K potentials at once (the batched ensemble fit, §4.4.4).

* :class:`StackedMLP` — K independent copies of an MLP stored as stacked weights
  ``[K, out, in]`` and evaluated with one batched matmul, so an ensemble of K
  members trains in one pass instead of K.
* :class:`StackedTrainer` — owns the stacked parameters during a fit and
  snapshots / restores them for early stopping.
* :func:`stack_frozen_layers` / :func:`run_frozen_layers` — the frozen members'
  layers as detached ``[K, in, out]`` tensors (masks applied once) and their
  evaluation with one ``baddbmm`` per layer: the building blocks of each potential
  kind's stacked evaluation (``stack_frozen`` / ``stacked_raw``, run by
  :mod:`~rlshape.potentials.fused`).
"""
from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import nn, Tensor

__all__ = ["StackedMLP", "StackedTrainer", "run_frozen_layers", "same_config",
           "stack_frozen_layers"]

#: parameter-free activations a frozen stack may hold
ACTIVATIONS = (nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU)


class StackedMLP(nn.Module):
    """K independent MLPs with stacked weights, evaluated as ``x [K, B, in] → [K, B, out]``.

    Built from K ``nn.Sequential`` stacks of ``nn.Linear`` (or zuko ``MaskedLinear``,
    whose ``mask`` buffer is kept) and parameter-free activations; :meth:`write_back`
    copies the trained weights into the original modules. Because the members'
    parameters are disjoint slices and Adam is element-wise, one optimiser over the
    stacked tensors trains the K members exactly as K separate optimisers would.
    """

    def __init__(self, members: Sequence[nn.Sequential]) -> None:
        super().__init__()
        first = members[0]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        self.masks: list[Tensor | None] = []
        self.layers: list[tuple[str, Any]] = []
        for i, layer in enumerate(first):
            if isinstance(layer, nn.Linear):
                w = torch.stack([m[i].weight.detach() for m in members]).clone()
                b = torch.stack([m[i].bias.detach() for m in members]).clone()
                self.weights.append(nn.Parameter(w))
                self.biases.append(nn.Parameter(b))
                self.masks.append(getattr(layer, "mask", None))
                self.layers.append(("linear", len(self.weights) - 1))
            elif not any(True for _ in layer.parameters()):
                self.layers.append(("act", layer))
            else:
                raise TypeError(f"StackedMLP cannot stack layer {layer!r}")

    def forward(self, x: Tensor) -> Tensor:
        for kind, item in self.layers:
            if kind == "act":
                x = item(x)
                continue
            w, mask = self.weights[item], self.masks[item]
            if mask is not None:
                w = w * mask
            x = torch.baddbmm(self.biases[item].unsqueeze(1), x, w.transpose(1, 2))
        return x

    @torch.no_grad()
    def write_back(self, members: Sequence[nn.Sequential]) -> None:
        j = 0
        for i, layer in enumerate(members[0]):
            if isinstance(layer, nn.Linear):
                for k, m in enumerate(members):
                    m[i].weight.copy_(self.weights[j][k])
                    m[i].bias.copy_(self.biases[j][k])
                j += 1


class StackedTrainer:
    """Owns the stacked parameters of K members during :func:`fit_stacked`.

    Subclasses set ``self.params`` (tensors with leading dim K) and implement
    ``step(x [K, B, D], gen) -> dict[str, Tensor[K]]`` (must contain "train_loss"),
    ``val_loss(x [N, D], gen) -> Tensor[K]`` and ``write_back()``.
    """

    params: list[Tensor]

    def snapshot(self) -> list[Tensor]:
        return [p.detach().clone() for p in self.params]

    @torch.no_grad()
    def update_snapshot(self, state: list[Tensor], mask: Tensor) -> None:
        for saved, p in zip(state, self.params):
            m = mask.to(p.device)
            saved[m] = p.detach()[m]

    @torch.no_grad()
    def restore(self, state: list[Tensor]) -> None:
        for saved, p in zip(state, self.params):
            p.copy_(saved)


def same_config(members: Sequence[nn.Module]) -> bool:
    """Whether ``members`` are potentials of one class with one configuration (same
    state-dict shapes and dtypes, same fit hyper-parameters): then they can be
    trained, and evaluated, as one stacked network."""
    first = members[0]
    ref = {k: (v.shape, v.dtype) for k, v in first.state_dict().items()}
    for m in members[1:]:
        if type(m) is not type(first):
            return False
        if {k: (v.shape, v.dtype) for k, v in m.state_dict().items()} != ref:
            return False
        for attr in ("grad_penalty", "gp_target", "n_critic", "betas", "latent_dim", "offset",
                     "negatives", "action_bounds", "floor_margin"):
            if attr in first.__dict__ and getattr(first, attr) != getattr(m, attr, None):
                return False
    return True


def stack_frozen_layers(mlps: Sequence[nn.Sequential],
                        dtype: torch.dtype | None = None) -> list:
    """``[(W [K, in, out], b [K, 1, out]) or activation module, ...]`` of K
    ``nn.Sequential`` stacks with one structure (``MaskedLinear`` masks applied),
    detached and cast to ``dtype`` when given; ``TypeError`` for a layer that is
    neither a biased linear layer nor a known activation."""
    layers: list = []
    for i, layer in enumerate(mlps[0]):
        if isinstance(layer, nn.Linear):
            if layer.bias is None:
                raise TypeError(f"cannot stack {layer!r}: it has no bias")
            ws = []
            for m in mlps:
                w = m[i].weight.detach()
                mask = getattr(m[i], "mask", None)
                ws.append(w * mask if mask is not None else w)
            b = torch.stack([m[i].bias.detach() for m in mlps]).unsqueeze(1)
            w = torch.stack(ws).transpose(1, 2).contiguous()
            layers.append((w.to(dtype), b.to(dtype)) if dtype is not None else (w, b))
        elif isinstance(layer, ACTIVATIONS):
            layers.append(layer)
        else:
            raise TypeError(f"cannot stack {layer!r}")
    return layers


def run_frozen_layers(layers: list, x: Tensor) -> Tensor:
    """``x [K, N, in] → [K, N, out]`` through :func:`stack_frozen_layers`' output."""
    for layer in layers:
        if isinstance(layer, tuple):
            w, b = layer
            x = torch.baddbmm(b, x, w)
        elif isinstance(layer, nn.ReLU):  # in place: baddbmm's output is not saved
            x = torch.relu_(x)
        else:
            x = layer(x)
    return x
