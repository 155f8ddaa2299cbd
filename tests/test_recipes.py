"""End-to-end: the recipes learn Reach-2D (fixed seeds, budgets known to pass)."""
from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]


def run_recipe(script: str, run_dir: Path, *overrides: str, timeout: int = 900) -> dict:
    # one thread: the same numerics on any machine, and no oversubscription on 2 cores
    env = {**os.environ, "RL_WARNINGS": "False", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "recipes" / script), "progress=false",
           f"hydra.run.dir={run_dir}", *overrides]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for name in ("metrics.csv", "summary.json", "learning_curve.png"):
        assert (run_dir / name).exists(), name
    return json.loads((run_dir / "summary.json").read_text())


def read_metrics(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv") as fh:
        return list(csv.DictReader(fh))


def test_td3_shaping_improves_on_suboptimal_demos_on_reach2d(tmp_path):
    """The recipe's defaults (NF shaping, the BC actor kept as a reference) on Reach-2D
    with sub-optimal demos, seed 0: RL improves on the demonstrator within 8k env steps.
    Measured with the current code: success / return 1.0 / −15.0 (BC) at 0, 0.2 at
    1k–2k, 1.0 from 3k, −11.0, −10.0, −8.6, −7.6, −7.8, −7.2 at 3k–8k (207 s with one
    other job on the 2 cores); with the acting code of commit aa8ca48 (the same maths,
    other float rounding) seeds 0–3 were at −7.0 … −8.0 by 6k–8k
    (benchmarks/results/reach2d_default)."""
    summary = run_recipe("td3_shaping.py", tmp_path, "env.total_frames=8000",
                         "demos.quality=suboptimal", "seed=0", timeout=1800)
    rows = read_metrics(tmp_path)
    bc_return = float(rows[0]["eval_return"])  # the BC actor, before RL
    assert summary["final_eval_success"] == 1.0
    assert summary["final_eval_return"] >= bc_return + 5.0, (summary["final_eval_return"],
                                                             bc_return)
    assert all(float(r["eval_success"]) == 1.0 for r in rows[-3:]), rows[-3:]


@pytest.mark.slow
def test_td3_shaping_solves_reach2d(tmp_path):
    """TD3 + NF shaping (the recipe's defaults, seed 0) keeps Reach-2D solved from
    noisy starts while it learns, and ends near the optimum (−7) at 14k env steps.
    Measured with the current defaults (k from Φ's slope, k = 0.215, the BC actor kept
    as a reference): 1.0 / −7.0 at all 14 evaluations to 13k (the run was stopped by
    a 900 s timeout on a machine running four other jobs); with the thesis's TD3
    (``td3.proposal=none``): success 1.0 at all 15 evaluations, returns −7 … −9. With the thesis's drop rule
    (``potential.auto_scale.rule=drop``, k = 6.6) it lost the task at 2 of 15
    (0.0 / −12 at 3k, 0.0 / −10 at 6k) and ended at −8."""
    summary = run_recipe("td3_shaping.py", tmp_path, "env.total_frames=14000",
                         "env.eval_episodes=1", "seed=0", timeout=2400)
    assert summary["final_eval_success"] == 1.0
    assert summary["final_eval_return"] >= -11.0
    rows = read_metrics(tmp_path)
    assert set(rows[0]) >= {"step", "eval_success", "eval_return", "potential_k"}
    success = [float(r["eval_success"]) for r in rows]
    assert sum(success) / len(success) >= 0.9, success
    assert summary["env_steps"] == 14000 and summary["config"]["potential"]["kind"] == "nf"
    assert summary["config"]["potential"]["auto_scale"]["rule"] == "gradient"
    assert 0.05 < float(rows[-1]["potential_k"]) < 1.0  # the slope rule's k (drop rule: 6.6)
    assert any(k.startswith("diag/") for k in rows[-1])  # the actor diagnostics are logged


@pytest.mark.slow
def test_after_the_hand_over_pi_acts_alone_and_keeps_reach2d(tmp_path):
    """``td3.proposal_until`` ends the reference's share of the acting, and π alone
    then keeps learning the task. Reach-2D, sub-optimal demos, seed 0, hand-over at 8k
    of 14k. Measured (235 s beside two other jobs): mixture 1.0 at 3k–7k; π alone 0.0 /
    −19 at 8k and 9k (an early hand-over: π was not yet competent alone), then 1.0 at
    every evaluation from 10k to 14k, −7.0 at the end; BC −15.0. Seed 1, same command:
    1.0 at every evaluation from 2k, −7.0 at 14k."""
    summary = run_recipe("td3_shaping.py", tmp_path, "env.total_frames=14000",
                         "demos.quality=suboptimal", "seed=0", "td3.proposal_until=8000",
                         timeout=2400)
    rows = read_metrics(tmp_path)
    share = {int(r["step"]): float(r["proposal/reference_share"]) for r in rows}
    assert share[7000] > 0.1, share  # the reference acted before the hand-over
    assert all(v == 0.0 for step, v in share.items() if step > 8000), share
    bc_return = float(rows[0]["eval_return"])
    assert summary["final_eval_success"] == 1.0
    assert summary["final_eval_return"] >= bc_return + 5.0, (summary["final_eval_return"],
                                                             bc_return)
    assert all(float(r["eval_success"]) == 1.0 for r in rows[-3:]), rows[-3:]


@pytest.mark.slow
@pytest.mark.parametrize("script", ["td3_shaping.py"])
def test_recipe_default_reaches_the_optimum(tmp_path, script):
    """The main job with no arguments: eval success 1.0 at the end (measured with
    the current defaults, k = 0.215: 1.0 at all 21 evaluations, −7 … −9, 1.0 / −7.0
    at 20k, 182 s of training; with the drop rule, k = 6.6: 1.0 / −8.0 at 20k,
    0.0 at 3k, 4k and 19k)."""
    summary = run_recipe(script, tmp_path)
    assert summary["final_eval_success"] == 1.0
    assert summary["final_eval_return"] >= -11.0


TINY = ["env.total_frames=400", "env.frames_per_batch=200", "env.updates_per_batch=2",
        "env.eval_every=400", "env.eval_episodes=1", "potential.epochs=2", "bc.epochs=2",
        "demos.episodes=2", "td3.hidden=[32]", "td3.batch_size=32", "td3.demo_batch_size=16"]


@pytest.mark.parametrize("task", [
    "reach2d",
    pytest.param("peg2d", marks=pytest.mark.slow),
    pytest.param("peg3d", marks=pytest.mark.slow),
    pytest.param("fetch-pick-place", marks=pytest.mark.slow),
    pytest.param("mw-button-press", marks=pytest.mark.slow),
    pytest.param("mw-drawer-close", marks=pytest.mark.slow),
    pytest.param("mw-hammer", marks=pytest.mark.slow),
])
def test_td3_recipe_smoke_on_each_task(tmp_path, task):
    if task != "reach2d":
        pytest.importorskip("mujoco")
    # the robot presets step several envs at once: one evaluation episode per env
    num_envs = OmegaConf.load(ROOT / "recipes" / "config" / "env" / f"{task}.yaml").num_envs
    summary = run_recipe("td3_shaping.py", tmp_path, f"env={task}", *TINY,
                         f"env.eval_episodes={num_envs}")
    assert summary["env_steps"] == 400 and summary["config"]["env"]["num_envs"] == num_envs
    assert 0.0 <= summary["final_eval_success"] <= 1.0
    assert summary["config"]["env"]["name"] == task


@pytest.mark.parametrize("q_filter, keys", [("false", "method"), ("true", "td3")])
def test_td3_bc_hybrid_baseline_smoke(tmp_path, q_filter, keys):
    """TD3+BC(λ) (+ Q-filter) from the command line; ``td3.bc_lambda`` and
    ``td3.q_filter`` are the old names of ``method.bc_lambda`` / ``method.q_filter``."""
    summary = run_recipe("td3_shaping.py", tmp_path, *TINY, "potential.kind=none",
                         f"{keys}.bc_lambda=0.01", f"{keys}.q_filter={q_filter}")
    assert summary["env_steps"] == 400 and summary["config"]["method"] == {
        "bc_lambda": 0.01, "q_filter": q_filter == "true"}


@pytest.mark.parametrize("script", ["td3_shaping.py", "sac_shaping.py"])
def test_recipe_with_several_envs_per_step(tmp_path, script):
    """``env.num_envs=2`` on Reach-2D with 3-step returns: 400 env steps are 2 × 200
    collected in [2, T] batches; the updates per batch and the evaluation rows are
    those of one env."""
    algo = "td3" if script.startswith("td3") else "sac"
    tiny = [o.replace("td3.", f"{algo}.") for o in TINY]
    summary = run_recipe(script, tmp_path, *tiny, "env.num_envs=2", f"{algo}.nstep=3",
                         "env.eval_episodes=2")
    rows = read_metrics(tmp_path)
    assert summary["env_steps"] == 400 and summary["config"]["env"]["num_envs"] == 2
    assert [int(r["step"]) for r in rows] == [0, 400]
    assert int(rows[-1]["updates"]) == 400 // 200 * 2


def test_sac_recipe_smoke(tmp_path):
    summary = run_recipe("sac_shaping.py", tmp_path, *[o.replace("td3.", "sac.") for o in TINY])
    assert summary["env_steps"] == 400 and "alpha" in read_metrics(tmp_path)[0]


def test_sac_recipe_logs_diagnostics_on_request_and_skips_a_finished_run(tmp_path):
    tiny = [o.replace("td3.", "sac.") for o in TINY]
    run_recipe("sac_shaping.py", tmp_path, *tiny, "diagnostics=true")
    row = read_metrics(tmp_path)[-1]
    for key in ("diag/rl/grad_q", "diag/rl/grad_phi", "diag/demo/drift"):
        assert math.isfinite(float(row[key])), key
    summary = run_recipe("sac_shaping.py", tmp_path, *tiny, "diagnostics=true", "skip_done=true")
    assert summary["env_steps"] == 400 and len(read_metrics(tmp_path)) == 2  # not run again


def test_recipe_rejects_an_unknown_task(tmp_path):
    cmd = [sys.executable, str(ROOT / "recipes" / "td3_shaping.py"), "env=reach3d",
           f"hydra.run.dir={tmp_path}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "reach3d" in proc.stderr + proc.stdout


def test_bc_only_baseline_writes_the_same_outputs(tmp_path):
    """method=bc (§5.1): the BC-trained actor is evaluated, no env step is taken."""
    summary = run_recipe("td3_shaping.py", tmp_path, *TINY, "method=bc")
    rows = read_metrics(tmp_path)
    assert summary["env_steps"] == 0 and summary["updates"] == 0
    assert [int(float(r["step"])) for r in rows] == [0, 400]
    assert rows[0]["eval_return"] == rows[1]["eval_return"]  # the same, untouched policy
    assert summary["config"]["method_name"] == "bc" and (tmp_path / "actor.pt").exists()


@pytest.mark.parametrize("method, expected", [
    ("td3", {"potential.kind": "none", "bc.epochs": 0}),
    ("td3_bc_init", {"potential.kind": "none", "method.bc_lambda": None}),
    ("td3_bc_1e-1", {"potential.kind": "none", "method.bc_lambda": 0.1}),
    ("td3_bc_1e-4", {"potential.kind": "none", "method.bc_lambda": 1e-4, "method.q_filter": False}),
    ("td3_bc_qfilter", {"potential.kind": "none", "method.q_filter": True}),
    ("shaping_nf", {"potential.kind": "nf"}),
    ("shaping_gan", {"potential.kind": "gan"}),
    ("bc", {"bc.only": True}),
])
def test_method_presets(method, expected):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose("td3_shaping", overrides=[f"method={method}"])
    assert cfg.method_name == method
    for key, value in expected.items():
        assert OmegaConf.select(cfg, key) == value, key


def test_bc_lambda_with_a_potential_warns(tmp_path):
    env = {**os.environ, "RL_WARNINGS": "False", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "recipes" / "td3_shaping.py"), "progress=false",
           f"hydra.run.dir={tmp_path}", *TINY, "td3.bc_lambda=0.01"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "method.bc_lambda=0.01 with potential.kind=nf" in proc.stderr


@pytest.mark.slow
def test_gan_reference_preset_improves_on_bc_on_peginsertion(tmp_path):
    """``method=shaping_gan_ref`` on PegInsertion (sub-optimal demos, seed 0, the
    preset's 10 envs per step, the task's BC anchor to 8k env steps) keeps the task and
    ends well above BC. Measured (this test, 166 s beside two other runs): success 1.0
    at every evaluation 0–16k, returns −18.0 (BC), −18.1, −18.2, −17.9, −17.5, −18.1,
    −17.9, −9.3, −8.6 at 0, 2k, …, 16k. Before the task had the anchor the same command
    gave 1.0 0.1 0.6 0.7 at 0–6k, then 1.0 from 8k, ending at −10.9; with the anchor to
    20k it stays at −18.1 at 16k and fails the return check. The plain shaped recipe
    (thesis TD3) is at 0.0 from 4k on this task."""
    pytest.importorskip("mujoco")
    summary = run_recipe("td3_shaping.py", tmp_path, "env=peg3d", "demos.quality=suboptimal",
                         "seed=0", "method=shaping_gan_ref", "env.total_frames=16000",
                         "env.eval_every=2000", timeout=2400)
    rows = read_metrics(tmp_path)
    bc_return = float(rows[0]["eval_return"])  # the BC actor, before RL
    late = [float(r["eval_success"]) for r in rows if float(r["step"]) >= 8000]
    assert summary["final_eval_success"] >= 0.9 and min(late) >= 0.7, late
    assert summary["final_eval_return"] > bc_return + 3.0, (summary["final_eval_return"],
                                                              bc_return)


@pytest.mark.slow
def test_default_recipe_keeps_and_improves_peginsertion(tmp_path):
    """The default recipe (NF shaping, the BC reference, the task's BC anchor to 8k env
    steps, LayerNorm critic, smoothed Φ) on PegInsertion with sub-optimal demos, seed 0,
    16k env steps: the BC actor's success is kept at every evaluation and the return ends
    well above BC's. Measured (this test's command, 98 s alone): success 1.0 at 0, 4k,
    …, 16k, returns −17.8 (BC), −17.8, −18.2, −16.3, −7.8, the first 16k of the committed
    160k run of seed 0 evaluation for evaluation
    (``benchmarks/results/peg3d_anchor/runs/default160k_seed0``); seeds 1–3 there are at
    −6.3, −8.1 and −8.3 at 16k. Without the anchor (``env.bc_anchor=null``) about half the
    seeds fell to 0.0–0.6 in the first 12k steps."""
    pytest.importorskip("mujoco")
    summary = run_recipe("td3_shaping.py", tmp_path, "env=peg3d", "demos.quality=suboptimal",
                         "seed=0", "env.total_frames=16000", timeout=2400)
    rows = read_metrics(tmp_path)
    bc_return = float(rows[0]["eval_return"])  # the BC actor, before RL
    success = [float(r["eval_success"]) for r in rows]
    assert summary["config"]["td3"]["bc_anchor"] == "auto"
    assert summary["config"]["env"]["bc_anchor"] == 100
    assert len(success) == 5 and min(success) >= 0.9, success
    assert summary["final_eval_return"] > bc_return + 5.0, (summary["final_eval_return"],
                                                              bc_return)


@pytest.mark.slow
def test_default_recipe_keeps_and_improves_pickandplace(tmp_path):
    """The default recipe (NF shaping, BC actor kept as a reference, 10 envs per step)
    on Fetch PickAndPlace with sub-optimal demos, seed 0, 40k env steps: the policy is
    back at the demonstrator's success after its early dip (mean eval success over the
    last five evaluations, 24k–40k, ≥ 0.8) with a return well above BC's. Measured in
    the committed 160k cell with the same config (``benchmarks/results/vec10``,
    ``shaping_nf_ref`` seed 0): success 1.0 0.6 0.0 0.8 0.6 1.0 1.0 1.0 0.9 0.7 0.9 at
    0–40k (0.90 over 24k–40k), return −25.6 (BC) → −11.1 at 40k; this test's command gave
    the same numbers (282 s beside the CI run). Those numbers predate the row-major
    acting of 10-env calls (other last bits); measured again later, the test gave 1.0 0.7
    0.0 0.9 1.0 0.9 1.0 1.0 1.0 1.0 0.9 (0.96 over 24k–40k), −25.6 → −11.3 (234 s with
    the Fetch smoke test). With the 2-bijector flows of the current default, the same
    cell (``benchmarks/results/flow2t``, seed 0) gave 1.0 0.3 0.0 0.7 1.0 0.7 1.0 1.0 1.0
    1.0 1.0 (1.0 over 24k–40k), −26.0 (BC) → −10.6. With one env per step
    (``env.num_envs=1``, ``benchmarks/results/flow64``): 0.9 0.8 0.1 0.5 0.8 1.0 1.0 1.0
    1.0 1.0 1.0, −26.4 (BC) → −9.9. A single 10-episode evaluation moves by 0.1–0.3
    between neighbours here, hence the mean. Under the thesis's TD3
    (``td3.proposal=none``) the same task is at 0.0–0.1 from 4k on."""
    pytest.importorskip("mujoco")
    summary = run_recipe("td3_shaping.py", tmp_path, "env=fetch-pick-place",
                         "demos.quality=suboptimal", "seed=0", "env.total_frames=40000",
                         timeout=5400)
    rows = read_metrics(tmp_path)
    bc_return = float(rows[0]["eval_return"])  # the BC actor, before RL
    late = [float(r["eval_success"]) for r in rows if int(r["step"]) >= 24000]
    assert summary["config"]["td3"]["proposal"] == "auto"
    assert summary["config"]["env"]["num_envs"] == 10
    assert len(late) >= 5 and sum(late) / len(late) >= 0.8, [r["eval_success"] for r in rows]
    assert summary["final_eval_return"] > bc_return + 10.0, (summary["final_eval_return"],
                                                               bc_return)