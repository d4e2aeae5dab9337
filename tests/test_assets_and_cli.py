"""Mesh assets (generated, cached, loaded with collision) and the command line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from factorynav.tasks import episodes as ep
from factorynav.tasks import factory_plan as fp
from factorynav.tasks import scene_builder as sb


def test_assets_are_written_once_and_deterministic(tmp_path, monkeypatch):
    monkeypatch.setenv("FACTORYNAV_CACHE", str(tmp_path))
    plan = fp.build_plan(0)
    folder, manifest = sb.ensure_assets(plan)
    assert folder.parent == tmp_path / "assets"
    files = sorted(p.name for p in folder.iterdir())
    assert "manifest.json" in files
    assert any(f.startswith("visual_region1_") for f in files)
    assert {f"collision_{g}.obj" for g in ("walls", "region1", "region2", "region3", "region4")} <= set(files)
    n_parts = sum(len(__import__("factorynav.tasks.props", fromlist=["x"]).prop_parts(p.kind)) for p in plan.props)
    assert sb.count_collision_pieces(manifest) == n_parts + len(plan.walls)
    for v in manifest["visual"]:
        assert len(v["rgba"]) == 4
    stamp = (folder / "manifest.json").stat().st_mtime_ns
    folder2, manifest2 = sb.ensure_assets(plan)  # cached: not rebuilt
    assert folder2 == folder and (folder / "manifest.json").stat().st_mtime_ns == stamp
    assert manifest2 == json.loads((folder / "manifest.json").read_text())


def test_collision_file_holds_one_object_per_convex_part(tmp_path, monkeypatch):
    monkeypatch.setenv("FACTORYNAV_CACHE", str(tmp_path))
    folder, manifest = sb.ensure_assets(fp.build_plan(0))
    text = (folder / "collision_region1.obj").read_text()
    entry = next(c for c in manifest["collision"] if c["group"] == "region1")
    assert text.count("\no ") == entry["pieces"]


def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "factorynav.benchmark.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_cli_lists_tasks():
    out = _cli("tasks")
    assert out.returncode == 0, out.stderr
    for tid in ("FactoryNav-Region1-v0", "FactoryNav-Region4-v0", "FactoryNav-Full-v0"):
        assert tid in out.stdout
    stats = _cli("tasks", "--stats")
    assert stats.returncode == 0, stats.stderr
    payload = ep.load()
    for tid, split in (("FactoryNav-Region1-v0", "heldout"), ("FactoryNav-Full-v0", "validation")):
        row = next(line.split() for line in stats.stdout.splitlines() if line.split()[:2] == [tid, split])
        st = payload["episode_stats"][tid][split]
        assert int(row[2]) == st["episodes"] == len(payload["tasks"][tid][split])
        assert float(row[4]) == round(st["geodesic_distance_m"]["mean"], 1)
        assert float(row[7]) == round(st["straight_line_blocked_fraction"], 2)
        assert row[-1] == "/".join(str(st["channels_crossed_histogram"][str(n)]) for n in range(4))


@pytest.mark.parametrize("args,message", [
    (("render-episode", "--task", "FactoryNav-Region9-v0"), "unknown task 'FactoryNav-Region9-v0'; accepted:"),
    (("render-episode", "--task", "FactoryNav-Region1-v0", "--split", "val"), "unknown split 'val'; accepted: train, validation, heldout"),
    (("render-episode", "--task", "FactoryNav-Region1-v0", "--episode", "500"), "out of range"),
    (("speed", "--steps", "3"), "--steps must be at least 100"),
])
def test_cli_bad_input_is_one_clear_line(args, message):
    out = _cli(*args)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_cli_draws_the_map_and_a_first_person_strip(tmp_path):
    import imageio.v3 as iio

    out = _cli("draw", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    m = iio.imread(tmp_path / "factory_map.png")
    strip = iio.imread(tmp_path / "first_person_rgbd.png")
    assert m.shape[0] > 500 and m.shape[1] > 500
    assert strip.shape[1] == 4 * (64 + 2 + 64) and strip.std() > 10


def test_cli_docstring_lists_every_command():
    from factorynav.benchmark import cli

    commands = cli.build_parser()._subparsers._group_actions[0].choices
    for name in commands:
        assert f"factorynav {name}" in cli.__doc__, name


def test_curve_labels_tell_runs_with_the_same_folder_name_apart(tmp_path):
    from factorynav.benchmark.cli import CliError, run_labels

    a, b, c = tmp_path / "ppo" / "region1", tmp_path / "models" / "lstm_ppo" / "region1", tmp_path / "ppo" / "region2"
    assert run_labels([str(a), str(c)]) == ["region1", "region2"]
    assert run_labels([str(a), str(b)]) == ["ppo/region1", "lstm_ppo/region1"]
    with pytest.raises(CliError, match="twice"):
        run_labels([str(a), str(a)])
