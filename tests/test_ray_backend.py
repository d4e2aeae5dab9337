"""The Ray path, on a local Ray instance started by the test: evaluation shards and training jobs."""

from __future__ import annotations

import json

import pytest

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():
    from factorynav.benchmark.ray_backend import session

    with session("local", num_cpus=2) as r:
        yield r


def _strip(records):
    return sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in records), key=lambda r: r["episode_index"])


def test_evaluation_shards_over_ray_match_local_workers(local_ray, tmp_path):
    from factorynav.benchmark.evaluate import EvalConfig, evaluate
    from factorynav.benchmark.results import read_run

    common = dict(agent="random", task="FactoryNav-Region3-v0", split="heldout", episodes=3, seed=5, progress=False)
    evaluate(EvalConfig(workers=1, out=str(tmp_path / "local.jsonl"), **common))
    evaluate(EvalConfig(workers=2, ray_address="local", out=str(tmp_path / "ray.jsonl"), **common))
    local, sharded = read_run(tmp_path / "local.jsonl").records, read_run(tmp_path / "ray.jsonl").records
    assert len(sharded) == 3 and _strip(sharded) == _strip(local)


def test_training_jobs_run_on_ray(local_ray, tmp_path):
    from factorynav.baselines.lstm_ppo.train_regions import region_config, train_jobs

    cfg = region_config(4, tmp_path, dict(num_envs=1, num_steps=16, seq_len=8, num_minibatches=1, update_epochs=1,
                                          total_env_steps=32, eval_every=1, eval_episodes=1, max_episode_steps=16,
                                          wandb_mode="disabled"))
    (out,) = train_jobs([cfg], "local")
    assert out["update"] >= 2 and out["global_step"] >= 32
    log = [json.loads(x) for x in (tmp_path / "region4" / "log.jsonl").read_text().splitlines()]
    assert [r["update"] for r in log] == list(range(1, out["update"] + 1)) and "validation_success" in log[-1]
    assert (tmp_path / "region4" / "best.pt").exists() and (tmp_path / "region4" / "training_episodes.json").exists()
