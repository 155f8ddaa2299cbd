"""Run TorchRL's own ``TestTD3`` and ``TestSAC`` on ``PotentialShapingLoss`` with Φ ≡ 0.

TorchRL's wheel ships no tests, so this needs a checkout of its source
(https://github.com/pytorch/rl; the tests of the installed minor version)::

    python tests/torchrl_suite.py /path/to/pytorch-rl [--reads none|action] [pytest args]

It writes two small test modules next to TorchRL's ``test/objectives/test_ddpg.py``
and ``test_sac.py`` (in a temporary copy of that folder, so the checkout is left
as it was) that replace the names ``TD3Loss`` / ``SACLoss`` inside TorchRL's test
modules by a constructor returning ``PotentialShapingLoss(TD3Loss | SACLoss,
potential=<Φ ≡ 0>, **the test's arguments)``, then runs pytest on them: every
TorchRL TD3/SAC test then builds, calls and checks the shaped loss instead of the
stock one, with rlshape's defaults (the fused update wherever its networks allow).

``--reads none`` (default): Φ reads no batch entry (it returns zeros of the batch
shape), so it fits every test's keys; ``--reads action``: Φ reads the action, which
follows the loss's ``set_keys`` (the key mapping is exercised too).

``tests/test_torchrl_suite.py`` runs this (``-m slow``) when the environment
variable ``TORCHRL_SRC`` names such a checkout.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ZERO = '''\
import os
import torch
from tensordict.nn import TensorDictModuleBase
from rlshape.objectives import PotentialShapingLoss

READS = os.environ.get("RLSHAPE_ZERO_PHI_READS", "none")


class ZeroPotential(TensorDictModuleBase):
    """Φ ≡ 0, reading nothing (``none``) or the loss's action (``action``)."""

    def __init__(self):
        super().__init__()
        self.in_keys = [] if READS == "none" else ["action"]
        self.out_keys = ["potential"]

    def forward(self, td):
        if READS == "none":
            return td.set("potential", torch.zeros(*td.batch_size, 1))
        return td.set("potential", torch.zeros_like(td.get("action")[..., :1]))


def shaped(base):
    """A stand-in for ``base`` whose instances are PotentialShapingLoss(base, Φ ≡ 0)."""

    class Shaped(base):
        def __new__(cls, actor_network=None, qvalue_network=None, *args, **kwargs):
            if args:
                raise TypeError(f"{base.__name__} takes two positional arguments")
            return PotentialShapingLoss(base, actor_network=actor_network,
                                        qvalue_network=qvalue_network,
                                        potential=ZeroPotential(), **kwargs)

    Shaped.__name__ = Shaped.__qualname__ = base.__name__
    return Shaped
'''

WRAPPERS = {
    "test_rlshape_td3.py": ("test_ddpg", "TD3Loss", "TestTD3"),
    "test_rlshape_sac.py": ("test_sac", "SACLoss", "TestSAC"),
}


def write_suite(torchrl_src: Path, into: Path) -> Path:
    """Copy TorchRL's ``test/objectives`` into ``into`` and add the wrappers; returns
    the copied folder."""
    source = torchrl_src / "test" / "objectives"
    missing = [m for m, _, _ in WRAPPERS.values() if not (source / f"{m}.py").exists()]
    if missing:
        raise FileNotFoundError(f"{source} has no {missing}: pass the root of a pytorch/rl "
                                "checkout whose tests match the installed TorchRL")
    folder = into / "objectives"
    shutil.copytree(source, folder)
    (folder / "_rlshape_zero.py").write_text(ZERO)
    for name, (module, loss, cls) in WRAPPERS.items():
        (folder / name).write_text(
            f"import _rlshape_zero, {module}\n"
            f"from torchrl.objectives import {loss}\n"
            f"{module}.{loss} = _rlshape_zero.shaped({loss})\n"
            f"from {module} import {cls}  # noqa: E402,F401\n")
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("torchrl_src", type=Path, help="root of a pytorch/rl checkout")
    parser.add_argument("--reads", choices=["none", "action"], default="none",
                        help="what Φ ≡ 0 reads from the batch")
    args, pytest_args = parser.parse_known_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_suite(args.torchrl_src.resolve(), Path(tmp))
        env = {"RLSHAPE_ZERO_PHI_READS": args.reads}
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
               "-o", "addopts=", *WRAPPERS, *pytest_args]
        return subprocess.call(cmd, cwd=folder, env={**os.environ, **env})


if __name__ == "__main__":
    raise SystemExit(main())
