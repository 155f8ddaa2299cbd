"""SAC + potential-based reward shaping from demonstrations (thesis eq 4.8-4.11).

    python recipes/sac_shaping.py                       # Reach-2D, GAN potential (K=2)
    python recipes/sac_shaping.py potential.kind=nf     # NF potential
    python recipes/sac_shaping.py potential.kind=none   # SAC + BC-init baseline

Same library parts and Trainer as ``td3_shaping.py``
(:func:`rlshape.trainers.make_shaping_trainer` reads the ``sac`` section):
demos → fitted, frozen potential → NLL BC-initialisation of the squashed-Gaussian
actor (eq 4.14) → SAC on the shaped MDP (the entropy bonus enters the target as
−α log π, as in standard SAC) with a 1-step (+ n-step) buffer and a demo buffer
for the actor; checkpoints and ``resume=true`` as in ``td3_shaping.py``. The
thesis left SAC + shaping as future work.
"""
from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from rlshape.config import rename_overrides
from rlshape.trainers.recorder import finished_summary
from rlshape.trainers import make_shaping_trainer


@hydra.main(config_path="config", config_name="sac_shaping", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_dir = hydra.core.hydra_config.HydraConfig.get().runtime.output_dir
    if (cfg.skip_done or cfg.resume) and (done := finished_summary(run_dir)) is not None:
        print(f"skipping {run_dir}: summary.json exists (the run has finished)")
        return done
    run = make_shaping_trainer(cfg, run_dir, exp_name="sac_shaping")
    summary = run.train()
    if summary is None:  # stopped by SIGINT/SIGTERM after a checkpoint
        raise SystemExit(128 + run.signal_received)
    return summary


if __name__ == "__main__":
    sys.argv[1:] = rename_overrides(sys.argv[1:])  # the old flat key names keep working
    main()
