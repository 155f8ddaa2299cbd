"""Demo datasets: save/load, validation, Minari import/export, the rlshape-demos CLI."""
from __future__ import annotations

import os

import pytest
import torch
from tensordict import TensorDict

from rlshape.data.datasets import (
    export_minari,
    import_minari,
    load_demos,
    save_demos,
    validate_demos,
)
from rlshape.envs import expert_demos, make_env


def _assert_same(a, b) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    assert a.batch_size == b.batch_size
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype, key
        assert torch.equal(x, y), key


@pytest.fixture(scope="module")
def demos():
    return expert_demos("reach2d", 3, quality="optimal", noise=0.05, seed=1)


def test_save_load_round_trip(demos, tmp_path):
    path = save_demos(demos, tmp_path / "reach")
    loaded = load_demos(path)
    _assert_same(demos, loaded)
    assert not loaded.is_memmap()  # in memory, independent of the files
    # validated against an env's specs
    _assert_same(demos, load_demos(path, env=make_env("reach2d")))
    with pytest.raises(ValueError, match="observation"):
        load_demos(path, observation_dim=3)
    with pytest.raises(ValueError, match="action"):
        load_demos(path, action_low=-0.5, action_high=0.5)


def test_save_refuses_to_overwrite(demos, tmp_path):
    path = save_demos(demos, tmp_path / "d")
    with pytest.raises(FileExistsError):
        save_demos(demos[:5], path)
    _assert_same(load_demos(path), demos)
    save_demos(demos[:5], path, overwrite=True)
    _assert_same(load_demos(path), demos[:5])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # no temp dirs left


def test_failed_save_leaves_nothing(demos, tmp_path, monkeypatch):
    def boom(self, *args, **kwargs):
        raise OSError("disk full")

    target = tmp_path / "d"
    monkeypatch.setattr(TensorDict, "memmap", boom)
    with pytest.raises(OSError, match="disk full"):
        save_demos(demos, target)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    # a failed overwrite keeps the old dataset intact
    save_demos(demos, target)
    monkeypatch.setattr(TensorDict, "memmap", boom)
    with pytest.raises(OSError):
        save_demos(demos[:4], target, overwrite=True)
    monkeypatch.undo()
    _assert_same(load_demos(target), demos)
    assert [p.name for p in tmp_path.iterdir()] == ["d"]


def test_load_missing_path(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_demos(tmp_path / "nope")


def _good(n=6, obs_dim=3, act_dim=2):
    return TensorDict({
        "observation": torch.zeros(n, obs_dim),
        "action": torch.zeros(n, act_dim),
        "episode": torch.zeros(n, dtype=torch.int64),
        "step": torch.arange(n),
        "next": TensorDict({"observation": torch.zeros(n, obs_dim),
                            "reward": -torch.ones(n, 1)}, [n]),
    }, [n])


def _with(td, key, value):
    td = td.clone()
    td.set(key, value)
    return td


BAD = {
    "missing observation": (lambda: _good().exclude("observation"), "observation"),
    "missing action": (lambda: _good().exclude("action"), "action"),
    "empty": (lambda: _good()[:0], "empty"),
    "integer observation": (lambda: _with(_good(), "observation", torch.zeros(6, 3, dtype=torch.int64)), "observation"),
    "bool action": (lambda: _with(_good(), "action", torch.zeros(6, 2, dtype=torch.bool)), "action"),
    "1-d observation": (lambda: _good().exclude("observation").set("observation", torch.zeros(6)), "observation"),
    "3-d action": (lambda: _good().exclude("action").set("action", torch.zeros(6, 2, 1)), "action"),
    "nan observation": (lambda: _with(_good(), "observation", torch.full((6, 3), float("nan"))), "observation"),
    "inf action": (lambda: _with(_good(), "action", torch.full((6, 2), float("inf"))), "action"),
    "nan reward": (lambda: _with(_good(), ("next", "reward"), torch.full((6, 1), float("nan"))), "next.reward"),
    "next observation mismatch": (
        lambda: _good().exclude(("next", "observation")).set(("next", "observation"), torch.zeros(6, 4)),
        "next.observation"),
    "float episode": (lambda: _with(_good(), "episode", torch.zeros(6)), "episode"),
    "two batch dims": (lambda: _good().reshape(2, 3), "batch"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_validate_rejects_bad_inputs(case):
    build, field = BAD[case]
    with pytest.raises(ValueError, match=field):
        validate_demos(build())


def test_validate_dims_bounds_and_type():
    good = _good()
    assert validate_demos(good, observation_dim=3, action_dim=2, action_low=-1, action_high=1) is good
    with pytest.raises(ValueError, match="observation_dim"):
        validate_demos(good, observation_dim=4)
    with pytest.raises(ValueError, match="action_dim"):
        validate_demos(good, action_dim=4)
    out = _with(good, "action", torch.tensor([[0.0, 1.5]] * 6))
    with pytest.raises(ValueError, match="action_high"):
        validate_demos(out, action_low=-1.0, action_high=1.0)
    with pytest.raises(ValueError, match="action_low"):
        validate_demos(_with(good, "action", -out["action"]), action_low=[-1.0, -1.0], action_high=1.0)
    with pytest.raises(ValueError, match="TensorDict"):
        validate_demos({"observation": torch.zeros(2, 2)})
    with pytest.raises(ValueError, match="action_low"):
        validate_demos(good, action_low=[-1.0, -1.0, -1.0])
    with pytest.raises(ValueError, match="empty"):
        save_demos(good[:0], "/nonexistent/never-written")


def test_minari_round_trip(demos, tmp_path):
    pytest.importorskip("minari")
    root = tmp_path / "minari"
    before = os.environ.get("MINARI_DATASETS_PATH")
    dataset = export_minari(demos, "rlshape/reach2d/test-v0", root=root)
    assert os.environ.get("MINARI_DATASETS_PATH") == before  # restored
    assert dataset.total_episodes == 3 and dataset.total_steps == demos.shape[0]
    # by id under root, and by path
    _assert_same(demos, import_minari("rlshape/reach2d/test-v0", root=root))
    _assert_same(demos, import_minari(root / "rlshape" / "reach2d" / "test-v0"))
    _assert_same(demos, import_minari(dataset))
    with pytest.raises(ValueError, match="already exists"):
        export_minari(demos, "rlshape/reach2d/test-v0", root=root)


def test_minari_round_trip_robotics(tmp_path):
    pytest.importorskip("minari")
    pytest.importorskip("mujoco")
    demos = expert_demos("peg2d", 2, quality="suboptimal", noise=0.1, seed=0)
    export_minari(demos, "rlshape/peg2d/test-v0", root=tmp_path)
    back = import_minari("rlshape/peg2d/test-v0", root=tmp_path)
    _assert_same(demos, back)
    path = save_demos(back, tmp_path / "peg2d")
    _assert_same(demos, load_demos(path, env=make_env("peg2d")))


def test_cli_make_and_info(tmp_path, capsys):
    from rlshape.demos import main

    argv = ["make", "--env", "reach2d", "--episodes", "2", "--quality", "suboptimal",
            "--out", str(tmp_path), "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "expert success rate: 100.0%" in out
    path = tmp_path / "reach2d_suboptimal_2ep_seed0"
    demos = load_demos(path)
    assert int(demos["episode"].max()) == 1
    assert main(argv) == 1  # refuses to overwrite
    assert main(argv + ["--overwrite"]) == 0
    assert main(["info", str(path)]) == 0
    assert '"episodes": 2' in capsys.readouterr().out
    assert main(["make", "--env", "nope", "--out", str(tmp_path), "--no-progress"]) == 2


def test_cli_make_robotics_with_minari(tmp_path, capsys):
    pytest.importorskip("mujoco")
    pytest.importorskip("minari")
    from rlshape.demos import main

    assert main(["make", "--env", "peg3d", "--episodes", "2", "--out", str(tmp_path),
                 "--minari", "rlshape/peg3d/cli-v0", "--minari-root", str(tmp_path / "m"),
                 "--no-progress"]) == 0
    assert "exported Minari dataset" in capsys.readouterr().out
    _assert_same(load_demos(tmp_path / "peg3d_optimal_2ep_seed0"),
                 import_minari("rlshape/peg3d/cli-v0", root=tmp_path / "m"))
