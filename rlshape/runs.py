"""One import for the parts a recipe run is set up with; each lives with what it serves:

* :mod:`rlshape.runtime`: :func:`select_device`, :func:`apply_threads`,
  :func:`seed_everything`;
* :mod:`rlshape.config`: :func:`validate_config`, :func:`setting` and the config's
  defaults;
* :mod:`rlshape.tasks`: the task's env and demos (:func:`make_task`,
  :func:`load_task_demos`);
* :mod:`rlshape.trainers.potential_part`: :func:`fit_potential_from_config`,
  :func:`schedule_from_config`;
* :mod:`rlshape.trainers.recorder`: the run's records (:class:`RunRecorder`,
  :func:`finished_summary`, :func:`clear_partial_run`, :func:`plot_learning_curve`).
"""
from rlshape.config import DEFAULTS, POTENTIAL_KINDS, setting, validate_config
from rlshape.runtime import apply_threads, seed_everything, select_device
from rlshape.tasks import Task, describe_demos, load_task_demos, make_task
from rlshape.trainers.potential_part import fit_potential_from_config, schedule_from_config
from rlshape.trainers.recorder import (
    PARTIAL_OUTPUTS,
    RunRecorder,
    clear_partial_run,
    finished_summary,
    plot_learning_curve,
)

__all__ = ["DEFAULTS", "PARTIAL_OUTPUTS", "POTENTIAL_KINDS", "RunRecorder", "Task",
           "apply_threads", "clear_partial_run", "describe_demos", "fit_potential_from_config",
           "finished_summary", "load_task_demos", "make_task", "plot_learning_curve",
           "schedule_from_config", "seed_everything", "select_device", "setting",
           "validate_config"]
