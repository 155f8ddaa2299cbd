"""Evaluate a run's checkpoints with the acting rule's variants: the mixture the run
evaluates (π or the frozen BC reference, per state, by the confident rule), the greedy
rule, π alone and the reference alone.

    python benchmarks/ad_hoc/checkpoint_policies.py RUN_DIR step_000120000 step_000140000 \
        --episodes 50 --out benchmarks/results/<name>/<run>.json

RUN_DIR is a ``recipes/td3_shaping.py`` run folder with ``.hydra/config.yaml`` and
``checkpoints/``, from a run with the BC reference (``td3.proposal=bc|auto``). The run is
rebuilt from its resolved config (the potential is fitted again, then overwritten by the
checkpoint's), each checkpoint is loaded, and every variant plays ``--episodes``
deterministic episodes on the run's evaluation env (success: reached the goal and
stayed, as in the run's own evaluations). Prints and writes success, return and the
reference's share of states per checkpoint and variant. Run it with the code that made
the run (``PYTHONPATH=<worktree>``).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule, TensorDictModuleBase

from rlshape.evaluation import evaluate
from rlshape.models import ProposalPolicy
from rlshape.trainers import make_shaping_trainer
from rlshape.trainers.checkpoint import load_checkpoint


class _Greedy(TensorDictModuleBase):
    """The run's ProposalPolicy with IBRL's greedy rule for the duration of a call."""

    def __init__(self, policy: ProposalPolicy) -> None:
        super().__init__()
        self.policy, self.in_keys, self.out_keys = policy, policy.in_keys, policy.out_keys

    def forward(self, tensordict):
        rule, self.policy.rule = self.policy.rule, "greedy"
        try:
            return self.policy(tensordict)
        finally:
            self.policy.rule = rule


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("checkpoints", nargs="+", help="checkpoint names under checkpoints/")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(1)
    cfg = OmegaConf.load(args.run_dir / ".hydra" / "config.yaml")
    cfg.progress = False
    run = make_shaping_trainer(cfg, tempfile.mkdtemp(prefix="checkpoint_policies_"))
    policy = run.policy
    if not isinstance(policy, ProposalPolicy):
        raise SystemExit(f"{args.run_dir} did not run with the BC reference proposal")
    eval_env = run.evaluation.evaluate.args[0]  # partial(evaluate, eval_env, ...)
    reference = TensorDictModule(policy.proposal, in_keys=[policy.proposal.in_key],
                                 out_keys=policy.out_keys)
    variants = {"mixture (confident rule)": policy, "greedy rule": _Greedy(policy),
                "pi alone": policy.actor, "reference alone": reference}
    result = {"run_dir": str(args.run_dir), "episodes": args.episodes, "checkpoints": {}}
    for name in args.checkpoints:
        load_checkpoint(run.trainer, args.run_dir / "checkpoints" / name)
        rows = result["checkpoints"][name] = {}
        for label, acting in variants.items():
            policy.reset_share()
            torch.manual_seed(0)
            row = evaluate(eval_env, acting, num_episodes=args.episodes,
                           max_steps=int(cfg.env.horizon))
            share = policy.reference_share
            row["reference_share"] = None if share != share else round(share, 4)  # NaN: unused
            rows[label] = row
            print(f"{name} {label}: {row}", flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
