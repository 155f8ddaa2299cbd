"""Behaviour-cloning pre-training of the actor (thesis §4.4.3).

* deterministic actor (TD3): MSE, ``J = Σ (π(s) − a)²`` (eq 4.13);
* stochastic actor (SAC): NLL, ``J = Σ −log π(a | s)`` (eq 4.14).

Both are averaged over mini-batches of demonstration pairs.

The NLL can fit a state it finds hard by widening π's spread there instead of moving
its mean (Seitzer et al., 2022, "On the pitfalls of heteroscedastic uncertainty
estimation"). ``nll_beta = β > 0`` weights each action dimension's NLL by its
detached variance ``σ²ᵝ`` (their β-NLL; β = 0 is eq 4.14 itself), which closes that
way out. It matters where a demonstrated action switches between nearby states. On
Fetch PickAndPlace (sub-optimal demos, 200 epochs, 4 seeds), where the gripper command
flips from +1 to −1 as the fingers reach the object, eq 4.14's clone put a gripper σ of
3.1–4.5 at those states (0.04–0.2 elsewhere), never commanded closing there, and solved
none of its rollouts; the β = 0.5 clone closed the gripper and solved all of them.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tqdm.auto import tqdm


def bc_mse_loss(
    actor: TensorDictModuleBase, batch: TensorDictBase, action_key: str = "action"
) -> torch.Tensor:
    """Eq 4.13 on a batch: mean over pairs of ``‖π(s) − a‖²``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from rlshape.models import make_td3_actor
        >>> actor = make_td3_actor(3, Bounded(-1.0, 1.0, shape=(2,)), [8])
        >>> batch = TensorDict({"observation": torch.randn(5, 3), "action": torch.zeros(5, 2)}, [5])
        >>> pred = actor(batch.exclude("action"))["action"]
        >>> bool(torch.isclose(bc_mse_loss(actor, batch), pred.pow(2).sum(-1).mean()))
        True
    """
    target = batch.get(action_key)
    pred = actor(batch.exclude(action_key)).get(action_key)
    return (pred - target).pow(2).sum(-1).mean()


def bc_nll_loss(
    actor: TensorDictModuleBase,
    batch: TensorDictBase,
    action_key: str = "action",
    *,
    low: torch.Tensor | float = -1.0,
    high: torch.Tensor | float = 1.0,
    beta: float = 0.0,
) -> torch.Tensor:
    """Eq 4.14 on a batch: mean over pairs of ``−log π(a | s)``; with ``beta > 0``
    the β-NLL (module docstring): mean over pairs of
    ``Σ_d sg(σ_d²ᵝ) · (−log π_d(a_d | s))``, the per-dimension terms of a
    tanh-squashed Gaussian (pre-tanh ``N(μ_d, σ_d)``) weighted by their detached
    variance.

    ``actor`` must expose ``get_dist`` (a TorchRL ``ProbabilisticActor``; with
    ``beta > 0``, one whose distribution has the pre-tanh ``loc`` and ``scale``, as
    TorchRL's ``TanhNormal``). Demo actions are pulled a hair inside ``[low, high]``
    because a tanh-squashed density is infinite-NLL on the boundary itself.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from rlshape.models import make_sac_actor
        >>> actor = make_sac_actor(3, Bounded(-1.0, 1.0, shape=(2,)), hidden=[8])
        >>> batch = TensorDict({"observation": torch.randn(5, 3),
        ...                     "action": torch.rand(5, 2) * 2 - 1}, [5])
        >>> nll = bc_nll_loss(actor, batch)
        >>> dist = actor.get_dist(batch.exclude("action"))
        >>> bool(torch.isclose(nll, -dist.log_prob(batch["action"].clamp(-0.9998, 0.9998)).mean()))
        True
        >>> bool(torch.isfinite(bc_nll_loss(actor, batch, beta=0.5)))  # the β-NLL
        True
    """
    if not beta >= 0:
        raise ValueError(f"the β-NLL's beta must be >= 0 (0 is eq 4.14), got {beta}")
    low_t = torch.as_tensor(low, dtype=batch.get(action_key).dtype)
    high_t = torch.as_tensor(high, dtype=low_t.dtype)
    eps = 1e-4 * (high_t - low_t)
    action = batch.get(action_key).clamp(low_t + eps, high_t - eps)
    dist = actor.get_dist(batch.exclude(action_key))
    if beta == 0:
        return -dist.log_prob(action).mean()
    loc, scale = getattr(dist, "loc", None), getattr(dist, "scale", None)
    if not (isinstance(loc, torch.Tensor) and isinstance(scale, torch.Tensor)
            and _broadcasts_to(action.shape, loc.shape, scale.shape)):
        raise ValueError(f"beta > 0 needs a tanh-squashed Gaussian actor whose distribution "
                         f"has a pre-tanh loc and scale that broadcast to the action's shape "
                         f"{tuple(action.shape)}, as TorchRL's TanhNormal; got "
                         f"{type(dist).__name__}")
    half = (high_t - low_t) / 2
    y = (action - (high_t + low_t) / 2) / half  # in (-1, 1)
    # −log π_d(a_d|s) = −log N(atanh y_d; μ_d, σ_d) + log(half_d · (1 − y_d²))
    nll = (-torch.distributions.Normal(loc, scale).log_prob(torch.atanh(y))
           + torch.log(half * (1 - y.pow(2))))
    return (scale.detach().pow(2 * beta) * nll).sum(-1).mean()


def _broadcasts_to(shape: torch.Size, *shapes: torch.Size) -> bool:
    try:
        return torch.broadcast_shapes(shape, *shapes) == shape
    except RuntimeError:
        return False


def _is_stochastic(actor: TensorDictModuleBase) -> bool:
    return hasattr(actor, "get_dist")


def _actor_sizes(actor: TensorDictModuleBase) -> tuple[int | None, int | None, object]:
    """``(observation_dim, action_dim, action space)`` read from the actor's modules:
    the first ``nn.Linear``'s input width and the bounded output's (TorchRL
    ``TanhModule``) action spec; ``None`` where the actor has no such module."""
    from torch import nn
    from torchrl.modules import TanhModule

    obs_dim = next((m.in_features for m in actor.modules()
                    if isinstance(m, nn.Linear) and not isinstance(m, nn.LazyLinear)), None)
    tanh = next((m for m in actor.modules() if isinstance(m, TanhModule)), None)
    spec = tanh.spec["action"] if tanh is not None and "action" in tanh.spec.keys() else None
    if spec is None:
        return obs_dim, None, None
    return obs_dim, spec.shape[-1], getattr(spec, "space", None)


def pretrain_bc(
    actor: TensorDictModuleBase,
    demos: TensorDictBase,
    *,
    epochs: int = 200,
    batch_size: int = 128,
    lr: float = 1e-3,
    criterion: str = "auto",
    action_low: torch.Tensor | float = -1.0,
    action_high: torch.Tensor | float = 1.0,
    val_fraction: float = 0.0,
    patience: int = 50,
    nll_beta: float = 0.0,
    progress: bool = True,
    seed: int | None = 0,
) -> list[float]:
    """Pre-train ``actor`` on the demo ``(s, a)`` pairs; returns the training loss
    per epoch.

    Args:
        actor: the policy (its parameters are updated in place).
        demos: demo TensorDict ``[N]`` with ``"observation"`` and ``"action"``.
        epochs: at most this many passes over the demonstrations (Appendix A uses
            2000 with batch 128).
        batch_size: demo pairs per Adam step (the last batch of an epoch may be smaller).
        lr: Adam's learning rate.
        criterion: ``"mse"`` (eq 4.13), ``"nll"`` (eq 4.14), or ``"auto"`` (NLL for
            actors with ``get_dist``, MSE otherwise).
        action_low, action_high: the action box, for the NLL's squashing and for
            the check that every demo action lies inside it (a deterministic
            actor's own bounds, read from its ``TanhModule``, take precedence).
        val_fraction: fraction of the pairs held out; when > 0, training stops
            after ``patience`` epochs without a lower held-out loss and the actor
            is left at its best held-out epoch. 0 trains on every pair for
            ``epochs`` epochs.
        patience: epochs without a lower held-out loss before stopping (only with
            ``val_fraction > 0``).
        nll_beta: the NLL criterion's β (:func:`bc_nll_loss`): 0 is eq 4.14, β > 0
            the β-NLL. Ignored by the MSE criterion.
        progress: show a tqdm progress bar.
        seed: seeds the held-out split and the batch order (a generator of its own,
            torch's global RNG untouched); ``None`` uses torch's global RNG.

    The demos are validated first (:func:`rlshape.data.validate_demos`, against the
    actor's input width, action width and action box); a bad set raises
    ``ValueError`` naming the problem before any weight changes.

    Examples:
        A TD3 actor cloned with the MSE of eq 4.13 (``criterion="auto"`` picks it,
        the actor has no ``get_dist``):

        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from rlshape.envs import expert_demos
        >>> from rlshape.models import make_td3_actor
        >>> _ = torch.manual_seed(0)
        >>> actor = make_td3_actor(2, Bounded(-1.0, 1.0, shape=(2,)), [32])
        >>> demos = expert_demos("reach2d", 4)
        >>> losses = pretrain_bc(actor, demos, epochs=20, progress=False)
        >>> len(losses), losses[-1] < losses[0]
        (20, True)
    """
    from rlshape.data.validation import validate_demos

    obs_dim, act_dim, space = _actor_sizes(actor)
    low, high = (space.low, space.high) if space is not None else (action_low, action_high)
    validate_demos(demos, observation_dim=obs_dim, action_dim=act_dim, action_low=low,
                   action_high=high, where="pretrain_bc")
    if criterion == "auto":
        criterion = "nll" if _is_stochastic(actor) else "mse"
    if criterion not in ("mse", "nll"):
        raise ValueError(f"unknown BC criterion {criterion!r}; expected 'mse' or 'nll'")
    if not nll_beta >= 0:
        raise ValueError(f"nll_beta must be >= 0 (0 is eq 4.14), got {nll_beta}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    data = demos.select("observation", "action").reshape(-1)
    generator = torch.Generator().manual_seed(seed) if seed is not None else None
    n_val = int(round(val_fraction * data.shape[0])) if data.shape[0] > 1 else 0
    split = torch.randperm(data.shape[0], generator=generator)
    val, data = data[split[:n_val]], data[split[n_val:]]

    def batch_loss(batch: TensorDictBase) -> torch.Tensor:
        if criterion == "mse":
            return bc_mse_loss(actor, batch)
        return bc_nll_loss(actor, batch, low=action_low, high=action_high, beta=nll_beta)

    optim = torch.optim.Adam(actor.parameters(), lr=lr)
    history: list[float] = []
    best, best_state, stale = float("inf"), None, 0
    actor.train()
    bar = tqdm(range(epochs), desc=f"BC pre-training ({criterion})", disable=not progress)
    for _ in bar:
        perm = torch.randperm(data.shape[0], generator=generator)
        total, count = 0.0, 0
        for start in range(0, data.shape[0], batch_size):
            batch = data[perm[start:start + batch_size]]
            loss = batch_loss(batch)
            optim.zero_grad()
            loss.backward()
            optim.step()
            total += loss.item() * batch.shape[0]
            count += batch.shape[0]
        history.append(total / count)
        postfix = {"loss": f"{history[-1]:.4f}"}
        if n_val > 0:
            with torch.no_grad():
                val_loss = batch_loss(val).item()
            postfix["val"] = f"{val_loss:.4f}"
            if val_loss < best:
                best, stale = val_loss, 0
                best_state = {k: v.detach().clone() for k, v in actor.state_dict().items()}
            else:
                stale += 1
        bar.set_postfix(postfix)
        if n_val > 0 and stale >= patience:
            break
    if best_state is not None:
        actor.load_state_dict(best_state)
    return history


__all__ = ["bc_mse_loss", "bc_nll_loss", "pretrain_bc"]
