"""Choose a DAgger run's student on the validation pool, among the rounds it kept.

A run's `best.pt` is the round whose check on the split's 50 or 100 validation episodes was highest:
the best of 15-25 noisy checks, which reads a few points above what that student scores on other
validation targets (region 1: 99 % on the split's 100, 94.5-94.8 % on the pool's 290 others). With
`--keep-rounds K` the trainer keeps the weights of the K best-checked rounds (`rounds/`; per
validation count, when stretches check on different counts); this step
scores each of them, and the region's shipped model beside them, on every episode of a larger
validation file (`factorynav validation-pool`), and writes the record `pool_selection.json`. With
`--ship` the run's winner replaces the shipped model only if it beats it there (success, a tie going
to the higher SPL). Validation targets only: the scored held-out split is never touched.

    .venv/bin/factorynav validation-pool
    .venv/bin/python -m factorynav.baselines.dagger.pool_selection --run-dir runs/dagger/region1_seed61 \
        --episodes-file outputs/validation_pool_v2.json --workers 2 [--ship]

Each candidate's results file is kept in `pool/`, so an interrupted selection resumes and a
finished one is free.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

INDEX = "kept.json"  # rounds/ index: round -> the check that ranked it
RULE = ("the run's kept rounds (its best checks on the validation split) scored on the validation pool; the "
        "highest success (a tie: the higher SPL) ships if it beats the shipped model there")


def _write_json(path: Path, payload) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(payload, indent=1) + "\n")
    os.replace(tmp, path)


def kept_rounds(rounds_dir: Path) -> dict[int, dict]:
    index = Path(rounds_dir) / INDEX
    if not index.is_file():
        return {}
    return {int(k): v for k, v in json.loads(index.read_text()).items()}


def keep_round(rounds_dir: Path, snapshot: dict, success: float, spl: float, episodes: int, keep: int) -> None:
    """Keep this round's student if its check ranks among the `keep` best so far that were checked
    on as many episodes (ties: SPL; an equal check keeps the earlier round). Checks on another count
    (a stretch with another --validation-episodes) are not compared with it: they keep their own
    best `keep`, and the pool compares them all. The snapshot is written before the index names it,
    and a dropped round's file is removed only after, so a kill at any point leaves the index true."""
    rounds_dir = Path(rounds_dir)
    rounds_dir.mkdir(parents=True, exist_ok=True)
    kept = kept_rounds(rounds_dir)
    r = int(snapshot["update"])
    kept.pop(r, None)  # a round re-run after a resume replaces its own entry
    candidate = dict(success=float(success), spl=float(spl), episodes=int(episodes))
    same = [(k, v) for k, v in kept.items() if v["episodes"] == candidate["episodes"]]
    ranked = sorted([*same, (r, candidate)], key=lambda kv: (-kv[1]["success"], -kv[1]["spl"], kv[0]))
    stay = {k: v for k, v in kept.items() if v["episodes"] != candidate["episodes"]} | dict(ranked[:keep])
    if r in stay:
        from factorynav.baselines.lstm_ppo.train import _save  # atomic: a kill mid-save leaves no torn file

        _save(rounds_dir / f"round_{r:02d}.pt", snapshot)
    _write_json(rounds_dir / INDEX, {str(k): v for k, v in sorted(stay.items())})
    for k in set(kept) - set(stay):
        (rounds_dir / f"round_{k:02d}.pt").unlink(missing_ok=True)


def _score(agent: str, checkpoint: Path | None, task: str, episodes_file: Path, out: Path, workers: int,
           episodes: int | None) -> dict:
    from factorynav.benchmark.evaluate import EvalConfig, evaluate

    kwargs = {} if checkpoint is None else {"checkpoint": str(checkpoint)}
    s = evaluate(EvalConfig(agent=agent, agent_kwargs=kwargs, task=task, split="validation", workers=workers,
                            episodes=episodes, progress=False, episodes_file=str(episodes_file), out=str(out)))
    return dict(success=s["success_rate"], spl=s["spl"], collision=s["collision_rate"], timeout=s["timeout_rate"],
                episodes=s["episodes"])


def select_on_pool(run_dir: str | Path, episodes_file: str | Path, workers: int = 2, agent: str = "lstm_dagger",
                   episodes: int | None = None) -> dict:
    """Score the run's kept rounds and `agent`'s shipped model for the run's task on the file's
    validation episodes (all, or the first `episodes`); returns (and writes to `pool_selection.json`)
    every score and the winner."""
    from factorynav.tasks import episodes as ep

    run_dir, episodes_file = Path(run_dir), Path(episodes_file)
    kept = kept_rounds(run_dir / "rounds")
    if not kept:
        raise ValueError(f"{run_dir / 'rounds'} holds no kept rounds: train the run with --keep-rounds K (K >= 1)")
    task = json.loads((run_dir / "config.json").read_text())["task"]
    n = len(ep.episodes_for(task, "validation", episodes_file))  # a file without them is refused here, in one line
    out_dir = run_dir / "pool"
    out_dir.mkdir(exist_ok=True)
    stem = episodes_file.stem
    names = {r: f"round_{r:02d}" for r in sorted(kept)}
    scores = {}
    for r, name in names.items():
        scores[name] = _score(agent, run_dir / "rounds" / f"{name}.pt", task, episodes_file,
                              out_dir / f"{name}-{stem}.jsonl", workers, episodes)
        print(f"round {r}: {json.dumps(scores[name])}", flush=True)
    scores["shipped"] = _score(agent, None, task, episodes_file, out_dir / f"shipped-{stem}.jsonl", workers, episodes)
    print(f"shipped {agent}: {json.dumps(scores['shipped'])}", flush=True)
    best = names[max(names, key=lambda r: (scores[names[r]]["success"], scores[names[r]]["spl"], -r))]  # a tie: the earlier round
    beats = (scores[best]["success"], scores[best]["spl"]) > (scores["shipped"]["success"], scores["shipped"]["spl"])
    record = dict(task=task, agent=agent, episodes_file=episodes_file.name, episodes_hash=ep.episodes_hash(episodes_file),
                  episodes_in_file=n, kept_checks={name: kept[r] for r, name in names.items()},
                  scores=scores, winner=best, beats_shipped=beats)
    _write_json(run_dir / "pool_selection.json", record)
    return record


def pool_best(run_dir: str | Path, record: dict) -> Path:
    """The winner's snapshot as `pool_best.pt`, its record saying what chose it (what `ship` reports)."""
    from factorynav.baselines.lstm_ppo.train import load_checkpoint

    run_dir = Path(run_dir)
    snap = load_checkpoint(run_dir / "rounds" / f"{record['winner']}.pt")
    won = record["scores"][record["winner"]]
    snap["state"].update(best_validation=won["success"], best_validation_spl=won["spl"],
                         validation_episodes=won["episodes"],
                         selected_on=dict(episodes_file=record["episodes_file"], episodes_hash=record["episodes_hash"],
                                          task=record["task"], split="validation", episodes=won["episodes"],
                                          success=won["success"], spl=won["spl"], rule=RULE))
    path = run_dir / "pool_best.pt"
    torch.save(snap, path)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run-dir", required=True, help="a DAgger run trained with --keep-rounds")
    p.add_argument("--episodes-file", required=True, help="a derived episodes file with the task's validation "
                   "episodes, e.g. outputs/validation_pool_v2.json (`factorynav validation-pool`)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--ship", action="store_true", help="ship the run's winner if it beats the shipped model on the file")
    args = p.parse_args(argv)
    run_dir = Path(args.run_dir)
    if not (run_dir / "config.json").is_file():
        p.error(f"{run_dir} is not a DAgger run folder (no config.json)")
    if not Path(args.episodes_file).is_file():
        p.error(f"--episodes-file {args.episodes_file} does not exist; `factorynav validation-pool` writes one")
    try:
        record = select_on_pool(run_dir, args.episodes_file, workers=args.workers)
    except (ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({k: record[k] for k in ("winner", "beats_shipped")}))
    if args.ship:
        if not record["beats_shipped"]:
            print(f"not shipped: {record['winner']} does not beat the shipped model on {record['episodes_file']}")
            return 0
        from factorynav.baselines.dagger.train import ship

        print(json.dumps(ship(run_dir, best_name=pool_best(run_dir, record).name), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
