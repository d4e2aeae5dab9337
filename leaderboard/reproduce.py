"""`factorynav reproduce`: the paper's Table I from the shipped models, in one command.

It evaluates the shipped models on all five tasks and both splits (the local region model
`lstm_ppo` on the four regions, `distributed_lstm_ppo` on the entire factory, and the equal-budget
global model if one ships), then writes, into `--out`:

  results/<agent>/*.jsonl              the new results files (resumable: a rerun continues them)
  LEADERBOARD.md, tables/*.md|csv|tex  Table I (success) beside the paper's row, SPL and collisions,
                                       with the shipped baseline rows (oracle, reactive, random), and
                                       the equal-budget ablation (steps, training time, full-map success)
  figures/success_*.png                bar charts with 95 % intervals
  figures/training_success.png         Fig. 5-like curves, from the shipped training logs
  figures/training_reward.png          Fig. 6-like curves
  figures/route_full_map.png           Fig. 7-like route with the hand-over points
  wandb/                               an offline wandb comparison run (or --wandb-mode online)

`--quick` scores only the first episodes of each cell (for CI); its tables say how many.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from factorynav import shipped
from factorynav.tasks import episodes as ep
from factorynav.tasks import factory_plan as fp

SHIPPED_RESULTS = shipped.RESULTS
SHIPPED_BASELINES = ("oracle", "expert", "reactive", "random")
# Each learned recipe: (results folder of its region agent, the agent, its shipped models' folder).
# A recipe's folder may also hold `global.pt`, its equal-budget ablation: one model for the whole map.
RECIPES = (("lstm_ppo", "lstm_ppo", shipped.models("lstm_ppo")),
           ("lstm_ppo_corrected", "lstm_ppo_corrected", shipped.models("lstm_ppo_corrected")),
           ("lstm_dagger", "lstm_dagger", shipped.models("lstm_dagger")),
           ("lstm_dagger_ppo", "lstm_dagger_ppo", shipped.models("lstm_dagger_ppo")),
           ("lstm_dagger_ensemble", "lstm_dagger_ensemble", shipped.models("lstm_dagger_ensemble")))


@dataclass
class ReproduceConfig:
    out: str = "outputs/reproduce"
    quick: bool = False
    ablations: bool = False  # also re-evaluate the ablation rows (else their shipped results are used)
    # Table I is held-out success: the main job re-evaluates that split; "train" too doubles its time,
    # and without it the training-target tables use the shipped results of the same models
    splits: tuple[str, ...] = ("heldout",)
    workers: int = 2
    seed: int = 0
    ray_address: str | None = None
    wandb_mode: str = "offline"
    wandb_project: str = "factorynav"
    wandb_entity: str | None = None
    progress: bool = True


def shipped_regions(models_dir: Path) -> list[int]:
    """The regions a recipe ships a model for: `region<N>.pt`, or an ensemble's `region<N>/member*.pt`."""
    from factorynav.baselines.lstm_ppo.agent import ensemble_members

    return [r.index for r in fp.REGIONS
            if (models_dir / f"region{r.index}.pt").is_file() or ensemble_members(models_dir / f"region{r.index}")]


def evaluation_plan(ablations: bool = False, recipes=RECIPES) -> list[tuple[str, str, dict, list[str]]]:
    """(results folder, agent, agent kwargs, tasks) for every shipped model to evaluate.

    The headline rows, always: the region models and the distributed agent of the strongest recipe
    whose four region models ship (RECIPES is in order of strength). With `ablations` (they would push the main job past 15 minutes), also every
    other recipe's models (the paper-faithful `lstm_ppo` row among them), the other distributed
    agents and the equal-budget global models; without it those rows come from the shipped results."""
    regional, distributed, global_models = [], [], []
    for folder, agent, models in recipes:
        regions = shipped_regions(models)
        if regions:
            regional.append((folder, agent, {}, [ep.task_id_for_region(r) for r in regions]))
        if len(regions) == len(fp.REGIONS):  # the region classifier is shared by every recipe
            distributed.append((f"distributed_{folder}", f"distributed_{agent}", {}, [ep.FULL_TASK_ID]))
        if (models / "global.pt").is_file():
            global_models.append((f"global_{folder}", agent, {"checkpoint": str(models / "global.pt")}, [ep.FULL_TASK_ID]))
    complete = [row for row in regional if len(row[3]) == len(fp.REGIONS)]
    return (regional + distributed + global_models) if ablations else (complete[-1:] + distributed[-1:])


RECIPE_CAPTION = ("Learned recipes per region: success and cost (env steps/s: a run's env steps over its wall time, "
                  "checks included, on the 2-core machine that trained it; the four lstm_ppo runs shared it side by side)")


def recipe_table(runs: dict) -> tuple[list[str], list[list[str]]]:
    """Recipe x region: held-out success and SPL, and what the models cost (env steps, expert labels,
    wall time), from the shipped models' meta.json and the results."""
    from factorynav.baselines.lstm_ppo.train_regions import cumulative_env_steps, cumulative_wall_s, lineage
    from factorynav.benchmark import metrics

    rows = []
    for _folder, agent, models in RECIPES:
        for r in shipped_regions(models):
            meta_path = models / f"region{r}" / "meta.json"
            meta = json.loads(meta_path.read_text()) if meta_path.is_file() else None
            recs = runs.get((agent, "heldout", ep.task_id_for_region(r)))
            rows.append([agent, f"region {r}",
                         "—" if not recs else f"{100 * metrics.success_rate(recs):.1f} %",
                         "—" if not recs else f"{metrics.spl(recs):.3f}",
                         "—" if not recs else f"{100 * metrics.collision_rate(recs):.1f} %",
                         "—" if meta is None else f"{cumulative_env_steps(meta):,}",
                         "—" if meta is None else f"{sum(m.get('expert_labels_total', 0) for m in lineage(meta)):,}",
                         "—" if meta is None else f"{cumulative_wall_s(meta) / 60:.0f} min",
                         "—" if meta is None or not cumulative_wall_s(meta) else
                         f"{cumulative_env_steps(meta) / cumulative_wall_s(meta):.0f}"])
    # throughput end to end: every env step over the whole wall time, checks and fitting included
    head = ["recipe", "region", "held-out success", "held-out SPL", "collisions", "env steps", "expert labels",
            "training wall time", "env steps/s"]
    return head, rows


def ablation_table(runs: dict, recipes=RECIPES) -> tuple[list[str], list[list[str]]] | None:
    """The equal-budget ablation, per recipe that ships a global model: its distributed agent (four
    region models) against its one global model, with the env steps, expert labels and training
    time each cost, from the models' meta.json and the full-map results; None until one ships."""
    from factorynav.baselines.lstm_ppo.train_regions import cumulative_env_steps, cumulative_wall_s, lineage
    from factorynav.benchmark import metrics

    rows = []
    for _folder, agent, models_dir in recipes:
        metas = {p.parent.name: json.loads(p.read_text()) for p in sorted(models_dir.glob("*/meta.json"))}
        if "global" not in metas:
            continue
        regions = [m for name, m in metas.items() if name.startswith("region")]
        for label, models in ((f"distributed_{agent} ‡", regions), (f"{agent}[checkpoint=global.pt]", [metas["global"]])):
            cells = []
            for split in ("heldout", "train"):
                recs = runs.get((label, split, ep.FULL_TASK_ID))
                cells += ["—", "—"] if not recs else [f"{100 * metrics.success_rate(recs):.1f} %", f"{metrics.spl(recs):.3f}"]
            labels = sum(m.get("expert_labels_total", 0) for model in models for m in lineage(model))
            rows.append([label, str(len(models)), f"{sum(cumulative_env_steps(m) for m in models):,}", f"{labels:,}",
                         f"{sum(cumulative_wall_s(m) for m in models) / 60:.0f} min", *cells])
    head = ["agent", "models", "env steps", "expert labels", "training time (sum over runs)",
            "full map held-out success", "held-out SPL", "training-target success", "training-target SPL"]
    return (head, rows) if rows else None


def route_episode(results_path: Path) -> int:
    """The held-out full-map episode to draw: the first success that crossed the most channels
    (the first episode when nothing succeeded)."""
    from factorynav.benchmark.results import read_run

    eps = ep.episodes_for(ep.FULL_TASK_ID, "heldout")
    records = read_run(results_path).records if results_path.is_file() else []
    wins = [r["episode_index"] for r in records if r["success"]]
    if not wins:
        return 0
    return max(sorted(wins), key=lambda i: len(eps[i]["channels_crossed"]))


def _route_figure(out: Path, seed: int, index: int, agent_name: str) -> Path:
    """Drive the distributed agent through one held-out full-map episode and draw it."""
    from factorynav.benchmark.agents import build_agent
    from factorynav.benchmark.evaluate import localization
    from factorynav.leaderboard.figures import route_picture
    from factorynav.tasks import make_env

    eps = ep.episodes_for(ep.FULL_TASK_ID, "heldout")
    env = make_env(ep.FULL_TASK_ID, split="heldout")
    agent = build_agent(agent_name)
    try:
        obs, info = env.reset(seed=seed + index, options={"episode_index": index})
        agent.reset(seed=seed + index)
        path = [env.unwrapped.robot_pose[0, :2].tolist()]
        while True:
            obs, _, term, trunc, info = env.step(agent.act(obs, localization(env.unwrapped)))
            path.append(env.unwrapped.robot_pose[0, :2].tolist())
            if term or trunc:
                break
    finally:
        env.close()
    outcome = "success" if info["success"] else "collision" if info["collision"] else "timeout"
    return route_picture(path, agent.events, eps[index], out,
                         title=f"{agent_name}, {eps[index]['episode_id']}: {outcome} (cf. paper Fig. 7)")


def reproduce(cfg: ReproduceConfig) -> dict:
    from factorynav.benchmark.evaluate import EvalConfig, evaluate, format_summary
    from factorynav.leaderboard import figures, tables

    out = Path(cfg.out)
    t0 = time.perf_counter()
    timings, new_files = {}, []
    plan = evaluation_plan(cfg.ablations)
    bad = [s for s in cfg.splits if s not in ep.SCORED_SPLITS]
    if bad or not cfg.splits:
        raise ValueError(f"splits must be some of {list(ep.SCORED_SPLITS)}, got {list(cfg.splits)}")
    evaluated = set()
    for folder, agent, kwargs, tasks in plan:
        for split in cfg.splits:
            for task in tasks:
                evaluated.add((folder, f"{task}-{split}-seed{cfg.seed}.jsonl"))
                n = len(ep.episodes_for(task, split))
                path = out / "results" / folder / f"{task}-{split}-seed{cfg.seed}.jsonl"
                t = time.perf_counter()
                summary = evaluate(EvalConfig(agent=agent, task=task, split=split, agent_kwargs=kwargs,
                                              episodes=(2 if task != ep.FULL_TASK_ID else 1) if cfg.quick else n,
                                              seed=cfg.seed, workers=cfg.workers, out=str(path),
                                              progress=cfg.progress, ray_address=cfg.ray_address))
                timings[f"{folder} {task} {split}"] = round(time.perf_counter() - t, 1)
                new_files.append(path)
                print(f"{folder:22s} {task:24s} {split:8s} {format_summary(summary)}", flush=True)
    # cells not re-evaluated here come from the shipped results files
    shipped_files = [p for d in sorted(SHIPPED_RESULTS.iterdir()) if d.is_dir()
                     for p in sorted(d.glob("*.jsonl")) if (d.name, p.name) not in evaluated] if SHIPPED_RESULTS.is_dir() else []
    built = tables.build(shipped_files + new_files, out, require_complete=not cfg.quick)
    # the paper-recipe models' logs (Figs. 5-6), the global ablation's (if it ships) after the four regions
    model_dirs = sorted((p for p in shipped.models("lstm_ppo").iterdir() if p.is_dir()), key=lambda p: (p.name == "global", p.name))
    logs = {d.name: figures.read_training_log(d) for d in model_dirs if (d / "episodes.jsonl").is_file()}
    artefacts = list(built["written"])
    extra = {"recipes": (recipe_table(built["runs"]), RECIPE_CAPTION)}
    ablation = ablation_table(built["runs"])
    if ablation:
        extra["ablation_equal_budget"] = (ablation, "Equal-budget ablation, per recipe: distributed vs one global model")
    for stem, (tab, caption) in extra.items():
        for ext, text in (("md", tables.to_markdown(*tab)), ("csv", tables.to_csv(*tab)),
                          ("tex", tables.to_latex(*tab, caption))):
            path = out / "tables" / f"{stem}.{ext}"
            path.write_text(text)
            artefacts.append(str(path))
    if logs:
        artefacts += [str(p) for p in figures.training_curves(logs, out / "figures")]
    distributed = [(folder, agent) for folder, agent, _kw, tasks in plan if agent.startswith("distributed_")]
    if distributed:  # the route of the strongest distributed agent evaluated here
        folder, agent = distributed[-1]
        picked = route_episode(out / "results" / folder / f"{ep.FULL_TASK_ID}-heldout-seed{cfg.seed}.jsonl")
        artefacts.append(str(_route_figure(out / "figures" / "route_full_map.png", cfg.seed, picked, agent)))
    from factorynav.leaderboard.site import build_site

    figs = out / "figures"
    artefacts.append(str(build_site(built, out / "site", figures={
        "Success, held-out targets": figs / "success_heldout.png", "Success, training targets": figs / "success_train.png",
        "A route across the factory (cf. the paper's Fig. 7)": figs / "route_full_map.png",
        "Training curves (cf. Fig. 5)": figs / "training_success.png",
        "Episode return during training (cf. Fig. 6)": figs / "training_reward.png"})))
    run_id = None
    if cfg.wandb_mode != "disabled":
        from factorynav.leaderboard.wandb_log import log_comparison

        named = {f"{m}_{s}": tables.table(built["runs"], m, s) for s in tables.SPLITS for m in tables.TABLE_METRICS}
        figs = {Path(a).stem: a for a in artefacts if a.endswith(".png")}
        run_id = log_comparison(named, figs, project=cfg.wandb_project, entity=cfg.wandb_entity,
                                mode=cfg.wandb_mode, directory=str(out))
    report = dict(quick=cfg.quick, splits=list(cfg.splits), wall_s=round(time.perf_counter() - t0, 1), evaluation_s=timings,
                  artefacts=artefacts, wandb_run=run_id)
    (out / "reproduce.json").write_text(json.dumps(report, indent=1) + "\n")
    return report
