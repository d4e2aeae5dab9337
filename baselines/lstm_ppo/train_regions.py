"""Train the four region models (local processes by default, or Ray jobs) and ship them.

    python -m factorynav.baselines.lstm_ppo.train_regions --run-root runs/regions            # all four
    python -m factorynav.baselines.lstm_ppo.train_regions --warm-start 1 --parallel 3        # the shipped recipe
    python -m factorynav.baselines.lstm_ppo.train_regions --ray-address auto                 # on a Ray cluster
    python -m factorynav.baselines.lstm_ppo.train_regions --ship-only --run-root runs/regions # copy into models/

Each region is one run of `train.py` in `<run-root>/region<N>`, so a killed driver is simply run
again: every run resumes from its own last checkpoint and a finished one returns at once.
`--fine-tune-shipped` starts every region from its shipped model instead (the shipped models were
made that way in a second round, see models/README.md); the exported meta keeps the first run's
meta, so budgets count both. `--warm-start R` trains region R first and starts the other regions from its best model (their
optimizer starts fresh); that is how the shipped models were made (see models/README.md).
Any further `--key value` options are passed to every training run (e.g. `--total-env-steps 300000`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

from factorynav.baselines.lstm_ppo.agent import MODELS_DIR
from factorynav.baselines.lstm_ppo.model import NetConfig
from factorynav.baselines.lstm_ppo.train import (OLD_CHECK_KEYS, TrainConfig, checkpoint_state, config_from_dict,
                                                 load_checkpoint, renamed)
from factorynav.tasks import factory_plan as fp
from factorynav.tasks.episodes import task_id_for_region


def region_config(region: int, run_root: Path, overrides: dict, init_from: str | None = None) -> dict:
    cfg = dataclasses.asdict(TrainConfig(task=task_id_for_region(region), seed=region,
                                         run_dir=str(run_root / f"region{region}")))
    cfg.update(overrides)
    cfg["init_from"] = init_from if init_from else cfg.get("init_from")
    config_from_dict(cfg)  # reject unknown or ill-typed options before anything starts
    return cfg


def _command(cfg: dict) -> list[str]:
    args = [sys.executable, "-m", "factorynav.baselines.lstm_ppo.train"]
    for k, v in cfg.items():
        if k != "net" and v is not None:
            args += [f"--{k.replace('_', '-')}", str(v)]
    default_net = dataclasses.asdict(NetConfig())
    for k, v in (cfg.get("net") or {}).items():  # the network as --net-<name>, where it is not the default
        if v != default_net.get(k):
            args += [f"--net-{k.replace('_', '-')}", str(v)]
    return args


def run_local(configs: list[dict], parallel: int) -> None:
    """Each config as its own process, at most `parallel` at a time; a failed run is an error."""
    pending, running, failed = list(configs), [], []
    while pending or running:
        while pending and len(running) < parallel:
            cfg = pending.pop(0)
            Path(cfg["run_dir"]).mkdir(parents=True, exist_ok=True)
            log = open(Path(cfg["run_dir"]) / "stdout.log", "a")
            print(f"start {cfg['task']} -> {cfg['run_dir']}", flush=True)
            running.append((subprocess.Popen(_command(cfg), stdout=log, stderr=subprocess.STDOUT), cfg, log))
        time.sleep(2)
        for item in list(running):
            proc, cfg, log = item
            if proc.poll() is not None:
                running.remove(item)
                log.close()
                print(f"done  {cfg['task']} (exit {proc.returncode})", flush=True)
                if proc.returncode:
                    failed.append(f"{cfg['task']}: exit {proc.returncode}, see {cfg['run_dir']}/stdout.log")
    if failed:
        raise RuntimeError("training failed: " + "; ".join(failed))


def fine_tune_parent(region: int, run_dir: Path, models_dir: Path = MODELS_DIR) -> str:
    """Copy the shipped model of `region` and its meta into the run folder and return the copy's
    path: shipping the fine-tuned model later overwrites the original, and the meta keeps its steps."""
    import shutil

    src, meta = models_dir / f"region{region}.pt", models_dir / f"region{region}" / "meta.json"
    if not (src.is_file() and meta.is_file()):
        raise FileNotFoundError(f"--fine-tune-shipped: {src} or {meta} is missing; ship region {region} first")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / "parent.pt").exists():  # a rerun must not take the already fine-tuned model as parent
        shutil.copyfile(meta, run_dir / "parent_meta.json")
        shutil.copyfile(src, run_dir / "parent.pt")
    return str(run_dir / "parent.pt")


def _train_job(cfg_dict: dict) -> dict:
    """One region's training as a Ray task (see train_jobs)."""
    from factorynav.baselines.lstm_ppo.train import config_from_dict, train

    state = train(config_from_dict(cfg_dict))
    return {k: state[k] for k in ("update", "global_step", "best_validation", "wall_s")}


def train_jobs(configs: list[dict], address: str) -> list[dict]:
    """Training configs (TrainConfig as dicts) as Ray tasks; each reserves one CPU per env."""
    from factorynav.benchmark.ray_backend import run_jobs

    return run_jobs(_train_job, configs, address, cpus=lambda c: c.get("num_envs", 2))


def train_regions(regions, run_root: Path, overrides: dict, parallel: int = 1, warm_start: int | None = None,
                  ray_address: str | None = None, fine_tune_shipped: bool = False) -> None:
    def launch(configs):
        if ray_address:

            for cfg, out in zip(configs, train_jobs(configs, ray_address)):
                print(f"done  {cfg['task']}: {out}", flush=True)
        else:
            run_local(configs, parallel)

    rest = list(regions)
    init = None
    if fine_tune_shipped:
        if warm_start is not None:
            raise ValueError("--fine-tune-shipped and --warm-start exclude each other")
        launch([region_config(r, run_root, overrides, fine_tune_parent(r, run_root / f"region{r}")) for r in rest])
        return
    if warm_start is not None:
        if warm_start not in rest:
            raise ValueError(f"--warm-start {warm_start} is not among the regions trained {rest}")
        launch([region_config(warm_start, run_root, overrides)])
        init = str(run_root / f"region{warm_start}" / "best.pt")
        rest.remove(warm_start)
    if rest:
        launch([region_config(r, run_root, overrides, init) for r in rest])


def export_model(run_dir: Path, name: str, task: str, out_dir: Path = MODELS_DIR) -> dict:
    """Copy a run's best model (weights and config, no optimizer) to `out_dir/<name>.pt` and its
    training log to `out_dir/<name>/`; the run must have trained `task`."""
    run_dir = Path(run_dir)
    best, last = load_checkpoint(run_dir / "best.pt"), load_checkpoint(run_dir / "last.pt")
    best_state, last_state = checkpoint_state(best), checkpoint_state(last)
    cfg = config_from_dict(best["config"])
    if cfg.task != task:
        raise ValueError(f"{run_dir} trained {cfg.task}, not {task}")
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.save(dict(model=best["model"], config=best["config"], update=best["update"],
                    state={k: best_state[k] for k in ("update", "global_step", "best_validation", "wall_s")}),
               out_dir / f"{name}.pt")
    logs = out_dir / name
    logs.mkdir(exist_ok=True)
    # the log under today's key names, as a resumed run would have it (OLD_CHECK_KEYS)
    rows = [json.loads(x) for x in (run_dir / "log.jsonl").read_text().splitlines() if x.strip()]
    (logs / "log.jsonl").write_text("".join(json.dumps(renamed(r, OLD_CHECK_KEYS)) + "\n" for r in rows))
    (logs / "episodes.jsonl").write_text("".join(json.dumps(h) + "\n" for h in last_state["history"]))
    run_cfg = json.loads((run_dir / "config.json").read_text())
    meta = dict(task=cfg.task, seed=cfg.seed, init_from=cfg.init_from, code_revision=run_cfg.get("code_revision"),
                command=" ".join(["python -m factorynav.baselines.lstm_ppo.train"] + _command(best["config"])[3:]),
                best_update=best["update"], env_steps_at_best=best_state["global_step"],
                validation_success_at_best=best_state["best_validation"], env_steps_total=last_state["global_step"],
                updates_total=last_state["update"], wall_s_total=round(last_state["wall_s"], 1),
                evaluations=last_state["evals"], check_split="validation", stretches=last_state.get("stretches", []))
    parent = run_dir / "parent_meta.json"
    if parent.is_file():  # a fine-tuned model: its budget includes the run it started from
        meta["parent"] = json.loads(parent.read_text())
    meta["env_steps_cumulative"] = cumulative_env_steps(meta)
    (logs / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def lineage(meta: dict | None) -> list[dict]:
    """A model's runs, first run first: the runs it was fine-tuned from, then its own."""
    chain = []
    while meta:
        chain.append(meta)
        meta = meta.get("parent")
    return chain[::-1]


def cumulative_env_steps(meta: dict | None) -> int:
    """Env steps spent on a model, counting the runs it was fine-tuned from."""
    return sum(m["env_steps_total"] for m in lineage(meta))


def cumulative_wall_s(meta: dict | None) -> float:
    return sum(m["wall_s_total"] for m in lineage(meta))


def _stretches_note(m: dict) -> str:
    """' (2 stretches: abc123 def456)' for a run resumed across sessions; nothing for one stretch."""
    revs = [st["code_revision"][:7] for st in m.get("stretches", [])]
    return f" ({len(revs)} stretches: {' '.join(revs)})" if len(revs) > 1 else ""


def best_check(m: dict) -> tuple[float, str]:
    """A model's best training-time check and the split it was made on: world-v1 runs checked on
    held-out episodes (their meta says `heldout_success_at_best`), later runs on validation ones."""
    if "validation_success_at_best" in m:
        return m["validation_success_at_best"], "validation"
    return m["heldout_success_at_best"], "heldout"


def _check_cell(m: dict) -> str:
    words = m["command"].split()
    n = words[words.index("--eval-episodes") + 1] if "--eval-episodes" in words else "?"
    success, split = best_check(m)
    return f"{success:.0%} ({split}, {n} ep.)"


def write_models_readme(out_dir: Path = MODELS_DIR) -> Path:
    """<out_dir>/README.md, generated from the shipped models' meta.json files (no typed-in numbers);
    a folder other than lstm_ppo's holds another recipe's models, for the agent of its name."""
    metas = {p.parent.name: json.loads(p.read_text()) for p in sorted(out_dir.glob("*/meta.json"))}
    rows, commands = [], []
    for name, m in metas.items():
        runs = " + ".join(f"{c['env_steps_total']:,}" + _stretches_note(c) for c in lineage(m))
        rows.append(f"| {name} | {m['task']} | {m['seed']} | {cumulative_env_steps(m):,} | "
                    f"{runs} | {cumulative_wall_s(m) / 60:.0f} min | "
                    f"{m['env_steps_at_best']:,} | {_check_cell(m)} | "
                    f"`{(m['code_revision'] or '?')[:12]}` |")
        commands += [c["command"] for c in lineage(m)]  # in the order they ran: parents first
    commands = sorted(set(commands), key=lambda c: ("--init-from" in c, c))
    ship = "python -m factorynav.baselines.lstm_ppo.train_regions --ship-only" + (
        "" if out_dir == MODELS_DIR else f" --models-dir {_shown(out_dir)}")
    v1 = ["Models whose best check is on held-out episodes were trained on world v1 (factory plan v1,",
          "episodes v1: one prop stream for all regions, no validation split) and selected on those",
          "episodes; the world has since changed (plan v2, episodes v2), and the leaderboard scores them",
          "on the current world as they are.", ""] if any(best_check(m)[1] == "heldout" for m in metas.values()) else []
    text = "\n".join([
        "# Shipped LSTM-PPO models" + ("" if out_dir == MODELS_DIR else f" of the agent `{Path(out_dir).name}`"), "",
        f"Generated by `{ship}`" + (" (and" if "global" in metas else "; do not edit."),
        *(["`train_global --ship-only`); do not edit."] if "global" in metas else []),
        "Each `<model>.pt` is the best checkpoint of its run (weights and config, no optimizer) by its",
        "training-time check; `<model>/` holds its training log (`log.jsonl`, one row per PPO update), its",
        "episodes (`episodes.jsonl`: env step, success, return) and `meta.json` (command, seed, steps, wall",
        "time, every check). The best check column says the split and episodes it was made on; the",
        "leaderboard scores all 100 held-out episodes. `global` is the equal-budget ablation: one",
        "model for the whole factory, trained with the four region models' env steps together.", "",
        "A fine-tuned model (`--init-from`) counts the steps and wall time of the run it started from:",
        "the runs column lists each run's env steps, first run first, and the code revisions of a run",
        "resumed in stretches (`meta.json`'s `stretches`: where each began, by which code).", "", *v1,
        "| model | task | seed | env steps (all runs) | runs | wall time | env steps at best (last run) | "
        "best check | code |",
        "|---|---|---:|---:|---|---:|---:|---:|---|", *rows, "", "Commands:", "",
        *[f"    {c}" for c in commands], ""])
    path = out_dir / "README.md"
    path.write_text(text)
    return path


def _shown(path: Path) -> str:
    """A path as the README shows it: relative to the repository when inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _parse_overrides(extra: list[str]) -> dict:
    if len(extra) % 2:
        raise ValueError(f"training options come in '--key value' pairs, got {extra}")
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    out = {}
    for k, v in zip(extra[::2], extra[1::2]):
        name = k.lstrip("-").replace("-", "_")
        if not k.startswith("--") or name not in fields or name in ("task", "run_dir", "net"):
            raise ValueError(f"unknown training option {k!r}; accepted: "
                             f"{sorted('--' + n.replace('_', '-') for n in fields if n not in ('task', 'run_dir', 'net'))}")
        default = fields[name].default
        out[name] = (v.lower() in ("1", "true", "yes")) if isinstance(default, bool) else (
            type(default)(v) if default is not None else (int(v) if name == "max_episode_steps" else v))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--regions", default=",".join(str(r.index) for r in fp.REGIONS))
    p.add_argument("--run-root", default="runs/regions")
    p.add_argument("--parallel", type=int, default=1, help="local training processes at a time")
    p.add_argument("--warm-start", type=int, default=None, help="train this region first, start the others from it")
    p.add_argument("--fine-tune-shipped", action="store_true",
                   help="start every region from its shipped model (steps are added to its budget)")
    p.add_argument("--ray-address", default=None, help="run the jobs on Ray: local, auto, or ray://host:port")
    p.add_argument("--ship", action="store_true", help="afterwards copy the best models into the package")
    p.add_argument("--ship-only", action="store_true", help="only copy the finished runs' best models")
    p.add_argument("--models-dir", default=None, help=f"where to ship (default {MODELS_DIR}): e.g. "
                   "shipped/models/lstm_ppo_corrected for the corrected recipe's agent")
    args, extra = p.parse_known_args(argv)
    try:
        regions = [int(r) for r in args.regions.split(",")]
        bad = [r for r in regions if r not in fp.REGION_BY_INDEX]
        if bad:
            raise ValueError(f"unknown regions {bad}; accepted: {sorted(fp.REGION_BY_INDEX)}")
        if args.parallel < 1:
            raise ValueError(f"--parallel must be at least 1, got {args.parallel}")
        root = Path(args.run_root)
        if not args.ship_only:
            train_regions(regions, root, _parse_overrides(extra), args.parallel, args.warm_start, args.ray_address,
                          args.fine_tune_shipped)
        if args.ship or args.ship_only:
            models = Path(args.models_dir) if args.models_dir else MODELS_DIR
            for r in regions:
                meta = export_model(root / f"region{r}", f"region{r}", task_id_for_region(r), models)
                print(f"shipped region {r}: best check {_check_cell(meta)} at "
                      f"{meta['env_steps_at_best']} env steps", flush=True)
            print(f"wrote {write_models_readme(models)}")
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"train_regions: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
