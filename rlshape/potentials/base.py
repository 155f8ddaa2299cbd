"""Shared machinery of the learned shaping potentials Φ(s, a).

* :class:`InputNormalizer`, :func:`check_demos` — in :mod:`.inputs` (re-exported).
* :mod:`.stacked` — K members stored as stacked weights, trained in one pass.
* :class:`PotentialBase` — the TensorDictModule contract shared by every potential
  (``in_keys == ["observation", "action"]``, ``out_keys == ["potential"]``), the
  unscaled / scaled evaluation, input validation, and the fit loop (held-out split,
  early stopping on the held-out loss, best-state restore, tqdm, history, freeze).

Training always runs on stacked members (K = 1 for a single potential), so a
single potential and a batched ensemble go through exactly the same code.
"""
from __future__ import annotations

import math
import warnings
from typing import Any, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from tqdm.auto import tqdm

from .fused import fused_raw
from .inputs import InputNormalizer, _check_sizes, check_demos

__all__ = [
    "InputNormalizer", "PotentialBase", "check_demos", "fit_stacked",
]

_DEFAULT = object()  # sentinel: "use self.scale"
#: default input smoothing of the fits (see PotentialBase.smoothing_std)
ACTION_SMOOTHING = 0.2  # raw action units: the recipes' exploration noise
OBSERVATION_SMOOTHING = 0.1  # demo stds


class PotentialBase(TensorDictModuleBase):
    """Common base of learned potentials Φ(s, a).

    Evaluation:

    * ``potential(obs, act)`` → ``self.scale · raw(obs, act)``, shape ``[*batch, 1]``;
    * ``potential(obs, act, scale=k_t)`` → ``k_t · raw`` (float or broadcastable tensor),
      for a time-varying scale (§4.4.5);
    * ``potential(obs, act, scale=None)`` ≡ ``raw(obs, act)``: the unscaled value (k = 1);
    * calling the module on a TensorDict writes ``"potential"`` (scaled by ``self.scale``).

    ``scale`` is a plain attribute: it may be changed at any time, also after fitting.
    Batch dims of observation and action broadcast against each other; any batch shape
    (including ``[]``) is accepted. Calling an unfitted potential issues a
    ``UserWarning`` (once) and uses identity normalisation.

    Subclasses implement ``_raw(x)`` on normalised inputs ``x [..., obs_dim+act_dim]``
    (returning ``[..., 1]``) and the stacked training hooks used by :meth:`fit`. A
    subclass that also defines ``stack_frozen(members, compute_dtype)`` and
    ``stacked_raw(form, x, mlp)`` — its frozen members' weights stacked, and Φ/k of
    ``x [K, N, D]`` from them — is evaluated fused once frozen and fitted
    (:mod:`~rlshape.potentials.fused`; the flow and GAN potentials do).
    """

    in_keys = ["observation", "action"]
    out_keys = ["potential"]
    #: default fit arguments; subclasses override
    _fit_defaults: dict[str, Any] = dict(
        epochs=500, batch_size=128, lr=1e-3, val_fraction=0.2, patience=20
    )

    def __init__(
        self, observation_dim: int, action_dim: int, *, scale: float = 1.0, clip: float = 5.0,
        action_smoothing: float = 0.0, observation_smoothing: float = 0.0,
        obs_std_floor: float = 0.01, action_std_floor: float = 0.1,
    ) -> None:
        super().__init__()
        if action_smoothing < 0 or observation_smoothing < 0:
            raise ValueError("action_smoothing and observation_smoothing must be >= 0, got "
                             f"{action_smoothing}, {observation_smoothing}")
        self.action_smoothing = float(action_smoothing)
        self.observation_smoothing = float(observation_smoothing)
        if observation_dim < 1 or action_dim < 1:
            raise ValueError(
                f"observation_dim and action_dim must be >= 1, got {observation_dim}, {action_dim}"
            )
        self.observation_dim = int(observation_dim)
        self.action_dim = int(action_dim)
        self.scale = scale
        self.normalizer = InputNormalizer(observation_dim, action_dim, clip,
                                          obs_std_floor=obs_std_floor,
                                          action_std_floor=action_std_floor)
        self.history: dict[str, list] | None = None
        self._warned_unfitted = False

    def smoothing_std(self) -> Tensor:
        """Per-feature std of the Gaussian noise added to the *normalised* demo
        inputs while fitting: ``observation_smoothing`` (in units of the floored demo
        std) on state features, ``action_smoothing`` (in raw action units, i.e.
        divided by σ_a) on action features. Fitting on noisy copies of the demos
        learns the demo density convolved with that Gaussian, so Φ keeps a slope
        towards the demonstrated actions out to about the exploration noise instead
        of a spike that is flat (saturated at log b) a few hundredths away."""
        n = self.normalizer
        obs = torch.full_like(n.obs_scale, self.observation_smoothing)
        act = self.action_smoothing / n.act_scale
        return torch.cat([obs, act])

    @property
    def input_dim(self) -> int:
        return self.observation_dim + self.action_dim

    @property
    def is_fitted(self) -> bool:
        """True after :meth:`fit`, or after loading the complete state dict of a
        fitted potential of the same kind and sizes."""
        return bool(self.normalizer.fitted)

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False):
        """``nn.Module.load_state_dict``; a load that leaves any of this potential's
        weights missing (``strict=False`` with another kind's or a partial state)
        marks it unfitted, since its weights are then not a fitted potential's."""
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        if result.missing_keys:
            for module in self.modules():
                if isinstance(module, InputNormalizer):
                    module.fitted.fill_(False)
        return result

    # ------------------------------------------------------------------ evaluation
    def _raw(self, x: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def raw(self, observation: Tensor, action: Tensor) -> Tensor:
        """Unscaled potential Φ/k, shape ``[*batch, 1]``, differentiable in the inputs."""
        # frozen and fitted: all members' layers batched (fused.py)
        if (out := fused_raw(self, [self], observation, action)) is not None:
            return out[0]
        _check_sizes(observation, action, self.observation_dim, self.action_dim)
        if not self.is_fitted and not self._warned_unfitted:
            warnings.warn(
                f"{type(self).__name__} is evaluated before .fit(demos): its output is "
                "an untrained network's", UserWarning, stacklevel=3,
            )
            self._warned_unfitted = True
        batch = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1])
        ref = self.normalizer.obs_loc  # inputs follow the module's dtype and device
        observation = observation.to(ref).expand(*batch, self.observation_dim)
        action = action.to(ref).expand(*batch, self.action_dim)
        x = self.normalizer(observation, action).reshape(-1, self.input_dim)
        return self._raw(x).reshape(*batch, 1)

    def potential(self, observation: Tensor, action: Tensor, scale: Any = _DEFAULT) -> Tensor:
        """Φ(s, a) = k · raw(s, a); ``scale`` defaults to ``self.scale``, ``None`` means 1."""
        out = self.raw(observation, action)
        k = self.scale if scale is _DEFAULT else scale
        return out if k is None else out * k

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for key in self.in_keys:
            if key not in tensordict.keys():
                raise ValueError(f"input TensorDict is missing key {key!r}")
        value = self.potential(tensordict.get("observation"), tensordict.get("action"))
        tensordict.set("potential", value)
        return tensordict

    @property
    def compute_dtype(self) -> torch.dtype | None:
        """Opt-in dtype of the matmuls when the frozen potential is evaluated fused
        (:mod:`~rlshape.potentials.fused`), e.g. ``torch.bfloat16`` on CPUs with AMX
        or on GPUs; ``None`` (default): the module's own dtype. Φ stays one fixed
        function of (s, a), about 1e-2 (relative) from the fp32 one. Accepts a
        ``torch.dtype`` or its name (``"bfloat16"``)."""
        return self.__dict__.get("_compute_dtype")

    @compute_dtype.setter
    def compute_dtype(self, value: torch.dtype | str | None) -> None:
        if isinstance(value, str):
            name = value.removeprefix("torch.")
            value = getattr(torch, name, None)
            if not isinstance(value, torch.dtype):
                raise ValueError(f"unknown compute_dtype {name!r}: use e.g. 'bfloat16' or 'float32'")
        if value is not None and not (isinstance(value, torch.dtype) and value.is_floating_point):
            raise ValueError(f"compute_dtype must be a floating torch.dtype or None, got {value!r}")
        self.__dict__["_compute_dtype"] = value

    def freeze(self) -> "PotentialBase":
        """Make every parameter non-trainable and switch to eval mode."""
        self.requires_grad_(False)
        return self.eval()

    # -------------------------------------------------------------------- training
    # Stacked hooks (members are instances of the same class and configuration).
    @classmethod
    def _make_trainer(cls, members: Sequence["PotentialBase"], lr: float) -> Any:
        raise NotImplementedError

    def _after_fit(self, x: Tensor) -> None:
        """Called on the full normalised demos once the weights are final."""

    def fit(
        self,
        demos: TensorDictBase,
        *,
        epochs: int | None = None,
        batch_size: int | None = None,
        lr: float | None = None,
        val_fraction: float | None = None,
        patience: int | None | object = _DEFAULT,
        progress: bool = True,
        seed: int = 0,
        action_low: Any = None,
        action_high: Any = None,
    ) -> dict[str, list]:
        """Fit on ``demos`` (TensorDict ``[N]`` with "observation", "action").

        The demos are validated first (:func:`rlshape.data.validate_demos`: sizes,
        finite values, and actions inside ``[action_low, action_high]`` when the
        env's action box is given); a bad set raises ``ValueError`` naming it.

        An epoch is one pass over the training split (at least one mini-batch).
        ``val_fraction`` of the pairs is held out; if ``patience`` is not None,
        training stops once the held-out loss has not improved for ``patience + 1``
        epochs in a row (``patience`` epochs without improvement are tolerated) and
        the best weights are restored. Returns (and stores in
        ``self.history``) a dict of per-epoch lists; the potential is left frozen
        (``requires_grad=False``, eval mode).
        """
        return fit_stacked(
            [self], demos, epochs=epochs, batch_size=batch_size, lr=lr,
            val_fraction=val_fraction, patience=patience, progress=progress, seed=seed,
            action_low=action_low, action_high=action_high,
        )[0]


def _smoothed(x: Tensor, noise_std: Tensor, gen: torch.Generator) -> Tensor:
    """``x`` plus Gaussian noise of per-feature std ``noise_std`` (none if all 0)."""
    if not bool((noise_std > 0).any()):
        return x
    noise = torch.randn(x.shape, generator=gen, dtype=x.dtype, device="cpu").to(x.device)
    return x + noise * noise_std


def fit_stacked(
    members: Sequence[PotentialBase],
    demos: TensorDictBase,
    *,
    epochs: int | None = None,
    batch_size: int | None = None,
    lr: float | None = None,
    val_fraction: float | None = None,
    patience: int | None | object = _DEFAULT,
    progress: bool = True,
    seed: int = 0,
    action_low: Any = None,
    action_high: Any = None,
) -> list[dict[str, list]]:
    """Train K same-configuration potentials together (one batched network).

    Each member gets its own mini-batch order and noise; the held-out split is shared.
    Early stopping and best-state restore are per member. Returns one history per member.
    """
    cls = type(members[0])
    d = cls._fit_defaults
    epochs = d["epochs"] if epochs is None else int(epochs)
    batch_size = d["batch_size"] if batch_size is None else int(batch_size)
    lr = d["lr"] if lr is None else float(lr)
    val_fraction = d["val_fraction"] if val_fraction is None else float(val_fraction)
    patience = d["patience"] if patience is _DEFAULT else patience
    if epochs < 1 or batch_size < 1:
        raise ValueError(f"epochs and batch_size must be >= 1, got {epochs}, {batch_size}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    obs, act = check_demos(demos, members[0].observation_dim, members[0].action_dim,
                           where=f"{cls.__name__}.fit", action_low=action_low,
                           action_high=action_high)
    if action_low is None and action_high is None and (peak := float(act.abs().max())) > 1.0 + 1e-5:
        warnings.warn(f"{cls.__name__}.fit: demo actions reach |a| = {peak:.3g}, outside "
                      "[-1, 1]; pass action_low/action_high (the env's action box) to have them "
                      "checked, or ignore this if the env's box is that wide", UserWarning,
                      stacklevel=3)
    for m in members:
        m.normalizer.fit(obs, act)
    ref = members[0].normalizer.obs_loc
    x_all = members[0].normalizer(obs.to(ref), act.to(ref))
    noise_std = members[0].smoothing_std().to(ref)
    n = x_all.shape[0]
    gen = torch.Generator().manual_seed(seed)
    perm = torch.randperm(n, generator=gen)
    n_val = int(round(val_fraction * n))
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    else:
        n_val = 0
    x_val, x_train = x_all[perm[:n_val]], x_all[perm[n_val:]]
    k_members, n_train = len(members), x_train.shape[0]
    bs = min(batch_size, n_train)
    steps = max(getattr(members[0], "_min_steps_per_epoch", 1), n_train // bs)
    reps = -(-steps * bs // n_train)  # permutations needed to cover `steps` batches

    for m in members:
        m.train()
    trainer = cls._make_trainer(members, lr)
    histories: list[dict[str, list]] = [dict(epoch=[], train_loss=[], val_loss=[]) for _ in members]
    best = torch.full((k_members,), math.inf)
    best_state = trainer.snapshot()
    since_best = torch.zeros(k_members, dtype=torch.long)
    active = torch.ones(k_members, dtype=torch.bool)
    bar = tqdm(range(epochs), desc=f"fit {cls.__name__}" + (f" x{k_members}" if k_members > 1 else ""),
               disable=not progress, leave=False)
    for epoch in bar:
        order = torch.stack([
            torch.cat([torch.randperm(n_train, generator=gen) for _ in range(reps)])
            for _ in members
        ])
        sums: dict[str, Tensor] = {}
        for s in range(steps):
            idx = order[:, s * bs:(s + 1) * bs]
            stats = trainer.step(_smoothed(x_train[idx], noise_std, gen), gen)
            for key, v in stats.items():
                sums[key] = sums.get(key, 0.0) + v.detach()
        val = (trainer.val_loss(_smoothed(x_val, noise_std, gen), gen) if n_val
               else sums["train_loss"] / steps).detach().cpu()
        for k in range(k_members):
            if not active[k]:
                continue
            h = histories[k]
            h["epoch"].append(epoch)
            for key, v in sums.items():
                h.setdefault(key, []).append(float(v[k]) / steps)
            h["val_loss"].append(float(val[k]))
        threshold = torch.where(
            torch.isfinite(best), best - 1e-4 * best.abs().clamp_min(1.0), best
        )
        improved = (val < threshold) & active
        if improved.any():
            best = torch.where(improved, val, best)
            trainer.update_snapshot(best_state, improved)
        since_best = torch.where(improved, 0, since_best + 1)
        if patience is not None:
            active &= since_best <= int(patience)
        bar.set_postfix(train=f"{float(sums['train_loss'].mean() / steps):.3g}",
                        val=f"{float(val.mean()):.3g}")
        if not active.any():
            break
    bar.close()
    if patience is not None:
        trainer.restore(best_state)
    trainer.write_back()
    for m, h in zip(members, histories):
        with torch.no_grad():
            m._after_fit(x_all)
        m.history = h
        m.freeze()
    return histories
