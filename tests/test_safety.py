"""The safety layer (`shielded`): obstacle points from depth, their memory, the veto, the hand-over."""

from __future__ import annotations

import math

import numpy as np
import pytest

from factorynav.baselines.reactive import CAMERA_FORWARD, CAMERA_HEIGHT, camera_geometry, floor_depth, odometry_step
from factorynav.baselines.safety import DepthObstacleMemory, SafetyShield, ShieldedAgent
from factorynav.benchmark.agents import Agent, AgentError
from factorynav.tasks.observations import DEPTH_RANGE_M

TAN_COLS, TAN_ROWS = camera_geometry()


def _depth(z_by_column=None, bottom=0.0, top=1.0) -> np.ndarray:
    """A depth image of an empty floor, with, in the columns given a depth, a surface spanning the
    heights [bottom, top] at that depth."""
    d = np.tile(np.minimum(floor_depth(TAN_ROWS), DEPTH_RANGE_M)[:, None], (1, len(TAN_COLS)))
    for col, z in (z_by_column or {}).items():
        height = CAMERA_HEIGHT - z * TAN_ROWS
        hit = (height >= bottom) & (height <= top) & (z < d[:, col])
        d[hit, col] = z
    return d[..., None].astype(np.float32)


def _wall_ahead(z: float, cols=range(12, 20)) -> np.ndarray:
    return _depth({c: z for c in cols})


def _obs(depth, prev=(0.0, 0.0), target=(5.0, 0.0)) -> dict:
    return dict(depth=depth, prev_velocity=np.array(prev, np.float32), target=np.array(target, np.float32),
                rgb=np.zeros((48, 64, 3), np.uint8), prev_reward=np.zeros(1, np.float32))


def test_only_what_stands_in_the_base_s_way_becomes_an_obstacle_point():
    memory = DepthObstacleMemory()
    assert len(memory.seen(_depth())) == 0  # the floor
    assert len(memory.seen(_depth({16: 1.0}, bottom=0.6, top=2.0))) == 0  # a shelf the robot passes under
    pts = memory.seen(_wall_ahead(1.0))
    assert len(pts) > 0
    np.testing.assert_allclose(pts[:, 0], 1.0 + CAMERA_FORWARD)
    assert set(np.round(pts[:, 1], 6)) == set(np.round(TAN_COLS[12:20] * 1.0, 6))


def test_memory_keeps_what_left_the_view_and_forgets_what_is_far():
    memory = DepthObstacleMemory(keep_within=3.0)
    first = memory.update(_obs(_wall_ahead(1.0)))
    assert len(first) and np.allclose(first[:, 0], 1.2, atol=0.03)
    turn = 1.5
    for _ in range(10):  # turn on the spot, the wall out of view: the points stay, now on the right
        pts = memory.update(_obs(_depth(), prev=(0.0, turn)))
    yaw = turn * 0.1 * 10
    expect = np.stack([1.2 * math.cos(yaw) + TAN_COLS[12:20] * math.sin(yaw),
                       -1.2 * math.sin(yaw) + TAN_COLS[12:20] * math.cos(yaw)], 1)
    assert len(pts) == len(first)
    assert np.abs(pts[:, None] - expect[None]).sum(-1).min(1).max() < 0.06  # one 4 cm cell of rounding
    for _ in range(40):  # drive 4 m away from it: forgotten
        pts = memory.update(_obs(_depth(), prev=(1.0, 0.0)))
    assert len(pts) == 0


def test_shield_vetoes_what_would_come_too_near_and_lets_the_rest_pass():
    shield = SafetyShield(margin=0.06, horizon=3)
    wall = np.stack([np.full(41, 0.5), np.linspace(-1, 1, 41)], 1)
    cmd, vetoed = shield.filter(wall, np.array([1.0, 0.0], np.float32))
    assert vetoed and cmd[0] < 1.0 and shield.safe(wall, np.array([cmd[0]]), np.array([cmd[1]]))[0]
    for free in ((0.0, 1.5), (0.0, -1.5)):  # the base is round: a turn on the spot never hits
        assert not shield.filter(wall, np.array(free, np.float32))[1]
    assert not shield.filter(-wall, np.array([1.0, 0.0], np.float32))[1]  # the wall is behind
    # nearer than the clearance already (0.25 m from the centre, the base's edge 3 cm off): it may
    # drive on past the point beside it, but not come closer to one a little ahead
    beside, ahead = np.array([[0.0, -0.25]]), np.array([[0.1, -0.25]])
    assert not shield.filter(beside, np.array([0.5, 0.0], np.float32))[1]
    cmd, vetoed = shield.filter(ahead, np.array([0.5, 0.0], np.float32))
    assert vetoed and shield.safe(ahead, np.array([cmd[0]]), np.array([cmd[1]]))[0]


def test_free_heading_is_the_smallest_turn_to_a_clear_way_towards_the_preferred_side():
    shield = SafetyShield(margin=0.06)
    ahead = np.stack([np.full(41, 0.5), np.linspace(-1, 1, 41)], 1)
    assert shield.free_heading(np.zeros((0, 2)), 0.3, 0.6) == 0.0
    assert shield.free_heading(ahead[ahead[:, 1] > 0.5], 0.3, 0.6) == 0.0  # the way ahead is clear
    left = shield.free_heading(ahead, 0.3, 0.6)
    assert math.radians(45) <= left <= math.radians(120)
    assert shield.free_heading(ahead, -0.3, 0.6) == -left  # the same turn the other way when preferred
    on_the_left = np.stack([np.linspace(-1, 1, 41), np.full(41, 0.45)], 1)
    assert shield.free_heading(np.concatenate([ahead, on_the_left]), 0.3, 0.6) < 0  # the left is walled off
    boxed = np.array([[r * math.cos(a), r * math.sin(a)] for r in (0.4,) for a in np.linspace(-math.pi, math.pi, 90)])
    assert shield.free_heading(boxed, 0.3, 0.6) == math.pi


class _Pushing(Agent):
    """Always full speed ahead, whatever it sees."""

    def act(self, observation, privileged=None):
        return np.array([1.0, 0.0], np.float32)


def _depth_of_wall_at(x_wall: float, pose) -> np.ndarray:
    """What the camera at `pose` sees of an endless 1 m high wall along x = x_wall."""
    x, _y, yaw = pose
    cam_x = x + CAMERA_FORWARD * math.cos(yaw)
    z = {}
    for col, t in enumerate(TAN_COLS):
        ray = yaw + math.atan(t)
        if math.cos(ray) > 1e-6:
            z[col] = (x_wall - cam_x) / math.cos(ray) * math.cos(math.atan(t))
    return _depth({c: v for c, v in z.items() if 0.05 <= v < DEPTH_RANGE_M})


def test_shielded_agent_keeps_a_pushing_agent_off_the_wall_and_turns_it_free_when_it_stalls(monkeypatch):
    import factorynav.baselines.safety as safety

    monkeypatch.setattr(safety, "build_agent", lambda spec, **kw: _Pushing())
    agent = ShieldedAgent(agent="pushing", stall_steps=3)
    agent.reset(0)
    pose, prev, x_wall = np.zeros(3), (0.0, 0.0), 3.0
    nearest = math.inf
    for _ in range(120):
        action = agent.act(_obs(_depth_of_wall_at(x_wall, pose), prev=prev, target=(8.0, 0.0)))
        pose = odometry_step(pose, float(action[0]), float(action[1]))
        prev = (float(action[0]), float(action[1]))
        nearest = min(nearest, x_wall - pose[0])
    assert nearest > 0.22 + 0.02, nearest  # never touched (the base's radius is 0.22 m)
    assert nearest < 0.6  # it did drive up to the wall
    assert agent.escapes >= 1 and agent.vetoes > 0
    assert abs(pose[2]) > math.radians(60)  # it was turned to drive along the wall, not into it


def test_the_target_cube_is_not_an_obstacle(monkeypatch):
    import factorynav.baselines.safety as safety

    monkeypatch.setattr(safety, "build_agent", lambda spec, **kw: _Pushing())
    agent = ShieldedAgent(agent="pushing")
    agent.reset(0)
    cube = _depth({c: 0.35 for c in range(14, 18)}, top=0.4)  # the cube, just ahead
    action = agent.act(_obs(cube, target=(0.6, 0.0)))
    assert action.tolist() == [1.0, 0.0] and agent.vetoes == 0
    agent.reset(0)
    action = agent.act(_obs(cube, target=(3.0, 0.0)))  # the same picture, the target elsewhere: a box
    assert action[0] < 1.0 and agent.vetoes == 1


@pytest.mark.parametrize("kwargs,says", [
    (dict(), "agent=NAME"),
    (dict(agent="no_such_agent"), "unknown agent"),
    (dict(agent="random", agent_kwargs="seed=1"), "JSON object"),
    (dict(agent="random", margin=-0.1), "margin must be a number in [0.0, 0.5]"),
    (dict(agent="random", horizon=2.5), "whole number"),
    (dict(agent="random", escape_length=True), "escape_length must be a number"),
])
def test_shielded_agent_refuses_bad_arguments(kwargs, says):
    with pytest.raises(AgentError, match=None) as err:
        ShieldedAgent(**kwargs)
    assert says in str(err.value)


def test_the_wrapper_is_marked_as_what_it_wraps():
    assert ShieldedAgent(agent="oracle").privileged and not ShieldedAgent(agent="random").privileged


def test_lstm_dagger_shielded_runs_a_real_episode_the_same_way_twice(make_shared_env):
    from factorynav.benchmark.agents import build_agent
    from factorynav.benchmark.evaluate import run_episode

    env = make_shared_env("FactoryNav-Region1-v0", "validation")
    runs = []
    for _ in range(2):
        agent = build_agent("lstm_dagger_shielded")
        agent.bind_task("FactoryNav-Region1-v0")
        rec = run_episode(env, agent, 0, seed=0)
        runs.append({k: v for k, v in rec.items() if k != "wall_time_s"})
    assert runs[0]["error"] is None and runs[0]["success"], runs[0]
    assert runs[0] == runs[1]
