"""The five FactoryNav tasks, registered with ManiSkill (and so with gymnasium).

Each task is the one `FactoryNavEnv` with a `TaskSpec`: the four regions of the paper and the whole
factory. A new region (a `RegionSpec` in the factory plan) becomes a task with one class here.
"""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from factorynav.tasks.episodes import FULL_TASK_ID, task_id_for_region
from factorynav.tasks.nav_env import FactoryNavEnv, TaskSpec

REGION_MAX_STEPS = 500  # 50 s at 10 Hz: the longest region episode is ~30 m
FULL_MAX_STEPS = 1500  # the longest full-map episode is ~80 m


def _region_task(region: int) -> TaskSpec:
    return TaskSpec(task_id_for_region(region), region, REGION_MAX_STEPS)


@register_env(task_id_for_region(1), max_episode_steps=REGION_MAX_STEPS)
class FactoryNavRegion1Env(FactoryNavEnv):
    """FactoryNav-Region1-v0: navigation inside region 1, the production line."""

    task = _region_task(1)


@register_env(task_id_for_region(2), max_episode_steps=REGION_MAX_STEPS)
class FactoryNavRegion2Env(FactoryNavEnv):
    """FactoryNav-Region2-v0: navigation inside region 2, the office."""

    task = _region_task(2)


@register_env(task_id_for_region(3), max_episode_steps=REGION_MAX_STEPS)
class FactoryNavRegion3Env(FactoryNavEnv):
    """FactoryNav-Region3-v0: navigation inside region 3, the outdoor area."""

    task = _region_task(3)


@register_env(task_id_for_region(4), max_episode_steps=REGION_MAX_STEPS)
class FactoryNavRegion4Env(FactoryNavEnv):
    """FactoryNav-Region4-v0: navigation inside region 4, the restaurant."""

    task = _region_task(4)


@register_env(FULL_TASK_ID, max_episode_steps=FULL_MAX_STEPS)
class FactoryNavFullEnv(FactoryNavEnv):
    """FactoryNav-Full-v0: start in one region, the target in another; across the whole factory."""

    task = TaskSpec(FULL_TASK_ID, None, FULL_MAX_STEPS)


TASK_CLASSES: dict[str, type[FactoryNavEnv]] = {cls.task.task_id: cls for cls in (
    FactoryNavRegion1Env, FactoryNavRegion2Env, FactoryNavRegion3Env, FactoryNavRegion4Env, FactoryNavFullEnv)}
TASKS: dict[str, TaskSpec] = {task_id: cls.task for task_id, cls in TASK_CLASSES.items()}
