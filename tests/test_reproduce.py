"""`factorynav reproduce --quick`: every artefact of the one-command reproduction, from the shipped models."""

from __future__ import annotations

import json


def test_reproduce_quick_writes_every_artefact(tmp_path):
    from factorynav.benchmark.cli import main
    from factorynav.leaderboard.wandb_log import read_offline_run

    out = tmp_path / "repro"
    assert main(["reproduce", "--quick", "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    for split in ("heldout", "train"):
        for metric in ("success_rate", "spl", "collision_rate"):
            for ext in ("md", "csv", "tex"):
                assert (out / "tables" / f"{metric}_{split}.{ext}").stat().st_size > 0
        assert (out / "figures" / f"success_{split}.png").stat().st_size > 0
    for fig in ("training_success", "training_reward", "route_full_map"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 10_000
    table = (out / "tables" / "success_rate_heldout.md").read_text()
    for row in ("lstm_ppo", "distributed_lstm_ppo ‡", "oracle †", "paper (Table I)"):
        assert f"| {row} |" in table, table
    report = json.loads((out / "reproduce.json").read_text())
    from factorynav.leaderboard.reproduce import GLOBAL_MODEL

    # 4 regions x 2 splits + full map x 2 splits, and the global model's 2 splits when it ships
    assert report["quick"] and len(report["evaluation_s"]) == 10 + 2 * GLOBAL_MODEL.is_file()
    if GLOBAL_MODEL.is_file():
        assert "| lstm_ppo[checkpoint=global.pt] |" in table, table
    runs = list((out / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and read_offline_run(runs[0])["tables"]


def test_retrain_runs_the_four_steps_in_dependency_order(capsys):
    from factorynav.baselines.retrain import retrain_steps
    from factorynav.benchmark.cli import main

    assert main(["retrain", "--dry-run", "--run-root", "somewhere", "--region-env-steps", "1000"]) == 0
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[retrain]")]
    assert [line.split(":")[0] for line in printed] == [
        "[retrain] region models", "[retrain] classifier frames", "[retrain] region classifier", "[retrain] global model"]
    steps = dict(retrain_steps("somewhere", 2, 1000))
    assert steps["region models"][-5:] == ["--parallel", "2", "--total-env-steps", "1000", "--ship"]
    assert "somewhere/frames" in steps["region classifier"] and "somewhere/global" in steps["global model"]
    assert main(["retrain", "--dry-run", "--parallel", "0"]) == 2
    assert "parallel must be at least 1" in capsys.readouterr().err
