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
    from factorynav.leaderboard.reproduce import evaluation_plan, shipped_regions, RECIPES

    plan = evaluation_plan()
    agents = [agent for _f, agent, _kw, _t in plan]
    strongest = [agent for _f, agent, models in RECIPES if len(shipped_regions(models)) == 4][-1]
    assert agents[0] == strongest and len(agents) == 2 and agents[1].startswith("distributed_")
    assert {a for _f, a, _kw, _t in evaluation_plan(ablations=True)} >= {"lstm_ppo", "lstm_dagger"}
    rows = ["lstm_ppo", "distributed_lstm_ppo ‡", "oracle †", "paper (Table I)"]  # shipped rows stay
    rows += [agent for _f, agent, models in RECIPES if shipped_regions(models)]
    for row in rows:
        assert f"| {row} |" in table, table
    report = json.loads((out / "reproduce.json").read_text())
    # every (model, task) of the plan on the held-out split (Table I); the training split's cells are shipped
    assert report["quick"] and report["splits"] == ["heldout"]
    assert len(report["evaluation_s"]) == sum(len(t) for *_x, t in plan)
    assert all(key.endswith(" heldout") for key in report["evaluation_s"])
    recipes = (out / "tables" / "recipes.md").read_text()
    for _f, agent, models in RECIPES:
        for r in shipped_regions(models):
            assert f"| {agent} | region {r} |" in recipes, recipes
    from factorynav.leaderboard.reproduce import SHIPPED_RESULTS

    for folder, agent, models in RECIPES:
        if (models / "global.pt").is_file():  # a recipe's ablation rows stand once its global model ships ...
            assert f"| distributed_{agent} ‡ | 4 |" in (out / "tables" / "ablation_equal_budget.md").read_text()
        if (SHIPPED_RESULTS / f"global_{folder}").is_dir():  # ... and its global row in Table I once its results do
            assert f"| {agent}[checkpoint=global.pt] |" in table, table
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


def test_ablation_table_counts_steps_labels_and_time_of_every_run(tmp_path):
    from factorynav.leaderboard.reproduce import ablation_table

    def meta(folder, name, steps, wall, parent=None, labels=None):
        (tmp_path / folder / name).mkdir(parents=True)
        m = {"env_steps_total": steps, "wall_s_total": wall, **({"parent": parent} if parent else {}),
             **({"expert_labels_total": labels} if labels is not None else {})}
        (tmp_path / folder / name / "meta.json").write_text(json.dumps(m))

    recipes = (("ppo", "lstm_ppo", tmp_path / "ppo"), ("dagger", "lstm_dagger", tmp_path / "dagger"))
    for r in (1, 2, 3):
        meta("ppo", f"region{r}", 100, 60.0)
        meta("dagger", f"region{r}", 10, 6.0, labels=10)
    meta("ppo", "region4", 50, 30.0, parent={"env_steps_total": 50, "wall_s_total": 30.0})  # fine-tuned
    meta("dagger", "region4", 10, 6.0, labels=10)
    assert ablation_table({}, recipes) is None  # nothing to compare before a global model ships
    meta("ppo", "global", 400, 600.0)
    recs = [{"success": s, "geodesic_distance": 10.0, "path_length": 20.0} for s in (True, False, False, False)]
    head, rows = ablation_table({("distributed_lstm_ppo ‡", "heldout", "FactoryNav-Full-v0"): recs}, recipes)
    assert len(rows) == 2 and head[3] == "expert labels"
    assert rows[0][:7] == ["distributed_lstm_ppo ‡", "4", "400", "0", "4 min", "25.0 %", "0.125"]
    assert rows[1][:5] == ["lstm_ppo[checkpoint=global.pt]", "1", "400", "0", "10 min"] and rows[1][5] == "—"
    meta("dagger", "global", 40, 24.0, labels=40)  # the second recipe's pair follows
    _, rows = ablation_table({}, recipes)
    assert [r[:4] for r in rows[2:]] == [["distributed_lstm_dagger ‡", "4", "40", "40"],
                                         ["lstm_dagger[checkpoint=global.pt]", "1", "40", "40"]]
