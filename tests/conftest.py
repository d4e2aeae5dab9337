"""Shared fixtures. Envs are expensive to build (the first one compiles shaders), so tests share
one env per (task, split) for the whole session and reset it as they need."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")

_ENVS: dict = {}


@pytest.fixture(scope="session")
def make_shared_env():
    from factorynav.tasks import make_env

    def get(task_id: str, split: str = "train"):
        key = (task_id, split)
        if key not in _ENVS:
            _ENVS[key] = make_env(task_id, split=split)
        return _ENVS[key]

    yield get
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


@pytest.fixture(scope="session")
def occupancy():
    from factorynav.tasks.occupancy import occupancy_for

    return occupancy_for(0)


@pytest.fixture(scope="session")
def episodes_payload():
    from factorynav.tasks import episodes

    return episodes.load()


@pytest.fixture(scope="session")
def validation_pool_file(tmp_path_factory, episodes_payload):
    """The validation pool as `factorynav validation-pool` writes it, made once (it plans paths from
    all 40 starts: ~25 s)."""
    from factorynav.tasks import episodes

    path = tmp_path_factory.mktemp("pool") / "validation_pool.json"
    episodes.write(episodes.validation_pool(episodes_payload), path)
    return path
