"""The default PickAndPlace slice of ``benchmarks/run_profile.py`` with another number of
MAF transforms per flow, to price a cheaper potential (the probe behind the
``fetch-pick-place_16k_s20_transforms*`` results).

    python benchmarks/ad_hoc/run_profile_transforms.py 2 --out <folder outside the repo>

It sets ``FlowPotential``'s ``num_transforms`` for the whole process and runs
``run_profile.main`` on the defaults; the output is named ``transforms<N>``. It was
written before the recipes had a key for it: ``python benchmarks/run_profile.py --
potential.flow_transforms=N`` now runs the same slice through the config.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import run_profile  # noqa: E402

from rlshape.potentials import flow  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("transforms", type=int)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    init = flow.FlowPotential.__init__

    def with_transforms(self, *a, num_transforms: int = 4, **k):
        init(self, *a, num_transforms=args.transforms, **k)

    flow.FlowPotential.__init__ = with_transforms
    run_profile.main(["--name", f"transforms{args.transforms}", "--out", args.out])


if __name__ == "__main__":
    main()
