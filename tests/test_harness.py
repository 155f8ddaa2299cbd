"""The experiment harness (benchmarks/sample_efficiency.py, report.py,
peg2d_trajectories.py): resume, reports, steps to 90 % success.

The harness tests run the real recipe through one hydra multirun (joblib, 2
jobs) with tiny budgets on Reach-2D."""
from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from helpers import load_benchmark as load
from helpers import point_latest_at

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
TINY = ["env.total_frames=400", "env.frames_per_batch=200", "env.updates_per_batch=2",
        "env.eval_every=400", "env.eval_episodes=1", "potential.epochs=2", "bc.epochs=2",
        "demos.episodes=2", "td3.hidden=[32]", "td3.batch_size=32", "td3.demo_batch_size=16"]
METRICS_FIELDS = ["step", "eval_success", "eval_return", "updates", "wall_time_s",
                  "potential_scale"]


report = load("report")


def harness(out: Path, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RL_WARNINGS": "False"}
    cmd = [sys.executable, str(BENCH / "sample_efficiency.py"), "--tasks", "reach2d",
           "--qualities", "optimal", "--seeds", "0", "--jobs", "2", "--out", str(out),
           *args, "--", *TINY]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def write_cell(out: Path, task: str, quality: str, method: str, seed: int,
               rows: list[tuple[int, float, float]], finished: bool = True,
               env_steps: int | None = None) -> Path:
    """A hand-written run folder: metrics rows (step, success, return) and a summary."""
    run = out / "runs" / task / quality / method / f"seed{seed}"
    run.mkdir(parents=True)
    with open(run / "metrics.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(METRICS_FIELDS)
        writer.writerows([(s, succ, ret, 0, 1.0, 1.0) for s, succ, ret in rows])
    if finished:
        (run / "summary.json").write_text(json.dumps({
            "final_eval_success": rows[-1][1], "final_eval_return": rows[-1][2],
            "env_steps": rows[-1][0] if env_steps is None else env_steps,
            "wall_time_s": 10.0 + seed, "config": {"method_name": method}}))
    return run


def test_steps_to_success_first_eval_at_90_percent():
    rows = [{"step": 0.0, "eval_success": 0.0}, {"step": 1000.0, "eval_success": 0.8},
            {"step": 2000.0, "eval_success": 0.9}, {"step": 3000.0, "eval_success": 0.2},
            {"step": 4000.0, "eval_success": 1.0}]
    assert report.steps_to_success(rows) == 2000  # first reach, even if lost later
    assert report.steps_to_success(rows, threshold=1.0) == 4000
    assert report.steps_to_success(rows[:2]) is None
    assert report.steps_to_success([]) is None
    assert report.steps_to_success([{"step": 0.0, "eval_success": 1.0}]) == 0  # BC: at once


def test_dip_and_recovery_after_step_zero():
    def rows(*succ):
        return [{"step": 4000.0 * i, "eval_success": v} for i, v in enumerate(succ)]
    # BC actor at 1.0; the lowest, 0.0, first at 8k (again at 12k); back at 16k
    assert report.dip_and_recovery(rows(1.0, 0.5, 0.0, 0.0, 1.0)) == {
        "min": 0.0, "min_step": 8000, "back_step": 16000}
    assert report.dip_and_recovery(rows(1.0, 0.5, 0.0, 0.95)) == {
        "min": 0.0, "min_step": 8000, "back_step": 12000}
    # step 0 does not count (it is the BC actor); no evaluation below 0.9 after it
    assert report.dip_and_recovery(rows(0.0, 0.9, 1.0)) == {
        "min": 0.9, "min_step": 4000, "back_step": 0}
    assert report.dip_and_recovery(rows(1.0, 0.2, 0.8)) == {
        "min": 0.2, "min_step": 4000, "back_step": None}
    assert report.dip_and_recovery(rows(1.0)) is None  # BC: no RL evaluation
    assert report._fmt_dip({"min": 0.0, "min_step": 8000, "back_step": 12000}) == "0.0 at 8k → 12k"
    assert report._fmt_dip({"min": 0.2, "min_step": 4000, "back_step": None}) == (
        "0.2 at 4k → not regained")


def test_report_on_handwritten_runs_lists_missing_and_unfinished(tmp_path):
    for seed, reach in ((0, 2000), (1, None)):
        write_cell(tmp_path, "peg2d", "suboptimal", "shaping_nf", seed,
                   [(0, 0.0, -40.0), (1000, 0.4, -30.0), (2000, 1.0 if reach else 0.6, -7.0),
                    (3000, 1.0 if reach else 0.8, -7.0 if reach else -12.0)])
    for seed in (0, 1):  # BC: no RL, a flat line
        write_cell(tmp_path, "peg2d", "suboptimal", "bc", seed,
                   [(0, 1.0, -18.0), (3000, 1.0, -18.0)], env_steps=0)
    write_cell(tmp_path, "peg2d", "suboptimal", "td3", 0, [(0, 0.0, -40.0)], finished=False)
    (tmp_path / "harness.json").write_text(json.dumps([{"cells": [
        ["peg2d", "suboptimal", m, s] for m in ("td3", "bc", "shaping_nf") for s in (0, 1)]}]))

    written = report.write_reports(tmp_path, quiet=True)
    assert written == [tmp_path / "peg2d_suboptimal.md"]
    for suffix in (".md", ".png", ".json", ".csv"):
        assert (tmp_path / f"peg2d_suboptimal{suffix}").stat().st_size > 0
    table = (tmp_path / "peg2d_suboptimal.md").read_text()
    assert "| TD3+Shaping(NF) (`shaping_nf`) | 0,1 | 2000, not reached |" in table
    assert "| BC (`bc`) | 0,1 | 0, 0 |" in table
    # mean (min) eval success over each run's evaluations: (0 + .4 + 1 + 1) / 4 and
    # (0 + .4 + .6 + .8) / 4
    assert "| 0.60 (0.0), 0.45 (0.0) |" in table
    # the dip after step 0: 0.4 at 1k on both seeds; seed 0 is back at 2k, seed 1 never
    assert "| 0.4 at 1k → 2k; 0.4 at 1k → not regained |" in table
    assert "| –; – |" in table  # BC: no RL evaluations, no dip
    assert "`td3` seed 0: unfinished" in table and "`td3`: no run folder for seed(s) 1" in table
    data = json.loads((tmp_path / "peg2d_suboptimal.json").read_text())
    nf = data["methods"]["shaping_nf"]
    assert nf["final_eval_return"] == {"mean": pytest.approx(-9.5), "std": pytest.approx(2.5)}
    assert nf["reached_90"] == 1 and nf["wall_time_s_mean"] == pytest.approx(10.5)
    assert nf["mean_eval_success"]["mean"] == pytest.approx(0.525)
    assert data["methods"]["td3"]["seeds"] == [] and data["methods"]["td3"]["missing"] == [1]
    with open(tmp_path / "peg2d_suboptimal.csv") as fh:
        status = {(r["method"], r["seed"]): r["status"] for r in csv.DictReader(fh)}
    assert status[("td3", "0")] == "unfinished" and status[("td3", "1")] == "missing"
    assert status[("shaping_nf", "1")] == "finished"


def test_harness_skips_finished_cells_and_reruns_killed_ones(tmp_path):
    """First invocation: one cell (bc). Then a killed td3 cell (partial metrics.csv,
    no summary.json) is planted; the second invocation over {bc, td3} leaves the bc
    cell untouched and reruns the td3 one from scratch; the report is written."""
    harness(tmp_path, "--methods", "bc", "--no-report")
    bc = tmp_path / "runs" / "reach2d" / "optimal" / "bc" / "seed0"
    before = {n: ((bc / n).read_bytes(), (bc / n).stat().st_mtime_ns)
              for n in ("summary.json", "metrics.csv")}
    assert json.loads(before["summary.json"][0])["config"]["method_name"] == "bc"

    killed = write_cell(tmp_path, "reach2d", "optimal", "td3", 0, [(0, 0.0, -99.0)],
                        finished=False)
    (killed / "actor.pt").write_bytes(b"partial")
    proc = harness(tmp_path, "--methods", "bc", "td3")
    assert "2 cells (1 already done)" in proc.stdout
    assert {n: ((bc / n).read_bytes(), (bc / n).stat().st_mtime_ns)
            for n in ("summary.json", "metrics.csv")} == before
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["env_steps"] == 400 and summary["config"]["method_name"] == "td3"
    rows = report.read_metrics(killed / "metrics.csv")
    assert [r["step"] for r in rows] == [0.0, 400.0] and rows[0]["eval_return"] != -99.0
    assert (killed / "actor.pt").read_bytes() != b"partial"

    log = json.loads((tmp_path / "harness.json").read_text())
    assert len(log) == 2 and log[1]["unfinished"] == [] and log[1]["launcher"] == "joblib"
    assert "method=bc,td3" in log[1]["multirun"] and "skip_done=true" in log[1]["multirun"]
    table = (tmp_path / "reach2d_optimal.md").read_text()
    assert "| TD3 (`td3`) | 0 |" in table and "| BC (`bc`) | 0 |" in table
    assert (tmp_path / "reach2d_optimal.png").stat().st_size > 0


def test_harness_resumes_an_interrupted_cell_from_its_checkpoint(tmp_path):
    """A cell stopped after its checkpoint at 200 env steps (simulated: summary.json
    removed, latest.json pointing at step 200) continues from that checkpoint
    when the same command is run again: its step-0 row is the one it had, and the
    run ends at the budget. harness.json records the commit the cells ran from."""
    harness(tmp_path, "--methods", "td3", "--checkpoint-every", "200", "--no-report")
    cell = tmp_path / "runs" / "reach2d" / "optimal" / "td3" / "seed0"
    ckpts = cell / "checkpoints"
    assert "step_000000200" in [p.name for p in ckpts.glob("step_*")]  # (none at the end)
    first_row = report.read_metrics(cell / "metrics.csv")[0]
    (cell / "summary.json").unlink()
    point_latest_at(ckpts, 200)
    proc = harness(tmp_path, "--methods", "td3", "--checkpoint-every", "200", "--no-report")
    assert "1 cells (0 already done)" in proc.stdout
    log = (tmp_path / "logs" / "multirun.log").read_text()
    assert f"resumed from {ckpts / 'step_000000200'} at 200 env steps" in log
    rows = report.read_metrics(cell / "metrics.csv")
    assert [r["step"] for r in rows] == [0.0, 400.0] and rows[0] == first_row
    assert json.loads((cell / "summary.json").read_text())["env_steps"] == 400
    entries = json.loads((tmp_path / "harness.json").read_text())
    assert all(e["multirun"].count("resume=true") == 1 and "checkpoint.every=200" in e["multirun"]
               for e in entries)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    assert entries[-1]["commit"] == (head or None)


def test_harness_launcher_choice_and_sweeping_overrides(monkeypatch):
    se = load("sample_efficiency")
    assert se.choose_launcher("auto") == ("joblib", "")
    assert se.choose_launcher("submitit_slurm") == ("submitit_slurm", "")
    with pytest.raises(SystemExit, match="sweeps"):
        se.check_overrides(["env.total_frames=400", "potential.scale=1,5"])
    se.check_overrides(["env.total_frames=400", "td3.hidden=[32,32]"])  # a list, no sweep
    args = se.hydra_arguments(se.ROOT / "benchmarks" / "results" / "x", ["peg2d"],
                              ["suboptimal"], ["td3", "bc"], [0, 1], "submitit_slurm", 4, [])
    assert "hydra.launcher.n_jobs=4" not in args and "method=td3,bc" in args
    assert "hydra.sweep.dir=benchmarks/results/x/runs" in args and "seed=0,1" in args
    assert not any(a.startswith(("resume=", "checkpoint.every=")) for a in args)
    assert "overwrite=true" in args  # without checkpoints a killed cell restarts from scratch
    monkeypatch.setenv("PYTHONPATH", "/elsewhere")
    env = se.cell_environment()
    assert env["PYTHONPATH"].split(os.pathsep) == [str(se.ROOT), "/elsewhere"]
    assert env["OMP_NUM_THREADS"] == "1"
    assert se.resume_overrides(5000) == ["checkpoint.every=5000", "resume=true"]
    with pytest.raises(SystemExit, match="--checkpoint-every=-1 must be >= 0"):
        se.main(["--checkpoint-every", "-1", "--dry-run"])
    monkeypatch.setattr(se.importlib.util, "find_spec", lambda name: None)
    launcher, note = se.choose_launcher("auto")
    assert launcher == "basic" and "hydra-joblib-launcher is not installed" in note


def test_peg2d_trajectories_figure(tmp_path):
    pytest.importorskip("mujoco")
    import torch

    from rlshape.envs import make_env
    from rlshape.models import make_td3_actor

    env = make_env("peg2d", start_noise=0.0)
    run = tmp_path / "runs" / "peg2d" / "suboptimal" / "shaping_nf" / "seed0"
    run.mkdir(parents=True)
    torch.save(make_td3_actor(6, env.action_spec_unbatched, [32]).state_dict(), run / "actor.pt")
    (run / "summary.json").write_text(json.dumps(
        {"config": {"td3": {"hidden": [32]}, "method_name": "shaping_nf"}}))
    env.close()
    record = load("peg2d_trajectories").main(
        ["--root", str(tmp_path), "--demo-episodes", "2", "--max-steps", "10"])
    assert set(record["runs"]) == {"shaping_nf"} and len(record["missing"]) == 3
    nf = record["runs"]["shaping_nf"]
    assert nf["steps"] == 10 and len(nf["x"]) == 11 and -10.0 <= nf["return"] <= 0.0
    assert (tmp_path / "peg2d_suboptimal_trajectories.png").stat().st_size > 0
    assert json.loads((tmp_path / "peg2d_suboptimal_trajectories.json").read_text())["runs"]


def test_default_out_is_outside_the_repository(monkeypatch, tmp_path):
    spec = importlib.util.spec_from_file_location("se_default_out", BENCH / "sample_efficiency.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.delenv("RLSHAPE_RUNS", raising=False)
    assert not module.default_out().resolve().is_relative_to(BENCH.parent.resolve())
    monkeypatch.setenv("RLSHAPE_RUNS", str(tmp_path))
    assert module.default_out() == tmp_path / "sample_efficiency"
    assert module.parse_args([])[0].out == tmp_path / "sample_efficiency"


def test_threads_compare_runs_each_count_alone_and_busy(monkeypatch, tmp_path):
    """``benchmarks/threads.py --compare``: every thread count runs once alone and once
    beside the competitor, and each row carries that count's busy / idle ratio."""
    threads = load("threads")
    calls = []

    def fake_run(count, overrides, competitor):
        calls.append((count, competitor))
        return {("auto", False): 100.0, ("auto", True): 130.0,
                (2, False): 90.0, (2, True): 450.0}[(count, competitor)]

    monkeypatch.setattr(threads, "run_once", fake_run)
    result = threads.main(["--threads", "auto", "2", "--compare", "--out", str(tmp_path),
                           "--", "env.total_frames=400"])
    assert calls == [("auto", False), ("auto", True), (2, False), (2, True)]
    ratios = {(r["threads"], r["competitor"]): r["busy_over_idle"] for r in result["rows"]}
    assert ratios == {("auto", False): 1.3, ("auto", True): 1.3,
                      (2, False): 5.0, (2, True): 5.0}
    assert result["overrides"] == ["env.total_frames=400"]
    assert (tmp_path / "threads_compare.json").exists()
    assert (tmp_path / "threads_compare.png").exists()
    with pytest.raises(SystemExit):
        threads.main(["--threads", "0", "--out", str(tmp_path)])


def test_run_profile_timers_are_exclusive_and_absorb_bc_and_evaluation(monkeypatch):
    """A nested timed call's time leaves its caller's, except inside BC pre-training
    or evaluation, which keep all of theirs (BC's actor calls are not acting)."""
    run_profile = load("run_profile")
    clock = iter(range(100))  # every perf_counter() reading advances one second
    monkeypatch.setattr(run_profile.time, "perf_counter", lambda: float(next(clock)))
    timers = run_profile.ExclusiveTimers()
    policy = timers.wrap("policy", lambda: None)
    bc = timers.wrap("bc pretraining", lambda: [policy() for _ in range(3)])
    update = timers.wrap("updates", policy)
    bc()      # reads 0 .. 7: 7 s, all BC's
    update()  # reads 8 .. 11: 3 s, of which the policy call inside took 1
    assert dict(timers.seconds) == {"bc pretraining": 7.0, "updates": 2.0, "policy": 1.0}
    assert timers.calls["policy"] == 4 and timers.calls["bc pretraining"] == 1


def test_run_profile_splits_script_arguments_from_recipe_overrides():
    """What follows ``--`` goes to the recipe, the rest to the script (run_profile.py and
    ad_hoc/update_parts.py share this)."""
    run_profile = load("run_profile")
    assert run_profile.split_overrides(["--steps", "8", "--", "method=td3", "seed=1"]) == (
        ["--steps", "8"], ["method=td3", "seed=1"])
    assert run_profile.split_overrides(["--steps", "8"]) == (["--steps", "8"], [])
    assert run_profile.split_overrides(["--", "x=1"]) == ([], ["x=1"])


def test_run_profile_floor_probe_reads_no_run_randomness_and_scales_its_chunks():
    """The floor's chunks run on an env of their own without touching torch's random
    stream (the profiled run stays the run it would be), and the raw env's seconds
    for the run's steps are its measured seconds scaled by steps."""
    from rlshape.envs import make_env

    run_profile = load("run_profile")
    probe = run_profile.FloorProbe(make_env("reach2d"), env_steps=30, width=8, rows=4,
                                   gemm_s=0.01)
    torch.manual_seed(3)
    expected = torch.rand(5)
    torch.manual_seed(3)
    probe.chunk()
    probe.chunk()
    assert torch.equal(torch.rand(5), expected)
    assert [c["env_steps"] for c in probe.chunks] == [30, 30]
    seconds = sum(c["env_s"] for c in probe.chunks)
    assert probe.raw_env_seconds(600) == pytest.approx(10 * seconds)
    assert probe.gemm_rate() > 0 and probe.spent >= seconds
    assert "no gymnasium env inside" in probe.name  # Reach-2D is TorchRL-native


def test_run_profile_floor_on_fetch_is_the_package_env_with_rlshape_env_beside_it():
    """On Fetch the floor's raw env runs gymnasium-robotics' own observation code, and
    each chunk also times the gymnasium env inside rlshape's env (the second ratio)."""
    pytest.importorskip("gymnasium_robotics")
    from gymnasium_robotics.utils import mujoco_utils

    from rlshape.envs import fetch, make_env

    run_profile = load("run_profile")
    kwargs = run_profile.STOCK_ENV_KWARGS["fetch-pick-place"]
    probe = run_profile.FloorProbe(make_env("fetch-pick-place", **kwargs), env_steps=20,
                                   width=8, rows=4, gemm_s=0.01,
                                   own=make_env("fetch-pick-place"))
    assert probe.raw.unwrapped._utils is mujoco_utils
    assert isinstance(probe.own.unwrapped._utils, fetch.JointAddressCache)
    probe.chunk()
    (chunk,) = probe.chunks
    assert chunk["env_s"] > 0 and chunk["rlshape_env_s"] > 0
    assert probe.raw_env_seconds(40, "rlshape_env_s") == pytest.approx(2 * chunk["rlshape_env_s"])
    assert probe.spent >= chunk["env_s"] + chunk["rlshape_env_s"]


def test_probe_table_shows_the_options_the_probes_vary(tmp_path):
    """benchmarks/ad_hoc/probe_table.py: one row per run folder, option columns only for
    the options whose values differ, and the mean eval success after step 0."""
    probe_table = load("ad_hoc/probe_table")
    runs = []
    for name, margin, curve in (("a", 0.0, [0.8, 0.2, 0.4]), ("b", 1.0, [0.8, 1.0, 0.7])):
        run = tmp_path / name
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "config.yaml").write_text(
            f"seed: 0\nenv: {{name: reach2d}}\ntd3: {{proposal_margin: {margin}, "
            "proposal: auto}\n")
        with open(run / "metrics.csv", "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["step", "eval_success", "eval_return"])
            writer.writerows([i * 100, s, -10.0 * (1 - s)] for i, s in enumerate(curve))
        runs.append(run)
    probe_table.main([*map(str, runs), "--out", str(tmp_path / "out")])
    lines = (tmp_path / "out" / "probes.md").read_text().splitlines()
    assert "td3.proposal_margin" in lines[0] and "td3.proposal |" not in lines[0]
    assert lines[2].startswith("| a | reach2d | 0 | 0.0 | 0.8 0.2 0.4 | 0.30 | 200 | -6.0 |")
    assert lines[3].startswith("| b | reach2d | 0 | 1.0 | 0.8 1.0 0.7 | 0.85 | 200 | -3.0 |")
    assert (tmp_path / "out" / "probes.png").exists() and (tmp_path / "out" / "a.csv").exists()
    # a probe's run folder keeps its config in summary.json instead of .hydra/
    probe = tmp_path / "c"
    probe.mkdir()
    (probe / "summary.json").write_text(json.dumps({"config": {
        "seed": 1, "env": {"name": "mw-hammer"}, "experimental": {"bc_anchor": 10.0}}}))
    (probe / "metrics.csv").write_text("step,eval_success,eval_return\n0,0.5,-100\n15000,1.0,-50\n")
    probe_table.main([str(runs[0]), str(probe), "--out", str(tmp_path / "out2")])
    lines = (tmp_path / "out2" / "probes.md").read_text().splitlines()
    assert "experimental.bc_anchor" in lines[0]
    assert lines[3].startswith("| c | mw-hammer | 1 |") and "| 10.0 |" in lines[3]
    assert "bc_anchor: 10.0" in (tmp_path / "out2" / "c.config.yaml").read_text()
    with pytest.raises(SystemExit, match="neither .hydra/config.yaml nor summary.json"):
        probe_table.main([str(tmp_path / "out"), "--out", str(tmp_path / "out3")])
