"""rlshape's docstring examples: there are enough of them, on the public API.

The examples themselves run as doctests in the README's test command
(``python -m pytest -q -n 2 --doctest-modules rlshape tests``); this module checks that
they exist where users look for them and that the command keeps running them.
"""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "rlshape"


def _example_lines() -> dict[str, int]:
    return {str(p.relative_to(ROOT)): p.read_text().count(">>> ")
            for p in PACKAGE.rglob("*.py") if ">>> " in p.read_text()}


def test_there_are_examples():
    lines = _example_lines()
    assert len(lines) >= 3 and sum(lines.values()) >= 30, lines


def test_public_entry_points_have_examples():
    lines = _example_lines()
    for module in ["rlshape/potentials/flow.py", "rlshape/potentials/gan.py",
                   "rlshape/potentials/ensemble.py", "rlshape/objectives/shaping.py",
                   "rlshape/envs/__init__.py"]:
        assert lines.get(module, 0) > 0, f"{module} has no >>> example"


def test_readme_test_command_runs_the_doctests():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = re.search(r"python -m pytest -q[^\n`]*", readme).group(0)
    assert "--doctest-modules rlshape" in command
    assert command in ci
