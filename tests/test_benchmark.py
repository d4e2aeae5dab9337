"""The benchmark: agent registry, evaluation protocol (resume, faults, determinism), metrics."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from factorynav.benchmark import metrics
from factorynav.benchmark.agents import Agent, AgentError, build_agent, list_agents, register_agent, resolve_agent
from factorynav.benchmark.evaluate import EvalConfig, evaluate
from factorynav.benchmark.results import ResultsError, read_run

QUIET = dict(progress=False)


def _records(path):
    return {r["episode_index"]: {k: v for k, v in r.items() if k != "wall_time_s"} for r in read_run(path).records}


# --- metrics ------------------------------------------------------------------------------------
def test_spl_hand_computed():
    assert metrics.episode_spl(True, 10.0, 12.5) == pytest.approx(0.8)
    assert metrics.episode_spl(True, 10.0, 8.0) == 1.0  # arrival radius: shorter than the geodesic
    assert metrics.episode_spl(False, 10.0, 10.0) == 0.0
    recs = [dict(success=True, geodesic_distance=10.0, path_length=12.5),
            dict(success=True, geodesic_distance=4.0, path_length=4.0),
            dict(success=False, geodesic_distance=7.0, path_length=3.0)]
    assert metrics.spl(recs) == pytest.approx((0.8 + 1.0 + 0.0) / 3)


def test_wilson_interval_matches_published_values():
    lo, hi = metrics.wilson_interval(8, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)
    lo, hi = metrics.wilson_interval(0, 10)
    assert lo == 0.0 and round(hi, 4) == 0.2775
    lo, hi = metrics.wilson_interval(10, 10)
    assert round(lo, 4) == 0.7225 and hi == 1.0
    with pytest.raises(ValueError):
        metrics.wilson_interval(11, 10)


def test_clustered_interval_widens_only_when_failures_share_a_target():
    ok = [True] * 90 + [False] * 10
    # one episode per target: nothing but the k / (k - 1) small-sample factor (1 % here)
    assert metrics.clustered_wilson_interval(ok, range(100)) == pytest.approx(metrics.wilson_interval(90, 100), rel=0.002)
    # one failure on each of ten targets of ten episodes: no between-target variance, Wilson itself
    spread = [i % 10 for i in range(100)]
    lo_s, hi_s = metrics.clustered_wilson_interval(ok, spread)
    # the ten failures all on one target of ten episodes: a much smaller effective sample
    one = [i // 10 for i in range(100)]
    lo_c, hi_c = metrics.clustered_wilson_interval(ok, one)
    lo_w, hi_w = metrics.wilson_interval(90, 100)
    assert (lo_s, hi_s) == pytest.approx((lo_w, hi_w)) and lo_c < lo_w and hi_c > hi_w
    assert (round(lo_c, 3), round(hi_c, 3)) == (0.577, 0.983)  # deff 11.1 -> n_eff 9
    assert metrics.clustered_wilson_interval([True] * 5, "aabbc") == metrics.wilson_interval(5, 5)
    with pytest.raises(ValueError, match="cluster labels"):
        metrics.clustered_wilson_interval(ok, range(99))


def test_summary_counts():
    recs = [dict(success=True, collision=False, timeout=False, steps=10, wall_time_s=1.0, geodesic_distance=5.0,
                 path_length=5.0, error=None),
            dict(success=False, collision=True, timeout=False, steps=4, wall_time_s=1.0, geodesic_distance=5.0,
                 path_length=2.0, error=None),
            dict(success=False, collision=False, timeout=False, steps=0, wall_time_s=0.5, geodesic_distance=5.0,
                 path_length=0.0, error="agent.act raised")]
    s = metrics.summarize(recs)
    assert s["success_rate"] == pytest.approx(1 / 3) and s["collision_rate"] == pytest.approx(1 / 3)
    assert s["errors"] == 1 and s["mean_steps"] == pytest.approx(14 / 3) and s["episodes"] == 3


# --- registry -----------------------------------------------------------------------------------
@register_agent("test_straight")
class StraightAgent(Agent):
    """Drives straight at 0.3 m/s."""

    def act(self, observation, privileged=None):
        return np.array([0.3, 0.0], np.float32)


def test_builtin_and_decorated_agents_are_listed():
    names = {e.name: e for e in list_agents()}
    assert {"random", "oracle", "reactive", "test_straight"} <= set(names)
    assert names["oracle"].source == "builtin" and names["test_straight"].source == "decorator"
    assert resolve_agent("test_straight") is StraightAgent
    assert resolve_agent("oracle").privileged


def test_module_class_string(tmp_path, monkeypatch):
    (tmp_path / "my_agents_mod.py").write_text(textwrap.dedent('''
        import numpy as np
        from factorynav.benchmark.agents import Agent
        class Spin(Agent):
            version = "7"
            def act(self, observation, privileged=None):
                return np.array([0.0, 1.0], np.float32)
        class NotAnAgent:
            pass
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    agent = build_agent("my_agents_mod:Spin")
    assert agent.version == "7" and agent.name == "my_agents_mod:Spin"
    with pytest.raises(AgentError, match="not a subclass"):
        resolve_agent("my_agents_mod:NotAnAgent")
    with pytest.raises(AgentError, match="has no attribute"):
        resolve_agent("my_agents_mod:Missing")
    with pytest.raises(AgentError, match="cannot import module"):
        resolve_agent("no_such_module_xyz:Agent")


def _plugin_distribution(root):
    """A path-based distribution with a 'factorynav.agents' entry point (as pip would install it)."""
    pkg = root / "fn_plugin_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent('''
        import numpy as np
        from factorynav.benchmark.agents import Agent
        class PluginAgent(Agent):
            """An agent from a separately installed package."""
            version = "3"
            def act(self, observation, privileged=None):
                return np.array([0.1, 0.0], np.float32)
    '''))
    info = root / "fn_plugin_pkg-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fn-plugin-pkg\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[factorynav.agents]\nplugin_agent = fn_plugin_pkg:PluginAgent\n")
    return root


def test_entry_point_plugin(tmp_path, monkeypatch):
    root = _plugin_distribution(tmp_path)
    monkeypatch.syspath_prepend(str(root))
    names = {e.name: e for e in list_agents()}
    assert "plugin_agent" in names and names["plugin_agent"].source.startswith("entry point")
    agent = build_agent("plugin_agent")
    assert type(agent).__name__ == "PluginAgent" and agent.version == "3"
    # and the command line sees it, in a fresh process
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-m", "factorynav.benchmark.cli", "agents"], capture_output=True,
                         text=True, env=env, timeout=120)
    assert out.returncode == 0 and "plugin_agent" in out.stdout and "fn-plugin-pkg" in out.stdout


def test_unknown_agent_names_the_registered_ones():
    with pytest.raises(AgentError, match=r"unknown agent 'nope'; registered agents: \[.*'oracle'.*'random'"):
        resolve_agent("nope")
    with pytest.raises(AgentError, match="cannot be built with arguments"):
        build_agent("random", speed=3)


# --- evaluation ---------------------------------------------------------------------------------
class RaisingAgent(Agent):
    name = "raising"

    def act(self, observation, privileged=None):
        if observation["prev_velocity"][0] > 0:  # after the first step
            raise RuntimeError("boom")
        return np.array([0.2, 0.0], np.float32)


class MalformedAgent(Agent):
    name = "malformed"

    def reset(self, seed=None):
        self._n = seed

    def act(self, observation, privileged=None):
        return [np.zeros(3), np.array([np.nan, 0.0]), "fast"][self._n % 3]


def test_agent_faults_fail_the_episode_and_the_run_goes_on(tmp_path):
    out = tmp_path / "raise.jsonl"
    s = evaluate(EvalConfig(agent="test_benchmark:RaisingAgent", task="FactoryNav-Region2-v0", episodes=2,
                            out=str(out), **QUIET))
    recs = read_run(out).records
    assert len(recs) == 2 and s["errors"] == 2 and s["success_rate"] == 0
    assert all("RuntimeError: boom" in r["error"] and r["steps"] == 1 for r in recs)
    out = tmp_path / "malformed.jsonl"
    s = evaluate(EvalConfig(agent="test_benchmark:MalformedAgent", task="FactoryNav-Region2-v0", episodes=3,
                            out=str(out), **QUIET))
    errs = sorted(r["error"] for r in read_run(out).records)
    assert s["errors"] == 3
    assert any("shape (3,)" in e for e in errs) and any("NaN" in e for e in errs) and any("'fast'" in e for e in errs)


def test_same_seed_same_results_with_any_worker_count(tmp_path):
    a, b, c = (tmp_path / f"{k}.jsonl" for k in "abc")
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region3-v0", episodes=4, seed=5, out=str(a), **QUIET))
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region3-v0", episodes=4, seed=5, out=str(b), workers=2,
                        **QUIET))
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region3-v0", episodes=4, seed=6, out=str(c), **QUIET))
    assert _records(a) == _records(b)
    assert _records(a) != _records(c)


def test_kill_and_resume_loses_nothing_and_repeats_nothing(tmp_path):
    out = tmp_path / "killed.jsonl"
    cmd = [sys.executable, "-m", "factorynav.benchmark.cli", "evaluate", "--agent", "random", "--task",
           "FactoryNav-Region1-v0", "--split", "train", "--episodes", "14", "--out", str(out), "--no-progress",
           "--wandb-mode", "disabled"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            if out.exists() and out.read_text().count("\n") >= 1 + 4:
                break
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    before = _records(out)
    assert 4 <= len(before) < 14
    with open(out, "a") as f:  # as if killed in the middle of writing a line
        f.write('{"type": "episode", "episode_id": "R1-tra')
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", split="train", episodes=14, out=str(out),
                        **QUIET))
    after = read_run(out).records
    indices = [r["episode_index"] for r in after]
    assert sorted(indices) == list(range(14)) and len(indices) == len(set(indices))
    for i, rec in before.items():  # finished work was kept as it was
        assert _records(out)[i] == rec
    ref = tmp_path / "uninterrupted.jsonl"
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", split="train", episodes=14, out=str(ref),
                        **QUIET))
    assert _records(ref) == _records(out)


def test_resuming_into_another_runs_file_is_refused(tmp_path):
    out = tmp_path / "run.jsonl"
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", episodes=1, out=str(out), **QUIET))
    with pytest.raises(ResultsError, match=r"different run \(seed differ"):
        evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", episodes=1, seed=1, out=str(out), **QUIET))
    with pytest.raises(ResultsError, match="agent.spec"):
        evaluate(EvalConfig(agent="test_straight", task="FactoryNav-Region1-v0", episodes=1, out=str(out), **QUIET))
    # an agent whose `localized` changed between the runs is another run too
    header = json.loads(out.read_text().splitlines()[0])
    header["agent"]["localized"] = True
    out.write_text("\n".join([json.dumps(header)] + out.read_text().splitlines()[1:]) + "\n")
    with pytest.raises(ResultsError, match="agent.localized"):
        evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", episodes=1, out=str(out), **QUIET))


def test_bad_evaluation_requests():
    with pytest.raises(ValueError, match="episodes must be between 1 and 100"):
        evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", episodes=0, **QUIET))
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(EvalConfig(agent="random", task="Region1", **QUIET))
    with pytest.raises(ValueError, match="unknown split"):
        evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", split="val", **QUIET))
    with pytest.raises(ValueError, match="video episodes"):
        evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", episodes=2, video_episodes=[5], **QUIET))
    with pytest.raises(ValueError, match="needs a video_recorder"):
        evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", episodes=2, video_episodes=[1], **QUIET))


ORACLE_SAMPLE = [("FactoryNav-Region1-v0", "train", 11), ("FactoryNav-Region1-v0", "heldout", 23),
                 ("FactoryNav-Region2-v0", "train", 35), ("FactoryNav-Region2-v0", "heldout", 47),
                 ("FactoryNav-Region3-v0", "train", 59), ("FactoryNav-Region3-v0", "heldout", 61),
                 ("FactoryNav-Region4-v0", "train", 73), ("FactoryNav-Region4-v0", "heldout", 85),
                 ("FactoryNav-Full-v0", "train", 9), ("FactoryNav-Full-v0", "heldout", 14)]


@pytest.mark.parametrize("task,split,index", ORACLE_SAMPLE)
def test_oracle_succeeds_on_a_sample_of_every_task(make_shared_env, task, split, index):
    from factorynav.benchmark.evaluate import run_episode

    rec = run_episode(make_shared_env(task, split), build_agent("oracle"), index, seed=0)
    assert rec["error"] is None and rec["success"], rec
    assert 0.5 < rec["spl"] <= 1.0


def test_privileged_state_goes_only_to_privileged_agents(make_shared_env):
    from factorynav.benchmark.evaluate import run_episode

    seen = []

    class Probe(Agent):
        def act(self, observation, privileged=None):
            seen.append(privileged)
            return np.array([0.0, 0.5], np.float32)

    env = make_shared_env("FactoryNav-Region2-v0")
    run_episode(env, Probe(), 0, seed=0)
    assert seen and all(p is None for p in seen)


def test_video_of_chosen_episodes(tmp_path):
    import imageio.v2 as imageio

    from factorynav.leaderboard.video import EpisodeVideo

    evaluate(EvalConfig(agent="random", task="FactoryNav-Region2-v0", episodes=2, out=str(tmp_path / "v.jsonl"),
                        video_episodes=[1], video_dir=str(tmp_path / "videos"), video_recorder=EpisodeVideo, **QUIET))
    files = list((tmp_path / "videos").glob("*.mp4"))
    assert [f.name for f in files] == ["R2-heldout-001.mp4"]
    reader = imageio.get_reader(files[0])
    n_frames, frame = reader.count_frames(), reader.get_data(0)
    reader.close()
    rec = read_run(tmp_path / "v.jsonl").records
    steps = next(r["steps"] for r in rec if r["episode_index"] == 1)
    assert n_frames == steps + 1 and frame.ndim == 3 and frame.shape[-1] == 3


def test_wandb_offline_run_records_config_summary_and_table(tmp_path):
    from functools import partial

    from factorynav.leaderboard.wandb_log import log_evaluation, read_offline_run

    report = partial(log_evaluation, project="fn-test", entity=None, mode="offline", directory=str(tmp_path / "wb"))
    s = evaluate(EvalConfig(agent="random", task="FactoryNav-Region4-v0", episodes=3, out=str(tmp_path / "w.jsonl"),
                            progress=False, reporters=(report,)))
    runs = list((tmp_path / "wb" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1
    logged = read_offline_run(runs[0])
    assert logged["config"]["task"] == "FactoryNav-Region4-v0" and logged["config"]["agent_name"] == "random"
    assert logged["config"]["episodes_hash"] == read_run(tmp_path / "w.jsonl").header["episodes_hash"]
    assert logged["summary"]["eval/success_rate"] == s["success_rate"]
    assert logged["summary"]["eval/episodes"] == 3
    (name, table), = logged["tables"].items()
    assert "episode_records" in name  # its own key, not the count's
    assert len(table["data"]) == 3 and "spl" in table["columns"]
    ids = [row[table["columns"].index("episode_id")] for row in table["data"]]
    assert sorted(ids) == ["R4-heldout-000", "R4-heldout-001", "R4-heldout-002"]


def test_reading_an_offline_run_waits_for_its_exit_record_and_refuses_a_cut_off_log(tmp_path):
    """wandb-core may still be flushing after run.finish(): a reader must wait, not return a config-less run."""
    import shutil
    import threading

    from factorynav.leaderboard.wandb_log import log_evaluation, read_offline_run

    header = {"type": "header", "agent": {"name": "random"}, "task": "FactoryNav-Region4-v0", "split": "heldout",
              "seed": 0}
    log_evaluation(header, [], {"success_rate": 0.5}, project="fn-test", mode="offline", directory=str(tmp_path / "wb"))
    (run,) = (tmp_path / "wb" / "wandb").glob("offline-run-*")
    (log,) = run.glob("run-*.wandb")
    read_offline_run(run, wait_s=60)  # the same race: let the original log finish before copying it
    whole = log.read_bytes()
    cut = tmp_path / "cut"
    shutil.copytree(run, cut)
    (cut / log.name).write_bytes(whole[: len(whole) // 2])
    with pytest.raises(ValueError, match="not finished"):
        read_offline_run(cut, wait_s=0.3)
    threading.Timer(0.5, (cut / log.name).write_bytes, args=(whole,)).start()  # the writer catches up
    assert read_offline_run(cut, wait_s=20)["config"]["task"] == "FactoryNav-Region4-v0"


def test_json_roundtrip_of_records_is_exact(tmp_path):
    out = tmp_path / "r.jsonl"
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", episodes=1, out=str(out), **QUIET))
    lines = out.read_text().splitlines()
    assert json.loads(lines[0])["type"] == "header" and json.loads(lines[1])["type"] == "episode"


def test_cli_exits_non_zero_when_an_agent_errored(tmp_path, monkeypatch, capsys):
    """A CI job must be able to tell: every episode failing with an agent error is exit 2, not 0."""
    from factorynav.benchmark.cli import main

    (tmp_path / "raising_agent.py").write_text(
        "from factorynav.benchmark.agents import Agent\n"
        "class Raising(Agent):\n"
        "    def act(self, observation, privileged=None):\n"
        "        raise RuntimeError('boom')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    base = ["evaluate", "--agent", "raising_agent:Raising", "--task", "FactoryNav-Region1-v0", "--episodes", "2",
            "--no-progress", "--wandb-mode", "disabled"]
    assert main(base + ["--out", str(tmp_path / "a.jsonl")]) == 2
    assert main(base + ["--out", str(tmp_path / "b.jsonl"), "--allow-errors"]) == 0
    assert "agent error" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.startswith("factorynav 0.")
    import subprocess
    import sys

    as_module = subprocess.run([sys.executable, "-m", "factorynav", "--version"], capture_output=True, text=True)
    assert as_module.returncode == 0 and as_module.stdout.startswith("factorynav 0."), as_module.stderr


def test_every_builtin_agent_describes_itself():
    from factorynav.benchmark.agents import list_agents

    for entry in list_agents():
        if entry.source == "builtin":
            assert (entry.factory.__doc__ or "").strip(), f"{entry.name} has no description for `factorynav agents`"


def test_a_registered_subclass_gets_its_own_name():
    """lstm_dagger subclasses lstm_ppo: its results must say lstm_dagger, or the two share a table cell."""
    from factorynav.benchmark.agents import resolve_agent

    assert resolve_agent("lstm_dagger").name == "lstm_dagger" and resolve_agent("lstm_ppo").name == "lstm_ppo"
    assert resolve_agent("distributed_lstm_dagger").name == "distributed_lstm_dagger"
    corrected = resolve_agent("lstm_ppo_corrected")
    assert corrected.name == "lstm_ppo_corrected" and corrected.models_dir.name == "lstm_ppo_corrected"
    distributed = resolve_agent("distributed_lstm_ppo_corrected")
    assert distributed.name == "distributed_lstm_ppo_corrected" and distributed.default_models == corrected.models_dir


def test_one_episode_record_schema_for_evaluator_validator_and_wandb():
    from factorynav.benchmark.results import EPISODE_FIELDS, new_record
    from factorynav.leaderboard.wandb_log import EPISODE_COLUMNS

    rec = new_record("R1-heldout-000", 0, 12.5, 11.23456)
    assert list(rec) == list(EPISODE_FIELDS) == EPISODE_COLUMNS
    assert all(isinstance(rec[k], types) for k, types in EPISODE_FIELDS.items())
    assert rec["final_distance"] == 11.2346 and not rec["success"] and rec["error"] is None
