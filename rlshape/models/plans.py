"""Plans of the fused update: a network as plain batched tensor steps.

:class:`MLPPlan` reads a ``TensorDictModule`` over a TorchRL ``MLP`` (or an
``nn.Sequential``) of ``Linear`` layers, parameter-free activations and
``LayerNorm`` layers, optionally behind a :class:`~rlshape.models.Standardized`
input normalisation, as steps into the loss's parameter TensorDict, so that all
critic copies run as one ``baddbmm`` per layer; :class:`ActorPlan` chains such
plans and TorchRL's ``TanhModule`` into a deterministic actor. :func:`probe_critic`
checks a plan against the module it was read from; anything a plan cannot read
(``None``) or misreads (probe fails) keeps TorchRL's own code. :class:`PlainParams`
hands a plan the current tensors of a module without a TensorDict lookup per key
(the update and the acting path), and :class:`CopiesOf` some of its stacked copies.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (TensorDictModule, TensorDictModuleBase, TensorDictParams,
                            TensorDictSequential)
from tensordict.utils import NestedKey
from torch import nn, Tensor
from torchrl.modules import MLP, TanhModule

from rlshape._torchrl import mlp_reshapes_output, own_tensor_dicts, tanh_squash
from rlshape.models.networks import Standardized

__all__ = ["MLPPlan", "ActorPlan", "CopiesOf", "PlainParams", "module_names", "probe_critic",
           "tensordict_of"]

#: up to this many rows per call an MLP plan runs row-major (``x·Wᵀ + b``), above it
#: features-first (``W·x + b``, whose weight gradient comes out in the parameter's
#: own layout). Measured on CPU, one thread, 256x256 layer, 2 stacked copies: at 10
#: rows (the acting path of 10 batched envs) row-major took 88 µs against 365 µs, at
#: 40 rows 151 against 166, at 256 rows 910 against 827
ROWS_MAX = 64

_ACTIVATIONS = (nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU, nn.Identity)


def module_names(root: nn.Module) -> dict[int, tuple[str, ...]]:
    """``{id(submodule): its path of names}`` under ``root`` (the key prefix of its tensors)."""
    return {id(m): tuple(n.split(".")) if n else () for n, m in root.named_modules()}


def _flatten(seq: nn.Module) -> list[nn.Module] | None:
    if isinstance(seq, (nn.Linear, nn.LayerNorm)) or isinstance(seq, _ACTIVATIONS):
        return [seq]
    if not isinstance(seq, nn.Sequential):
        return None
    out: list[nn.Module] = []
    for layer in seq:
        sub = _flatten(layer)
        if sub is None:
            return None
        out += sub
    return out


class _LayerNormStep:
    """``LayerNorm`` over the features of a features-first ``[C, h, N]`` activation."""

    def __init__(self, weight: tuple, bias: tuple, eps: float) -> None:
        self.weight, self.bias, self.eps = weight, bias, eps

    def __call__(self, params: TensorDictBase, x: Tensor, rows: bool = False) -> Tensor:
        """Features-first ``[C, h, N]`` (or ``[h, N]``); ``rows``: ``[C, N, h]``."""
        if rows:
            h = x.shape[-1]
            x = nn.functional.layer_norm(x, (h,), eps=self.eps)
            return torch.addcmul(params.get(self.bias).unsqueeze(-2), x,
                                 params.get(self.weight).unsqueeze(-2))
        h = x.shape[-2]
        x = nn.functional.layer_norm(x.transpose(-1, -2), (h,), eps=self.eps).transpose(-1, -2)
        return torch.addcmul(params.get(self.bias).unsqueeze(-1), x,
                             params.get(self.weight).unsqueeze(-1))


class MLPPlan:
    """A ``TensorDictModule`` over an MLP as ``(weight key, bias key)`` / LayerNorm /
    activation steps into the loss's parameter TensorDict; inputs are concatenated
    (as TorchRL's ``MLP`` does)."""

    def __init__(self, steps: list, in_features: int, norm: tuple | None = None) -> None:
        self.steps, self.in_features, self.norm = steps, in_features, norm
        # LayerNorm normalises the last dim: features-first it needs a transposed copy,
        # and forward + backward of a [2, 256, 256] critic took 11.2 ms against 7.5 ms
        # row-major (5.4 and 6.6 ms without LayerNorm), so such a plan stays row-major
        self.rows_only = any(isinstance(step, _LayerNormStep) for step in steps)

    @classmethod
    def of(cls, module: TensorDictModuleBase, names: dict[int, tuple]) -> "MLPPlan | None":
        if type(module) is not TensorDictModule and not isinstance(module, TensorDictModule):
            return None
        net, norm = module.module, None
        if isinstance(net, Standardized):  # obs normalisation: a fixed first step
            norm, net = (names[id(net)], net.clip), net.net
        elif len(module.in_keys) > 1 and not isinstance(net, MLP):
            return None
        if isinstance(net, MLP) and mlp_reshapes_output(net):
            return None
        layers = _flatten(net)
        if not layers or not isinstance(layers[0], nn.Linear):
            return None
        steps: list = []
        for layer in layers:
            if isinstance(layer, nn.Linear):
                if layer.bias is None:
                    return None
                name = names[id(layer)]
                steps.append((name + ("weight",), name + ("bias",)))
            elif isinstance(layer, nn.LayerNorm):
                if (len(layer.normalized_shape) != 1 or not layer.elementwise_affine
                        or layer.bias is None):
                    return None
                name = names[id(layer)]
                steps.append(_LayerNormStep(name + ("weight",), name + ("bias",), layer.eps))
            else:
                steps.append(layer)
        return cls(steps, layers[0].in_features, norm)

    def keys(self) -> list[tuple]:
        """Every parameter / buffer key the plan reads."""
        keys = [] if self.norm is None else [self.norm[0] + ("loc",), self.norm[0] + ("scale",)]
        for step in self.steps:
            if isinstance(step, tuple):
                keys += list(step)
            elif isinstance(step, _LayerNormStep):
                keys += [step.weight, step.bias]
        return keys

    def __call__(self, params: TensorDictBase | "PlainParams", x: Tensor, copies: bool) -> Tensor:
        """``x [*B, in]`` (or ``[C, *B, in]`` with ``copies``, params ``[C, ...]``)."""
        # Features-first layout h = W·x + b ([C, out, N]): the weight gradient
        # grad·xᵀ then comes out in the parameter's own [out, in] layout (no copy
        # when it is accumulated), and each layer is one (b)addmm / baddbmm.
        # Up to ROWS_MAX rows (acting), and with LayerNorm steps, row-major x·Wᵀ + b is
        # the faster one.
        shape = x.shape[:-1]
        x = (x.reshape(x.shape[0], -1, x.shape[-1]) if copies else x.reshape(-1, x.shape[-1]))
        if self.norm is not None:  # Standardized: loc/scale are buffers in ``params``
            (name, clip), sl = self.norm, (slice(None), None) if copies else (None,)
            x = Standardized.standardize(x, params.get(name + ("loc",))[sl],
                                         params.get(name + ("scale",))[sl], clip)
        rows = self.rows_only or x.shape[-2] <= ROWS_MAX
        if not rows:
            x = x.transpose(-1, -2)
        for step in self.steps:
            if isinstance(step, tuple):
                w, b = params.get(step[0]), params.get(step[1])
                if rows:
                    x = (torch.baddbmm(b.unsqueeze(-2), x, w.transpose(-1, -2)) if copies
                         else torch.addmm(b, x, w.t()))
                else:
                    x = (torch.baddbmm(b.unsqueeze(-1), w, x) if copies
                         else torch.addmm(b.unsqueeze(-1), w, x))
            elif isinstance(step, _LayerNormStep):
                x = step(params, x, rows)
            elif isinstance(step, nn.ReLU):  # in place: (b)addmm's output is not saved
                x = torch.relu_(x)
            else:
                x = step(x)
        if not rows:
            x = x.transpose(-1, -2)
        return x.reshape(*shape, x.shape[-1])


class PlainParams:
    """The current tensors of a module, read by a plan's keys (``params.get(key)``).

    Args:
        root: an ``nn.Module`` (a network: keys are paths of submodule names ending
            in a parameter or buffer name) or a ``TensorDictParams`` (keys are its
            nested keys, under ``prefix``).
        prefix: a key prefix inside a ``TensorDictParams`` (e.g. the critic's).

    A key is resolved once to its owner's own parameter / buffer dict; each
    :meth:`get` reads that dict, so in-place updates, ``load_state_dict`` and a
    replaced parameter are all seen. Nested TensorDict lookups cost more than the
    layers at one state per call, and about as much as a small layer in an update,
    which is why the acting path and the fused update use this.
    """

    def __init__(self, root: nn.Module, prefix: tuple = ()) -> None:
        self.root, self.prefix = root, tuple(prefix)
        self._slots: dict = {}

    def _resolve(self, key: NestedKey) -> tuple[dict, str]:
        key = (key,) if isinstance(key, str) else tuple(key)
        if isinstance(self.root, TensorDictParams):  # leaves registered by dotted name
            owner, name = self.root, ".".join(self.prefix + key)
        else:
            owner, name = self.root.get_submodule(".".join(self.prefix + key[:-1])), key[-1]
        for d in own_tensor_dicts(owner):
            if name in d:
                return d, name
        raise KeyError(f"{key} is neither a parameter nor a buffer of {type(self.root).__name__}")

    def get(self, key: NestedKey) -> Tensor:
        slot = self._slots.get(key)
        if slot is None:
            slot = self._slots[key] = self._resolve(key)
        return slot[0][slot[1]]


class CopiesOf:
    """``params.get(key)[index]``, detached: some copies of stacked parameters
    (``index`` an int or a slice over the copy dimension) as a plan reads them,
    without a TensorDict index per call. :meth:`snapshot` freezes their current
    values (clones), e.g. before an optimiser step changes them."""

    def __init__(self, params: "PlainParams | TensorDictBase", index: int | slice) -> None:
        self.params, self.index = params, index

    def get(self, key: NestedKey) -> Tensor:
        return self.params.get(key)[self.index].detach()

    def snapshot(self, keys: list) -> dict:
        return {key: self.get(key).clone() for key in keys}


@torch.no_grad()
def probe_critic(plan: MLPPlan, critic: TensorDictModuleBase, params0: TensorDictBase) -> bool:
    """Whether ``plan`` with the first copy's parameters ``params0`` reproduces the
    critic module on random inputs (split over its in_keys, which it concatenates)."""
    try:
        g = torch.Generator().manual_seed(1)
        ref = next(iter(params0.values(True, True)))
        n = len(critic.in_keys)
        sizes = [plan.in_features - n + 1] + [1] * (n - 1)
        if sizes[0] < 1:
            return False
        xs = [torch.randn(5, s, generator=g).to(ref) for s in sizes]
        with params0.to_module(critic):
            theirs = critic(tensordict_of(dict(zip(critic.in_keys, xs)), [5])).get(critic.out_keys[0])
        mine = plan(params0, torch.cat(xs, -1), copies=False)
        return mine.shape == theirs.shape and bool(torch.allclose(mine, theirs, atol=1e-5, rtol=1e-4))
    except Exception:  # any structure the plan misreads: the caller keeps TorchRL's code
        return False


class ActorPlan:
    """A deterministic actor as MLP / tanh-onto-bounds steps from one key."""

    def __init__(self, in_key: NestedKey, steps: list) -> None:
        self.in_key, self.steps = in_key, steps

    @classmethod
    def of(cls, actor: TensorDictModuleBase, action_key: NestedKey) -> "ActorPlan | None":
        modules = list(actor.module) if isinstance(actor, TensorDictSequential) else [actor]
        names = module_names(actor)
        if len(actor.in_keys) != 1:
            return None
        key, steps = actor.in_keys[0], []
        for m in modules:
            if list(m.in_keys) != [key] or len(m.out_keys) != 1:
                return None
            if isinstance(m, TanhModule):
                out = m.out_keys[0]
                name = out if isinstance(out, str) else "_".join(out)
                steps.append(("tanh", m, name))  # bounds read at each call (.to() moves them)
            else:
                plan = MLPPlan.of(m, names)
                if plan is None:
                    return None
                steps.append(plan)
            key = m.out_keys[0]
        return cls(actor.in_keys[0], steps) if key == action_key else None

    def __call__(self, params: TensorDictBase | PlainParams, obs: Tensor) -> Tensor:
        x = obs
        for step in self.steps:
            if isinstance(step, MLPPlan):
                x = step(params, x, copies=False)
                continue
            _, module, name = step
            x = tanh_squash(module, name, x)
        return x


def tensordict_of(values: dict, batch: list) -> TensorDictBase:
    """A TensorDict of ``{key: tensor}`` (nested keys allowed) with batch size ``batch``."""
    td = TensorDict(batch_size=batch)
    for key, value in values.items():
        td.set(key, value)
    return td
