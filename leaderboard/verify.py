"""Verification by re-evaluation: a results file is believed only as far as its episodes repeat.

    factorynav verify shipped/results/oracle/FactoryNav-Region1-v0-heldout-seed0.jsonl
    factorynav verify FILE --episodes 25 --seed 3      # another seeded sample of 25
    factorynav verify FILE --all                       # every episode in the file

Evaluation is deterministic for a seed (episode i is reset with `seed + i`, the agent too, and an
episode does not depend on the episodes a process ran before it), so the agent named in the header
— the same spec, version and constructor kwargs, and, where the header has one, weights with the
same checkpoint hash — run again with the benchmark's own `run_episode` must give the same record.
Compared field by field: success, collision, timeout, steps and whether there was an error exactly;
path length, final distance and SPL within `TOLERANCE` (1e-3). Validation (`results.validate_file`)
checks that a record is possible; this checks that it is what the agent does.

Exact on the machine that made the file. On another CPU model the renderer and torch's kernels may
round differently and long episodes drift apart (the header's `platform` says where a file was
made, and a mismatch report names the differences); short episodes still repeat.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from factorynav.benchmark.results import ResultsError, platform_differences, platform_info, validate_file

EXACT_FIELDS = ("episode_id", "success", "collision", "timeout", "steps")
CLOSE_FIELDS = ("path_length", "final_distance", "spl")
TOLERANCE = 1e-3
DEFAULT_EPISODES = 10


class VerifyError(ResultsError):
    """The file cannot be verified at all (its agent cannot be rebuilt as it was); says why."""


@dataclass
class EpisodeCheck:
    episode_index: int
    episode_id: str
    diffs: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.diffs


@dataclass
class VerifyReport:
    path: Path
    agent: str
    task: str
    split: str
    episodes_in_file: int
    checks: list[EpisodeCheck]
    platform_differences: list[str] = field(default_factory=list)  # the file's machine against this one

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    @property
    def mismatches(self) -> list[EpisodeCheck]:
        return [c for c in self.checks if not c.ok]


def sample_indices(indices: list[int], episodes: int | None, seed: int) -> list[int]:
    """A seeded sample of `episodes` of the file's episode indices (all of them for None), in order."""
    indices = sorted(indices)
    if episodes is None or episodes >= len(indices):
        return indices
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}")
    pick = np.random.default_rng(seed).choice(len(indices), size=episodes, replace=False)
    return sorted(indices[k] for k in pick)


def compare(recorded: dict, rerun: dict, tol: float = TOLERANCE) -> list[str]:
    """Human-readable differences between a recorded and a re-run episode record."""
    diffs = []
    for k in EXACT_FIELDS:
        if recorded[k] != rerun[k]:
            diffs.append(f"{k}: file {_fmt(recorded[k])}, re-run {_fmt(rerun[k])}")
    for k in CLOSE_FIELDS:
        if abs(float(recorded[k]) - float(rerun[k])) > tol:
            diffs.append(f"{k}: file {recorded[k]}, re-run {rerun[k]}")
    if (recorded["error"] is None) != (rerun["error"] is None):
        first = lambda e: "none" if e is None else repr(e.splitlines()[0])  # noqa: E731
        diffs.append(f"error: file {first(recorded['error'])}, re-run {first(rerun['error'])}")
    return diffs


def _fmt(v) -> str:
    return str(v).lower() if isinstance(v, bool) else str(v)


def rebuild_agent(header: dict):
    """The agent the header names, bound to its task; VerifyError where it is not the same agent."""
    from factorynav.benchmark.agents import AgentError, build_agent

    a = header["agent"]
    try:
        agent = build_agent(a["spec"], **a["kwargs"])
        agent.bind_task(header["task"])
    except (AgentError, ValueError, FileNotFoundError) as e:
        raise VerifyError(f"cannot rebuild agent {a['spec']!r} with {a['kwargs']}: {e}") from None
    if str(agent.version) != a["version"]:
        raise VerifyError(f"agent {a['spec']!r} is version {agent.version} here, the file was made with version "
                          f"{a['version']}: only the same agent can verify it")
    if agent.checkpoint_hash != a["checkpoint_hash"]:
        have = (agent.checkpoint_hash or "none")[:12]
        raise VerifyError(f"checkpoint hash differs: the file was made with weights {(a['checkpoint_hash'] or 'none')[:12]}, "
                          f"agent {a['spec']!r} with {a['kwargs']} loads {have} here; verification needs the same weights")
    if bool(agent.privileged) != a["privileged"] or bool(agent.localized) != bool(a.get("localized", False)):
        raise VerifyError(f"agent {a['spec']!r} is not privileged/localized as the file says")
    return agent


def verify_file(path: str | Path, episodes: int | None = DEFAULT_EPISODES, seed: int = 0,
                time_limit_s: float | None = 600.0, on_episode=None, indices: list[int] | None = None) -> VerifyReport:
    """Re-run a seeded sample of the file's episodes (`episodes=None`: all; `indices`: exactly
    these) and compare the records.

    `on_episode(check)` is called after each episode (for progress output)."""
    import torch

    from factorynav.benchmark.evaluate import run_episode
    from factorynav.tasks import make_env

    run = validate_file(path)
    h = run.header
    by_index = {r["episode_index"]: r for r in run.records}
    if not by_index:
        raise VerifyError(f"{path}: no episode records to verify")
    missing = sorted(set(indices or ()) - set(by_index))
    if missing:
        raise VerifyError(f"{path}: no records for episode indices {missing}")
    chosen = list(indices) if indices is not None else sample_indices(list(by_index), episodes, seed)
    agent = rebuild_agent(h)
    torch.set_num_threads(1)
    env = make_env(h["task"], split=h["split"])
    checks = []
    try:
        for i in chosen:
            rec = run_episode(env, agent, i, h["seed"], time_limit_s=time_limit_s)
            check = EpisodeCheck(i, by_index[i]["episode_id"], compare(by_index[i], rec))
            checks.append(check)
            if on_episode is not None:
                on_episode(check)
    finally:
        env.close()
    return VerifyReport(Path(path), h["agent"]["name"], h["task"], h["split"], len(by_index), checks,
                        platform_differences(h.get("platform"), platform_info()))


# --- verification records: what the leaderboard marks as verified ---------------------------------
def record_path(results_path: str | Path) -> Path:
    p = Path(results_path)
    return p.with_name(p.name.removesuffix(".jsonl") + ".verified.json")


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_record(report: VerifyReport) -> Path:
    """Beside the results file: which episodes were re-run, with what outcome, for which file bytes."""
    import json
    from datetime import datetime, timezone

    from factorynav.benchmark.results import code_revision

    out = record_path(report.path)
    out.write_text(json.dumps({
        "format": "factorynav-verification", "results_sha256": _sha256(report.path), "ok": report.ok,
        "episodes_in_file": report.episodes_in_file, "episodes_verified": [c.episode_index for c in report.checks],
        "mismatches": [c.episode_index for c in report.mismatches], "code_revision": code_revision(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds")}, indent=1) + "\n")
    return out


def verification_of(results_path: str | Path) -> dict | None:
    """The passing verification record of exactly these file bytes, or None (missing, failed, stale,
    or not a verification record)."""
    import json

    rec = record_path(results_path)
    try:
        data = json.loads(rec.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != "factorynav-verification":
        return None
    if not data.get("ok") or data.get("results_sha256") != _sha256(Path(results_path)) or not data.get("episodes_verified"):
        return None
    return data
