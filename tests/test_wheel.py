"""The built wheel works on its own: built from the tracked files, installed in a fresh venv (with
the test machine's dependencies but without the editable checkout), `factorynav reproduce --quick`
runs from it and finds every shipped model, results file and asset that the source tree has."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, **kw):
    out = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert out.returncode == 0, f"{cmd} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


def test_wheel_installs_and_reproduces_from_its_own_files(tmp_path):
    # build from a copy of the tracked files: what a clean clone (or an sdist) holds, no build/ debris
    src = tmp_path / "src"
    files = _run(["git", "ls-files", "-z"], cwd=ROOT).stdout.split("\0")
    for name in filter(None, files):
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_bytes((ROOT / name).read_bytes())
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path / "dist"),
          str(src)])
    (wheel,) = (tmp_path / "dist").glob("factorynav-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for must in ("factorynav/tasks/data/robot/diff_drive.urdf", "factorynav/tasks/data/episodes_v2.json",
                 "factorynav/shipped/models/lstm_ppo/region1.pt", "factorynav/shipped/models/lstm_dagger/region1.pt",
                 "factorynav/shipped/models/region_classifier.pt",
                 "factorynav/shipped/results/oracle/FactoryNav-Region1-v0-heldout-seed0.jsonl"):
        assert must in names, f"{must} is missing from the wheel"

    # a fresh venv: the dependencies through a path file, the package only from the wheel
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    site = Path(sysconfig.get_path("purelib", vars={"base": str(venv), "platbase": str(venv)}))
    site.mkdir(parents=True, exist_ok=True)
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    zipfile.ZipFile(wheel).extractall(site)
    python = venv / "bin" / "python"
    where = _run([str(python), "-c", "import factorynav.tasks as t; print(t.__file__)"], cwd=tmp_path).stdout
    assert str(site) in where, where  # not the checkout

    version = _run([str(python), "-m", "factorynav", "--version"], cwd=tmp_path).stdout
    assert version.strip().endswith("0.1.0"), version

    out = tmp_path / "repro"
    _run([str(python), "-c", "import sys; from factorynav.benchmark.cli import main; sys.exit(main(sys.argv[1:]))",
          "reproduce", "--quick", "--out", str(out), "--workers", "1", "--no-progress", "--wandb-mode", "disabled"],
         cwd=tmp_path, timeout=1500)
    table = (out / "tables" / "success_rate_heldout.md").read_text()
    for row in ("lstm_ppo", "lstm_dagger", "distributed_lstm_ppo ‡", "oracle †", "reactive", "random", "paper (Table I)"):
        assert f"| {row} |" in table, table
    assert (out / "figures" / "training_success.png").stat().st_size > 10_000
