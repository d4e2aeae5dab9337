"""The `factorynav` command line.

    factorynav tasks                         the registered tasks and their episodes
    factorynav draw --out outputs/           the factory map (Fig. 4) and a first-person RGB-D strip
    factorynav draw-map --out map.png        just the map
    factorynav render-episode --task T ...   just a first-person strip of one episode
    factorynav speed                         env steps/s against the raw-SAPIEN ceiling
    factorynav generate-episodes --check     regenerate the episodes and compare with the shipped file

Every command answers bad input with one line naming what was wrong and what is accepted.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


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
    print(save_episode_strip(args.task, args.split, args.out, episode_index=args.episode, frames=args.frames))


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
    report = measure(args.task, steps=args.steps, vector_envs=args.vector_envs)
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
    print(ep.write(payload, Path(args.out)))
    print(json.dumps(payload["episode_stats"], indent=1))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="factorynav", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("tasks", help="list the registered tasks and their episodes")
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
    s.set_defaults(func=cmd_speed)

    s = sub.add_parser("generate-episodes", help="(maintainers) regenerate the episodes file")
    s.add_argument("--out", default=None, help="where to write (default: the shipped file)")
    s.add_argument("--check", action="store_true", help="only check that generation reproduces the shipped file")
    s.set_defaults(func=cmd_generate_episodes)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "out", "") is None and args.command == "generate-episodes":
        from factorynav.tasks.episodes import DEFAULT_EPISODES_PATH

        args.out = str(DEFAULT_EPISODES_PATH)
    from factorynav.tasks.episodes import EpisodeFileError

    try:
        args.func(args)
    except (CliError, EpisodeFileError, ValueError, KeyError) as e:
        msg = e.args[0] if e.args else str(e)
        print(f"factorynav {args.command}: error: {msg}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
