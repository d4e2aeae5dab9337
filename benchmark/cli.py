"""The `factorynav` command line.

    factorynav tasks                         the registered tasks and their episodes
    factorynav draw --out outputs/           the factory map (Fig. 4) and a first-person RGB-D strip
    factorynav draw-map --out map.png        just the map
    factorynav render-episode --task T ...   just a first-person strip of one episode
    factorynav speed                         env steps/s against the raw-SAPIEN ceiling
    factorynav generate-episodes --check     regenerate the episodes and compare with the shipped file
    factorynav validation-pool               many more validation episodes, for selection near the ceiling
    factorynav agents                        the registered agents (built-in, decorated, plug-ins)
    factorynav evaluate --agent A --task T   evaluate one agent on one task and split (resumable)
    factorynav benchmark --agent A           evaluate on all five tasks and both splits
    factorynav validate FILE...              check results files against the schema, episodes and task
    factorynav verify FILE...                re-run a sample (or --all) of results files' episodes and compare
    factorynav draw-paths FILE               top-down paths of a results file's failed (or chosen) episodes
    factorynav reproduce                     the main job: Table I and every artefact from the shipped models
    factorynav retrain --dry-run             every learned model from scratch (four resumable steps)
    factorynav curves RUN...                 training curves (cf. Fig. 5 and 6) of training runs
    factorynav checks RUN...                 a run's checks: how much of their swing one check's noise explains
    factorynav leaderboard                   rebuild tables, figures, LEADERBOARD.md and the site from results

Every command answers bad input with one line naming what was wrong and what is accepted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from factorynav import shipped


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _task_ids() -> list[str]:
    from factorynav.tasks import task_ids

    return task_ids()


def _check_choice(value: str, accepted: list[str], what: str) -> str:
    if value not in accepted:
        raise CliError(f"unknown {what} {value!r}; accepted: {', '.join(accepted)}")
    return value


def cmd_tasks(args) -> None:
    from factorynav.tasks import TASKS
    from factorynav.tasks import episodes as ep

    payload = ep.load()
    print(f"episodes file {ep.DEFAULT_EPISODES_PATH.name}  version {payload['version']}  "
          f"hash {payload['content_hash'][:12]}")
    for tid, spec in TASKS.items():
        counts = {s: len(payload["tasks"][tid][s]) for s in ep.SPLITS}
        where = f"region {spec.region}" if spec.region else "whole factory"
        print(f"  {tid:24s} {where:14s} max {spec.max_episode_steps:5d} steps   "
              + "  ".join(f"{s}: {n} episodes" for s, n in counts.items()))
    if args.stats:
        _print_split_stats(payload, TASKS)


def _print_split_stats(payload: dict, tasks: dict) -> None:
    """The statistics the episodes file carries (computed when it was generated, covered by its
    hash), one row per task and split: are the splits alike?"""
    from factorynav.tasks import episodes as ep

    print("\nper split (from the file's episode_stats and target_split_stats):")
    print(f"  {'task':24s} {'split':10s} {'episodes':>8s} {'targets':>7s} {'geodesic m mean/median':>22s} "
          f"{'line blocked':>12s} {'target set clearance m':>22s} {'channels crossed 0/1/2/3':>24s}")
    for tid, spec in tasks.items():
        for split in ep.SPLITS:
            st = payload["episode_stats"][tid][split]
            geo = st["geodesic_distance_m"]
            targets = len({e["target_id"] for e in payload["tasks"][tid][split]})
            clear = (f"{payload['target_split_stats'][f'region{spec.region}'][split]['clearance_m']['mean']:.2f}"
                     if spec.region else "-")
            channels = "/".join(str(st["channels_crossed_histogram"][str(n)]) for n in range(4))
            print(f"  {tid:24s} {split:10s} {st['episodes']:8d} {targets:7d} {geo['mean']:16.1f} /{geo['median']:5.1f}"
                  f"{st['straight_line_blocked_fraction']:12.2f} {clear:>22s} {channels:>24s}")


def cmd_draw_map(args) -> None:
    from factorynav.tasks.map_render import save_map

    print(save_map(args.out))


def cmd_render_episode(args) -> None:
    from factorynav.tasks import episodes as ep
    from factorynav.tasks.map_render import save_episode_strip

    _check_choice(args.task, _task_ids(), "task")
    _check_choice(args.split, list(ep.SPLITS), "split")
    n = len(ep.episodes_for(args.task, args.split))
    if not 0 <= args.episode < n:
        raise CliError(f"--episode {args.episode} out of range; {args.task}/{args.split} has episodes 0..{n - 1}")
    print(save_episode_strip(args.task, args.split, args.out, episode_index=args.episode, frames=args.frames,
                             policy=_oracle_policy()))


def _oracle_policy():
    """The privileged oracle as a `policy(obs, env)`: for pictures of a sensible drive."""
    from factorynav.benchmark.agents import build_agent
    from factorynav.benchmark.evaluate import privileged_state

    oracle = build_agent("oracle")
    return lambda obs, env: oracle.act(obs, privileged_state(env.unwrapped))


def cmd_draw(args) -> None:
    out = Path(args.out)
    args_map = argparse.Namespace(out=out / "factory_map.png")
    cmd_draw_map(args_map)
    args_ep = argparse.Namespace(task=args.task, split="train", episode=0, frames=8,
                                 out=out / "first_person_rgbd.png")
    cmd_render_episode(args_ep)


def cmd_speed(args) -> None:
    from factorynav.benchmark.speed import measure

    _check_choice(args.task, _task_ids(), "task")
    if args.steps < 100:
        raise CliError(f"--steps must be at least 100, got {args.steps}")
    if args.vector_envs < 1:
        raise CliError(f"--vector-envs must be at least 1, got {args.vector_envs}")
    from factorynav.tasks.observations import OBS_MODES

    for mode in args.obs_modes:
        _check_choice(mode, OBS_MODES, "--obs-modes entry")
    report = measure(args.task, steps=args.steps, vector_envs=args.vector_envs, obs_modes=tuple(args.obs_modes))
    print(report.to_markdown())


def cmd_generate_episodes(args) -> None:
    from factorynav.tasks import episodes as ep

    payload = ep.generate()
    if args.check:
        shipped = ep.load()
        same = shipped["content_hash"] == payload["content_hash"]
        print(f"regenerated hash {payload['content_hash'][:12]}, shipped {shipped['content_hash'][:12]}: "
              + ("identical" if same else "DIFFERENT"))
        if not same:
            raise CliError("regenerated episodes differ from the shipped file")
        return
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    print(ep.write(payload, Path(args.out)))
    print(json.dumps(payload["episode_stats"], indent=1))


def cmd_validation_pool(args) -> None:
    from factorynav.tasks import episodes as ep

    if args.full_map_episodes < 1:
        raise CliError(f"--full-map-episodes must be at least 1, got {args.full_map_episodes}")
    payload = ep.validation_pool(ep.load(), full_map_episodes=args.full_map_episodes, seed=args.seed)
    out = Path(args.out)
    _writable_file(out, "--out")
    out.parent.mkdir(parents=True, exist_ok=True)
    ep.write(payload, out)
    counts = ", ".join(f"{t} {len(v['validation'])}" for t, v in payload["tasks"].items())
    print(f"{out} (content hash {payload['content_hash'][:12]}): {counts} validation episodes")


def _parse_kwargs(text: str | None) -> dict:
    if not text:
        return {}
    try:
        kw = json.loads(text)
    except json.JSONDecodeError as e:
        raise CliError(f"--agent-kwargs must be a JSON object, e.g. '{{\"seed\": 3}}': {e}") from None
    if not isinstance(kw, dict):
        raise CliError(f"--agent-kwargs must be a JSON object, got {type(kw).__name__}")
    return kw


def _parse_int_list(text: str | None, what: str) -> list[int]:
    if not text:
        return []
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CliError(f"{what} takes comma-separated episode indices, e.g. 0,5,9; got {text!r}") from None


def cmd_agents(args) -> None:
    from factorynav.benchmark.agents import list_agents, resolve_agent

    entries = list_agents()
    width = max([24] + [len(e.name) for e in entries])
    for e in entries:
        try:
            cls = resolve_agent(e.name)
            flags = " (privileged)" if cls.privileged else " (localized)" if cls.localized else ""
            doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
            print(f"  {e.name:{width}s} v{cls.version:6s} {e.source:22s}{flags} {doc}")
        except Exception as err:  # a broken plug-in is listed with its error, not hidden
            print(f"  {e.name:{width}s} {'':7s} {e.source:22s} cannot be loaded: {err}")


def _writable_dir(d: Path, flag: str, target: Path | None = None) -> None:
    """One line, before any work, for an output folder that cannot be made or written."""
    shown = target or d
    anc = d
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise CliError(f"{flag} {shown}: {anc} is a file, not a folder")
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=d):
            pass
    except OSError as e:
        raise CliError(f"{flag} {shown}: cannot write in {d}: {e.strerror or e}") from None


def _writable_file(path: Path, flag: str) -> None:
    if path.is_dir():
        raise CliError(f"{flag} {path} is a folder; give a file path, e.g. {path / 'results.jsonl'}")
    _writable_dir(path.parent, flag, target=path)
    if path.exists() and not os.access(path, os.W_OK):
        raise CliError(f"{flag} {path}: the file is not writable")


def _time_limit(value: float | None) -> float | None:
    if value is None or value == 0:
        return None
    if not value > 0:
        raise CliError(f"--episode-time-limit must be positive seconds (0: no limit), got {value}")
    return float(value)


def _eval_config(args, task: str, split: str, out: str | None):
    from factorynav.benchmark.evaluate import EvalConfig

    from functools import partial

    from factorynav.leaderboard.video import EpisodeVideo
    from factorynav.leaderboard.wandb_log import log_evaluation

    reporters = ()
    if args.wandb_mode != "disabled":
        reporters = (partial(log_evaluation, project=args.wandb_project, entity=args.wandb_entity,
                             mode=args.wandb_mode, directory=args.wandb_dir),)
    return EvalConfig(agent=args.agent, task=task, split=split, episodes=args.episodes, seed=args.seed,
                      episode_time_limit_s=_time_limit(args.episode_time_limit),
                      workers=args.workers, ray_address=args.ray_address, out=out, agent_kwargs=_parse_kwargs(args.agent_kwargs),
                      video_episodes=_parse_int_list(getattr(args, "video", None), "--video"),
                      video_dir=getattr(args, "video_dir", None), video_recorder=EpisodeVideo, reporters=reporters,
                      progress=not args.no_progress)


def cmd_evaluate(args) -> None:
    from factorynav.benchmark.evaluate import evaluate, format_summary
    from factorynav.tasks import episodes as ep

    _check_choice(args.task, _task_ids(), "task")
    _check_choice(args.split, list(ep.SPLITS), "split")
    cfg = _eval_config(args, args.task, args.split, args.out)
    if args.episodes_file:  # checked before any worker starts; episodes_for names what the file lacks
        ep.episodes_for(args.task, args.split, args.episodes_file)
        cfg.episodes_file = args.episodes_file
    _writable_file(cfg.results_path(), "--out")
    summary = evaluate(cfg)
    print(f"{args.agent} on {args.task}/{args.split}: {format_summary(summary)}")
    print(f"results: {cfg.results_path()}")
    _fail_on_agent_errors(args, [summary])


def _fail_on_agent_errors(args, summaries) -> None:
    """A CI job must see a run whose agent raised: non-zero exit unless --allow-errors."""
    errors = sum(s["errors"] for s in summaries)
    if errors and not args.allow_errors:
        raise CliError(f"{errors} episode(s) ended with an agent error (see the results file's `error` fields); "
                       "pass --allow-errors to exit 0 anyway")


def cmd_benchmark(args) -> None:
    from factorynav.benchmark.evaluate import evaluate, format_summary
    from factorynav.tasks import episodes as ep

    tasks = _task_ids() if args.tasks == "all" else args.tasks.split(",")
    splits = (list(ep.SCORED_SPLITS) if args.splits == "both" else list(ep.SPLITS) if args.splits == "all"
              else args.splits.split(","))
    for t in tasks:
        _check_choice(t, _task_ids(), "task")
    for s in splits:
        _check_choice(s, list(ep.SPLITS), "split")
    _writable_dir(Path(args.results_dir), "--results-dir")
    summaries = []
    for split in splits:
        for task in tasks:
            name = args.agent.replace(":", "_").replace("/", "_")
            out = Path(args.results_dir) / name / f"{task}-{split}-seed{args.seed}.jsonl"
            summary = evaluate(_eval_config(args, task, split, str(out)))
            summaries.append(summary)
            print(f"{task:24s} {split:8s} {format_summary(summary)}", flush=True)
    _fail_on_agent_errors(args, summaries)


def cmd_validate(args) -> None:
    from factorynav.benchmark.results import ResultsError, validate_file

    bad = 0
    for path in args.files:
        try:
            run = validate_file(path, require_complete=args.complete)
            what = (f"({run.header['agent']['name']}, {run.header['task']}/{run.header['split']}, "
                    f"{len(run.records)} episodes)")
            if run.torn_tail:  # only without --complete, which rejects it
                print(f"partial  {path}  {what}; its last line is cut off ({run.torn_tail} bytes without a newline): "
                      "an interrupted run, not a leaderboard entry until resumed")
            else:
                print(f"ok       {path}  {what}")
        except ResultsError as e:
            bad += 1
            print(f"rejected {e}", file=sys.stderr)
    if bad:
        raise CliError(f"{bad} of {len(args.files)} results files rejected")


def cmd_verify(args) -> None:
    from factorynav.benchmark.results import ResultsError
    from factorynav.leaderboard.verify import VerifyError, verification_of, verify_file, write_record

    if not args.all and args.episodes < 1:
        raise CliError(f"--episodes must be at least 1, got {args.episodes}")

    def show(check):
        print(f"  {'ok' if check.ok else 'MISMATCH':9s} {check.episode_id} (episode {check.episode_index})"
              + ("" if check.ok else ": " + "; ".join(check.diffs)), flush=True)

    failed = []
    for path in args.files:
        done = verification_of(path) if args.skip_verified else None
        if done and (not args.all or len(done["episodes_verified"]) == done["episodes_in_file"]):
            print(f"skipped {path}: its verification record covers {len(done['episodes_verified'])} of "
                  f"{done['episodes_in_file']} episodes of these bytes", flush=True)
            continue
        print(f"verifying {path}: re-running "
              + ("every episode" if args.all else f"a sample of {args.episodes} episodes (sample seed {args.seed})"),
              flush=True)
        try:
            report = verify_file(path, episodes=None if args.all else args.episodes, seed=args.seed,
                                 time_limit_s=_time_limit(args.episode_time_limit), on_episode=show)
        except (VerifyError, ResultsError, OSError) as e:
            print(f"cannot verify {path}: {e}", file=sys.stderr, flush=True)
            failed.append(path)
            continue
        n, bad = len(report.checks), len(report.mismatches)
        if bad:
            print(f"{bad} of {n} re-run episodes differ from {path}: not verified", file=sys.stderr, flush=True)
            if report.platform_differences:
                print("  the file was made on another platform (" + "; ".join(report.platform_differences)
                      + "): exact re-runs are expected on the same one, and long episodes can drift apart "
                      "on another CPU model", file=sys.stderr, flush=True)
            failed.append(path)
            continue
        print(f"verified: {n} of {report.episodes_in_file} episodes re-run by {report.agent} on "
              f"{report.task}/{report.split} match the file", flush=True)
        if args.record:  # written per file, so an interrupted run over many files keeps what it finished
            print(f"verification record: {write_record(report)} (the leaderboard marks this run verified)", flush=True)
    if failed:
        which = failed[0] if len(args.files) == 1 else ", ".join(failed)
        raise CliError(f"{len(failed)} of {len(args.files)} results files not verified: {which}")


def cmd_draw_paths(args) -> None:
    from factorynav.benchmark.results import ResultsError
    from factorynav.leaderboard import paths

    if args.columns < 1:
        raise CliError(f"--columns must be at least 1, got {args.columns}")
    episodes = _parse_int_list(args.episodes, "--episodes") if args.episodes else None
    _writable_file(Path(args.out), "--out")
    try:
        header, driven, failed = paths.drive(args.file, episodes)
    except (ResultsError, OSError) as e:
        raise CliError(f"cannot draw {args.file}: {e}") from None
    if episodes is None:
        print(f"{len(driven)} of the file's {failed} failed episodes" + (" (one picture holds at most "
              f"{paths.MAX_PANELS}; --episodes picks others)" if failed > len(driven) else ""), flush=True)
    for d in driven:
        print(f"  {d.episode['episode_id']} -> {d.episode['target_id']}: {paths.outcome(d.record)}, "
              f"{d.record['steps']} steps" + (f"  RE-RUN DIFFERS: {'; '.join(d.diffs)}" if d.diffs else ""), flush=True)
    print(paths.draw(header, driven, args.out, columns=args.columns))
    differ = [d.episode["episode_id"] for d in driven if d.diffs]
    if differ:
        raise CliError(f"{len(differ)} of {len(driven)} re-run episodes differ from the file ({', '.join(differ)}): "
                       f"their panels are marked; `factorynav verify {args.file} --all` says more")


SHIPPED_VIDEOS = shipped.LEADERBOARD / "videos"


def cmd_leaderboard(args) -> None:
    from factorynav.leaderboard import tables

    files = sorted(Path(args.results_dir).rglob("*.jsonl"))
    if not files:
        raise CliError(f"no results files (*.jsonl) under {args.results_dir}")
    built = tables.build(files, args.out)
    for r in built["rejected"]:
        print(f"rejected: {r}", file=sys.stderr)
    from factorynav.leaderboard.site import build_site

    videos = sorted(SHIPPED_VIDEOS.glob("*.mp4")) if args.videos is None else [Path(v) for v in args.videos]
    for v in videos:
        if v.suffix != ".mp4" or not v.is_file():
            raise CliError(f"--videos: {v} is not an .mp4 file")
    figs = Path(args.out) / "figures"
    index = build_site(built, Path(args.out) / "site", videos=videos, figures={
        "Success, held-out targets": figs / "success_heldout.png", "Success, training targets": figs / "success_train.png",
        "A route across the factory (cf. the paper's Fig. 7)": figs / "route_full_map.png",
        "Training curves (cf. Fig. 5)": figs / "training_success.png"})
    print(f"{len(built['headers'])} runs -> {Path(args.out) / 'LEADERBOARD.md'}, {len(built['written']) - 1} "
          f"tables/figures and the site {index}")
    if args.wandb_mode != "disabled":
        from factorynav.leaderboard.wandb_log import log_comparison

        named = {f"{m}_{s}": tables.table(built["runs"], m, s) for s in tables.SPLITS for m in tables.TABLE_METRICS}
        figs = {f"success_{s}": str(Path(args.out) / "figures" / f"success_{s}.png") for s in tables.SPLITS}
        run_id = log_comparison(named, figs, project=args.wandb_project, entity=args.wandb_entity,
                                mode=args.wandb_mode, directory=args.wandb_dir)
        print(f"wandb comparison run {run_id} ({args.wandb_mode})")


def cmd_reproduce(args) -> None:
    from factorynav.leaderboard.reproduce import ReproduceConfig, reproduce

    if args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    splits = ("heldout",) if args.splits == "heldout" else ("heldout", "train")
    report = reproduce(ReproduceConfig(out=args.out, quick=args.quick, ablations=args.ablations, splits=splits,
                                       workers=args.workers, seed=args.seed,
                                       ray_address=args.ray_address, wandb_mode=args.wandb_mode,
                                       wandb_project=args.wandb_project, wandb_entity=args.wandb_entity,
                                       progress=not args.no_progress))
    print((Path(args.out) / "tables" / "success_rate_heldout.md").read_text())
    print(f"reproduced in {report['wall_s']:.0f} s; {len(report['artefacts'])} artefacts under {args.out} "
          f"(list in {Path(args.out) / 'reproduce.json'})")


def cmd_retrain(args) -> None:
    from factorynav.baselines.retrain import retrain

    try:
        wall = retrain(args.run_root, args.parallel, args.region_env_steps, args.dry_run)
    except (ValueError, RuntimeError) as e:
        raise CliError(str(e)) from None
    if wall:
        print(f"retrained in {sum(wall.values()) / 60:.0f} min: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in wall.items()))


def cmd_curves(args) -> None:
    from factorynav.leaderboard.figures import read_training_log, training_curves

    logs = {label: read_training_log(Path(d)) for label, d in zip(run_labels(args.runs), args.runs)}
    for p in training_curves(logs, Path(args.out)):
        print(p)


def cmd_checks(args) -> None:
    from factorynav.leaderboard.training_checks import check_noise_table

    print(check_noise_table(args.runs, after=args.after, episodes=args.episodes), end="")


def run_labels(runs: list[str]) -> list[str]:
    """Curve labels for run folders: the folder name, with as many parent folders as it takes to
    tell runs apart (runs/ppo/region1 and shipped/models/lstm_ppo/region1 must not share a curve)."""
    parts = [Path(r).resolve().parts for r in runs]
    for depth in range(1, max(len(p) for p in parts) + 1):
        labels = ["/".join(p[-depth:]) for p in parts]
        if len(set(labels)) == len(labels):
            return labels
    raise CliError(f"the same run folder is given twice: {runs}")


def _add_eval_args(s) -> None:
    s.add_argument("--agent", required=True, help="a registered agent name or module:Class")
    s.add_argument("--agent-kwargs", default=None, help="JSON object passed to the agent's constructor")
    s.add_argument("--episodes", type=int, default=None, help="only the first N episodes")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--workers", type=int, default=1, help="worker processes, each with its own env")
    s.add_argument("--ray-address", default=None,
                   help="shard the episodes over Ray actors instead: local, auto, or ray://host:port")
    s.add_argument("--no-progress", action="store_true")
    s.add_argument("--allow-errors", action="store_true",
                   help="exit 0 even when episodes ended with an agent error (default: exit 2)")
    _add_time_limit_arg(s)
    _add_wandb_args(s)


def _add_time_limit_arg(s) -> None:
    s.add_argument("--episode-time-limit", type=float, default=600.0, metavar="SECONDS",
                   help="wall-clock limit per episode; past it the episode fails with the error recorded "
                        "(default 600; 0: no limit)")


def _add_wandb_args(s) -> None:
    s.add_argument("--wandb-mode", default="offline", help="offline (default), online or disabled")
    s.add_argument("--wandb-project", default="factorynav")
    s.add_argument("--wandb-entity", default=None)
    s.add_argument("--wandb-dir", default=None, help="where wandb writes (default: ./wandb)")


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("factorynav")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="factorynav", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", action="version", version=f"factorynav {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("tasks", help="list the registered tasks and their episodes")
    s.add_argument("--stats", action="store_true", help="also each split's episode statistics (lengths, blocked "
                   "straight lines, target clearance, channels crossed)")
    s.set_defaults(func=cmd_tasks)

    s = sub.add_parser("draw", help="the main picture job: factory map + a first-person RGB-D strip")
    s.add_argument("--out", default="outputs", help="output folder (default: outputs)")
    s.add_argument("--task", default="FactoryNav-Region1-v0")
    s.set_defaults(func=cmd_draw)

    s = sub.add_parser("draw-map", help="draw the top-down factory map as PNG (cf. paper Fig. 4)")
    s.add_argument("--out", default="outputs/factory_map.png")
    s.set_defaults(func=cmd_draw_map)

    s = sub.add_parser("render-episode", help="first-person RGB and depth frames of one episode as PNG")
    s.add_argument("--task", required=True)
    s.add_argument("--split", default="train")
    s.add_argument("--episode", type=int, default=0, help="episode index in the task's split")
    s.add_argument("--frames", type=int, default=8)
    s.add_argument("--out", default="outputs/first_person_rgbd.png")
    s.set_defaults(func=cmd_render_episode)

    s = sub.add_parser("speed", help="env steps/s (1 env, N envs) against the raw-SAPIEN ceiling")
    s.add_argument("--task", default="FactoryNav-Region1-v0")
    s.add_argument("--steps", type=int, default=2000)
    s.add_argument("--vector-envs", type=int, default=2)
    s.add_argument("--obs-modes", nargs="*", default=["rgb+depth", "state"],
                   help="also time the ManiSkill env in these obs modes (none: skip)")
    s.set_defaults(func=cmd_speed)

    s = sub.add_parser("generate-episodes", help="(maintainers) regenerate the episodes file")
    s.add_argument("--out", default=None, help="where to write (default: outputs/episodes_v<N>.json; "
                   "maintainers replace the shipped file with --out tasks/data/episodes_v<N>.json)")
    s.add_argument("--check", action="store_true", help="only check that generation reproduces the shipped file")
    s.set_defaults(func=cmd_generate_episodes)

    s = sub.add_parser("validation-pool", help="a derived file of validation episodes, every (start, validation "
                       "target) pair of each region: selection near the ceiling, with `evaluate --episodes-file`")
    s.add_argument("--out", default="outputs/validation_pool_v2.json")
    s.add_argument("--full-map-episodes", type=int, default=400, help="sampled full-map pairs (default 400, `VALIDATION_POOL_FULL_MAP`)")
    s.add_argument("--seed", type=int, default=0, help="the full-map sample's seed")
    s.set_defaults(func=cmd_validation_pool)

    s = sub.add_parser("agents", help="list the registered agents")
    s.set_defaults(func=cmd_agents)

    s = sub.add_parser("evaluate", help="evaluate an agent on one task and split")
    s.add_argument("--task", required=True)
    s.add_argument("--split", default="heldout")
    s.add_argument("--out", default=None, help="results file (.jsonl); an existing one is resumed")
    s.add_argument("--video", default=None, help="episode indices to record as MP4, e.g. 0,5")
    s.add_argument("--video-dir", default=None)
    s.add_argument("--episodes-file", default=None,
                   help="a derived episodes file (e.g. from `factorynav validation-pool`) instead of the shipped one")
    _add_eval_args(s)
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("benchmark", help="evaluate an agent on every task and split into a results folder")
    s.add_argument("--tasks", default="all", help="comma-separated task ids, or all")
    s.add_argument("--splits", default="both", help="train, validation, heldout, a comma list, both (train and heldout: the scored splits) or all")
    s.add_argument("--results-dir", default="outputs/results", help="where results files go (default: outputs/results; the shipped ones are in shipped/results)")
    _add_eval_args(s)
    s.set_defaults(func=cmd_benchmark)

    s = sub.add_parser("validate", help="check results files")
    s.add_argument("files", nargs="+")
    s.add_argument("--complete", action="store_true", help="also require every episode of the split")
    s.set_defaults(func=cmd_validate)

    s = sub.add_parser("verify", help="re-run the agent of a results file on a sample of its episodes and compare")
    s.add_argument("files", nargs="+", metavar="FILE")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--episodes", type=int, default=10, help="how many of the file's episodes (default 10)")
    g.add_argument("--all", action="store_true", help="every episode in the file")
    s.add_argument("--seed", type=int, default=0, help="seed of the sample (the evaluation seed is the file's own)")
    s.add_argument("--record", action="store_true",
                   help="on success, write FILE's verification record beside it (<name>.verified.json)")
    s.add_argument("--skip-verified", action="store_true",
                   help="skip files whose verification record already covers these bytes (with --all: every "
                        "episode), so a long run over many files resumes where it stopped")
    _add_time_limit_arg(s)
    s.set_defaults(func=cmd_verify)

    s = sub.add_parser("draw-paths", help="top-down paths of a results file's failed (or chosen) episodes, re-run "
                                          "with the agent and weights of its header")
    s.add_argument("file", metavar="FILE")
    s.add_argument("--episodes", default=None, help="episode indices to draw, e.g. 3,17 (default: the failed ones)")
    s.add_argument("--columns", type=int, default=4)
    s.add_argument("--out", default="outputs/paths.png")
    s.set_defaults(func=cmd_draw_paths)

    s = sub.add_parser("reproduce", help="evaluate the shipped models on every task and split: Table I, figures, wandb")
    s.add_argument("--out", default="outputs/reproduce")
    s.add_argument("--quick", action="store_true", help="only the first episodes of each cell (CI)")
    s.add_argument("--ablations", action="store_true",
                   help="also re-evaluate the other recipes' rows (the paper-faithful lstm_ppo), the other "
                        "distributed agents and the global model; without it their shipped results files stand in "
                        "the tables")
    s.add_argument("--splits", choices=["heldout", "both"], default="heldout",
                   help="re-evaluate the held-out split (Table I; default) or both scored splits (twice the time); "
                        "cells not re-evaluated come from the shipped results files")
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--ray-address", default=None, help="shard the episodes over Ray: local, auto, or ray://host:port")
    s.add_argument("--no-progress", action="store_true")
    _add_wandb_args(s)
    s.set_defaults(func=cmd_reproduce)

    s = sub.add_parser("retrain", help="retrain every shipped learned model from scratch (hours; overwrites them)")
    s.add_argument("--run-root", default="runs")
    s.add_argument("--parallel", type=int, default=4, help="region runs side by side")
    s.add_argument("--region-env-steps", type=int, default=350_000)
    s.add_argument("--dry-run", action="store_true", help="only print the commands")
    s.set_defaults(func=cmd_retrain)

    s = sub.add_parser("curves", help="training curves (cf. paper Fig. 5 and 6) of training runs or shipped models")
    s.add_argument("runs", nargs="+", help="run folders (with last.pt) or shipped model folders (with meta.json)")
    s.add_argument("--out", default="outputs/curves")
    s.set_defaults(func=cmd_curves)

    s = sub.add_parser("checks", help="a run's training-time checks: their spread beside the binomial spread of one check")
    s.add_argument("runs", nargs="+", help="folders with a log.jsonl: training runs, campaign records, shipped models")
    s.add_argument("--after", type=int, default=0, help="only the checks made after this many env steps")
    s.add_argument("--episodes", type=int, default=None,
                   help="episodes per check (default: from the folder's config.json or meta.json)")
    s.set_defaults(func=cmd_checks)

    s = sub.add_parser("leaderboard", help="rebuild the leaderboard page, tables, figures and site from results files")
    s.add_argument("--results-dir", default=str(shipped.RESULTS))
    s.add_argument("--out", default="outputs/leaderboard",
                   help="default outputs/leaderboard; maintainers regenerate the shipped page with --out shipped/leaderboard")
    s.add_argument("--videos", nargs="*", default=None, metavar="MP4",
                   help="episode videos to embed in the site (default: shipped/leaderboard/videos/*.mp4 when there are any; "
                        "make them with `factorynav evaluate --video 0,1 --video-dir DIR`)")
    _add_wandb_args(s)
    s.set_defaults(func=cmd_leaderboard)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "out", "") is None and args.command == "generate-episodes":
        from factorynav.tasks.episodes import DEFAULT_EPISODES_PATH

        args.out = str(Path("outputs") / DEFAULT_EPISODES_PATH.name)
    from factorynav.tasks.episodes import EpisodeFileError

    if getattr(args, "wandb_mode", "offline") not in ("offline", "online", "disabled"):
        print(f"factorynav {args.command}: error: unknown --wandb-mode {args.wandb_mode!r}; "
              "accepted: offline, online, disabled", file=sys.stderr)
        return 2
    from factorynav.benchmark.evaluate import EvaluationError

    try:
        args.func(args)
    except (CliError, EpisodeFileError, ValueError, KeyError, OSError, EvaluationError) as e:
        print(f"factorynav {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    return 0


def _one_line(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:  # the system's own: "[Errno 30] ..." -> "Read-only file system: PATH"
        return f"{e.strerror}: {e.filename}" if e.filename else e.strerror
    msg = str(e.args[0]) if e.args else str(e)
    if isinstance(e, KeyError) and " " not in msg:
        msg = f"missing key {msg!r}"
    return msg.strip().splitlines()[0] if msg.strip() else type(e).__name__


if __name__ == "__main__":
    sys.exit(main())
