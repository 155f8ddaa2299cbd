"""Inconsistent recipe configs are refused with a message that names the valid values."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from rlshape.envs import TASK_NAMES
from rlshape.runs import POTENTIAL_KINDS, validate_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "recipes" / "config"
METHODS = sorted(p.stem for p in (CONFIG_DIR / "method").glob("*.yaml"))


def _cfg(algo: str = "td3", **sections) -> OmegaConf:
    """A minimal recipe config (Reach-2D values) with ``sections`` merged in."""
    base = {
        "env": {"name": "reach2d", "horizon": 20},
        "potential": {"kind": "nf"},
        algo: {"nstep": 1, "demo_batch_size": 128,
               **({"demo_critic_fraction": 0.25} if algo == "td3" else {})},
    }
    return OmegaConf.merge(base, sections)


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_consistent_config_passes(algo):
    validate_config(_cfg(algo), num_demo_pairs=200)
    validate_config(_cfg(algo, **{algo: {"nstep": 20, "demo_batch_size": 200}}), 200)


@pytest.mark.parametrize("algo, override, message", [
    ("td3", {"env": {"name": "reach3d"}}, "env.name='reach3d' is not a known task; valid: "
     + ", ".join(TASK_NAMES)),
    ("sac", {"potential": {"kind": "vae"}}, "potential.kind='vae' is not a potential; valid: "
     + ", ".join(POTENTIAL_KINDS)),
    ("td3", {"td3": {"nstep": 21}}, "td3.nstep=21 must be between 1 and the episode length "
     "env.horizon=20"),
    ("sac", {"sac": {"nstep": 0}}, "sac.nstep=0 must be between 1"),
    ("td3", {"td3": {"demo_batch_size": 201}}, "td3.demo_batch_size=201 must be between 0 and "
     "the 200 demo pairs"),
    ("sac", {"sac": {"demo_batch_size": -1}}, "sac.demo_batch_size=-1"),
    ("td3", {"td3": {"demo_critic_fraction": 1.0}}, "td3.demo_critic_fraction=1.0 must be in [0, 1)"),
    ("td3", {"td3": {"demo_critic_fraction": -0.1}}, "td3.demo_critic_fraction=-0.1"),
    ("td3", {"td3": {"target_update": "cycle"}}, "td3.target_update='cycle' must be 'epoch', 'step' or 'auto'"),
    ("td3", {"bc": {"only": True, "epochs": 0}}, "bc.only=true needs bc.epochs > 0"),
    ("td3", {"potential": {"auto_scale": {"rule": "slope"}}},
     "potential.auto_scale.rule='slope' must be 'drop' or 'gradient'"),
    ("td3", {"potential": {"auto_scale": {"gradient": 0}}},
     "potential.auto_scale.gradient=0 must be a number > 0"),
    ("td3", {"potential": {"fit": {"epochs": 0}}}, "potential.fit.epochs=0 must be null or an integer >= 1"),
    ("td3", {"method": {"bc_lambda": -1}}, "method.bc_lambda=-1 must be null or a number >= 0"),
    ("td3", {"experimental": {"return_bound": "demos"}},
     "experimental.return_bound='demos': the option was removed"),
    ("sac", {"method": {"bc_lambda": 0.1}}, "method.bc_lambda / method.q_filter (TD3+BC(λ), eq 5.1) are TD3 baselines"),
    ("td3", {"td3": {"obs_norm": "demos"}}, "td3.obs_norm='demos' must be true or false"),
    ("sac", {"experimental": {"critic_layer_norm": 1}},
     "experimental.critic_layer_norm=1 must be true or false"),
    ("td3", {"env": {"num_envs": 0}}, "env.num_envs=0 must be an integer >= 1"),
    ("td3", {"env": {"num_envs": 8, "frames_per_batch": 400, "eval_episodes": 10}},
     "env.eval_episodes=10 must be a multiple of env.num_envs=8"),
    ("sac", {"env": {"num_envs": 3, "frames_per_batch": 400}},
     "env.frames_per_batch=400 must be a multiple of env.num_envs=3"),
])
def test_inconsistent_config_is_refused(algo, override, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        validate_config(_cfg(algo, **override), num_demo_pairs=200)


def test_every_problem_is_reported_at_once():
    cfg = _cfg(env={"name": "nope"}, potential={"kind": "x"}, td3={"nstep": 50})
    with pytest.raises(ValueError) as err:
        validate_config(cfg, 200)
    assert str(err.value).count("\n") == 3  # header + 3 problems


def test_demo_batch_is_free_when_the_actor_uses_no_demos():
    # plain TD3 / BC-init: the actor update draws no demo states
    validate_config(_cfg(potential={"kind": "none"}, td3={"demo_batch_size": 128}), 10)
    with pytest.raises(ValueError, match="demo_batch_size"):  # TD3+BC(λ) does
        validate_config(_cfg(potential={"kind": "none"}, method={"bc_lambda": 0.01}), 10)


@pytest.mark.parametrize("recipe", ["td3_shaping", "sac_shaping"])
@pytest.mark.filterwarnings("ignore:The version_base parameter is deprecated")
def test_hydra_names_the_valid_envs_and_methods(recipe):
    """Unknown config-group names are Hydra's errors; they list the options."""
    assert sorted(p.stem for p in (CONFIG_DIR / "env").glob("*.yaml")) == sorted(TASK_NAMES)
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        with pytest.raises(Exception, match="Could not find 'env/reach3d'") as err:
            compose(recipe, overrides=["env=reach3d"])
        assert all(f"\t{name}\n" in str(err.value) + "\n" for name in TASK_NAMES)
        if recipe == "td3_shaping":
            with pytest.raises(Exception, match="Could not find 'method/foo'") as err:
                compose(recipe, overrides=["method=foo"])
            assert all(f"\t{name}\n" in str(err.value) + "\n" for name in METHODS)
        for env in TASK_NAMES:  # every shipped env config is consistent
            cfg = compose(recipe, overrides=[f"env={env}"])
            validate_config(cfg, num_demo_pairs=cfg.env.demo_episodes * cfg.env.horizon)


def test_recipe_refuses_a_bad_value_before_fitting(tmp_path):
    env = {**os.environ, "RL_WARNINGS": "False", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "recipes" / "td3_shaping.py"), "progress=false",
           f"hydra.run.dir={tmp_path}", "demos.episodes=2", "td3.nstep=25"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "td3.nstep=25 must be between 1 and the episode length env.horizon=20" in proc.stderr
    assert not (tmp_path / "metrics.csv").exists()


def test_old_flat_key_names_are_renamed_on_the_command_line():
    from rlshape.config import ALIASES, REMOVED, rename_overrides

    assert rename_overrides(["potential.epochs=5", "+potential.distill=true",
                             "td3.bc_lambda=0.1,0.01", "~td3.critic_warmup", "-m",
                             "method=td3", "td3.gamma=0.9", "hydra.run.dir=a"]) == [
        "potential.fit.epochs=5", "experimental.distill=true", "method.bc_lambda=0.1,0.01",
        "~experimental.critic_warmup", "-m", "method=td3", "td3.gamma=0.9", "hydra.run.dir=a"]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        for recipe in ("td3_shaping", "sac_shaping"):
            cfg = compose(recipe)
            for old, new in ALIASES.items():
                sac_lacks = recipe == "sac_shaping" and (  # no scale=auto, no TD3-only keys
                    "auto_scale" in old or new.startswith("td3."))
                if old.split(".")[0] in cfg and not sac_lacks and new not in REMOVED:
                    assert OmegaConf.select(cfg, new, default="missing") != "missing", (recipe, new)
        cfg = compose("td3_shaping", overrides=rename_overrides(
            ["potential.epochs=7", "potential.auto_scale_rule=drop", "td3.q_filter=true"]))
        assert (cfg.potential.fit.epochs, cfg.potential.auto_scale.rule, cfg.method.q_filter) == (
            7, "drop", True)


def test_setting_reads_the_config_or_the_default():
    from rlshape.config import DEFAULTS, setting

    cfg = _cfg("sac")
    assert setting(cfg, "method.bc_lambda") is None and setting(cfg, "experimental.critic_warmup") == 0
    assert setting(_cfg(method={"q_filter": True}), "method.q_filter") is True
    assert set(DEFAULTS) >= {"potential.auto_scale.rule", "experimental.critic_warmup"}
    with pytest.raises(KeyError, match="td3.nope"):
        setting(cfg, "td3.nope")


def test_a_removed_key_reads_as_absent_at_its_inert_value_and_is_refused_otherwise(tmp_path):
    """``experimental.return_bound`` is gone: a command or a recorded config (a
    checkpoint written before) that holds ``none``, what the code now always does,
    reads as if it lacked the key; any other value is refused with the reason."""
    import json

    from test_trainers import compose

    from rlshape.config import REMOVED, regroup_config, rename_overrides
    from rlshape.trainers.run_folder import RUN_CONFIG, RunFolderError, check_resume_config

    assert set(REMOVED) == {"experimental.return_bound"}
    assert rename_overrides(["seed=1", "td3.return_bound=none", "experimental.return_bound=none",
                             "~experimental.return_bound"]) == ["seed=1"]
    for arg in ("experimental.return_bound=auto", "td3.return_bound=demos"):
        with pytest.raises(ValueError, match="return_bound was removed: it raised the critic"):
            rename_overrides([arg])
    old = {"td3": {"gamma": 0.9, "return_bound": "none"}, "experimental": {"negatives": 0.5}}
    assert OmegaConf.to_container(regroup_config(old)) == {
        "td3": {"gamma": 0.9}, "experimental": {"negatives": 0.5}}
    current = OmegaConf.to_container(compose(), resolve=True)
    assert "return_bound" not in current["experimental"]
    recorded = json.loads(json.dumps(current))
    recorded["experimental"]["return_bound"] = "none"
    (tmp_path / RUN_CONFIG).write_text(json.dumps(recorded))
    check_resume_config(tmp_path, current)  # resumes: the run did what the code does now
    recorded["experimental"]["return_bound"] = "auto"
    (tmp_path / RUN_CONFIG).write_text(json.dumps(recorded))
    with pytest.raises(RunFolderError, match="experimental.return_bound: 'auto' in the checkpoint"):
        check_resume_config(tmp_path, current)


def test_regroup_config_moves_the_old_flat_keys():
    from rlshape.config import regroup_config

    old = {"potential": {"kind": "gan", "epochs": 3, "negatives": 0.5, "auto_scale_rule": "drop"},
           "td3": {"gamma": 0.9, "bc_lambda": 0.1, "critic_warmup": 5}}
    new = OmegaConf.to_container(regroup_config(old))
    assert new == {"potential": {"kind": "gan", "fit": {"epochs": 3}, "auto_scale": {"rule": "drop"}},
                   "td3": {"gamma": 0.9}, "method": {"bc_lambda": 0.1},
                   "experimental": {"negatives": 0.5, "critic_warmup": 5}}
    assert OmegaConf.to_container(regroup_config(new)) == new  # the grouped layout is kept


def test_flow_width_default_and_what_an_older_config_reads():
    """The shipped configs build [64, 64] flows; the Appendix A preset and a config
    recorded before ``potential.flow_hidden`` existed (whose checkpoints hold
    [256, 256] flows) read [256, 256]; a bad width is refused."""
    from hydra import compose, initialize_config_dir

    from rlshape.config import regroup_config, setting

    config_dir = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                              "recipes", "config")
    with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
        assert list(compose("td3_shaping").potential.flow_hidden) == [64, 64]
        assert list(compose("sac_shaping").potential.flow_hidden) == [64, 64]
        thesis = compose("td3_shaping", overrides=["method=shaping_nf_thesis"])
        assert list(thesis.potential.flow_hidden) == [256, 256]
    old = regroup_config({"potential": {"kind": "nf"}}, defaults_for=["potential.flow_hidden"])
    assert list(old.potential.flow_hidden) == [256, 256]
    assert list(setting(_cfg(potential={"flow_hidden": [32]}), "potential.flow_hidden")) == [32]
    with pytest.raises(ValueError, match="potential.flow_hidden"):
        validate_config(_cfg(potential={"flow_hidden": [0, 64]}), num_demo_pairs=200)


def test_flow_transforms_key():
    """``potential.flow_transforms``: 2 in both recipes, 4 (Appendix A) in the thesis
    preset and where a config lacks it (written before the key existed, with 4-bijector
    flows, so its checkpoints still load); a count below 1 is refused by name."""
    from rlshape.config import setting

    config_dir = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                              "recipes", "config")
    with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
        assert compose("td3_shaping").potential.flow_transforms == 2
        assert compose("sac_shaping").potential.flow_transforms == 2
        thesis = compose("td3_shaping", overrides=["method=shaping_nf_thesis"])
        assert thesis.potential.flow_transforms == 4

    assert setting(_cfg(potential={}), "potential.flow_transforms") == 4
    assert setting(_cfg(potential={"flow_transforms": 2}), "potential.flow_transforms") == 2
    with pytest.raises(ValueError, match="potential.flow_transforms"):
        validate_config(_cfg(potential={"flow_transforms": 0}), num_demo_pairs=200)


@pytest.mark.filterwarnings("ignore:The version_base parameter is deprecated")
def test_sac_per_task_defaults_apply_to_their_task_only():
    """``sac_env/<task>.yaml`` overrides the SAC recipe's defaults (its ``sac`` and
    ``bc`` sections) on that task only; every key it sets exists in the recipe, and
    the command line still wins."""
    files = sorted((CONFIG_DIR / "sac_env").glob("*.yaml"))
    assert files and all(p.stem in TASK_NAMES for p in files)
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        base = compose("sac_shaping")  # Reach-2D: the recipe's own defaults
        for path in files:
            own = OmegaConf.load(path)
            assert own and set(own) <= {"sac", "bc"}, (path.name, set(own))
            cfg = compose("sac_shaping", overrides=[f"env={path.stem}"])
            for section, values in own.items():
                assert set(values) <= set(base[section]), (path.name, section)
                assert all(cfg[section][k] == v for k, v in values.items()), path.name
                first = next(iter(values))
                flipped = compose("sac_shaping", overrides=[
                    f"env={path.stem}", f"{section}.{first}={base[section][first]}"])
                assert flipped[section][first] == base[section][first]
        for env in sorted(set(TASK_NAMES) - {p.stem for p in files}):  # e.g. gamma is the env's
            cfg = compose("sac_shaping", overrides=[f"env={env}"])
            for section in ("sac", "bc"):
                keys = [k for k in base[section]
                        if not OmegaConf.is_interpolation(base[section], k)]
                assert ({k: cfg[section][k] for k in keys}
                        == {k: base[section][k] for k in keys}), (env, section)
