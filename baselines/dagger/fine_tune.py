"""PPO fine-tuning of the shipped DAgger models with the environment's own reward (eq. 2): the
second half of the teacher–student recipe, shipped as the models of `lstm_dagger_ppo`.

    python -m factorynav.baselines.dagger.fine_tune --regions 1,2,4 --run-root runs/ppo_ft
    python -m factorynav.baselines.dagger.fine_tune --regions 2 --run-root runs/ppo_ft --ship-only

Shipping gates each region on all its validation episodes (`validation_gate`): the fine-tuned model
ships only if it beats its DAgger parent there, and otherwise the parent ships under this recipe's
name, so the recipe has a model for every region and its distributed agent can run.

Each region is one run of `lstm_ppo/train.py` (so it resumes like any PPO run) started from the
shipped DAgger model, which is copied into the run as `parent.pt` with its `parent_meta.json`, so
the exported budget counts the DAgger run's env steps and expert labels too. What makes the switch
from imitation to PPO safe here (`FINE_TUNE`): the DAgger model's critic was never trained, so the
first updates fit the value head alone on frozen features; its log-std was never trained either,
so it is set (e^-1.6 ≈ 0.2 m/s and rad/s); a small learning rate. The policy never sees anything
but the task's observation. `best.pt` is the best validation check (50 episodes), as for PPO.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
from pathlib import Path

import torch

from factorynav import shipped
from factorynav.baselines.lstm_ppo.model import ACTION_DISTRIBUTIONS, NetConfig
from factorynav.tasks import factory_plan as fp
from factorynav.tasks.episodes import task_id_for_region

RECIPE = "lstm_dagger_ppo"
PARENT_RECIPE = "lstm_dagger"
FINE_TUNE = dict(fine_tune_log_std=-1.6, critic_warmup_updates=10, lr=5e-5, total_env_steps=40_000, eval_every=20,
                 eval_episodes=50, patience=6, min_env_steps=40_000, wandb_mode="disabled")


def run_config(region: int, run_root: Path, seed: int | None = None, action_dist: str = "clipped_gaussian",
               **overrides) -> dict:
    """The TrainConfig fields of region `region`'s fine-tuning run; copies its parent in on first use.
    `action_dist` "tanh_gaussian" fine-tunes the parent's network with draws squashed instead of
    clipped (no bias at the action bounds); its std is then in normalised units."""
    if action_dist not in ACTION_DISTRIBUTIONS:  # before anything is copied into a run folder
        raise ValueError(f"action_dist must be one of {list(ACTION_DISTRIBUTIONS)}, got {action_dist!r}")
    from factorynav.baselines.lstm_ppo.train import TrainConfig, load_checkpoint

    run_dir = Path(run_root) / f"region{region}"
    parent = shipped.models(PARENT_RECIPE) / f"region{region}.pt"
    parent_meta = shipped.models(PARENT_RECIPE) / f"region{region}" / "meta.json"
    if not parent.is_file() or not parent_meta.is_file():
        raise FileNotFoundError(f"no shipped DAgger model for region {region} ({parent}); ship it first")
    started_from = run_dir / "parent.pt" if (run_dir / "parent.pt").exists() else parent  # a resumed run keeps its parent
    if action_dist != "clipped_gaussian":
        net = NetConfig(**load_checkpoint(started_from)["config"]["net"])
        overrides["net"] = dataclasses.replace(net, action_dist=action_dist, std_units="normalised")
    cfg = dict(FINE_TUNE, **overrides, task=task_id_for_region(region), seed=region if seed is None else seed,
               init_from=str(run_dir / "parent.pt"), run_dir=str(run_dir))
    TrainConfig(**cfg)  # refuses bad values before anything is copied into a run folder
    run_dir.mkdir(parents=True, exist_ok=True)
    if started_from == parent:
        shutil.copyfile(parent, run_dir / "parent.pt")
        shutil.copyfile(parent_meta, run_dir / "parent_meta.json")
    return cfg


def validation_gate(region: int, run_root: Path, workers: int = 2, episodes: int | None = None,
                    episodes_file: str | Path | None = None) -> dict:
    """The fine-tuned `best.pt` against its DAgger parent on every validation episode of the region.
    The fine-tuned model wins only with a higher success rate, or the same with a higher SPL: at a
    tie the parent stays, since PPO then bought nothing measurable. Each side's results file is kept
    in the run (`validation_<side>.jsonl`), so an interrupted gate resumes and a finished one is free.
    `episodes_file` gates on a derived file's validation episodes instead (`factorynav
    validation-pool`: a parent near 99 % of the split's 100 leaves nothing a fine-tuning can show
    there); the gate's record then names the file's hash."""
    from factorynav.benchmark.evaluate import EvalConfig, evaluate
    from factorynav.tasks import episodes as ep

    task = task_id_for_region(region)
    run_dir = Path(run_root) / f"region{region}"
    source = {}
    if episodes_file is not None:  # a file without this task's validation episodes is refused here, in one line
        n = len(ep.episodes_for(task, "validation", episodes_file))
        source = dict(episodes_file=Path(episodes_file).name, episodes_hash=ep.episodes_hash(episodes_file),
                      episodes_in_file=n)
    scores = {}
    for side, ck in (("parent", run_dir / "parent.pt"), ("fine_tuned", run_dir / "best.pt")):
        if not ck.is_file():
            raise FileNotFoundError(f"{ck} is missing: run the fine-tuning of region {region} first")
        cfg = EvalConfig(agent=PARENT_RECIPE, agent_kwargs={"checkpoint": str(ck)}, task=task, split="validation",
                         episodes=episodes, workers=workers, progress=False,
                         episodes_file=None if episodes_file is None else str(episodes_file),
                         out=str(run_dir / f"validation_{side}{'-' + Path(episodes_file).stem if episodes_file else ''}.jsonl"))
        s = evaluate(cfg)
        scores[side] = dict(success=s["success_rate"], spl=s["spl"], collision=s["collision_rate"], episodes=s["episodes"])
    ft, pa = scores["fine_tuned"], scores["parent"]
    wins = (ft["success"], ft["spl"]) > (pa["success"], pa["spl"])
    return dict(scores, **source, ships="fine_tuned" if wins else "parent")


def ship(region: int, run_root: Path, out_dir: Path | None = None, gate: dict | None = None) -> dict:
    """Ship region `region`'s fine-tuned model, or, when `gate` says its parent won on validation, the
    parent's weights under the fine-tuned name: the recipe's model is the better of the two, and its
    budget counts the fine-tuning steps spent either way."""
    from factorynav.baselines.lstm_ppo.train import _save, load_checkpoint
    from factorynav.baselines.lstm_ppo.train_regions import export_model

    out_dir = Path(out_dir) if out_dir else shipped.models(RECIPE)
    run_dir = Path(run_root) / f"region{region}"
    meta_path = out_dir / f"region{region}" / "meta.json"
    if gate is not None and gate["ships"] == "fine_tuned" and meta_path.is_file() and _same_weights(
            out_dir / f"region{region}.pt", run_dir / "best.pt"):
        # already shipped: only the gate's record is added, so the model's bytes (and the hash its
        # results files carry) stay as they are
        meta = json.loads(meta_path.read_text())
        meta["validation_gate"] = gate
        meta_path.write_text(json.dumps(meta, indent=1) + "\n")
        write_models_readme(out_dir)
        return meta
    meta = export_model(run_dir, f"region{region}", task_id_for_region(region), out_dir)
    if gate is not None:
        meta["validation_gate"] = gate
        if gate["ships"] == "parent":
            parent = load_checkpoint(run_dir / "parent.pt")
            _save(out_dir / f"region{region}.pt",
                  {k: parent[k] for k in ("model", "config", "update", "state", "recipe") if k in parent})
            meta.update(best_update="parent", validation_success_at_best=gate["parent"]["success"])
        (out_dir / f"region{region}" / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    write_models_readme(out_dir)
    return meta


def _same_weights(a: Path, b: Path) -> bool:
    from factorynav.baselines.lstm_ppo.train import load_checkpoint

    if not a.is_file() or not b.is_file():
        return False
    wa, wb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def write_models_readme(out_dir: Path) -> Path:
    """README.md of the fine-tuned models, from their meta.json files (no typed-in numbers)."""
    from factorynav.baselines.lstm_ppo.train_regions import cumulative_env_steps, cumulative_wall_s

    rows, commands = [], []
    for path in sorted(Path(out_dir).glob("*/meta.json")):
        m = json.loads(path.read_text())
        dagger = m.get("parent", {})
        g = m.get("validation_gate")
        on = (f" ({g['parent']['episodes']} ep. of `{g['episodes_file']}`, hash `{g['episodes_hash'][:12]}`)"
              if g and g.get("episodes_file") else "")
        pct = ".1%" if on else ".0%"  # a pool's few hundred episodes resolve a tenth of a point
        gate = (f"{g['parent']['success']:{pct}} / {g['parent']['collision']:{pct}} → "
                f"{g['fine_tuned']['success']:{pct}} / {g['fine_tuned']['collision']:{pct}}{on} | "
                f"{'fine-tuned' if g['ships'] == 'fine_tuned' else 'DAgger parent'}") if g else "— | fine-tuned (ungated)"
        rows.append(f"| {path.parent.name} | {m['task']} | {dagger.get('env_steps_total', 0):,} | "
                    f"{m['env_steps_total']:,} | {cumulative_env_steps(m):,} | {dagger.get('expert_labels_total', 0):,} | "
                    f"{cumulative_wall_s(m) / 60:.0f} min | {m['best_update']} | {gate} | "
                    f"`{(m['code_revision'] or '?')[:12]}` |")
        commands += [dagger.get("command", "?"), m["command"]]
    text = "\n".join([
        "# Shipped DAgger + PPO fine-tuned models", "",
        "Generated by `python -m factorynav.baselines.dagger.fine_tune --ship-only`; do not edit.",
        "Each `region<N>.pt` is the recipe's model of that region: the shipped DAgger model fine-tuned by",
        "PPO with the environment's reward (`fine_tune.py`; the best check of the run, 50 validation",
        "episodes, logged as `validation_success`), *if* it beats its DAgger parent on all 100 validation",
        "episodes (success, then SPL) — or on the validation pool's episodes where the gate column names",
        "that file (`--gate-episodes-file`) — and otherwise the DAgger parent itself (`best update`: parent).",
        "The gate column gives validation success / collisions, parent → fine-tuned. Env steps and wall",
        "time count the fine-tuning run either way. `region<N>/` holds the run's log, episodes and",
        "`meta.json`, whose `parent` is the DAgger run and `validation_gate` the gate's scores.", "",
        "| model | task | DAgger env steps | PPO env steps | env steps (all) | expert labels | wall time | "
        "best update | validation gate (100 ep. unless named) | ships | code |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---|---|", *rows, "", "Commands, in the order they ran:", "",
        *[f"    {c}" for c in commands], ""])
    path = Path(out_dir) / "README.md"
    path.write_text(text)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--regions", default=",".join(str(r.index) for r in fp.REGIONS))
    p.add_argument("--run-root", default="runs/ppo_ft")
    p.add_argument("--ship", action="store_true", help="afterwards copy the best models into shipped/models")
    p.add_argument("--ship-only", action="store_true", help="only gate and ship the finished runs")
    p.add_argument("--gate-only", action="store_true", help="only run the validation gate of the finished runs "
                   "and print it (ships nothing)")
    p.add_argument("--workers", type=int, default=2, help="evaluation processes of the validation gate")
    p.add_argument("--gate-episodes-file", metavar="PATH", help="gate on this derived file's validation episodes "
                   "(`factorynav validation-pool`) instead of the split's 100")
    p.add_argument("--seed", type=int, default=None, help="the runs' seed (default: each region's index, as the shipped runs)")
    p.add_argument("--lr", type=float, default=FINE_TUNE["lr"], help=f"learning rate (default {FINE_TUNE['lr']})")
    p.add_argument("--action-dist", choices=ACTION_DISTRIBUTIONS, default="clipped_gaussian",
                   help="the policy's action distribution while fine-tuning (default clipped_gaussian, as the "
                        "shipped runs; tanh_gaussian squashes the draws instead of clipping them)")
    p.add_argument("--total-env-steps", type=int, default=FINE_TUNE["total_env_steps"],
                   help=f"env steps of each region's run (default {FINE_TUNE['total_env_steps']:,})")
    p.add_argument("--clearance-shaping", type=float, default=0.0, help="weight W of the clearance term of "
                   "the training reward's shaping potential (default 0: off; see lstm_ppo/shaping.py)")
    p.add_argument("--clearance-margin", type=float, default=0.5, help="free space in metres under which the "
                   "clearance term costs (default 0.5)")
    args = p.parse_args(argv)
    if not args.lr > 0:
        p.error(f"--lr must be a positive number, got {args.lr}")
    if not args.total_env_steps > 0:
        p.error(f"--total-env-steps must be a positive whole number, got {args.total_env_steps}")
    # the clearance values are checked by TrainConfig, which says what it accepts
    overrides = dict(lr=args.lr, total_env_steps=args.total_env_steps, min_env_steps=args.total_env_steps,
                     clearance_shaping=args.clearance_shaping, clearance_margin=args.clearance_margin)
    try:
        regions = [int(r) for r in args.regions.split(",")]
        bad = [r for r in regions if r not in fp.REGION_BY_INDEX]
        if bad:
            raise ValueError(f"unknown regions {bad}; accepted: {sorted(fp.REGION_BY_INDEX)}")
        if not (args.ship_only or args.gate_only):
            from factorynav.baselines.lstm_ppo.train import TrainConfig, train

            for r in regions:  # one after another: each run already keeps two env processes busy
                train(TrainConfig(**run_config(r, Path(args.run_root), seed=args.seed, action_dist=args.action_dist, **overrides)))
        if args.ship or args.ship_only or args.gate_only:
            for r in regions:
                gate = validation_gate(r, Path(args.run_root), workers=args.workers, episodes_file=args.gate_episodes_file)
                if args.gate_only:
                    print(f"region {r}: " + ", ".join(
                        f"{side.replace('_', '-')} {gate[side]['success']:.1%} success, SPL {gate[side]['spl']:.3f}, "
                        f"{gate[side]['collision']:.1%} collisions" for side in ("parent", "fine_tuned"))
                          + f" ({gate['parent']['episodes']} episodes) -> the {gate['ships']} model wins", flush=True)
                else:
                    meta = ship(r, Path(args.run_root), gate=gate)
                    print(f"region {r}: validation parent {gate['parent']['success']:.0%}, fine-tuned "
                          f"{gate['fine_tuned']['success']:.0%}: ships the {gate['ships'].replace('_', '-')} model "
                          f"(update {meta['best_update']})", flush=True)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"fine_tune: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
