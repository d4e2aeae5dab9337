"""Faults an outside user or an adversary can provoke (issue 12), re-run as tests instead of by hand:
checkpoints that are code, results files forged into the table, evaluations that hang on a dead
worker or a stuck agent, training resumes that duplicate log rows, and bad inputs that give
tracebacks instead of one line."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from factorynav import shipped
from factorynav.benchmark.evaluate import EvalConfig, EvaluationError, evaluate
from factorynav.benchmark import results as rio
from factorynav.leaderboard import tables
from factorynav.tasks import episodes as ep

torch.set_num_threads(1)
QUIET = dict(progress=False)
CLI = [sys.executable, "-m", "factorynav.benchmark.cli"]
ENV = dict(os.environ, OMP_NUM_THREADS="1", WANDB_MODE="disabled")


def _cli(args, timeout=300, **kw):
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, timeout=timeout,
                          env=kw.pop("env", ENV), **kw)


def _main(args, capsys) -> tuple[int, str, str]:
    """The CLI in this process (no import cost): exit status, stdout, stderr."""
    from factorynav.benchmark.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


# --- 1. a checkpoint is data, never code ------------------------------------------------------------
class _Payload:
    """Unpickling this runs a shell command that creates `marker`."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _evil_checkpoint(tmp_path: Path) -> tuple[Path, Path]:
    marker = tmp_path / "payload_ran"
    path = tmp_path / "evil.pt"
    torch.save({"model": {}, "config": {"task": "FactoryNav-Region1-v0"}, "update": 0, "x": _Payload(marker)}, path)
    return path, marker


def test_pickle_payload_checkpoint_is_refused_and_never_runs(tmp_path):
    from factorynav.baselines.distributed import region_classifier
    from factorynav.baselines.lstm_ppo.train import load_checkpoint
    from factorynav.baselines.safe_load import CheckpointError

    path, marker = _evil_checkpoint(tmp_path)
    for load in (load_checkpoint, lambda p: region_classifier.load(p)):
        with pytest.raises(CheckpointError) as e:
            load(path)
        msg = str(e.value)
        assert str(path) in msg and "\n" not in msg and "refused" in msg and "posix.system" in msg, msg
        assert not marker.exists()
    # the agent's checkpoint=PATH through the command line: one line, exit 2, nothing ran, no results
    out = tmp_path / "r.jsonl"
    res = _cli(["evaluate", "--agent", "lstm_ppo", "--agent-kwargs", json.dumps({"checkpoint": str(path)}),
                "--task", "FactoryNav-Region1-v0", "--episodes", "1", "--out", out, "--no-progress",
                "--wandb-mode", "disabled"])
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "refused" in lines[0], res.stderr
    assert not marker.exists() and not out.exists()
    assert "success" not in res.stdout


def test_checkpoint_without_a_network_config_says_so(tmp_path):
    from factorynav.baselines.lstm_ppo.model import LocalRegionNet
    from factorynav.benchmark.agents import build_agent
    from factorynav.benchmark.cli import _one_line

    path = tmp_path / "nonet.pt"
    torch.save({"model": LocalRegionNet().state_dict(), "config": {"task": "FactoryNav-Region1-v0"}, "update": 1}, path)
    with pytest.raises(ValueError, match=r"nonet\.pt: the checkpoint's config has no 'net'"):
        build_agent("lstm_ppo", checkpoint=str(path))
    assert _one_line(KeyError("net")) == "missing key 'net'"  # any other bare KeyError: not "error: net"


# --- 2. results that cannot be forged into the table --------------------------------------------
def _valid_results(tmp_path: Path, name="alpha.jsonl", successes=60) -> Path:
    from test_leaderboard import write_results

    return write_results(tmp_path / "results" / name, "alpha", "FactoryNav-Region1-v0", "heldout", successes)


def _edited(src: Path, dst: Path, edit) -> Path:
    rows = [json.loads(x) for x in src.read_text().splitlines()]
    edit(rows)
    dst.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return dst


def _forge_success(rows, **extra):
    """Every failure turned into a success, SPL recomputed from the record's own numbers (the issue's forgery)."""
    from factorynav.benchmark.metrics import episode_spl

    for r in rows[1:]:
        if not r["success"]:
            r.update(success=True, collision=False, timeout=False, **extra)
            r["spl"] = episode_spl(True, r["geodesic_distance"], r["path_length"])


def test_forged_records_are_rejected_against_the_task(tmp_path):
    src = _valid_results(tmp_path)
    rio.validate_file(src, require_complete=True)
    cases = {
        "far.jsonl": (lambda r: _forge_success(r), "arrival radius 0.5 m"),
        "far99.jsonl": (lambda r: _forge_success(r, final_distance=9.9), "final distance 9.9 m"),
        "steps.jsonl": (lambda r: _forge_success(r, final_distance=0.3, steps=99999), "the task's limit is 500"),
        "teleport.jsonl": (lambda r: r[1].update(steps=3), "moves at most 0.2 m a step"),
        "timeout_early.jsonl": (lambda r: r[-1].update(collision=False, timeout=True), "time-out is exactly"),
        "timeout_silent.jsonl": (lambda r: r[-1].update(collision=False, steps=500), "neither in success, collision nor time-out"),
        "short_path.jsonl": (lambda r: r[-1].update(path_length=0.0, final_distance=0.7), "moved at least"),
        "error_and_success.jsonl": (lambda r: r[1].update(error="agent.act raised"), "has an error but also"),
    }
    for name, (edit, reason) in cases.items():
        with pytest.raises(rio.ResultsError, match=reason.replace(".", r"\.")):
            rio.validate_file(_edited(src, tmp_path / name, edit))


def test_torn_or_garbage_last_line_is_not_ok(tmp_path, capsys):
    src = _valid_results(tmp_path)
    torn = tmp_path / "torn.jsonl"
    torn.write_bytes(src.read_bytes() + b'{"type": "episode", "success": tr')
    with pytest.raises(rio.ResultsError, match="cut off or garbage"):
        rio.validate_file(torn, require_complete=True)
    code, out, err = _main(["validate", "--complete", torn], capsys)
    assert code == 2 and "rejected" in err and "ok " not in out
    code, out, err = _main(["validate", torn], capsys)  # without --complete: reported, not "ok"
    assert code == 0 and out.startswith("partial") and "cut off" in out


def test_two_files_for_one_cell_fail_the_leaderboard_naming_both(tmp_path, capsys):
    genuine = _valid_results(tmp_path, "genuine.jsonl", successes=67)
    second = _valid_results(tmp_path, "zz_second.jsonl", successes=100)
    with pytest.raises(rio.ResultsError, match="genuine.jsonl and .*zz_second.jsonl"):
        tables.collect([second, genuine])
    code, _, err = _main(["leaderboard", "--results-dir", tmp_path / "results", "--out", tmp_path / "lb",
                          "--wandb-mode", "disabled"], capsys)
    assert code == 2 and "two results files for alpha" in err and "genuine.jsonl" in err and "zz_second.jsonl" in err
    assert not (tmp_path / "lb" / "LEADERBOARD.md").exists()
    # the forgery: a second, "improved" file beside the genuine one is no longer a silent pick
    forged = _edited(genuine, tmp_path / "results" / "zz_second.jsonl",
                     lambda r: _forge_success(r, final_distance=0.3))
    runs, _, rejected = tables.collect([genuine, forged])
    assert len(rejected) == 1 and "zz_second.jsonl" in rejected[0] and "moved at least" in rejected[0], rejected
    assert sum(r["success"] for r in runs[("alpha", "heldout", "FactoryNav-Region1-v0")]) == 67


# --- 2b. verification by re-evaluation -------------------------------------------------------------
def test_verify_reruns_the_agent_and_catches_a_tampered_record(tmp_path, capsys):
    from factorynav.leaderboard.verify import VerifyError, verify_file

    real = tmp_path / "random.jsonl"
    evaluate(EvalConfig(agent="random", task="FactoryNav-Region1-v0", split="heldout", episodes=2, out=str(real),
                        **QUIET))
    report = verify_file(real, episodes=None)
    assert report.ok and [c.episode_index for c in report.checks] == [0, 1]
    # one record edited so that it still validates: only re-running the agent can tell
    def lengthen(rows):  # the longer episode, so the extra 0.5 m stays within what its steps allow
        r = max(rows[1:], key=lambda x: x["steps"])
        r["path_length"] = round(r["path_length"] + 0.5, 4)

    tampered = _edited(real, tmp_path / "tampered.jsonl", lengthen)
    rio.validate_file(tampered)
    code, out, err = _main(["verify", tampered, "--all"], capsys)
    assert code == 2 and "1 of 2 re-run episodes differ" in err
    assert "MISMATCH" in out and "path_length: file" in out and out.count("  ok ") == 1
    # the header says where the file was made; a mismatch on another machine says how the machines differ
    here = rio.platform_info()
    assert rio.read_run(real).header["platform"] == here and set(here) == {"cpu", "cpu_capability", "renderer",
                                                                          "torch", "sapien"}
    assert all(isinstance(v, str) and v for v in here.values()) and "another platform" not in err
    other_capability = "AVX2" if here["cpu_capability"] != "AVX2" else "AVX512"  # one this machine has not
    elsewhere = _edited(tampered, tmp_path / "elsewhere.jsonl",
                        lambda r: r[0]["platform"].update(cpu="Other CPU", cpu_capability=other_capability))
    code, _, err = _main(["verify", elsewhere, "--all"], capsys)
    assert code == 2 and "another platform (cpu: 'Other CPU' -> " in err and f"cpu_capability: '{other_capability}' -> " in err
    assert "renderer:" not in err  # only what differs
    bad = _edited(real, tmp_path / "bad_platform.jsonl", lambda r: r[0].update(platform=["x86"]))
    with pytest.raises(rio.ResultsError, match="'platform' must be an object of strings"):
        rio.validate_file(bad)
    # a header whose checkpoint hash the agent does not have cannot be verified
    other = _edited(real, tmp_path / "hash.jsonl", lambda r: r[0]["agent"].update(checkpoint_hash="ab" * 32))
    with pytest.raises(VerifyError, match="checkpoint hash differs"):
        verify_file(other, episodes=1)


def test_shipped_results_verify_on_a_sample():
    """One re-run episode of one shipped results file per agent (region 1 held-out where it has one):
    the file's shortest episode. Re-runs are exact on one machine, but float kernels differ between
    CPU models, and a long episode can drift: a 685-step full-map episode of `distributed_lstm_dagger`
    made on an earlier machine re-runs in 689 steps on an AMD EPYC one, from the same weights."""
    from factorynav.benchmark.results import validate_file
    from factorynav.leaderboard.verify import verify_file

    root = shipped.RESULTS
    picked = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        files = sorted(folder.glob("*.jsonl"))
        preferred = [f for f in files if f.name.startswith("FactoryNav-Region1-v0-heldout")]
        if files:
            picked.append((preferred or files)[0])
    assert picked, f"no shipped results under {root}: the shipped leaderboard has nothing to stand on"
    for f in picked:
        shortest = min(validate_file(f).records, key=lambda r: r["steps"])["episode_index"]
        report = verify_file(f, indices=[shortest])
        assert report.ok, (f, [c.diffs for c in report.checks])


# --- 3. evaluations never hang ------------------------------------------------------------------------
def _agent_module(tmp_path: Path, name: str, body: str) -> str:
    (tmp_path / f"{name}.py").write_text(textwrap.dedent('''
        import os, signal, time
        import numpy as np
        from factorynav.benchmark.agents import Agent
    ''') + textwrap.dedent(body))
    return name


@pytest.mark.timeout(300)  # the old pool waited forever here
def test_a_dead_worker_is_detected_retried_and_recorded(tmp_path, monkeypatch, capsys):
    mod = _agent_module(tmp_path, "fault_exit_agent", '''
        class ExitOnEpisodeOne(Agent):
            """Calls os._exit(3) in act() on episode 1 (seed 1), like a crash in native code."""
            def reset(self, seed=None):
                self.seed = seed
            def act(self, observation, privileged=None):
                if self.seed == 1:
                    os._exit(3)
                return np.array([1.0, 0.0], np.float32)
    ''')
    monkeypatch.syspath_prepend(str(tmp_path))  # only here: the workers get this process's sys.path
    out = tmp_path / "exit.jsonl"
    t0 = time.monotonic()
    s = evaluate(EvalConfig(agent=f"{mod}:ExitOnEpisodeOne", task="FactoryNav-Region2-v0", episodes=2, workers=2,
                            out=str(out), **QUIET))
    wall = time.monotonic() - t0
    recs = {r["episode_index"]: r for r in rio.read_run(out).records}
    assert sorted(recs) == [0, 1] and s["errors"] == 1, recs
    assert recs[0]["error"] is None
    assert "exited with code 3" in recs[1]["error"] and "again on its retry" in recs[1]["error"]
    err = capsys.readouterr().err
    assert "retrying the episode once" in err and "recorded as an error" in err
    rio.validate_file(out)  # the error record is a valid record
    print(f"dead-worker evaluation: {wall:.1f} s")


@pytest.mark.timeout(300)
def test_workers_that_cannot_import_the_agent_stop_with_the_cause(tmp_path, monkeypatch):
    mod = _agent_module(tmp_path, "fault_parent_only_agent", f'''
        if os.getpid() != {os.getpid()}:
            raise ImportError("this module imports only in the test process")
        class Straight(Agent):
            def act(self, observation, privileged=None):
                return np.array([0.5, 0.0], np.float32)
    ''')
    monkeypatch.syspath_prepend(str(tmp_path))
    t0 = time.monotonic()
    with pytest.raises(EvaluationError, match=r"could not build agent .*imports only in the test process.*PYTHONPATH"):
        evaluate(EvalConfig(agent=f"{mod}:Straight", task="FactoryNav-Region2-v0", episodes=2, workers=2,
                            out=str(tmp_path / "x.jsonl"), **QUIET))
    assert time.monotonic() - t0 < 60


@pytest.mark.timeout(300)
def test_per_episode_wall_clock_limit(tmp_path, monkeypatch):
    mod = _agent_module(tmp_path, "fault_slow_agent", '''
        class SleepOnEpisodeOne(Agent):
            """Sleeps 120 s in act() on episode 1: in Python (interruptible), or with SIGALRM blocked,
            as an agent stuck in native code would be."""
            block = False
            def reset(self, seed=None):
                self.seed = seed
            def act(self, observation, privileged=None):
                if self.seed == 1:
                    if self.block:
                        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
                    time.sleep(120)
                return np.array([1.0, 0.0], np.float32)
        class StuckOnEpisodeOne(SleepOnEpisodeOne):
            block = True
    ''')
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = dict(task="FactoryNav-Region2-v0", episodes=2, episode_time_limit_s=2.0, **QUIET)
    t0 = time.monotonic()
    outer = signal.getitimer(signal.ITIMER_REAL)[0]  # pytest-timeout's own alarm, if it uses one
    s = evaluate(EvalConfig(agent=f"{mod}:SleepOnEpisodeOne", out=str(tmp_path / "a.jsonl"), **cfg))  # in process
    if outer > 0:  # the watchdog gave the outer timer back
        assert 0 < signal.getitimer(signal.ITIMER_REAL)[0] <= outer
    recs = {r["episode_index"]: r for r in rio.read_run(tmp_path / "a.jsonl").records}
    assert s["errors"] == 1 and recs[0]["error"] is None, recs
    assert "wall-clock limit of 2 s per episode exceeded after 0 steps (in agent.act)" in recs[1]["error"]
    assert recs[1]["wall_time_s"] < 10 and time.monotonic() - t0 < 60
    t0 = time.monotonic()
    s = evaluate(EvalConfig(agent=f"{mod}:StuckOnEpisodeOne", out=str(tmp_path / "b.jsonl"), workers=2, **cfg))
    recs = {r["episode_index"]: r for r in rio.read_run(tmp_path / "b.jsonl").records}
    assert s["errors"] == 1 and recs[0]["error"] is None, recs
    assert "was killed: the episode ran past its wall-clock limit of 2 s" in recs[1]["error"]
    assert time.monotonic() - t0 < 60
    # the command line takes the limit (0: none)
    from factorynav.benchmark.cli import _eval_config, build_parser

    args = build_parser().parse_args(["evaluate", "--agent", "random", "--task", "FactoryNav-Region1-v0",
                                      "--episode-time-limit", "2"])
    assert _eval_config(args, args.task, args.split, None).episode_time_limit_s == 2.0
    args = build_parser().parse_args(["evaluate", "--agent", "random", "--task", "FactoryNav-Region1-v0"])
    assert _eval_config(args, args.task, args.split, None).episode_time_limit_s == 600.0


# --- 4. training resume is exact where it can be ----------------------------------------------------
def test_training_killed_at_a_random_moment_resumes_at_its_checkpoint(tmp_path):
    from factorynav.baselines.lstm_ppo.train import EpisodeSampler, TrainConfig, load_checkpoint, train

    run_dir = tmp_path / "run"
    args = dict(task="FactoryNav-Region2-v0", num_envs=2, num_steps=16, seq_len=8, num_minibatches=2, update_epochs=1,
                eval_every=10_000, eval_episodes=1, checkpoint_every=2, max_episode_steps=30, wandb_mode="disabled",
                channel_curriculum=False)
    cmd = [sys.executable, "-m", "factorynav.baselines.lstm_ppo.train", "--run-dir", str(run_dir),
           "--total-env-steps", "100000"] + [f"--{k.replace('_', '-')}={v}" for k, v in args.items()]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    delay = random.Random().uniform(0.0, 4.0)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not (run_dir / "last.pt").exists():
            time.sleep(0.2)
        time.sleep(delay)  # a random moment after the first checkpoint: mid-update, mid-log-write, mid-save
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    ck = load_checkpoint(run_dir / "last.pt")
    done, steps = ck["update"], ck["state"]["global_step"]
    assert isinstance(ck["rng"]["torch"], torch.Tensor) and ck["sampler"]["counts"]
    logged = [json.loads(x)["update"] for x in (run_dir / "log.jsonl").read_text().splitlines()
              if x.endswith("}")]
    assert logged[:done] == list(range(1, done + 1))  # (rows after the checkpoint may exist: they go)
    state = train(TrainConfig(run_dir=str(run_dir), total_env_steps=steps + 3 * 32, **args))
    rows = [json.loads(x) for x in (run_dir / "log.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == list(range(1, state["update"] + 1)), f"killed after {delay:.2f} s"
    # the first update after the checkpoint continues its counters (32 env slots, resets not counted)
    assert steps < rows[done]["env_steps"] <= steps + 32 and state["update"] > done
    assert rows[done - 1]["env_steps"] == steps
    # the training episodes: per env consecutive episode numbers, each the sampler's choice, and the env
    # really ran that episode; the ones in progress at the checkpoint were started again, none skipped
    sampler = EpisodeSampler(0, len(ep.episodes_for("FactoryNav-Region2-v0", "train")), 2)
    hist = state["history"]
    for n in range(2):
        ks = [h["k"] for h in hist if h["env"] == n]
        assert ks == list(range(len(ks))), (n, ks)
    assert all(h["episode"] == sampler.episode(h["env"], h["k"]) for h in hist)
    assert len({h["episode"] for h in hist}) > 1


# --- 5. every bad input is one clear line ----------------------------------------------------------
def test_bad_output_paths_are_one_line(tmp_path, capsys):
    afile = tmp_path / "a_file.txt"
    afile.write_text("x")
    base = ["evaluate", "--agent", "random", "--task", "FactoryNav-Region1-v0", "--episodes", "1",
            "--no-progress", "--wandb-mode", "disabled", "--out"]
    cases = [(base + [afile / "out.jsonl"], "is a file, not a folder"),
             (base + [tmp_path], "is a folder; give a file path"),
             (["benchmark", "--agent", "random", "--results-dir", afile, "--tasks", "FactoryNav-Region1-v0",
               "--wandb-mode", "disabled"], "--results-dir"),
             (["draw-map", "--out", afile / "map.png"], "File exists: ")]  # any command: the OS error, one line
    if not os.access("/sys", os.W_OK) or subprocess.run(["touch", "/sys/fn_probe"], capture_output=True).returncode:
        cases.append((base + ["/sys/factorynav_test/out.jsonl"], "cannot write in"))  # a file system that refuses writes
    for argv, reason in cases:
        code, out, err = _main(argv, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and reason in err, (argv, err)
        assert "Traceback" not in err


def test_a_read_only_file_system_is_one_line(tmp_path, capsys, monkeypatch):
    """EROFS (a read-only mount) reaches the same one-line answer as any write that fails."""
    import errno
    import tempfile

    def refuse(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    code, _, err = _main(["evaluate", "--agent", "random", "--task", "FactoryNav-Region1-v0", "--episodes", "1",
                          "--out", tmp_path / "ro" / "out.jsonl", "--wandb-mode", "disabled"], capsys)
    assert code == 2 and err.count("\n") == 1 and "Read-only file system" in err


def test_bad_reset_options_reward_config_and_actions(make_shared_env):
    from factorynav.tasks import make_env

    env = make_shared_env("FactoryNav-Region2-v0")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['episod_index'\]; accepted: \['episode_index', 'episode_id'"):
        env.reset(seed=0, options={"episod_index": 3})
    for bad in (3.7, True, "3", 3.0):
        with pytest.raises(ValueError, match="episode_index must be an integer"):
            env.reset(options={"episode_index": bad})
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"episode_index": 3, "episode_id": "R2-train-003"})
    env.reset(options={"episode_index": np.int64(3)})
    assert env.unwrapped.current_episodes[0]["episode_id"] == "R2-train-003"
    with pytest.raises(ValueError, match="action must be an array"):
        env.step("forward")
    with pytest.raises(ValueError, match=r"reward_config must be a dict .*got list \[1, 2\]; accepted keys: \['r_c'"):
        make_env("FactoryNav-Region1-v0", reward_config=[1, 2])


def test_a_verification_record_marks_the_run_verified_for_those_bytes_only(tmp_path, capsys):
    """`verify --record` writes a record the leaderboard shows; a changed file loses its mark."""
    from factorynav.benchmark.cli import main
    from factorynav.leaderboard import tables
    from factorynav.leaderboard.verify import record_path, verification_of

    res = tmp_path / "random" / "FactoryNav-Region1-v0-heldout-seed0.jsonl"
    assert main(["evaluate", "--agent", "random", "--task", "FactoryNav-Region1-v0", "--episodes", "2",
                 "--out", str(res), "--no-progress", "--wandb-mode", "disabled"]) == 0
    assert verification_of(res) is None
    assert main(["verify", str(res), "--episodes", "2", "--record"]) == 0
    rec = verification_of(res)
    # several files at once; --skip-verified passes over the recorded one, a missing one is named
    missing = tmp_path / "nothing.jsonl"
    capsys.readouterr()
    assert main(["verify", str(res), str(missing), "--episodes", "2", "--skip-verified"]) == 2
    out, err = capsys.readouterr()
    assert f"skipped {res}" in out and f"1 of 2 results files not verified: {missing}" in err, (out, err)
    assert verification_of(res) == rec
    assert rec and sorted(rec["episodes_verified"]) == [0, 1] and record_path(res).is_file()
    built = tables.build([res], tmp_path / "board", require_complete=False)
    assert "✓ 2 episodes" in (tmp_path / "board" / "LEADERBOARD.md").read_text()
    assert built["headers"][0]["verification"]["results_sha256"] == rec["results_sha256"]
    res.write_text(res.read_text().replace('"wall_time_s": ', '"wall_time_s": 1', 1))  # other bytes
    assert verification_of(res) is None


def test_an_evaluation_on_a_derived_episodes_file_names_it_and_never_passes_for_the_shipped(
        tmp_path, capsys, validation_pool_file):
    pool = ep.load(validation_pool_file)
    out = tmp_path / "pool.jsonl"
    argv = ["evaluate", "--agent", "random", "--task", "FactoryNav-Region1-v0", "--split", "validation",
            "--episodes", "2", "--no-progress", "--wandb-mode", "disabled", "--episodes-file", validation_pool_file]
    code, stdout, err = _main(argv + ["--out", out], capsys)
    assert code == 0 and "(2 episodes)" in stdout, err
    run = rio.read_run(out)
    assert run.header["episodes_hash"] == pool["content_hash"] != ep.episodes_hash()
    assert [r["episode_id"] for r in run.records] == ["R1-vpool-000", "R1-vpool-001"]
    with pytest.raises(rio.ResultsError, match="is not the shipped episodes'"):
        rio.validate_file(out)  # so no table or leaderboard takes it
    # its default name says which file; the shipped episodes' name stays free
    cfg = EvalConfig(agent="random", task="FactoryNav-Region1-v0", split="validation",
                     episodes_file=str(validation_pool_file))
    assert cfg.results_path().name == "FactoryNav-Region1-v0-validation-validation_pool-seed0.jsonl"
    # bad files and splits: one line each, naming what is there
    (tmp_path / "junk.json").write_text("[1, 2]")
    for extra, reason in [(["--split", "heldout"], "has no 'heldout' episodes for FactoryNav-Region1-v0; it has ['validation']"),
                          (["--episodes-file", tmp_path / "none.json"], "episodes file not found"),
                          (["--episodes-file", tmp_path / "junk.json"], "is not a FactoryNav episodes file")]:
        code, _, err = _main(argv + extra + ["--out", tmp_path / "bad.jsonl"], capsys)
        assert code == 2 and err.count("\n") == 1 and reason in err, (extra, err)
    assert not (tmp_path / "bad.jsonl").exists()
