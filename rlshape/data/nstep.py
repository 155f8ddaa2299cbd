"""n-step returns for the replay path (thesis §4.4.1, eq 4.12).

:class:`TerminalAwareMultiStep` is TorchRL's
:class:`~torchrl.envs.transforms.MultiStepTransform` (a replay-buffer transform
applied on ``extend``) with one bug fixed: TorchRL gathers ``("next", obs)`` at
``t + k`` (``k ≤ n``, stopping at the end of the episode) and writes
``steps_to_next_obs = k`` but leaves the ``("next", done/terminated/truncated)``
flags of step ``t``. When the episode *terminates* inside the window the target
then bootstraps from a terminal state. Here the end-of-window flags are gathered
at ``t + k − 1`` too, so

    ỹⁿ = Σ_{i<k} γ^i r_{t+i} − Φ(s_t,a_t) + γ^k (1 − term_{t+k−1}) (min Q̃' + Φ)(s_{t+k}, a')

with TorchRL's TD(0) estimator reading ``γ^k`` from ``"steps_to_next_obs"``.
(The thesis prints Σ r without γ^i; the standard discounted sum is used.)
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from rlshape._torchrl import MultiStepWindow


class TerminalAwareMultiStep(MultiStepWindow):
    """``MultiStepTransform`` whose done flags follow the n-step window.

    Args:
        n_steps: window length ``n`` (``n = 1`` leaves transitions unchanged
            apart from the added ``"steps_to_next_obs"``).
        gamma: discount factor.

    Keys written (on top of the input's): ``("next", "reward")`` the discounted
    window sum, ``("next", "original_reward")``, ``"steps_to_next_obs"``
    (int64 ``[*B]``), ``"gamma"``, ``"nonterminal"``; ``("next", obs)`` and the
    ``("next", done_keys)`` are those of step ``t + steps_to_next_obs − 1``.

    Like its parent it keeps the last ``n_steps`` frames of each ``extend`` until
    the next one, and expects the time dimension last (``[T]`` or ``[B, T]``).
    Unlike it, the output is flat (``[T − n]`` or ``[B·(T − n)]``), one buffer row
    per transition.
    """

    def finish_window(self, out: TensorDictBase, window: TensorDictBase) -> TensorDictBase:
        """The done flags gathered at the end of each window; one row per transition:
        a [B, T] batch (B envs) would otherwise be stored as B rows of T − n steps
        each, and a sample of the buffer would hold B·(T − n)."""
        out = _gather_done_flags(out, window, self.done_keys)
        return out[..., : -self.n_steps].reshape(-1)


def _gather_done_flags(
    out: TensorDictBase, source: TensorDictBase, done_keys: list
) -> TensorDictBase:
    """Set ``out[("next", d)][t] = source[("next", d)][t + steps_to_next_obs[t] − 1]``."""
    steps = out.get("steps_to_next_obs")
    T = out.shape[-1]
    idx = torch.arange(T, device=steps.device).expand(*out.shape[:-1], T)
    idx = (idx + steps.reshape(*out.shape) - 1).clamp_max(T - 1)
    for key in done_keys:
        nkey = ("next", key)
        if nkey not in source.keys(True):
            continue
        flag = source.get(nkey)
        gather_idx = idx.reshape(*idx.shape, *([1] * (flag.ndim - idx.ndim))).expand_as(flag)
        out.set(nkey, flag.gather(out.ndim - 1, gather_idx))
    return out


def one_step(tensordict: TensorDictBase) -> TensorDictBase:
    """Mark plain transitions as 1-step (``steps_to_next_obs = 1``) so they can be
    concatenated with n-step ones in one critic batch."""
    if "steps_to_next_obs" not in tensordict.keys():
        tensordict.set(
            "steps_to_next_obs",
            torch.ones(tensordict.shape, dtype=torch.int64, device=tensordict.device),
        )
    return tensordict


__all__ = ["TerminalAwareMultiStep", "one_step"]
