"""Results files (schema, validation, rejection) and the tables built from them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from factorynav.benchmark import results as rio
from factorynav.leaderboard import tables
from factorynav.tasks import episodes as ep

SUCCESSES = {"alpha": {"FactoryNav-Region1-v0": 90, "FactoryNav-Region2-v0": 80, "FactoryNav-Region3-v0": 70,
                       "FactoryNav-Region4-v0": 60, "FactoryNav-Full-v0": 50},
             "beta": {t: 100 for t in tables.PAPER_SUCCESS}}


def write_results(path: Path, agent: str, task: str, split: str, successes: int, privileged=False) -> Path:
    """A complete, valid results file: the first `successes` episodes succeed (SPL 0.8, or 1.0 for
    a privileged agent), the others end in a collision. Records are physically possible for the task
    (validation checks arrival, step counts and the displacement a path length implies)."""
    header = rio.make_header(agent_name=agent, agent_spec=agent, agent_version="1", privileged=privileged,
                             checkpoint_hash=None, agent_kwargs={}, task=task, split=split, seed=0,
                             episodes_hash=ep.episodes_hash())
    header["date"], header["code_revision"] = "2026-12-12T00:00:00+00:00", "0123456789abcdef"
    lines = [header]
    for i, e in enumerate(ep.episodes_for(task, split)):
        ok = i < successes
        geo = e["geodesic_distance"]
        path_len = geo * (1.0 if privileged else 1.25) if ok else geo / 2
        spl = (1.0 if privileged else 0.8) if ok else 0.0
        start_distance = math.dist(e["start"][:2], e["target"][:2])
        lines.append({"type": "episode", "episode_id": e["episode_id"], "episode_index": i, "success": ok,
                      "collision": not ok, "timeout": False, "steps": math.ceil(path_len / 0.09),
                      "path_length": path_len, "geodesic_distance": geo,
                      "final_distance": 0.3 if ok else round(start_distance, 4), "spl": spl,
                      "wall_time_s": 1.0, "error": None})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))
    return path


@pytest.fixture
def results_dir(tmp_path):
    for agent, by_task in SUCCESSES.items():
        for task, k in by_task.items():
            write_results(tmp_path / "results" / agent / f"{task}-heldout.jsonl", agent, task, "heldout", k,
                          privileged=(agent == "beta"))
    return tmp_path / "results"


EXPECTED_SUCCESS_MD = """\
| agent | region 1 | region 2 | region 3 | region 4 | entire env |
|---|---:|---:|---:|---:|---:|
| alpha | 90.0 % | 80.0 % | 70.0 % | 60.0 % | 50.0 % |
| beta † | 100.0 % | 100.0 % | 100.0 % | 100.0 % | 100.0 % |
| paper (Table I) | 95.0 % | 77.0 % | 78.0 % | 86.0 % | 84.0 % |
"""
EXPECTED_SPL_MD = """\
| agent | region 1 | region 2 | region 3 | region 4 | entire env |
|---|---:|---:|---:|---:|---:|
| alpha | 0.720 | 0.640 | 0.560 | 0.480 | 0.400 |
| beta † | 1.000 | 1.000 | 1.000 | 1.000 | 1.000 |
"""


def test_table_builder_reproduces_the_expected_tables(results_dir, tmp_path):
    built = tables.build(sorted(results_dir.rglob("*.jsonl")), tmp_path / "out")
    assert built["rejected"] == []
    out = tmp_path / "out" / "tables"
    assert (out / "success_rate_heldout.md").read_text() == EXPECTED_SUCCESS_MD
    assert (out / "spl_heldout.md").read_text() == EXPECTED_SPL_MD
    assert (out / "collision_rate_heldout.md").read_text().splitlines()[2] == \
        "| alpha | 10.0 % | 20.0 % | 30.0 % | 40.0 % | 50.0 % |"
    csv = (out / "success_rate_heldout.csv").read_text().splitlines()
    assert csv[0] == "agent,region 1,region 2,region 3,region 4,entire env"
    assert csv[1] == "alpha,90.0%,80.0%,70.0%,60.0%,50.0%"
    tex = (out / "success_rate_heldout.tex").read_text()
    assert r"alpha & 90.0 \% & 80.0 \%" in tex and r"beta $^\dagger$" in tex and r"\toprule" in tex
    # no training-split results yet: the agents show no cells, the paper row is still there
    assert (out / "success_rate_train.md").read_text().splitlines()[-1].startswith("| paper (Table I) | 95.0 %")
    page = (tmp_path / "out" / "LEADERBOARD.md").read_text()
    assert "do not edit by hand" in page and EXPECTED_SUCCESS_MD in page
    assert (tmp_path / "out" / "figures" / "success_heldout.png").stat().st_size > 10_000


def test_failure_table_counts_failures_per_target_from_the_episodes_file(results_dir, tmp_path):
    built = tables.build(sorted(results_dir.rglob("*.jsonl")), tmp_path / "out")
    task = "FactoryNav-Region1-v0"
    episodes = ep.episodes_for(task, "heldout")
    failed = {}  # alpha fails every episode from index 90 on (write_results)
    for e in episodes[90:]:
        failed[e["target_id"]] = failed.get(e["target_id"], 0) + 1
    episodes_of = {t: sum(e["target_id"] == t for e in episodes) for t in failed}
    head, rows = tables.failure_table(built["runs"], "heldout")
    row = next(r for r in rows if r[:2] == ["alpha", task])
    targets = {e["target_id"] for e in episodes}
    assert row[2] == "90.0 %" and row[3] == "82.6–94.5 %"
    assert row[5] == f"{len(failed)} of {len(targets)}"
    worst = max(failed, key=lambda t: (failed[t], failed[t] / episodes_of[t]))
    assert row[6].startswith(f"{worst} {failed[worst]}/{episodes_of[worst]}")
    lo = float(row[4].split("–")[0])
    assert lo <= 82.6  # the interval by target is never narrower than Wilson's
    assert next(r for r in rows if r[0] == "beta †")[5].startswith("0 of") and "## Failures by target" in \
        (tmp_path / "out" / "LEADERBOARD.md").read_text()
    assert (tmp_path / "out" / "tables" / "failures_heldout.csv").read_text().startswith("agent,task,success")


def test_tampered_results_are_rejected_with_a_reason(results_dir, tmp_path):
    src = results_dir / "alpha" / "FactoryNav-Region1-v0-heldout.jsonl"
    lines = src.read_text().splitlines()

    def variant(name, edit):
        rows = [json.loads(x) for x in lines]
        edit(rows)
        p = tmp_path / name
        p.write_text("".join(json.dumps(r) + "\n" for r in rows))
        return p

    cases = {
        "flipped.jsonl": (lambda r: r[-1].update(success=True, collision=False), "SPL"),
        "hash.jsonl": (lambda r: r[0].update(episodes_hash="0" * 64), "not the shipped episodes"),
        "geo.jsonl": (lambda r: r[3].update(geodesic_distance=1.0), "geodesic distance"),
        "id.jsonl": (lambda r: r[2].update(episode_id="R1-heldout-077"), "in the shipped episodes"),
        "dup.jsonl": (lambda r: r.append(dict(r[1])), "appears twice"),
        "missing.jsonl": (lambda r: r[1].pop("spl"), "missing field(s) ['spl']"),
        "type.jsonl": (lambda r: r[1].update(steps="many"), "field 'steps' must be int"),
        "fmt.jsonl": (lambda r: r[0].update(format="other"), "not a FactoryNav results file"),
        "both.jsonl": (lambda r: r[1].update(collision=True), "more than one of success/collision/timeout"),
    }
    for name, (edit, reason) in cases.items():
        with pytest.raises(rio.ResultsError, match=reason.replace("(", r"\(").replace(")", r"\)")
                           .replace("[", r"\[").replace("]", r"\]")):
            rio.validate_file(variant(name, edit))
    short = variant("short.jsonl", lambda r: r.__delitem__(slice(50, None)))
    rio.validate_file(short)  # a partial run is a valid file...
    with pytest.raises(rio.ResultsError, match="49 of 100 episodes"):  # header + 49 lines kept
        rio.validate_file(short, require_complete=True)  # ...but not a leaderboard entry
    built = tables.build([src, variant("flipped.jsonl", cases["flipped.jsonl"][0])], tmp_path / "out")
    assert len(built["rejected"]) == 1 and "SPL" in built["rejected"][0]
    assert "Rejected results files" in (tmp_path / "out" / "LEADERBOARD.md").read_text()


def test_cli_validate(results_dir, tmp_path):
    import subprocess
    import sys

    good = results_dir / "beta" / "FactoryNav-Full-v0-heldout.jsonl"
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    out = subprocess.run([sys.executable, "-m", "factorynav.benchmark.cli", "validate", str(good), str(bad)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "ok" in out.stdout and "not valid JSON" in out.stderr and "1 of 2 results files rejected" in out.stderr


def test_channel_table_splits_full_map_success_by_the_channels_each_route_crosses(results_dir, tmp_path):
    built = tables.build(sorted(results_dir.rglob("*.jsonl")), tmp_path / "out")
    task = "FactoryNav-Full-v0"
    crossed = [len(e["channels_crossed"]) for e in ep.episodes_for(task, "heldout")]
    head, rows = tables.channel_table(built["runs"], "heldout")
    present = sorted(set(crossed))  # a column per count the split has (the full map has no 0)
    assert head == ["agent", "task"] + [f"{n} channel{'s' * (n != 1)}" for n in present]
    assert [r[:2] for r in rows] == [["alpha", task], ["beta †", task]]  # region tasks have no such rows
    alpha = rows[0][2:]  # alpha wins the first 50 episodes (write_results)
    for n, cell in zip(present, alpha):
        k, total = sum(c == n for c in crossed[:50]), sum(c == n for c in crossed)
        assert cell == f"{k}/{total} ({100 * k / total:.0f} %)"
    assert sum(int(c.split("/")[1].split()[0]) for c in rows[1][2:] if c != "—") == len(crossed)
    page = (tmp_path / "out" / "LEADERBOARD.md").read_text()
    assert "## Success by channels crossed, held-out targets" in page
    assert "Success by channels crossed, training targets" not in page  # no training-split results
    train_head, train_rows = tables.channel_table(built["runs"], "train")
    assert train_rows == [] and (tmp_path / "out" / "tables" / "by_channels_train.csv").read_text() == ",".join(train_head) + "\n"


def test_shipped_leaderboard_is_generated_from_the_shipped_results(tmp_path):
    from factorynav import shipped

    files = sorted(shipped.RESULTS.rglob("*.jsonl"))
    assert len(files) >= 20, "the shipped results files are missing"  # a missing board must fail, not skip
    tables.build(files, tmp_path)
    assert (tmp_path / "LEADERBOARD.md").read_text() == (shipped.LEADERBOARD / "LEADERBOARD.md").read_text()
    for f in (tmp_path / "tables").iterdir():
        assert f.read_text() == (shipped.LEADERBOARD / "tables" / f.name).read_text(), f.name


def test_leaderboard_cli_logs_the_same_tables_to_a_wandb_comparison_run(results_dir, tmp_path):
    import subprocess
    import sys

    from factorynav.leaderboard.wandb_log import read_offline_run

    out = subprocess.run([sys.executable, "-m", "factorynav.benchmark.cli", "leaderboard", "--results-dir",
                          str(results_dir), "--out", str(tmp_path / "lb"), "--wandb-dir", str(tmp_path / "wb")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    (run_dir,) = (tmp_path / "wb" / "wandb").glob("offline-run-*")
    logged = read_offline_run(run_dir)
    success = next(t for name, t in logged["tables"].items() if name.startswith("success_rate_heldout"))
    md_rows = (tmp_path / "lb" / "tables" / "success_rate_heldout.md").read_text().splitlines()[2:]
    assert [" | ".join(r) for r in success["data"]] == [r.strip("| ") for r in md_rows]
    assert success["columns"] == ["agent", "region 1", "region 2", "region 3", "region 4", "entire env"]


def test_latex_escapes_both_agent_marks():
    tex = tables.to_latex(["agent", "region 1"], [["oracle †", "100.0 %"], ["distributed_lstm_dagger ‡", "90.0 %"]], "c")
    assert r"oracle $^\dagger$" in tex and r"distributed\_lstm\_dagger $^\ddagger$" in tex
    assert "†" not in tex and "‡" not in tex


def test_every_shipped_results_file_was_made_with_the_weights_that_ship(monkeypatch):
    """A model replaced without re-running its results would leave the board quoting old weights:
    every shipped results file's agent must rebuild here with the same version and checkpoint hash."""
    from factorynav import shipped
    from factorynav.leaderboard.verify import VerifyError, rebuild_agent

    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # checkpoint kwargs are repository paths
    stale = []
    for f in sorted(shipped.RESULTS.rglob("*.jsonl")):
        try:
            rebuild_agent(rio.read_run(f).header)
        except VerifyError as e:
            stale.append(f"{f.relative_to(shipped.RESULTS)}: {e}")
    assert not stale, "\n".join(stale)


def test_draw_paths_redrives_a_files_episodes_with_its_agent(tmp_path):
    """`factorynav draw-paths` re-runs the chosen episodes with the header's agent, gets the file's
    records back (so the path drawn is the episode scored) and draws one panel per episode; bad
    choices get one line naming what is accepted."""
    import subprocess
    import sys

    from factorynav import shipped
    from factorynav.leaderboard import paths

    src = shipped.RESULTS / "reactive" / "FactoryNav-Region1-v0-heldout-seed0.jsonl"
    records = rio.validate_file(src).records
    collided = next(r for r in records if r["collision"])
    header, driven, n_failed = paths.drive(src, [collided["episode_index"], 0])
    assert [d.record["episode_index"] for d in driven] == [collided["episode_index"], 0]
    assert all(d.diffs == [] for d in driven)  # the re-run is the file's episode
    first = driven[0]
    assert len(first.poses) == collided["steps"] + 1 and paths.outcome(first.record) == "collision"
    assert math.dist(first.poses[0][:2], first.episode["start"][:2]) < 0.05
    moved = np.linalg.norm(np.diff(first.poses[:, :2], axis=0), axis=1).sum()
    assert moved == pytest.approx(collided["path_length"], rel=0.05)
    png = paths.draw(header, driven, tmp_path / "p.png")
    assert png.stat().st_size > 20_000
    # the default is the failed episodes (28 here, one picture takes the first 24); an index the file
    # lacks is refused in one line
    failed = sorted(r["episode_index"] for r in records if not r["success"])
    assert len(failed) == n_failed == 28 and paths.choose(records, None) == failed[:paths.MAX_PANELS]
    out = subprocess.run([sys.executable, "-m", "factorynav.benchmark.cli", "draw-paths", str(src), "--episodes", "5,400",
                          "--out", str(tmp_path / "q.png")], capture_output=True, text=True)
    assert out.returncode != 0 and "episodes [400] are not in the file" in out.stderr and "Traceback" not in out.stderr
