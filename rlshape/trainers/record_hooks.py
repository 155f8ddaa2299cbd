"""The Trainer hooks that write a run's records: :class:`EvaluationHook` (one row per
deterministic evaluation in ``metrics.csv``) and :class:`LossLogHook` (the latest losses
to the run's loggers), both through a :class:`~rlshape.trainers.recorder.RunRecorder`.
See :mod:`rlshape.trainers.hooks` for the stages every hook uses."""
from __future__ import annotations

import time
from typing import Any, Callable

from tensordict import TensorDictBase
from torchrl.trainers import TrainerHookBase

from rlshape.trainers.hook_base import StatelessHook


class LossLogHook(StatelessHook):
    """After each batch, the stepper's latest ``keys`` losses to
    ``recorder.log_scalars`` at the env-step count.

    Examples:
        >>> from types import SimpleNamespace
        >>> recorder = SimpleNamespace(log_scalars=lambda values, step: print(step, values))
        >>> trainer = SimpleNamespace(
        ...     collected_frames=400, register_op=lambda stage, op: print(stage),
        ...     optimization_stepper=SimpleNamespace(last={"loss_qvalue": 0.5, "loss_actor": 2.0}))
        >>> hook = LossLogHook(recorder, keys=("loss_qvalue", "loss_actor"))
        >>> hook.register(trainer)
        post_steps
        >>> hook()
        400 {'loss_qvalue': 0.5, 'loss_actor': 2.0}
    """

    def __init__(self, recorder: Any, keys: tuple[str, ...] = ("loss_qvalue",)) -> None:
        self.recorder = recorder
        self.keys = keys
        self._trainer: Any = None

    def __call__(self) -> None:
        last = self._trainer.optimization_stepper.last
        self.recorder.log_scalars({k: last[k] for k in self.keys}, self._trainer.collected_frames)

    def register(self, trainer: Any, name: str = "loss_log") -> None:
        self._trainer = trainer
        trainer.register_op("post_steps", self)


class EvaluationHook(TrainerHookBase):
    """Deterministic evaluation every ``every`` env steps, one row per
    evaluation in ``metrics.csv`` (through a :class:`~rlshape.trainers.recorder.RunRecorder`).

    At ``batch_process`` — before the batch is stored or learned from — the
    policy that collected it is evaluated when the env steps collected before
    it reach the next evaluation step (0, ``every``, 2·``every``, …). At
    ``shutdown`` a finished run (all ``total_frames`` collected) is evaluated
    once more. Rows: ``step``, ``eval_success``, ``eval_return``, ``updates``,
    ``wall_time_s``, then ``extra(step)``'s columns.

    Its state (the rows so far, the next evaluation step, the wall time spent)
    is checkpointed, so a resumed run rewrites ``metrics.csv`` up to its
    checkpoint and every evaluation appears exactly once.

    Args:
        recorder: the run's recorder.
        evaluate: ``() -> {"success", "return", ...}``.
        every: env steps between evaluations.
        total_frames: the run's budget (for the final evaluation).
        extra: ``step -> {column: value}`` appended to each row, or ``None``.

    Examples:
        Evaluations at 0 and every 1000 env steps, and once more at the end:

        >>> from types import SimpleNamespace
        >>> recorder = SimpleNamespace(rows=[], log_eval=lambda row: print(
        ...     row["step"], row["eval_success"], row["eval_return"]))
        >>> trainer = SimpleNamespace(
        ...     collected_frames=0, optimization_stepper=SimpleNamespace(num_updates=0),
        ...     register_op=lambda stage, op: None, register_module=lambda name, module: None)
        >>> hook = EvaluationHook(recorder, lambda: {"success": 1.0, "return": -7.0},
        ...                       every=1000, total_frames=2000)
        >>> hook.register(trainer)
        >>> for frames in (0, 500, 1000, 1500):  # batch_process, before each batch is stored
        ...     trainer.collected_frames = frames
        ...     hook.on_batch(None)
        0 1.0 -7.0
        1000 1.0 -7.0
        >>> trainer.collected_frames = 2000
        >>> hook.on_shutdown()
        2000 1.0 -7.0
    """

    def __init__(self, recorder: Any, evaluate: Callable[[], dict], *, every: int,
                 total_frames: int, extra: Callable[[int], dict] | None = None) -> None:
        self.recorder = recorder
        self.evaluate = evaluate
        self.every = int(every)
        self.total_frames = int(total_frames)
        self.extra = extra
        self.next_eval = 0
        self.start_time = time.time()
        self.elapsed_before = 0.0  # wall time of the run's earlier segments (resume)
        self.last: dict = {}
        self._trainer: Any = None

    @property
    def wall_time(self) -> float:
        return self.elapsed_before + time.time() - self.start_time

    def log_row(self, step: int, updates: int) -> dict:
        metrics = self.evaluate()
        row = {"step": step, "eval_success": metrics["success"],
               "eval_return": metrics["return"], "updates": updates,
               "wall_time_s": self.wall_time}
        if self.extra is not None:
            row.update(self.extra(step))
        self.recorder.log_eval(row)
        self.last = metrics
        return metrics

    def _updates(self) -> int:
        return int(getattr(self._trainer.optimization_stepper, "num_updates", 0))

    def on_batch(self, batch: TensorDictBase) -> None:
        frames = self._trainer.collected_frames
        if frames >= self.next_eval:
            self.log_row(frames, self._updates())
            self.next_eval += self.every

    def on_shutdown(self) -> None:
        if self._trainer.collected_frames >= self.total_frames:
            self.log_row(self._trainer.collected_frames, self._updates())

    def progress(self, batch: TensorDictBase) -> dict | None:
        if not self.last:
            return None
        return {"eval_return": float(self.last["return"]),
                "eval_success": float(self.last["success"]), "log_pbar": True}

    def state_dict(self) -> dict[str, Any]:
        return {"next_eval": self.next_eval, "wall_time_s": self.wall_time,
                "rows": [dict(r) for r in self.recorder.rows]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.next_eval = int(state_dict["next_eval"])
        self.elapsed_before = float(state_dict["wall_time_s"])
        self.start_time = time.time()
        self.recorder.restore_rows(state_dict["rows"])

    def register(self, trainer: Any, name: str = "evaluation") -> None:
        self._trainer = trainer
        trainer.register_op("batch_process", self.on_batch)
        trainer.register_op("shutdown", self.on_shutdown)
        trainer.register_op("post_steps_log", self.progress)
        trainer.register_module(name, self)


__all__ = ["EvaluationHook", "LossLogHook"]
