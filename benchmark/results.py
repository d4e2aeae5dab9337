"""The results-file format, its writer with crash-safe resume, and its validator.

A results file is JSON Lines. Line 1 is the header:

    {"format": "factorynav-results", "version": 1, "type": "header",
     "agent": {"name", "spec", "version", "privileged", "localized", "checkpoint_hash", "kwargs"},
     "task", "split", "seed", "episodes_hash", "date", "code_revision", "factorynav_version",
     "platform": {"cpu", "cpu_capability", "renderer", "torch", "sapien"}}   # platform: optional (newer files)

every further line one episode:

    {"type": "episode", "episode_id", "episode_index", "success", "collision", "timeout", "steps",
     "path_length", "geodesic_distance", "final_distance", "spl", "wall_time_s", "error"}

`validate_file` rejects, with the reason, a file that breaks this schema, whose episodes hash is not
the shipped episodes', whose episodes do not match the shipped ones, whose SPL does not follow
from its own success, geodesic distance and path length, or whose records are not physically
possible for the task (`check_record_against_task`: success without arrival, steps past the limit,
a time-out before it, a path shorter than the displacement it implies). Records can still be
invented consistently; `factorynav verify` (leaderboard/verify.py) re-runs a sample to catch that.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

RESULTS_FORMAT = "factorynav-results"
RESULTS_VERSION = 1
IDENTITY_FIELDS = ("task", "split", "seed", "episodes_hash")
AGENT_IDENTITY_FIELDS = ("spec", "version", "privileged", "localized", "checkpoint_hash", "kwargs")

EPISODE_FIELDS: dict[str, tuple[type, ...]] = {
    "episode_id": (str,), "episode_index": (int,), "success": (bool,), "collision": (bool,),
    "timeout": (bool,), "steps": (int,), "path_length": (int, float), "geodesic_distance": (int, float),
    "final_distance": (int, float), "spl": (int, float), "wall_time_s": (int, float),
    "error": (str, type(None)),
}


def new_record(episode_id: str, episode_index: int, geodesic_distance: float, final_distance: float) -> dict:
    """An episode record before the episode has run: the one place its fields are listed with
    their starting values (the evaluator fills it in; a lost worker's episode stays like this)."""
    return dict(episode_id=episode_id, episode_index=episode_index, success=False, collision=False, timeout=False,
                steps=0, path_length=0.0, geodesic_distance=float(geodesic_distance),
                final_distance=round(float(final_distance), 4), spl=0.0, wall_time_s=0.0, error=None)


HEADER_FIELDS: dict[str, tuple[type, ...]] = {
    "format": (str,), "version": (int,), "type": (str,), "agent": (dict,), "task": (str,), "split": (str,),
    "seed": (int,), "episodes_hash": (str,), "date": (str,), "code_revision": (str,),
    "factorynav_version": (str,),
}
AGENT_FIELDS: dict[str, tuple[type, ...]] = {
    "name": (str,), "spec": (str,), "version": (str,), "privileged": (bool,),
    "checkpoint_hash": (str, type(None)), "kwargs": (dict,),
}


class ResultsError(ValueError):
    """A results file that is malformed, tampered with, or not for the shipped episodes."""


def code_revision() -> str:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if rev.returncode == 0:
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                                   capture_output=True, text=True, timeout=5).stdout.strip()
            return rev.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def platform_info() -> dict:
    """What an exact re-run depends on besides the code, the weights and the episodes. On another CPU
    model, lavapipe (which compiles its shaders for the host's vector units) and torch's kernels can
    round differently, and a long episode then ends a few steps apart: the shipped region 1
    `lstm_dagger` file, re-run on an AVX2 AMD EPYC, repeats the step count of 51 of its 100 episodes
    and the outcome of 98. Recorded so that a mismatch can say whether the machine differs."""
    import platform

    import sapien
    import torch

    cpu = platform.processor() or "unknown"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        renderer = sapien.render.get_device_summary().splitlines()[0].removeprefix("GPU: ").strip()
    except Exception as e:  # no Vulkan device: the evaluation itself will say so; the header stays writable
        renderer = f"unknown ({type(e).__name__})"
    return {"cpu": cpu, "cpu_capability": str(torch.backends.cpu.get_cpu_capability()), "renderer": renderer,
            "torch": torch.__version__, "sapien": sapien.__version__}


def platform_differences(recorded: dict | None, here: dict) -> list[str]:
    """`field: recorded -> here` for each platform field that differs (none known for an older file)."""
    if not recorded:
        return []
    return [f"{k}: {recorded.get(k)!r} -> {here.get(k)!r}" for k in sorted(set(recorded) | set(here))
            if recorded.get(k) != here.get(k)]


def make_header(*, agent_name, agent_spec, agent_version, privileged, checkpoint_hash, agent_kwargs, task, split,
                seed, episodes_hash, localized: bool = False) -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        fn_version = version("factorynav")
    except PackageNotFoundError:
        fn_version = "unknown"
    return {
        "format": RESULTS_FORMAT, "version": RESULTS_VERSION, "type": "header",
        "agent": {"name": agent_name, "spec": agent_spec, "version": agent_version, "privileged": privileged,
                  "localized": localized, "checkpoint_hash": checkpoint_hash, "kwargs": dict(agent_kwargs)},
        "task": task, "split": split, "seed": seed, "episodes_hash": episodes_hash,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "code_revision": code_revision(), "factorynav_version": fn_version, "platform": platform_info(),
    }


@dataclass
class Run:
    path: Path
    header: dict
    records: list[dict]
    torn_tail: int = 0  # bytes after the last newline: an interrupted write, or garbage appended


def _read_lines(path: Path) -> tuple[list[dict], int]:
    """Parsed lines, and the byte offset after the last complete line (a torn tail is ignored)."""
    data = path.read_bytes()
    out, good_end, start = [], 0, 0
    while start < len(data):
        nl = data.find(b"\n", start)
        if nl < 0:
            break  # no newline: a write that was cut off
        line = data[start:nl].strip()
        if line:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ResultsError(f"{path}: line {len(out) + 1} is not valid JSON ({e})") from None
        good_end = start = nl + 1
    return out, good_end


def read_run(path: str | Path) -> Run:
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"results file not found: {path}")
    lines, good_end = _read_lines(path)
    if not lines:
        raise ResultsError(f"{path}: empty results file (no header line)")
    header, records = lines[0], lines[1:]
    _check_fields(header, HEADER_FIELDS, f"{path}: header")
    if header["format"] != RESULTS_FORMAT or header["type"] != "header":
        raise ResultsError(f"{path}: not a FactoryNav results file (format must be {RESULTS_FORMAT!r})")
    if header["version"] != RESULTS_VERSION:
        raise ResultsError(f"{path}: results version {header['version']}; this FactoryNav reads version {RESULTS_VERSION}")
    _check_fields(header["agent"], AGENT_FIELDS, f"{path}: header.agent")
    if "platform" in header:  # optional: files written before it was recorded have none
        plat = header["platform"]
        if not isinstance(plat, dict) or not all(isinstance(v, str) for v in plat.values()):
            raise ResultsError(f"{path}: header field 'platform' must be an object of strings "
                               f"(cpu, cpu_capability, renderer, torch, sapien), got {plat!r}")
    for i, r in enumerate(records, start=2):
        if r.get("type") != "episode":
            raise ResultsError(f"{path}: line {i} has type {r.get('type')!r}, expected 'episode'")
        _check_fields(r, EPISODE_FIELDS, f"{path}: line {i}")
    return Run(path, header, records, torn_tail=path.stat().st_size - good_end)


def _check_fields(obj, fields: dict, where: str) -> None:
    if not isinstance(obj, dict):
        raise ResultsError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    missing = [k for k in fields if k not in obj]
    if missing:
        raise ResultsError(f"{where}: missing field(s) {missing}")
    for k, types in fields.items():
        v = obj[k]
        ok = isinstance(v, types) and not (isinstance(v, bool) and bool not in types)
        if not ok:
            names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise ResultsError(f"{where}: field {k!r} must be {names}, got {v!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise ResultsError(f"{where}: field {k!r} must be finite, got {v!r}")


def open_for_append(path: str | Path, header: dict) -> set[int]:
    """Create the file with `header`, or check it belongs to the same run; returns finished episodes.

    A torn last line (the process was killed mid-write) is cut off so it is evaluated again.
    """
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as f:
            f.write(json.dumps(header, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
        return set()
    _, good_end = _read_lines(path)
    if good_end < path.stat().st_size:
        with open(path, "r+b") as f:
            f.truncate(good_end)
    run = read_run(path)
    old = run.header
    diffs = [k for k in IDENTITY_FIELDS if old.get(k) != header.get(k)]
    diffs += [f"agent.{k}" for k in AGENT_IDENTITY_FIELDS if old["agent"].get(k) != header["agent"].get(k)]
    if diffs:
        raise ResultsError(f"{path} holds a different run ({', '.join(diffs)} differ); "
                           "resume only with the same agent, task, split, seed and episodes, or choose another --out")
    done = [r["episode_index"] for r in run.records]
    if len(done) != len(set(done)):
        raise ResultsError(f"{path}: some episodes appear twice; the file was edited or written by two runs")
    return set(done)


class RecordWriter:
    """Appends one line per episode and syncs it to disk before the next."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def __enter__(self):
        self._f = open(self.path, "a")
        return self

    def write(self, record: dict) -> None:
        self._f.write(json.dumps({"type": "episode", **record}, sort_keys=True) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def __exit__(self, *exc):
        self._f.close()


# Slack for the checks against the task: distances are recorded rounded to 0.1 mm from float32.
DISTANCE_TOL = 1e-3
# Most a base can move in one control step: 1 m/s at 10 Hz, twice over for contact pushes.
MAX_STEP_M = 0.2


def check_record_against_task(r: dict, *, max_steps: int, arrival_radius: float, start_distance: float) -> str | None:
    """Why the record cannot have come from an episode of this task, or None.

    Every episode ends in exactly one way: arrival (distance < the arrival radius, no collision),
    collision, the step limit (time-out), or an agent error before any of these.
    """
    steps, fd, p = r["steps"], r["final_distance"], r["path_length"]
    if steps < 0 or fd < 0 or p < 0 or r["wall_time_s"] < 0:
        return "has a negative steps, final distance, path length or wall time"
    if steps > max_steps:
        return f"has {steps} steps; the task's limit is {max_steps}"
    ends = sum((r["success"], r["collision"], r["timeout"]))
    if r["error"] is None and ends != 1:
        return "ended neither in success, collision nor time-out, and has no error"
    if r["error"] is not None and ends:
        return "has an error but also ended in success, collision or time-out"
    if r["success"] and fd > arrival_radius + 1e-4:
        return (f"is a success with final distance {fd} m; arrival is closer than the arrival radius "
                f"{arrival_radius} m")
    if not r["success"] and not r["collision"] and fd < arrival_radius - 1e-4:
        return (f"ended {fd} m from the target, inside the arrival radius {arrival_radius} m, "
                "but is neither a success nor a collision")
    if (r["success"] or r["collision"]) and steps < 1:
        return "ended in success or collision without a single step"
    if r["timeout"] != (steps == max_steps and not r["success"] and not r["collision"] and r["error"] is None):
        return (f"has timeout {str(r['timeout']).lower()} with {steps} of {max_steps} steps; a time-out is "
                "exactly an episode that reached the step limit")
    implied = abs(start_distance - fd)  # the robot moved at least this far (triangle inequality)
    if p < implied - DISTANCE_TOL - 1e-4 * start_distance:
        return (f"has path length {p} m, but it started {start_distance:.4f} m from the target and ended "
                f"{fd} m from it, so it moved at least {implied:.4f} m")
    if p > MAX_STEP_M * steps + DISTANCE_TOL:
        return f"has path length {p} m in {steps} steps; the base moves at most {MAX_STEP_M} m a step"
    return None


def validate_file(path: str | Path, require_complete: bool = False) -> Run:
    """Full check against the shipped episodes and the task; raises ResultsError with the reason."""
    from factorynav.benchmark.metrics import episode_spl
    from factorynav.tasks import episodes as episode_data
    from factorynav.tasks.registration import TASKS

    run = read_run(path)
    if require_complete and run.torn_tail:
        raise ResultsError(f"{path}: the last line is cut off or garbage ({run.torn_tail} bytes without a newline); "
                           "an interrupted run: resume it with the same command")
    h = run.header
    shipped = episode_data.episodes_hash()
    if h["episodes_hash"] != shipped:
        raise ResultsError(f"{path}: episodes hash {h['episodes_hash'][:12]} is not the shipped episodes' "
                           f"({shipped[:12]}); results from other episodes cannot be compared")
    try:
        eps = episode_data.episodes_for(h["task"], h["split"])
    except ValueError as e:
        raise ResultsError(f"{path}: {e}") from None
    # the evaluator runs every task with its registered step limit and the default reward (eq. 2)
    max_steps, radius = TASKS[h["task"]].max_episode_steps, TASKS[h["task"]].arrival_radius
    seen = set()
    for r in run.records:
        i = r["episode_index"]
        if not 0 <= i < len(eps):
            raise ResultsError(f"{path}: episode_index {i} outside 0..{len(eps) - 1}")
        if i in seen:
            raise ResultsError(f"{path}: episode {r['episode_id']} appears twice")
        seen.add(i)
        if r["episode_id"] != eps[i]["episode_id"]:
            raise ResultsError(f"{path}: episode_index {i} is {eps[i]['episode_id']} in the shipped episodes, "
                               f"not {r['episode_id']}")
        if abs(r["geodesic_distance"] - eps[i]["geodesic_distance"]) > 1e-3:
            raise ResultsError(f"{path}: {r['episode_id']} has geodesic distance {r['geodesic_distance']}, "
                               f"the shipped episode has {eps[i]['geodesic_distance']}")
        if sum((r["success"], r["collision"], r["timeout"])) > 1:
            raise ResultsError(f"{path}: {r['episode_id']} has more than one of success/collision/timeout")
        spl = episode_spl(r["success"], r["geodesic_distance"], r["path_length"])
        if abs(spl - r["spl"]) > 1e-6:
            raise ResultsError(f"{path}: {r['episode_id']} has SPL {r['spl']}, but its success, geodesic distance "
                               f"and path length give {spl:.6f}")
        e = eps[i]
        why = check_record_against_task(r, max_steps=max_steps, arrival_radius=radius, start_distance=math.dist(
            e["start"][:2], e["target"][:2]))
        if why:
            raise ResultsError(f"{path}: {r['episode_id']} {why}")
    if require_complete and len(seen) != len(eps):
        raise ResultsError(f"{path}: {len(seen)} of {len(eps)} episodes; the leaderboard takes complete runs")
    return run
