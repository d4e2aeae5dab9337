"""`factorynav checks`: a run's check-to-check spread beside one check's binomial spread."""

import json
import math

import pytest

from factorynav.benchmark.cli import main
from factorynav.leaderboard.training_checks import CheckLogError, check_noise, read_checks


def _run(folder, checks, config=None, meta=None, tail=""):
    folder.mkdir()
    rows = []
    for k, (steps, success) in enumerate(checks, 1):
        rows.append({"update": 2 * k - 1, "env_steps": steps - 100})  # an update without a check
        rows.append({"update": 2 * k, "env_steps": steps, "validation_success": success})
    (folder / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + tail)
    if config is not None:
        (folder / "config.json").write_text(json.dumps(config))
    if meta is not None:
        (folder / "meta.json").write_text(json.dumps(meta))
    return folder


def test_spread_of_the_checks_against_the_binomial_spread_by_hand():
    checks = [(100, 0.9), (200, 0.4), (300, 0.6), (400, 0.4), (500, 0.6)]
    n = check_noise(checks, episodes=50, after=150)
    assert n["checks"] == 4 and n["mean"] == pytest.approx(0.5) and n["best"] == 0.6
    assert n["sd"] == pytest.approx(0.1)  # every check 0.1 from the mean
    assert n["successive_sd"] == pytest.approx(math.sqrt(0.04 - (0.2 / 3) ** 2) / math.sqrt(2))
    assert n["binomial_sd"] == pytest.approx(math.sqrt(0.25 / 50))
    assert n["best_over_mean"] == pytest.approx(0.1 / math.sqrt(0.25 / 50))
    with pytest.raises(CheckLogError, match="2 checks after 300 env steps; at least 3"):
        check_noise(checks, episodes=50, after=300)


def test_episodes_per_check_come_from_the_config_or_the_trainers_command(tmp_path):
    checks = [(1000 * k, 0.5) for k in range(1, 5)]
    ppo = _run(tmp_path / "ppo", checks, config={"eval_episodes": 50})
    assert read_checks(ppo) == dict(checks=checks, split="validation", episodes=50)
    dagger = _run(tmp_path / "dagger", checks, config={"validation_episodes": 100, "check_episodes": 50})
    assert read_checks(dagger)["episodes"] == 100
    # a shipped folder: the command's option, else the trainer's default
    shipped_ppo = _run(tmp_path / "shipped_ppo", checks, meta={"command": "python -m factorynav.baselines.lstm_ppo.train --seed 1",
                                                              "stretches": [{"code_revision": "abc", "update": 0}]})
    assert read_checks(shipped_ppo)["episodes"] == 20
    stretches = ["python -m factorynav.baselines.dagger.train --rounds 15",
                 "python -m factorynav.baselines.dagger.train --rounds 31 --validation-episodes 100"]
    mixed = _run(tmp_path / "mixed", checks, meta={"command": stretches[-1], "commands": stretches})
    with pytest.raises(CheckLogError, match=r"checked on \[50, 100\] episodes each; give --episodes"):
        read_checks(mixed)
    assert read_checks(mixed, episodes=100)["episodes"] == 100
    # a resumed run's config.json is its last stretch's: it must not speak for the earlier ones
    resumed = _run(tmp_path / "resumed", checks, config={"validation_episodes": 100},
                   meta={"command": stretches[0], "commands": stretches[:1]})
    with pytest.raises(CheckLogError, match=r"checked on \[50, 100\] episodes each; give --episodes"):
        read_checks(resumed)
    agreeing = _run(tmp_path / "agreeing", checks, config={"validation_episodes": 100},
                    meta={"command": stretches[1], "commands": stretches[1:]})
    assert read_checks(agreeing)["episodes"] == 100
    bare = _run(tmp_path / "bare", checks)
    with pytest.raises(CheckLogError, match="cannot tell the episodes per check"):
        read_checks(bare)


def test_a_torn_last_row_is_a_run_still_writing_and_any_other_bad_row_is_refused(tmp_path):
    checks = [(1000 * k, 0.5) for k in range(1, 5)]
    live = _run(tmp_path / "live", checks, config={"eval_episodes": 50}, tail='{"update": 9, "env_st')
    assert read_checks(live)["checks"] == checks
    broken = _run(tmp_path / "broken", checks, config={"eval_episodes": 50}, tail='{"update": 9, "env_st\n{"update": 10}\n')
    with pytest.raises(CheckLogError, match=r"log.jsonl:9 is not a JSON row"):
        read_checks(broken)
    v1 = tmp_path / "mixed_keys"
    v1.mkdir()
    (v1 / "log.jsonl").write_text('{"env_steps": 1, "heldout_success": 0.5}\n{"env_steps": 2, "validation_success": 0.5}\n')
    with pytest.raises(CheckLogError, match=r"mixes checks on \['heldout', 'validation'\] episodes"):
        read_checks(v1)


def test_cli_prints_the_table_and_answers_bad_input_in_one_line(tmp_path, capsys):
    run = _run(tmp_path / "run", [(1000, 0.2), (2000, 0.4), (3000, 0.6), (4000, 0.4)], config={"eval_episodes": 50})
    assert main(["checks", str(run), "--after", "1500"]) == 0
    out = capsys.readouterr().out
    assert "checks made after 1,500 env steps" in out
    assert f"| {run} | validation | 50 | 3 | 46.7% | 9.4% |" in out
    flat = _run(tmp_path / "flat", [(1000, 0.0), (2000, 0.0), (3000, 0.0)], config={"eval_episodes": 50})
    assert main(["checks", str(flat)]) == 0  # a run that never succeeded: no spread to stand above
    assert f"| {flat} | validation | 50 | 3 | 0.0% | 0.0% | 0.0% | 0.0% | 0% | — (every check alike) |" in capsys.readouterr().out
    assert main(["checks", str(tmp_path)]) == 2
    assert "no log.jsonl; expected a training run folder" in capsys.readouterr().err
    assert main(["checks", str(run), "--episodes", "0"]) == 2
    assert "episodes per check must be >= 1, got 0" in capsys.readouterr().err
