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
    assert report["quick"] and len(report["evaluation_s"]) == 10  # 4 regions x 2 splits + full map x 2 splits
    runs = list((out / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and read_offline_run(runs[0])["tables"]
