"""A DAgger stretch that starts from a finished run's student and borrows other runs' labelled data.

    python -m factorynav.baselines.dagger.train --task FactoryNav-Region1-v0 --seed 91 \\
        --init-from shipped/models/lstm_dagger/region1.pt \\
        --prior-pools runs/dagger/region1_seed51,runs/dagger/region1_seed81 --run-dir runs/dagger/region1_pooled

Why: region 1's students differ more by seed than by any option tried, and each run's pool holds
only the states its own student reached. The pools of several runs of one task are all the same
protocol's data (training targets, the same teacher), so their union is a larger aggregate in
DAgger's sense, with the mistakes of several students in it. `--prior-pools` adds them to the
pool of every round's fit; `--init-from` starts the student from a finished run's weights, so the
stretch drives from its first round (beta 0: no expert round, no mixed control; its round counter
goes on from the checkpoint's) and a warm start keeps what the round-by-round fit taught it (a
fresh fit on a finished pool drives worse, `refit.py`'s record).

Budget: a new run's counters start at the initial student's plus every borrowed run's (env steps,
expert labels, student steps, wall time; a student from a borrowed run is counted once, by that
run), so what ships counts every env step behind it. The
borrowed runs must share this run's task, training episodes and teacher (`MUST_MATCH`), and hold the
data of every round they count.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

# options that decide which states a pool holds and how the teacher labelled them
MUST_MATCH = ("task", "episodes_path", "extra_targets", "extra_starts", "borrow_share", "expert_min_clearance",
              "expert_slow_clearance", "expert_stop_heading_error", "memory_beams", "memory_reach",
              "max_episode_steps")
COUNTERS = ("env_steps", "expert_steps", "student_steps", "wall_s")


def prior_dirs(cfg) -> list[Path]:
    return [Path(p) for p in cfg.prior_pools.split(",") if p.strip()]


def _run_state(run: Path, cfg) -> dict:
    """A borrowed run's counters, refused when it is not a compatible finished run."""
    import json

    from factorynav.baselines.lstm_ppo.train import load_checkpoint

    if not (run / "config.json").is_file() or not (run / "last.pt").is_file():
        raise ValueError(f"--prior-pools: {run} is not a DAgger run folder (it needs config.json and last.pt)")
    if run.resolve() == Path(cfg.run_dir).resolve():
        raise ValueError(f"--prior-pools: {run} is this run's own folder; name other runs of {cfg.task}")
    other = json.loads((run / "config.json").read_text())
    if other.get("init_from") or other.get("prior_pools"):  # its counters and rounds already hold other runs'
        raise ValueError(f"--prior-pools: {run} is itself a warm start (its budget counts the runs it started from "
                         f"or borrowed); borrow those runs instead")
    mine = {k: getattr(cfg, k) for k in MUST_MATCH}
    differ = [f"{k} {other.get(k)!r} (this run: {mine[k]!r})" for k in MUST_MATCH if other.get(k, mine[k]) != mine[k]]
    if differ:
        raise ValueError(f"--prior-pools: {run} collected other data than this run would: {'; '.join(differ)}")
    return load_checkpoint(run / "last.pt")["state"]


def borrowed_rounds(cfg) -> list[Path]:
    """The data folders of every round of every borrowed run, checked."""
    from factorynav.baselines.dagger.train import round_data

    rounds = []
    for run in prior_dirs(cfg):
        state = _run_state(run, cfg)
        found = [round_data(run / "data", k) for k in range(state["round"])]
        missing = [k for k, f in enumerate(found) if f is None]
        if missing:
            raise ValueError(f"--prior-pools: {run} counts {state['round']} rounds but its data folder lacks "
                             f"rounds {missing}; borrow only runs whose data is all there")
        rounds += found
    return rounds


def start_state(cfg, net) -> dict:
    """A new run's counters (and, with `init_from`, the student's weights loaded into `net`)."""
    from factorynav.baselines.lstm_ppo.train import load_checkpoint, network_mismatch

    state = dict.fromkeys(COUNTERS, 0)
    state.update(round=0, first_round=0, initial_check=False)
    if cfg.init_from:
        path = Path(cfg.init_from)
        if not path.is_file():
            raise ValueError(f"--init-from: no checkpoint at {path} (a DAgger run's best.pt, or a shipped "
                             f"shipped/models/lstm_dagger/regionN.pt)")
        ck = load_checkpoint(path)
        if ck.get("recipe") != "dagger" or ck["config"].get("task") != cfg.task:
            raise ValueError(f"--init-from: {path} is a {ck.get('recipe')!r} model of {ck['config'].get('task')!r}; "
                             f"this run needs a DAgger student of {cfg.task}")
        mismatch = network_mismatch(ck, net)
        if mismatch:
            raise ValueError(f"--init-from: {path} {mismatch}: start this run with the same --net-* options")
        net.load_state_dict(ck["model"])
        # the path may later hold another model (a shipped one replaced): the bytes name what it started from
        state["init_from_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
        if not {d.resolve() for d in prior_dirs(cfg)} & set(path.resolve().parents):  # else that run's last.pt counts it
            state.update({k: ck["state"].get(k, 0) for k in COUNTERS})
        # the round counter goes on from the checkpoint's; beta is 0 throughout (`DaggerConfig.beta`)
        state.update(round=ck["state"]["round"], first_round=ck["state"]["round"], initial_check=True)
    for run in prior_dirs(cfg):
        other = _run_state(run, cfg)
        for k in COUNTERS:
            state[k] += other.get(k, 0)
    return state
