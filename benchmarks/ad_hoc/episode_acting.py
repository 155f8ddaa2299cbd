"""A recipe run whose collector batches are acted whole by one policy, in turn: the
frozen BC reference alone for one batch, π alone for the next, and so on, instead of
the per-state mixture of the BC reference proposal (``td3.proposal``). Evaluations
play π alone. ``--acting mixture`` keeps the run's per-state acting and only evaluates
π alone: the control.

    python benchmarks/ad_hoc/episode_acting.py --env mw-hammer --steps 60000 \\
        --out <run folder> -- demos.quality=suboptimal seed=0 env.eval_episodes=20

Everything else is the TD3 recipe's run with the given overrides
(:func:`rlshape.trainers.make_shaping_trainer`): the same potential, BC
initialisation, replay, updates and IBRL bootstrap target. Only what acts in the
env changes: a batch acted by the reference keeps demonstrator-level data coming in,
a batch acted by π gives the critics π's own actions to be corrected on. The run
folder gets the recipe's ``metrics.csv`` (``eval_*``: π alone;
``proposal/reference_share``: the share of the steps since the last evaluation that
the reference acted). A probe, not a library option: it patches the run's
:class:`~rlshape.objectives.ProposalPolicy` instance.
"""
from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

import torch
from tensordict import TensorDictBase

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from rlshape.objectives import ProposalPolicy  # noqa: E402
from rlshape.trainers import make_shaping_trainer  # noqa: E402


class WholeBatchActing(ProposalPolicy):
    """:class:`ProposalPolicy` whose ``forward`` writes one policy's action for every
    state: the reference's while :attr:`reference_turn`, else π's (the parent's
    π-alone acting, with :attr:`reference_acts` off). Make one with
    :func:`whole_batch_acting`."""

    reference_turn: bool = True

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.reference_turn:
            return super().forward(tensordict)
        obs = tensordict.get(self.proposal.in_key)
        n = obs[..., 0].numel()
        self._seen += n
        self._chosen += n
        return tensordict.set(self.out_keys[0], self.proposal(obs))


def whole_batch_acting(policy: ProposalPolicy) -> WholeBatchActing:
    """Turn the run's ``policy`` into a :class:`WholeBatchActing` in place (the
    collector, the loss hooks and the checkpoints keep their reference to it)."""
    policy.__class__ = WholeBatchActing
    policy.reference_acts = False  # π's turns: ProposalPolicy's π-alone acting
    return policy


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

    cfg = compose(args.env, args.steps, list(args.overrides))
    torch.set_num_threads(1)
    run = make_shaping_trainer(cfg, str(args.out))
    policy = run.policy
    if not isinstance(policy, ProposalPolicy):
        raise SystemExit("this probe needs the BC reference proposal (td3.proposal=bc|auto)")
    actor = policy.actor
    if args.acting == "turns":
        whole_batch_acting(policy)

        def take_turns() -> None:
            policy.reference_turn = not policy.reference_turn

        run.trainer.register_op("post_steps", take_turns)
    fn = run.evaluation.evaluate  # partial(evaluate, eval_env, policy, **keywords)
    run.evaluation.evaluate = partial(fn.func, fn.args[0], actor, **fn.keywords)
    return run.train()


if __name__ == "__main__":
    main()
