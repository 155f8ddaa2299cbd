"""Saved demo datasets that cannot be trusted are refused, and never modified by a load."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
import torch

from rlshape.data import load_demos, save_demos
from rlshape.data.datasets import META_FILE
from rlshape.data.integrity import load_memmap_verified, record_files
from rlshape.envs import expert_demos


@pytest.fixture(scope="module")
def demos():
    return expert_demos("reach2d", 2, quality="optimal", noise=0.05, seed=3)


@pytest.fixture
def saved(demos, tmp_path) -> Path:
    return save_demos(demos, tmp_path / "reach")


def _snapshot(root: Path) -> dict[str, tuple[int, int, bytes]]:
    """Size, modification time and bytes of every file under ``root``."""
    return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted(root.rglob("*")) if p.is_file()}


def _assert_same(a, b) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert a.get(key).dtype == b.get(key).dtype and torch.equal(a.get(key), b.get(key)), key


def _make_legacy(path: Path) -> None:
    """Turn a dataset into one saved before checksums were recorded."""
    meta = json.loads((path / META_FILE).read_text())
    del meta["files"], meta["metadata_sha256"]
    (path / META_FILE).write_text(json.dumps(meta, indent=2))


def test_save_records_every_file_and_the_round_trip_is_exact(demos, saved):
    files = json.loads((saved / META_FILE).read_text())["files"]
    assert {"observation.memmap", "action.memmap", "meta.json", "next/reward.memmap",
            "next/meta.json"} <= set(files)
    assert META_FILE not in files
    assert files["observation.memmap"]["size"] == demos["observation"].numel() * 4
    assert files == record_files(saved, exclude=(META_FILE,))
    before = _snapshot(saved)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a verified dataset loads without a warning
        loaded = load_demos(saved)
    _assert_same(demos, loaded)
    assert not loaded.is_memmap()
    assert _snapshot(saved) == before  # a successful load writes nothing either


def test_truncated_file_is_refused_and_left_unchanged(saved):
    target = saved / "observation.memmap"
    target.write_bytes(b"\x00\x01")  # the case of the issue: it used to load as zeros
    before = _snapshot(saved)
    with pytest.raises(ValueError, match=r"observation\.memmap is truncated: 2 bytes"):
        load_demos(saved)
    assert _snapshot(saved) == before
    assert target.stat().st_size == 2 and target.read_bytes() == b"\x00\x01"


def test_bit_flip_is_refused_and_left_unchanged(saved):
    target = saved / "next" / "reward.memmap"
    data = bytearray(target.read_bytes())
    data[5] ^= 0x10
    target.write_bytes(bytes(data))
    before = _snapshot(saved)
    with pytest.raises(ValueError, match=r"next/reward\.memmap is corrupted: its SHA-256"):
        load_demos(saved)
    assert _snapshot(saved) == before


def test_missing_longer_and_corrupted_files_are_refused(saved):
    (saved / "action.memmap").unlink()
    with pytest.raises(ValueError, match=r"action\.memmap is missing"):
        load_demos(saved)
    (saved / "action.memmap").write_bytes(b"")
    with pytest.raises(ValueError, match=r"action\.memmap is truncated: 0 bytes"):
        load_demos(saved)
    with (saved / "step.memmap").open("ab") as fh:
        fh.write(b"\x00" * 8)
    meta = json.loads((saved / META_FILE).read_text())
    meta["files"].pop("action.memmap")  # skip to the next problem
    meta.pop("metadata_sha256")  # (an edit the metadata's digest would otherwise catch first)
    (saved / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"step\.memmap is longer than saved"):
        load_demos(saved)
    (saved / META_FILE).write_text('{"format": "rlshape-demos", "fil')
    with pytest.raises(ValueError, match=rf"{META_FILE} is corrupted"):
        load_demos(saved)


def test_recorded_paths_cannot_leave_the_dataset(saved):
    meta = json.loads((saved / META_FILE).read_text())
    meta["files"]["../elsewhere.memmap"] = {"size": 0, "sha256": ""}
    meta.pop("metadata_sha256")
    (saved / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="not a path inside"):
        load_demos(saved)


def test_legacy_dataset_warns_and_loads(demos, saved):
    _make_legacy(saved)
    before = _snapshot(saved)
    with pytest.warns(UserWarning, match="cannot be verified"):
        loaded = load_demos(saved)
    _assert_same(demos, loaded)
    assert _snapshot(saved) == before


def test_legacy_dataset_truncated_or_missing_file_is_still_refused(saved):
    _make_legacy(saved)
    (saved / "observation.memmap").write_bytes(b"\x00\x01")
    before = _snapshot(saved)
    with pytest.warns(UserWarning, match="cannot be verified"), \
            pytest.raises(ValueError, match=r"observation\.memmap is truncated: 2 bytes"):
        load_demos(saved)
    assert _snapshot(saved) == before  # TensorDict.load_memmap used to grow it back
    (saved / "observation.memmap").unlink()
    (saved / "next" / "reward.memmap").unlink()
    with pytest.warns(UserWarning), pytest.raises(ValueError, match=r"next\.reward.*missing"):
        load_memmap_verified(saved, None, exclude=(META_FILE,), expected_keys=["next.reward"])
