"""A recipe run whose collector batches are acted whole by one policy, in turn: the
frozen BC reference alone for one batch, π alone for the next, and so on, instead of
the per-state mixture of the BC reference proposal (``td3.proposal``). That is the
recipe's ``td3.proposal_rule=turns``, which evaluates π alone. ``--acting mixture``
keeps the run's per-state acting and evaluates π alone too: the control, which no
recipe key gives.

    python benchmarks/ad_hoc/episode_acting.py --env mw-hammer --steps 60000 \\
        --out <run folder> -- demos.quality=suboptimal seed=0 env.eval_episodes=20

Everything else is the TD3 recipe's run with the given overrides
(:func:`rlshape.trainers.make_shaping_trainer`): the same potential, BC
initialisation, replay, updates and IBRL bootstrap target. Only what acts in the
env changes: a batch acted by the reference keeps demonstrator-level data coming in,
a batch acted by π gives the critics π's own actions to be corrected on. The run
folder gets the recipe's ``metrics.csv`` (``eval_*``: π alone;
``proposal/reference_share``: the share of the steps since the last evaluation that
the reference acted). The control patches the run's evaluation, not its acting.
"""
from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from rlshape.models import ProposalPolicy  # noqa: E402
from rlshape.trainers import make_shaping_trainer  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="mw-hammer", help="the recipe's env preset")
    parser.add_argument("--steps", type=int, default=60000, help="env steps (env.total_frames)")
    parser.add_argument("--out", type=Path, required=True, help="run folder to write")
    parser.add_argument("--acting", choices=("turns", "mixture"), default="turns",
                        help="turns: whole batches by the reference and by π in turn; "
                             "mixture: the run's own per-state acting (the control)")
    parser.add_argument("overrides", nargs="*", help="recipe overrides, after --")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    from run_profile import compose  # the recipe's config, composed with the overrides

    turns = ["td3.proposal_rule=turns"] if args.acting == "turns" else []
    cfg = compose(args.env, args.steps, [*args.overrides, *turns])
    torch.set_num_threads(1)
    run = make_shaping_trainer(cfg, str(args.out))
    policy = run.policy
    if not isinstance(policy, ProposalPolicy):
        raise SystemExit("this probe needs the BC reference proposal (td3.proposal=bc|auto)")
    fn = run.evaluation.evaluate  # partial(evaluate, eval_env, policy, **keywords)
    run.evaluation.evaluate = partial(fn.func, fn.args[0], policy.actor, **fn.keywords)
    return run.train()


if __name__ == "__main__":
    main()
