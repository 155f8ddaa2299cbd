"""TD3 + potential-based reward shaping from demonstrations (thesis Algorithm 2).

    python recipes/td3_shaping.py                       # Reach-2D, NF potential (K=2)
    python recipes/td3_shaping.py potential.kind=gan    # GAN potential
    python recipes/td3_shaping.py method=td3_bc_1e-4    # a baseline preset (recipes/config/method/)
    python recipes/td3_shaping.py potential.kind=none   # TD3 + BC-init baseline
    python recipes/td3_shaping.py potential.kind=none bc.epochs=0   # plain TD3
    python recipes/td3_shaping.py potential.kind=none method.bc_lambda=0.01 [method.q_filter=true]
                                                        # TD3+BC(λ) (+ Q-filter), eq 5.1
    python recipes/td3_shaping.py env=peg3d seed=1 potential.scale=2
    python recipes/td3_shaping.py checkpoint.every=2000 hydra.run.dir=runs/a   # checkpoints;
    python recipes/td3_shaping.py checkpoint.every=2000 hydra.run.dir=runs/a resume=true
    python recipes/td3_shaping.py hydra.run.dir=runs/a overwrite=true   # start runs/a over
    python recipes/td3_shaping.py env=peg2d demos.path=demos/peg2d_suboptimal_40ep_seed0
                                                        # your own saved demos

Steps: demos → fit the potential(s) → BC-initialise the actor → TD3 on the shaped
MDP with a TorchRL Collector and Trainer (:func:`rlshape.trainers.make_shaping_trainer`):
a 1-step (+ n-step) replay buffer, a demo buffer for the actor, soft target
updates, periodic deterministic evaluation, checkpoints every
``checkpoint.every`` env steps and on SIGINT/SIGTERM. Writes ``metrics.csv``,
``summary.json``, ``learning_curve.png`` and ``actor.pt`` into the run folder.
"""
from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from rlshape.config import rename_overrides
from rlshape.trainers.recorder import finished_summary
from rlshape.trainers import make_shaping_trainer


@hydra.main(config_path="config", config_name="td3_shaping", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_dir = hydra.core.hydra_config.HydraConfig.get().runtime.output_dir
    if (cfg.skip_done or cfg.resume) and (done := finished_summary(run_dir)) is not None:
        print(f"skipping {run_dir}: summary.json exists (the run has finished)")
        return done
    # a folder holding a run is continued (resume=true), replaced (overwrite=true) or
    # refused; a cell killed before its first checkpoint restarts (skip_done=true)
    run = make_shaping_trainer(cfg, run_dir, exp_name="td3_shaping")
    summary = run.train()
    if summary is None:  # stopped by SIGINT/SIGTERM after a checkpoint
        raise SystemExit(128 + run.signal_received)
    return summary


if __name__ == "__main__":
    sys.argv[1:] = rename_overrides(sys.argv[1:])  # the old flat key names keep working
    main()
