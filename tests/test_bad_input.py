"""Bad input is refused by name, before anything is fitted or written: config values
out of range, bad demos at every entry point, the demos CLI's mistakes, and the
recipes' own-demos sources (``demos.path``)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from test_trainers import ROOT, TINY, build, compose, snapshot

from rlshape.config import validate_config


@pytest.mark.parametrize("override, message", [
    ("td3.gamma=1.5", "td3.gamma=1.5 must be a number in (0, 1)"),
    ("env.gamma=0", "env.gamma=0 must be a number in (0, 1)"),
    ("potential.scale=-1", "potential.scale=-1 must be a number >= 0 or auto"),
    ("potential.scale=big", "potential.scale='big' must be a number >= 0 or auto"),
    ("env.total_frames=-5", "env.total_frames=-5 must be an integer >= 1"),
    ("env.frames_per_batch=0", "env.frames_per_batch=0 must be an integer >= 1"),
    ("env.eval_episodes=0", "env.eval_episodes=0 must be an integer >= 1"),
    ("td3.policy_delay=0", "td3.policy_delay=0 must be an integer >= 1"),
    ("td3.tau=5", "td3.tau=5 must be a number in (0, 1]"),
    ("td3.random_action_prob=1.5", "td3.random_action_prob=1.5 must be a number in [0, 1]"),
    ("td3.actor_lr=0", "td3.actor_lr=0 must be a number > 0"),
    ("td3.hidden=[]", "td3.hidden=[] must be a non-empty list"),
    ("potential.ensemble=0", "potential.ensemble=0 must be an integer >= 1"),
    ("bc.epochs=-1", "bc.epochs=-1 must be an integer >= 0"),
    ("demos.episodes=0", "demos.episodes=0 must be an integer >= 1"),
    ("checkpoint.keep=0", "checkpoint.keep=0 must be an integer >= 1"),
    ("progress=maybe", "progress='maybe' must be true or false"),
    ("device=tpu", "device='tpu'"),
    ("potential.decay_start=100", "potential.decay_start needs potential.decay_window"),
    ("env.total_frames=100", "env.total_frames=100 must be at least one collected batch"),
    ("logger.backends=[foo]", "logger.backends=['foo'] must be auto or a list of csv"),
])
def test_td3_recipe_values_out_of_range_are_named(override, message):
    with pytest.raises(ValueError) as err:
        validate_config(compose(override))
    assert message in str(err.value)


@pytest.mark.parametrize("override, message", [
    ("sac.gamma=1.5", "sac.gamma=1.5 must be a number in (0, 1)"),
    ("sac.alpha_init=-1", "sac.alpha_init=-1 must be a number > 0"),
    ("sac.tau=0", "sac.tau=0 must be a number in (0, 1]"),
])
def test_sac_recipe_values_out_of_range_are_named(override, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        validate_config(compose(override, name="sac_shaping"))


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_missing_device_is_named():
    with pytest.raises(ValueError, match="device='cuda': this machine has no CUDA device"):
        validate_config(compose("device=cuda"))


def test_a_refused_config_writes_nothing(tmp_path):
    run_dir = tmp_path / "run"
    with pytest.raises(ValueError, match="td3.gamma=1.5"):
        build(run_dir, "td3.gamma=1.5", "potential.scale=1.0")
    assert not run_dir.exists()


# ---------------------------------------------------------------- demos at every entry point
def _demos(n: int = 64, obs: int = 2, act: int = 2) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict({
        "observation": torch.randn(n, obs, generator=g),
        "action": torch.rand(n, act, generator=g) * 2 - 1,
        "next": {"observation": torch.randn(n, obs, generator=g),
                 "reward": -torch.ones(n, 1), "done": torch.zeros(n, 1, dtype=torch.bool),
                 "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


@pytest.mark.parametrize("kind", ["nf", "gan"])
def test_potential_fits_refuse_bad_demos(kind):
    from rlshape.potentials import FlowPotential, GANPotential

    cls = FlowPotential if kind == "nf" else GANPotential
    potential = cls(2, 2)
    with pytest.raises(ValueError, match=rf"{cls.__name__}.fit: demos field 'observation' has 3 "
                                         "columns, expected observation_dim=2"):
        potential.fit(_demos(obs=3), epochs=1, progress=False)
    bad = _demos()
    bad["observation"][5, 0] = float("inf")
    with pytest.raises(ValueError, match="'observation' contains NaN or inf values"):
        potential.fit(bad, epochs=1, progress=False)
    far = _demos()
    far["action"] *= 50
    with pytest.raises(ValueError, match="'action' is (below action_low|above action_high)"):
        potential.fit(far, epochs=1, progress=False, action_low=-1.0, action_high=1.0)
    with pytest.warns(UserWarning, match=r"demo actions reach \|a\| = .*pass action_low"):
        cls(2, 2).fit(far, epochs=1, progress=False)  # no box given: a warning
    with pytest.raises(ValueError, match="demos is empty"):
        potential.fit(_demos()[:0], epochs=1, progress=False)
    assert not potential.is_fitted


def test_pretrain_bc_refuses_bad_demos_before_changing_the_actor():
    from torchrl.data import Bounded

    from rlshape.models import make_td3_actor
    from rlshape.objectives import pretrain_bc

    actor = make_td3_actor(2, Bounded(-1.0, 1.0, shape=(2,)), [16])
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    far = _demos()
    far["action"] *= 50
    with pytest.raises(ValueError, match="pretrain_bc: demos field 'action' is"):
        pretrain_bc(actor, far, epochs=1, progress=False)
    with pytest.raises(ValueError, match="pretrain_bc: demos field 'observation' has 5 columns"):
        pretrain_bc(actor, _demos(obs=5), epochs=1, progress=False)
    assert all((v == before[k]).all() for k, v in actor.state_dict().items())


def test_shaping_replay_refuses_non_finite_demos_and_foreign_batches():
    from rlshape.data import ShapingReplay

    for key in (("next", "observation"), ("next", "reward")):
        bad = _demos()
        bad[key][3] = float("nan") if key[1] == "reward" else float("inf")
        with pytest.raises(ValueError, match=rf"ShapingReplay: demos field '{'.'.join(key)}' "
                                             "contains NaN or inf"):
            ShapingReplay(100, 32, gamma=0.9, demos=bad, demo_critic_fraction=0.25)
    replay = ShapingReplay(100, 32, gamma=0.9, demos=_demos(), demo_batch_size=8)
    foreign = _demos(10, obs=3)
    with pytest.raises(ValueError, match=r"widths \(3, 2\), but the demos have \(2, 2\)"):
        replay.extend(foreign.unsqueeze(0))


def test_is_fitted_only_after_fit_or_a_complete_state_dict_of_the_same_kind():
    from rlshape.potentials import FlowPotential, GANPotential

    flow = FlowPotential(2, 2)
    flow.fit(_demos(), epochs=1, progress=False)
    gan = GANPotential(2, 2)
    gan.load_state_dict(flow.state_dict(), strict=False)
    assert flow.is_fitted and not gan.is_fitted
    twin = FlowPotential(2, 2)
    twin.load_state_dict(flow.state_dict())
    assert twin.is_fitted


# ---------------------------------------------------------------- the demos CLI
def _cli(*args: str) -> subprocess.CompletedProcess:
    # each call imports torch, TorchRL and the robot envs afresh: 18 s beside two busy
    # processes on 2 cores, 101 s at nice 10, past the old 120 s limit with more load;
    # the limit is only there to catch a hang
    return subprocess.run([sys.executable, "-m", "rlshape.demos", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=900)


def test_cli_overwrite_only_replaces_a_demo_dataset(tmp_path):
    (tmp_path / "mywork").mkdir()
    (tmp_path / "mywork" / "thesis.tex").write_text("months of work")
    out = _cli("make", "--env", "reach2d", "--episodes", "2", "--out", str(tmp_path),
               "--name", "mywork", "--overwrite", "--no-progress")
    assert out.returncode == 1 and "is not an rlshape demo dataset" in out.stderr
    assert (tmp_path / "mywork" / "thesis.tex").read_text() == "months of work"
    from rlshape.data import save_demos

    with pytest.raises(FileExistsError, match="not an rlshape demo dataset"):
        save_demos(_demos(), tmp_path / "mywork", overwrite=True)
    assert (tmp_path / "mywork" / "thesis.tex").exists()


def _cli_in_process(capsys, *args: str) -> subprocess.CompletedProcess:
    """The CLI's ``main`` in this process (no fresh import per call), as ``_cli`` returns it."""
    from rlshape.demos import main

    try:
        code = main(list(args))
    except SystemExit as exit_:  # argparse's usage errors
        code = exit_.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out.out, out.err)


def test_cli_names_bad_env_kwargs_and_an_edited_metadata_file(tmp_path, capsys):
    base = ["make", "--env", "reach2d", "--episodes", "2", "--out", str(tmp_path),
            "--no-progress"]
    out = _cli_in_process(capsys, *base, "--env-kwargs", "{bad")
    assert out.returncode == 2 and "--env-kwargs is not valid JSON" in out.stderr
    out = _cli_in_process(capsys, *base, "--env-kwargs", '{"colour": 1}')
    assert out.returncode == 2 and "refused by reach2d" in out.stderr and "colour" in out.stderr
    out = _cli_in_process(capsys, *base, "--name", "d")
    assert out.returncode == 0, out.stderr
    meta_file = tmp_path / "d" / "rlshape_demos.json"
    meta = json.loads(meta_file.read_text())
    assert json.loads(_cli_in_process(capsys, "info", str(tmp_path / "d")).stdout)["episodes"] == 2
    meta.update(env="peg2d", episodes=50)
    meta_file.write_text(json.dumps(meta))
    out = _cli("info", str(tmp_path / "d"))  # and once through `python -m rlshape.demos`
    assert out.returncode == 1 and "was edited after saving" in out.stderr


# ---------------------------------------------------------------- demos.path in the recipes
def test_recipes_train_from_a_saved_dataset_and_name_it(tmp_path):
    from rlshape.data import save_demos
    from rlshape.envs import expert_demos

    demos = expert_demos("reach2d", 3, seed=5)
    save_demos(demos, tmp_path / "mine")
    run = build(tmp_path / "run", f"demos.path={tmp_path / 'mine'}")
    assert run.demo_source == {"source": "path", "path": str(tmp_path / "mine"),
                               "pairs": demos.shape[0], "episodes": 3}
    summary = run.train()
    assert summary["demos"]["source"] == "path"
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["demos"]["pairs"] == \
        demos.shape[0]


def test_recipes_refuse_demos_of_another_env_or_outside_the_action_box(tmp_path):
    from rlshape.data import save_demos
    from rlshape.envs import expert_demos

    save_demos(expert_demos("peg2d", 1, seed=0), tmp_path / "peg")
    with pytest.raises(ValueError, match="'observation' has 6 columns, expected "
                                         "observation_dim=2"):
        build(tmp_path / "run", f"demos.path={tmp_path / 'peg'}")
    far = expert_demos("reach2d", 2, seed=0)
    far["action"] = far["action"] * 50
    save_demos(far, tmp_path / "far")
    before = snapshot(tmp_path / "far")
    with pytest.raises(ValueError, match="'action' is (below action_low|above action_high)"):
        build(tmp_path / "run2", f"demos.path={tmp_path / 'far'}")
    assert snapshot(tmp_path / "far") == before
    with pytest.raises(FileNotFoundError, match="no demo dataset"):
        build(tmp_path / "run3", f"demos.path={tmp_path / 'nowhere'}")


def test_threads_auto_is_one_thread_and_a_bad_count_is_named():
    from rlshape.runs import apply_threads

    before = torch.get_num_threads()
    try:
        assert apply_threads("auto") == 1 and torch.get_num_threads() == 1
        assert apply_threads(2) == 2 and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="threads=0 must be auto or an integer >= 1"):
        validate_config(compose("threads=0"))


def test_env_kwargs_the_task_does_not_take_are_named(tmp_path):
    with pytest.raises(ValueError, match=r"env.kwargs=\{'colour': 1\} refused by reach2d"):
        build(tmp_path / "run", "+env.kwargs.colour=1")


def test_recipes_train_from_a_minari_dataset(tmp_path):
    pytest.importorskip("minari")
    from rlshape.data import export_minari
    from rlshape.envs import expert_demos

    demos = expert_demos("reach2d", 2, seed=3)
    export_minari(demos, "rlshape/reach2d/mine-v0", root=tmp_path / "minari")
    run = build(tmp_path / "run", f"demos.minari={tmp_path / 'minari' / 'rlshape' / 'reach2d' / 'mine-v0'}")
    assert run.demo_source["source"] == "minari" and run.demo_source["pairs"] == demos.shape[0]
    assert run.demo_source["episodes"] == 2
    with pytest.raises(ValueError, match="give one source"):
        build(tmp_path / "run2", f"demos.minari={tmp_path}", f"demos.path={tmp_path}")


@pytest.mark.parametrize("task", ["peg2d", "mw-button-press"])
def test_robot_envs_refuse_non_finite_and_wrong_size_actions_by_name(task):
    # gymnasium-robotics and MetaWorld pass a NaN action into MuJoCo silently, and
    # name a wrong size only vaguely; the task's env refuses both before the step
    from rlshape.envs import make_env

    env, fresh = make_env(task, seed=0), make_env(task, seed=0)
    td, td_fresh = env.reset(), fresh.reset()
    with pytest.raises(ValueError, match="non-finite .*1 of its 4 entries"):
        env.step(td.clone().set("action", torch.tensor([0.0, float("nan"), 0.0, 0.0])))
    with pytest.raises(ValueError, match="expects actions of size 4, got shape \\(5,\\)"):
        env.step(td.clone().set("action", torch.zeros(5)))
    # nothing reached the simulator: the next valid step (outside the box: clipped by
    # the task, as before) lands where a fresh env's does
    action = torch.tensor([3.0, -3.0, 0.5, 0.0])
    out = env.step(td.set("action", action))["next", "observation"]
    expected = fresh.step(td_fresh.set("action", action))["next", "observation"]
    assert torch.isfinite(out).all() and torch.equal(out, expected)


def test_expert_demos_refuse_a_negative_noise():
    from rlshape.envs import expert_demos

    with pytest.raises(ValueError, match="noise .* must be >= 0, got -0.1"):
        expert_demos("reach2d", 2, noise=-0.1)
