"""The five FactoryNav tasks, registered with ManiSkill (and so with gymnasium).

Each task is the one `FactoryNavEnv` with a `TaskSpec`: the four regions of the paper and the whole
factory. Adding a region to the factory plan and a line to `TASKS` adds a task.
"""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from factorynav.tasks import factory_plan as fp
from factorynav.tasks.episodes import FULL_TASK_ID, task_id_for_region
from factorynav.tasks.nav_env import FactoryNavEnv, TaskSpec

REGION_MAX_STEPS = 500  # 50 s at 10 Hz: the longest region episode is ~30 m
FULL_MAX_STEPS = 1500  # the longest full-map episode is ~80 m

TASKS: dict[str, TaskSpec] = {
    **{task_id_for_region(r.index): TaskSpec(task_id_for_region(r.index), r.index, REGION_MAX_STEPS)
       for r in fp.REGIONS},
    FULL_TASK_ID: TaskSpec(FULL_TASK_ID, None, FULL_MAX_STEPS),
}


def _register_all() -> dict[str, type]:
    classes = {}
    for spec in TASKS.values():
        name = spec.task_id.replace("-", "").replace("FactoryNav", "FactoryNav_") + "Env"
        cls = type(name, (FactoryNavEnv,), {"task": spec, "__module__": __name__,
                                            "__doc__": f"{spec.task_id}: " + (
                                                f"navigation inside region {spec.region} ({fp.REGION_BY_INDEX[spec.region].name})"
                                                if spec.region else "navigation across the whole factory")})
        register_env(spec.task_id, max_episode_steps=spec.max_episode_steps)(cls)
        globals()[name] = cls  # importable by name, so vector-env workers can unpickle it
        classes[spec.task_id] = cls
    return classes


TASK_CLASSES = _register_all()
