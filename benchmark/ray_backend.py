"""Scale-out on Ray: evaluation shards and (given by the trainers) jobs, the same work the local processes do.

`address` is what `ray.init` accepts: "local" starts a Ray instance on this machine, "auto" joins
the cluster this machine belongs to, "ray://host:10001" a remote one. Results and run folders are
written by the driver (evaluation) or by each job into `run_dir` (training), which on a cluster must
be storage every node sees.
"""

from __future__ import annotations

import contextlib
import os
import sys


def _ray():
    if "ray" not in sys.modules:
        # One machine needs no ~/.ray/auth_token. Ray reads this at import: setting it later would
        # start a cluster without auth that the already-imported client cannot talk to.
        os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    try:
        import ray
    except ImportError:
        raise RuntimeError("the Ray backend needs ray: pip install 'factorynav[ray]'") from None
    return ray


@contextlib.contextmanager
def session(address: str, num_cpus: int | None = None):
    """A Ray connection for the duration of the block (reusing one that is already open)."""
    ray = _ray()
    if ray.is_initialized():
        yield ray
        return
    kw = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if address == "local":
        ray.init(num_cpus=num_cpus, **kw)
    else:
        ray.init(address=address, **kw)
    try:
        yield ray
    finally:
        ray.shutdown()


class _EvalWorker:
    """One env and one agent per Ray actor, as in a local worker process."""

    def __init__(self, cfg):
        from factorynav.benchmark.evaluate import _worker_init

        _worker_init(cfg)

    def run(self, index: int) -> dict:
        from factorynav.benchmark.evaluate import _worker_run

        return _worker_run(index)


def evaluate_episodes(cfg, indices, address: str):
    """Records of the episodes `indices`, as they finish, from `cfg.workers` Ray actors."""
    with session(address, num_cpus=cfg.workers) as ray:
        from ray.util import ActorPool

        actor = ray.remote(num_cpus=1)(_EvalWorker)
        pool = ActorPool([actor.remote(cfg) for _ in range(min(cfg.workers, len(indices)))])
        yield from pool.map_unordered(lambda a, i: a.run.remote(i), list(indices))


def run_jobs(job, configs: list[dict], address: str, cpus=lambda cfg: 1) -> list:
    """`job(config)` for each config as a Ray task (`cpus(config)` CPUs each), results in order.
    The training code passes its own job here, so this layer names no trainer."""
    with session(address) as ray:
        remote = ray.remote(job)
        refs = [remote.options(num_cpus=cpus(c)).remote(c) for c in configs]
        return ray.get(refs)
