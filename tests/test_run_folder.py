"""A run folder that holds a run is never cleared unless the user asks for it; a
resume is checked against the checkpoint's config and never refits the potential."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from test_trainers import build, snapshot

from rlshape.trainers.run_folder import RunFolderError, config_differences


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory) -> Path:
    """A tiny run with checkpoints at 200 and 400 env steps and no summary.json:
    what a run stopped after its second checkpoint leaves."""
    run_dir = tmp_path_factory.mktemp("interrupted")
    build(run_dir, "checkpoint.every=200", "potential.scale=auto").train()
    (run_dir / "summary.json").unlink()
    assert sorted(p.name for p in (run_dir / "checkpoints").glob("step_*")) == [
        "step_000000200", "step_000000400"]
    return run_dir


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_checkpoints_are_kept_without_resume_or_overwrite(interrupted, tmp_path):
    run_dir = _copy(interrupted, tmp_path / "run")
    before = snapshot(run_dir)
    with pytest.raises(RunFolderError, match="resume=true to continue it, or overwrite=true"):
        build(run_dir, "checkpoint.every=200", "potential.scale=auto")
    assert snapshot(run_dir) == before


@pytest.mark.parametrize("damage", ["missing", "empty", "garbage", "names-nothing"])
def test_a_broken_latest_json_falls_back_to_the_newest_verified_checkpoint(
        interrupted, tmp_path, damage):
    run_dir = _copy(interrupted, tmp_path / "run")
    latest = run_dir / "checkpoints" / "latest.json"
    if damage == "missing":
        latest.unlink()
    else:
        latest.write_text({"empty": "{}", "garbage": "{not json",
                           "names-nothing": json.dumps({"name": "step_000099999"})}[damage])
    with pytest.warns(UserWarning, match="using the newest checkpoint that verifies"):
        run = build(run_dir, "checkpoint.every=200", "potential.scale=auto", "resume=true")
    assert run.resumed_from.name == "step_000000400"
    assert (run_dir / "checkpoints" / "step_000000200").is_dir()  # nothing deleted


def test_a_corrupted_newest_checkpoint_falls_back_to_the_previous_one(interrupted, tmp_path):
    run_dir = _copy(interrupted, tmp_path / "run")
    (run_dir / "checkpoints" / "latest.json").unlink()
    newest = run_dir / "checkpoints" / "step_000000400"
    victim = max((p for p in newest.rglob("*") if p.is_file() and p.name != "checksums.json"),
                 key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[:-8])
    with pytest.warns(UserWarning, match="step_000000200"):
        run = build(run_dir, "checkpoint.every=200", "potential.scale=auto", "resume=true")
    assert run.resumed_from.name == "step_000000200"


@pytest.mark.parametrize("override, key, old, new", [
    ("seed=1", "seed", "0", "1"),
    ("potential.kind=gan", "potential.kind", "'nf'", "'gan'"),
    ("potential.kind=none", "potential.kind", "'nf'", "'none'"),
    ("td3.hidden=[64]", "td3.hidden", "[32]", "[64]"),
    ("td3.gamma=0.9", "td3.gamma", "0.95", "0.9"),
    ("method=td3_bc_1e-4", "method_name", "'shaping_nf'", "'td3_bc_1e-4'"),
])
def test_resume_refuses_a_config_that_changes_the_run(interrupted, tmp_path, override, key,
                                                      old, new):
    run_dir = _copy(interrupted, tmp_path / "run")
    before = snapshot(run_dir)
    with pytest.raises(RunFolderError) as err:
        build(run_dir, "checkpoint.every=200", "potential.scale=auto", "resume=true", override)
    assert f"{key}: {old} in the checkpoint, {new} in this command" in str(err.value)
    assert "overwrite=true" in str(err.value)
    assert snapshot(run_dir) == before


def test_resume_loads_the_potential_and_k_instead_of_refitting(interrupted, tmp_path,
                                                               monkeypatch):
    import rlshape.potentials.base as base
    import rlshape.potentials.ensemble as ensemble

    run_dir = _copy(interrupted, tmp_path / "run")
    fresh = build(tmp_path / "fresh", "checkpoint.every=200", "potential.scale=auto")
    saved_k = float(fresh.loss.potential.scale)

    def no_fit(*args, **kwargs):
        raise AssertionError("a resumed run refitted its potential")

    monkeypatch.setattr(base, "fit_stacked", no_fit)
    monkeypatch.setattr(ensemble, "fit_stacked", no_fit)
    with pytest.raises(AssertionError, match="refitted"):  # the patch does stop a fit
        build(tmp_path / "other", "potential.scale=auto")
    run = build(run_dir, "checkpoint.every=200", "potential.scale=auto", "resume=true")
    assert run.resumed_from.name == "step_000000400"
    assert float(run.loss.potential.scale) == pytest.approx(saved_k)
    fitted = fresh.loss.potential.state_dict()
    for name, value in run.loss.potential.state_dict().items():
        assert (value == fitted[name]).all(), name
    summary = run.train()
    assert summary["env_steps"] == 600


def test_run_control_keys_may_change_on_resume(interrupted, tmp_path):
    run_dir = _copy(interrupted, tmp_path / "run")
    run = build(run_dir, "checkpoint.every=300", "potential.scale=auto", "resume=true",
                "env.total_frames=800", "diagnostics=false")
    assert run.resumed_from is not None
    assert config_differences({"a": {"b": 1}, "progress": True},
                              {"a": {"b": 2}, "progress": False}) == [("a.b", 1, 2)]


def test_overwrite_starts_over_and_a_finished_run_is_refused(interrupted, tmp_path):
    run_dir = _copy(interrupted, tmp_path / "run")
    (run_dir / "notes.txt").write_text("mine")
    run = build(run_dir, "checkpoint.every=200", "potential.scale=auto", "overwrite=true")
    assert run.resumed_from is None and not (run_dir / "checkpoints").exists()
    assert not (run_dir / "metrics.csv").exists() and (run_dir / "notes.txt").exists()
    run.train()
    before = snapshot(run_dir)
    with pytest.raises(RunFolderError, match="holds a finished run"):
        build(run_dir, "potential.scale=auto")
    with pytest.raises(ValueError, match="resume=true and overwrite=true contradict"):
        build(run_dir, "resume=true", "overwrite=true")
    assert snapshot(run_dir) == before


def test_outputs_without_a_checkpoint_need_skip_done_or_overwrite(tmp_path):
    (tmp_path / "metrics.csv").write_text("step,eval_success\n0,1.0\n")
    with pytest.raises(RunFolderError, match=r"without a checkpoint \(metrics.csv\)"):
        build(tmp_path)
    assert (tmp_path / "metrics.csv").exists()
    run = build(tmp_path, "skip_done=true")  # the harness: a killed cell restarts
    assert run.resumed_from is None and not (tmp_path / "metrics.csv").exists()


def test_a_checkpoint_recorded_in_the_old_flat_layout_resumes(tmp_path):
    """Checkpoints of earlier versions record ``potential.epochs``, ``td3.bc_lambda``,
    ... and no ``experimental.distill``: the same run resumes, a changed run does not."""
    from omegaconf import OmegaConf

    from test_trainers import compose

    from rlshape.config import ALIASES, REMOVED
    from rlshape.trainers.run_folder import RUN_CONFIG, check_resume_config

    current = OmegaConf.to_container(compose(), resolve=True)
    old = json.loads(json.dumps(current))
    for flat, grouped in ALIASES.items():
        if flat.startswith("sac."):
            continue
        if grouped in REMOVED:  # a key since removed, recorded at what the code now does
            head, _, name = flat.rpartition(".")
            old[head][name] = REMOVED[grouped][0]
            continue
        *parents, leaf = grouped.split(".")
        node = old
        for part in parents:
            node = node[part]
        value = node.pop(leaf)
        head, _, name = flat.rpartition(".")
        if flat != "potential.distill":  # a hidden `+` key then: absent from old configs
            old[head][name] = value
    for key in ("bc_anchor", "bc_anchor_until"):  # newer keys: absent from old configs
        del old["experimental"][key]
    assert [old.pop("experimental"), old.pop("method"), old["potential"].pop("fit"),
            old["potential"].pop("auto_scale")] == [{}] * 4  # every grouped key has an old place
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    check_resume_config(tmp_path, current)  # the same run: no difference
    old["td3"]["critic_warmup"] = 5
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    with pytest.raises(RunFolderError, match="experimental.critic_warmup: 5 in the checkpoint, 0"):
        check_resume_config(tmp_path, current)


def test_a_sac_checkpoint_from_before_its_td3_options_resumes(tmp_path):
    """SAC configs recorded before ``experimental.critic_warmup``, ``sac.nstep_clear``,
    ``bc.val_fraction``, ``bc.patience`` and ``bc.nll_beta`` existed ran with 0, no
    clearing, no held-out split and eq 4.14's NLL: they resume with today's defaults,
    and not with other values."""
    from omegaconf import OmegaConf

    from test_trainers import compose

    from rlshape.trainers.run_folder import RUN_CONFIG, check_resume_config

    current = OmegaConf.to_container(compose(name="sac_shaping"), resolve=True)
    old = json.loads(json.dumps(current))
    del old["experimental"]["critic_warmup"], old["sac"]["nstep_clear"]
    del old["bc"]["val_fraction"], old["bc"]["patience"], old["bc"]["nll_beta"]
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    check_resume_config(tmp_path, current)
    changed = json.loads(json.dumps(current))
    changed["sac"]["nstep_clear"] = True
    with pytest.raises(RunFolderError, match="sac.nstep_clear: False in the checkpoint, True"):
        check_resume_config(tmp_path, changed)
