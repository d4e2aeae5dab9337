"""Long runs, excluded from the default test run: `python -m pytest -m slow` (about 15 min per agent
with 2 workers on a 2-core machine)."""

from __future__ import annotations

import pytest

from factorynav.tasks import episodes as ep
from factorynav.tasks.registration import TASKS


@pytest.mark.slow
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("agent", ["oracle", "expert"])
def test_privileged_agents_solve_every_episode_of_every_split(agent, tmp_path):
    """The solvability check: a map-reading agent succeeds on >= 98 % of every task's episodes."""
    from factorynav.benchmark.evaluate import EvalConfig, evaluate

    for task in TASKS:
        for split in ep.SPLITS:
            summary = evaluate(EvalConfig(agent=agent, task=task, split=split, workers=2, progress=False,
                                          out=str(tmp_path / f"{task}-{split}.jsonl")))
            assert summary["success_rate"] >= 0.98, (agent, task, split, summary)
