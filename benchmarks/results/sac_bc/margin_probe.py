"""The probe behind margin_probe.csv: SAC's eq 4.14 BC on PickAndPlace with the margin
by which the demo actions are pulled inside the action box varied (``bc_nll_loss``
uses 1e-4 of the box's width; this probe replaces it for the run).

    python benchmarks/results/sac_bc/margin_probe.py <margin> <tag> <run dir> [overrides...]

It builds the SAC recipe's run (PickAndPlace, sub-optimal demos, no potential, 400 env
steps, 50 evaluation episodes) and trains it; the evaluation at step 0 in
``<run dir>/<tag>/metrics.csv`` is the cloned actor's success.
"""
import json
import sys
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

import rlshape.objectives.bc as bc
from rlshape.config import rename_overrides
from rlshape.trainers import make_shaping_trainer

margin, tag, out, extra = float(sys.argv[1]), sys.argv[2], Path(sys.argv[3]), sys.argv[4:]


def nll(actor, batch, action_key="action", *, low=-1.0, high=1.0, beta=0.0):
    low_t = torch.as_tensor(low, dtype=batch.get(action_key).dtype)
    high_t = torch.as_tensor(high, dtype=low_t.dtype)
    eps = margin * (high_t - low_t)
    action = batch.get(action_key).clamp(low_t + eps, high_t - eps)
    return -actor.get_dist(batch.exclude(action_key)).log_prob(action).mean()


bc.bc_nll_loss = nll  # pretrain_bc reads it from its module
config = Path(__file__).resolve().parents[3] / "recipes" / "config"
with initialize_config_dir(str(config), version_base="1.3"):
    cfg = compose("sac_shaping", overrides=rename_overrides([
        "env=fetch-pick-place", "demos.quality=suboptimal", "potential.kind=none",
        "env.total_frames=400", "env.eval_episodes=50", "progress=false",
        "logger.backends=csv", "overwrite=true", *extra]))
start = time.time()
make_shaping_trainer(cfg, str(out / tag), exp_name="probe").train()
print(json.dumps({"tag": tag, "margin": margin, "extra": extra, "wall": time.time() - start}))
