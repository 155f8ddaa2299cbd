"""rlshape on TorchRL's Trainer: each hook does its job on a real
``torchrl.trainers.Trainer``; checkpoints are atomic, checksummed and refused
when corrupted; a NaN loss stops training; identical seeds give identical runs."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]

TINY = ["env.total_frames=600", "env.frames_per_batch=200", "env.updates_per_batch=4",
        "env.eval_every=200", "env.eval_episodes=1", "potential.epochs=2", "bc.epochs=2",
        "demos.episodes=2", "td3.hidden=[32]", "td3.batch_size=32", "td3.demo_batch_size=16",
        "td3.buffer_size=5000", "progress=false", "logger.backends=[csv]", "potential.scale=1.0"]


def compose(*overrides: str, name: str = "td3_shaping"):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from rlshape.config import rename_overrides

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base="1.3"):
        return hydra_compose(name, overrides=rename_overrides(overrides))  # as the recipes


def build(run_dir: Path, *overrides: str, name: str = "td3_shaping"):
    from rlshape.trainers import make_shaping_trainer

    defaults = TINY if name == "td3_shaping" else [o.replace("td3.", "sac.") for o in TINY]
    return make_shaping_trainer(compose(*defaults, *overrides, name=name), run_dir)


def metrics(run_dir: Path, drop=("wall_time_s",)) -> list[dict]:
    with open(run_dir / "metrics.csv") as fh:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(fh)]


def snapshot(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): (p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_hooks_do_their_jobs_on_a_real_trainer(tmp_path):
    from torchrl.trainers import Trainer

    from rlshape.trainers import ScaleScheduleHook

    run = build(tmp_path)
    trainer, loss, replay, actor = run.trainer, run.loss, run.replay, run.actor
    assert isinstance(trainer, Trainer)
    stepper = trainer.optimization_stepper

    # BC runs at setup, before the first collection; the target actor follows it
    collected_at_bc = []
    real_pretrain = run.bc.pretrain
    run.bc.pretrain = lambda: (collected_at_bc.append(trainer.collected_frames), real_pretrain())

    def targets_follow_bc():
        for online, target in zip(loss.actor_network_params.values(True, True),
                                  loss.target_actor_network_params.values(True, True)):
            assert torch.equal(online.data, target.data)
    trainer.register_op("setup", targets_follow_bc)

    # the actor batch holds the critic batch's RL states + td3.demo_batch_size demo states
    sizes, demo_rows = [], []
    objective = stepper.actor_objective
    demo_obs = {tuple(o.tolist()) for o in replay.demo_buffer[:]["observation"]}

    def spy(states):
        sizes.append(states.shape[0])
        demo_rows.append(sum(tuple(o.tolist()) in demo_obs for o in states["observation"][-16:]))
        return objective(states)
    stepper.actor_objective = spy

    # the k_t schedule: once per batch in env steps (recipes), or once per optim step
    class StepLog:
        def __init__(self):
            self.steps = []

        def set_step(self, t):
            self.steps.append(t)
    per_batch, per_step = StepLog(), StepLog()
    ScaleScheduleHook(per_batch).register(trainer)
    ScaleScheduleHook(per_step, unit="optim_steps").register(trainer)

    run.train()
    assert collected_at_bc == [0] and run.bc.done
    assert sizes == [32 + 16] * 6 and all(n == 16 for n in demo_rows)  # delay 2: 6 of 12 updates
    assert per_batch.steps == [200, 400, 600]
    assert per_step.steps == list(range(1, 13))
    assert stepper.num_updates == 12 and trainer.collected_frames == 600

    # Φ(s, a) cached at insertion equals Φ recomputed on the stored pairs
    stored = replay.buffer[:]
    with torch.no_grad():
        phi = loss.potential(stored.select("observation", "action").clone())["potential"]
    torch.testing.assert_close(stored["potential"], phi)
    assert len(replay) == 600

    # evaluation rows at 0, 200, 400 (before each batch is learned from) and at the end
    rows = metrics(tmp_path)
    assert [int(r["step"]) for r in rows] == [0, 200, 400, 600]
    assert [int(r["updates"]) for r in rows] == [0, 4, 8, 12]


def test_shaping_added_to_a_hand_built_trainer():
    """The README's library example: rlshape hooks on a user's own Trainer."""
    from torchrl.collectors import Collector
    from torchrl.objectives import SoftUpdate, TD3Loss
    from torchrl.trainers import Trainer

    from rlshape.data import ShapingReplay
    from rlshape.envs import expert_demos, make_env
    from rlshape.models import make_critic, make_exploration_policy, make_td3_actor
    from rlshape.objectives import PotentialShapingLoss
    from rlshape.trainers import (DemoActorStates, ScaleScheduleHook, ShapingReplayHook,
                                  ShapingTD3Stepper, TargetUpdateHook)
    from helpers import linear_potential

    torch.manual_seed(0)
    env, demos = make_env("reach2d"), expert_demos("reach2d", 2)
    phi = linear_potential([0.0, 0.0, 1.0, 1.0])
    actor, critic = make_td3_actor(2, env.action_spec_unbatched, [32]), make_critic(2, 2, [32])
    loss = PotentialShapingLoss(TD3Loss, actor_network=actor, qvalue_network=critic,
                                potential=phi, action_spec=env.action_spec_unbatched,
                                scale=lambda t: 1.0 - t / 1000)
    loss.make_value_estimator(gamma=0.95)
    replay = ShapingReplay(10_000, 32, gamma=0.95, demos=demos, demo_batch_size=16,
                           potential=phi)
    stepper = ShapingTD3Stepper(loss, torch.optim.Adam(loss.actor_network_params.values(True, True)),
                                torch.optim.Adam(loss.qvalue_network_params.values(True, True)))
    collector = Collector(env, make_exploration_policy(actor, env.action_spec_unbatched),
                          frames_per_batch=200, total_frames=400,
                          auto_register_policy_transforms=True)
    trainer = Trainer(collector=collector, total_frames=400, frame_skip=1,
                      optim_steps_per_batch=4, loss_module=loss, optimization_stepper=stepper,
                      progress_bar=False)
    ShapingReplayHook(replay).register(trainer)
    DemoActorStates(replay, actor.in_keys).register(trainer)
    ScaleScheduleHook(loss).register(trainer)
    TargetUpdateHook(SoftUpdate(loss, tau=0.05)).register(trainer)
    trainer.train()
    assert stepper.num_updates == 8 and len(replay) == 400
    assert loss.scale == pytest.approx(0.6)  # k_t at t = 400 env steps
    stored = replay.buffer[:]
    torch.testing.assert_close(stored["potential"], stored["action"].sum(-1, keepdim=True))


def test_nstep_replay_hook_mixes_and_clears_the_nstep_buffer(tmp_path):
    run = build(tmp_path, "env.nstep=3")
    trainer, replay = run.trainer, run.replay
    steps, sizes = [], []

    def record(batch):
        steps.append(int(batch["steps_to_next_obs"].max()))
        sizes.append(batch.shape[0])
        return batch
    trainer.register_op("process_optim_batch", record)
    trainer.register_op("post_steps", lambda: sizes.append(len(replay.nstep_buffer)))
    run.train()
    # each critic batch: 1-step rows, n-step rows (up to 3 steps), demo transitions;
    # Bⁿ is emptied after every batch's updates (Algorithm 2 line 23)
    assert steps == [3] * 12
    assert sizes == ([32] * 4 + [0]) * 3


def test_identical_seeds_give_identical_metrics(tmp_path):
    build(tmp_path / "a", "checkpoint.every=200").train()
    try:  # the flag changes nothing on CPU
        build(tmp_path / "b", "checkpoint.every=200", "deterministic=true").train()
        assert torch.are_deterministic_algorithms_enabled()
    finally:
        torch.use_deterministic_algorithms(False)
    assert metrics(tmp_path / "a") == metrics(tmp_path / "b")
    assert len(metrics(tmp_path / "a")) == 4


def test_nan_loss_stops_training_and_keeps_the_last_checkpoint(tmp_path):
    from rlshape.trainers import NonFiniteLossError, latest_checkpoint, load_checkpoint

    import signal

    sigint_before = signal.getsignal(signal.SIGINT)
    run = build(tmp_path, "checkpoint.every=200")
    trainer = run.trainer

    def poison(batch):  # a NaN reward in the third batch's critic data
        if trainer.collected_frames >= 600:
            batch["next", "reward"][0] = float("nan")
        return batch
    trainer.register_op("process_optim_batch", poison)
    before = None
    with pytest.raises(NonFiniteLossError, match="loss_qvalue is nan at optimisation step 9 "
                       r"\(env step 600\).*last checkpoint is intact: .*step_000000400"):
        try:
            run.train()
        finally:
            before = snapshot(tmp_path / "checkpoints")
    path = latest_checkpoint(tmp_path / "checkpoints")
    assert path.name == "step_000000400"
    assert signal.getsignal(signal.SIGINT) is sigint_before  # the handlers are put back
    load_checkpoint(build(tmp_path / "fresh").trainer, path)  # intact and loadable
    assert snapshot(tmp_path / "checkpoints") == before


def test_corrupted_checkpoint_is_refused_and_left_unchanged(tmp_path):
    from rlshape.trainers import latest_checkpoint, load_checkpoint

    build(tmp_path, "checkpoint.every=200").train()
    path = latest_checkpoint(tmp_path / "checkpoints")
    memmaps = sorted(p for p in path.rglob("*.memmap") if p.stat().st_size > 8)
    target = build(tmp_path / "other").trainer

    flipped = memmaps[0]
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0x01
    flipped.write_bytes(bytes(data))
    before = snapshot(path)
    with pytest.raises(ValueError, match=f"checkpoint file {flipped} is corrupted"):
        load_checkpoint(target, path)
    assert snapshot(path) == before

    truncated = memmaps[-1]
    truncated.write_bytes(truncated.read_bytes()[:2])
    data[len(data) // 2] ^= 0x01
    flipped.write_bytes(bytes(data))  # repaired
    before = snapshot(path)
    with pytest.raises(ValueError, match=f"checkpoint file {truncated} is truncated"):
        load_checkpoint(target, path)
    assert snapshot(path) == before

    (path / "checksums.json").write_text("{}")
    with pytest.raises(ValueError, match="checksums.json is corrupted"):
        load_checkpoint(target, path)


def test_a_kill_during_a_checkpoint_write_leaves_the_previous_one(tmp_path, monkeypatch):
    from rlshape.trainers import checkpoint as ckpt

    run = build(tmp_path, "checkpoint.every=200")
    trainer = run.trainer
    real = ckpt.record_files

    class Killed(BaseException):
        pass

    def dies_at_400(root, **kwargs):
        out = real(root, **kwargs)
        if trainer.collected_frames == 400:  # the components are written, not yet published
            raise Killed
        return out
    monkeypatch.setattr(ckpt, "record_files", dies_at_400)
    with pytest.raises(Killed):
        run.train()
    directory = tmp_path / "checkpoints"
    assert [p.name for p in directory.iterdir() if p.name.startswith(".step_000000400")]
    assert json.loads((directory / "latest.json").read_text())["step"] == 200
    fresh = build(tmp_path / "fresh")
    ckpt.load_checkpoint(fresh.trainer, ckpt.latest_checkpoint(directory))
    assert fresh.trainer.collected_frames == 200 and fresh.trainer.optimization_stepper.num_updates == 4
    assert [int(r["step"]) for r in fresh.recorder.rows] == [0]


def test_sac_trainer_resumes_in_process(tmp_path):
    run = build(tmp_path, "checkpoint.every=400", name="sac_shaping")
    run.train()
    reference = metrics(tmp_path, drop=("wall_time_s", "alpha"))
    (tmp_path / "summary.json").unlink()
    resumed = build(tmp_path, "checkpoint.every=400", "resume=true", name="sac_shaping")
    assert resumed.resumed_from.name == "step_000000400"
    summary = resumed.train()
    rows = metrics(tmp_path, drop=("wall_time_s", "alpha"))
    assert [int(r["step"]) for r in rows] == [0, 200, 400, 600]
    assert rows[:2] == reference[:2]  # up to the checkpoint (later: fresh eval episodes)
    assert summary["env_steps"] == 600 and summary["updates"] == 12


def test_sac_bc_nll_beta_reaches_pretraining(tmp_path):
    """``bc.nll_beta`` is the β of SAC's NLL BC (β-NLL); the TD3 recipe's MSE BC has none."""
    run = build(tmp_path / "sac", "bc.nll_beta=0.5", name="sac_shaping")
    assert run.bc.pretrain.keywords["criterion"] == "nll"
    assert run.bc.pretrain.keywords["nll_beta"] == 0.5
    run = build(tmp_path / "td3")
    assert run.bc.pretrain.keywords["criterion"] == "mse"
    assert "nll_beta" not in run.bc.pretrain.keywords


def test_sac_takes_the_td3_options_that_apply(tmp_path):
    """``experimental.critic_warmup``, ``sac.nstep_clear`` and BC early stopping
    (``bc.val_fraction`` / ``bc.patience``) work in the SAC recipe as in the TD3 one:
    the actor and α stay put for the first updates while the critic learns, Bⁿ is
    emptied after every batch, and BC pre-training gets its held-out split."""
    run = build(tmp_path, "experimental.critic_warmup=6", "sac.nstep_clear=true", "env.nstep=3",
                "bc.val_fraction=0.5", "bc.patience=1", name="sac_shaping")
    assert run.bc.pretrain.keywords["val_fraction"] == 0.5
    assert run.bc.pretrain.keywords["patience"] == 1
    assert run.bc.pretrain.keywords["nll_beta"] == 0.0  # eq 4.14 unless bc.nll_beta is set
    loss, trainer = run.loss, run.trainer
    params = lambda group: [p.detach().clone() for p in group.values(True, True)]  # noqa: E731
    seen = {}

    def first_batch(batch):  # after BC pre-training, before the first update
        seen.setdefault("start", (params(loss.actor_network_params),
                                  params(loss.qvalue_network_params), loss.log_alpha.item()))
        return batch
    trainer.register_op("process_optim_batch", first_batch)
    after, nstep = [], []
    trainer.register_op("post_steps", lambda: after.append(
        (params(loss.actor_network_params), params(loss.qvalue_network_params),
         loss.log_alpha.item())))
    trainer.register_op("post_steps", lambda: nstep.append(len(run.replay.nstep_buffer)))
    run.train()
    same = lambda a, b: all(torch.equal(x, y) for x, y in zip(a, b))  # noqa: E731
    actor0, critic0, alpha0 = seen["start"]
    (actor1, critic1, alpha1), (actor2, _, alpha2) = after[0], after[1]
    assert same(actor1, actor0) and alpha1 == alpha0  # updates 1–4: critic only
    assert not same(critic1, critic0)
    assert not same(actor2, actor1) and alpha2 != alpha1  # updates 7–8 move them
    assert nstep == [0, 0, 0]


@pytest.mark.parametrize("kind", ["gan", "none"])
def test_sac_takes_demo_transitions_and_a_pessimistic_critic(tmp_path, kind):
    """``sac.demo_critic_fraction`` / ``sac.critic_init`` work as their TD3 twins: demo
    rows in the critic batches (with or without a potential), the critic's output
    starting at −1/(1−γ)."""
    overrides = (f"potential.kind={kind}", "sac.demo_critic_fraction=0.25",
                 "sac.critic_init=pessimistic")
    run = build(tmp_path, *overrides, name="sac_shaping")
    gamma = compose(*overrides, name="sac_shaping").sac.gamma
    demo_rows = run.replay.demo_transitions.sample()
    assert demo_rows.shape[0] == 8  # 0.25 of the critic batch of 32
    critic = run.loss.qvalue_network
    critic = getattr(critic, "critic", critic)  # Q̃ without Φ
    with torch.no_grad():
        value = critic(demo_rows.clone())["state_action_value"]
    # the output bias is −1/(1−γ) = −20; the weights keep their init (outputs ±1 of it)
    torch.testing.assert_close(value, torch.full_like(value, -1.0 / (1.0 - gamma)),
                               atol=1.0, rtol=0)
    assert run.train()["env_steps"] == 600  # TINY's env.total_frames


def test_checkpoint_every_must_be_positive():
    from rlshape.runs import validate_config

    for bad in (0, -5):
        with pytest.raises(ValueError, match=f"checkpoint.every={bad} must be a positive"):
            validate_config(compose(f"checkpoint.every={bad}"), 1000)
    validate_config(compose("checkpoint.every=1000"), 1000)


def test_signals_then_sigkill_then_resume_each_eval_row_once(tmp_path):
    """SIGTERM: checkpoint after the batch, exit 143. Resumed, then SIGKILL after a
    newer checkpoint. Resumed again: the run ends at its budget with every
    evaluation row exactly once."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "RL_WARNINGS": "False", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "recipes" / "td3_shaping.py"), f"hydra.run.dir={tmp_path}",
           *[o for o in TINY if not o.startswith("env.total_frames")],
           "env.total_frames=2000", "checkpoint.every=200"]
    latest = tmp_path / "checkpoints" / "latest.json"

    def run_until(extra, sig, past_step):
        proc = subprocess.Popen(cmd + extra, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        while proc.poll() is None:
            try:
                if json.loads(latest.read_text())["step"] > past_step:
                    break
            except (FileNotFoundError, json.JSONDecodeError, KeyError):
                pass
            time.sleep(0.01)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=300)
        return proc.returncode, out

    rc, out = run_until([], signal.SIGTERM, 0)
    assert rc == 128 + signal.SIGTERM, out[-2000:]
    stopped = json.loads(latest.read_text())["step"]
    assert "SIGTERM: saving a checkpoint" in out and not (tmp_path / "summary.json").exists()
    rc, out = run_until(["resume=true"], signal.SIGKILL, stopped)
    assert rc == -signal.SIGKILL, out[-2000:]
    assert f"resumed from {latest.parent / f'step_{stopped:09d}'}" in out
    assert not (tmp_path / "summary.json").exists()
    proc = subprocess.run(cmd + ["resume=true"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["env_steps"] == 2000 and summary["updates"] == 40
    assert [int(r["step"]) for r in metrics(tmp_path)] == list(range(0, 2001, 200))


def test_obs_norm_default_standardises_with_the_demo_statistics(tmp_path):
    """td3.obs_norm (default true): actor and critic read (s − mean_D)/std_D clipped to
    ±5, std floored at 0.01, with the demos' own statistics; the update stays fused;
    obs_norm=false builds the raw networks of the thesis's text."""
    from rlshape.models import Standardized, observation_stats

    run = build(tmp_path / "on", "env=peg2d")
    net = run.actor.module[0].module
    assert isinstance(net, Standardized)
    loc, scale = observation_stats(run.replay.demo_buffer[:]["observation"])
    torch.testing.assert_close(net.loc, loc)
    torch.testing.assert_close(net.scale, scale)
    assert float(scale[1]) == pytest.approx(0.01)  # peg2d's y never moves: the std floor
    critic_net = run.loss.qvalue_network.critic.module  # inside the shaped Q̃ + k·Φ wrapper
    assert isinstance(critic_net, Standardized) and critic_net.loc.shape[0] == loc.shape[0] + 4
    assert run.loss.fused_plan() is not None
    off = build(tmp_path / "off", "td3.obs_norm=false")
    assert not isinstance(off.actor.module[0].module, Standardized)
