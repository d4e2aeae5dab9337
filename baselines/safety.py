"""`shielded`: any agent behind a safety layer built from what the depth camera has seen.

    factorynav evaluate --agent shielded --agent-kwargs '{"agent": "lstm_dagger"}' --task FactoryNav-Region1-v0
    factorynav evaluate --agent lstm_dagger_shielded --task FactoryNav-Region1-v0     # the same, by name

The wrapped agent drives; each step the layer
1. turns the depth image into obstacle points (every pixel whose height above the floor lies between
   `depth_memory.FLOOR_TOLERANCE` and `ROBOT_TOP`, so neither the floor nor what the robot passes under counts),
   and keeps them in an odometry frame integrated from V(t-1) for as long as they lie within
   `keep_within` metres, however long ago they were seen: the corner the robot rounds has left the
   72-degree view by then, and that is where the DAgger students collide;
2. drops the points around the target (its cube is visual only: arriving means driving into it);
3. rolls the command out `horizon` control steps and, if the base's circle would come closer than
   `robot_radius + margin` to a point (to one already that near: closer than it is now), replaces it by the nearest safe
   command on a grid of slower speeds and other turns, or by turning on the spot, which is always safe
   for the round base;
4. when it has stopped the agent `stall_steps` times in a row, escapes: turns on the spot by the
   smallest angle (towards the target's side first) after which `escape_length` metres straight
   ahead are clear, drives them while they stay clear, and gives the wheel back.
The wrapped agent keeps acting every step, so its memory follows the episode. The layer uses no map
and no pose, only the task's observation; the agent inside gets what it is entitled to (a
distributed agent its localization), and the wrapper is marked the same in the tables. Parameters were chosen on validation episodes
(docs/training.md, "A safety layer").
"""

from __future__ import annotations

import math

import numpy as np

from factorynav.baselines.depth_memory import DepthObstacleMemory
from factorynav.baselines.reactive import DT
from factorynav.benchmark.agents import Agent, AgentError, build_agent, register_agent
from factorynav.tasks.robot import ACTION_HIGH

TARGET_CUBE_CLEARANCE = 0.45  # m: the 0.4 m target cube's corners lie within 0.29 m of its centre
SPEED_SCALES = (1.0, 0.75, 0.5, 0.25, 0.0)  # of the agent's own speed, for a replacement command
TURN_OFFSETS = np.linspace(-ACTION_HIGH[1], ACTION_HIGH[1], 13)  # added to the agent's own turn
ESCAPE_SPEED = 0.5  # m/s, straight ahead after an escape's turn


def _sweep(v: np.ndarray, w: np.ndarray, steps: int) -> np.ndarray:
    """(K, steps, 2) positions of the base under constant commands (v, w), one per control step."""
    th = np.outer(w, np.arange(steps + 1)) * DT
    mid = th[:, :-1] + w[:, None] * DT / 2
    return np.stack([np.cumsum(v[:, None] * DT * np.cos(mid), 1), np.cumsum(v[:, None] * DT * np.sin(mid), 1)], 2)


class SafetyShield:
    """Vetoes a command whose next `horizon` steps would bring the base too near a remembered point."""

    def __init__(self, robot_radius: float = 0.22, margin: float = 0.06, horizon: int = 3, turn_weight: float = 0.1):
        self.clearance, self.horizon, self.turn_weight = robot_radius + margin, horizon, turn_weight

    def _bound(self, points: np.ndarray) -> np.ndarray:
        """(P,) how near each point may come: the clearance, or a little less than now if nearer already."""
        return np.minimum(self.clearance, np.hypot(points[:, 0], points[:, 1]) - 0.005)

    def safe(self, points: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Per command: does its sweep keep `clearance` from every point (from one already nearer: not
        come any closer, so the base may drive on past what it is beside)?"""
        if not len(points):
            return np.ones(len(v), bool)
        bound = self._bound(points)
        sweep = _sweep(v, w, self.horizon)  # (K, T, 2)
        d2 = ((sweep[:, :, None, :] - points[None, None]) ** 2).sum(-1)  # (K, T, P)
        return (d2 >= bound ** 2).all(axis=(1, 2))

    def free_heading(self, points: np.ndarray, prefer: float, length: float) -> float:
        """The smallest turn (rad, left positive) after which `length` metres straight ahead are safe;
        of two equal turns the one towards `prefer`; a half turn if no heading is free."""
        if not len(points):
            return 0.0
        bound = self._bound(points)
        side = 1.0 if prefer >= 0 else -1.0
        for turn in np.radians(np.arange(0, 181, 15)):
            for phi in (side * turn, -side * turn):
                c, s = math.cos(phi), math.sin(phi)
                ahead = c * points[:, 0] + s * points[:, 1]  # the points in the turned frame
                across = -s * points[:, 0] + c * points[:, 1]
                along = np.clip(ahead, 0.0, length)
                if (np.hypot(ahead - along, across) >= bound).all():
                    return float(phi)
        return side * math.pi

    def filter(self, points: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """The command to drive and whether it was changed: the agent's own if safe, else the safe one
        nearest to it (speed first, then turn), else a turn on the spot."""
        v, w = float(action[0]), float(action[1])
        if self.safe(points, np.array([v]), np.array([w]))[0]:
            return action, False
        vs = np.repeat(v * np.array(SPEED_SCALES), len(TURN_OFFSETS))
        ws = np.clip(w + np.tile(TURN_OFFSETS, len(SPEED_SCALES)), -ACTION_HIGH[1], ACTION_HIGH[1])
        cost = (vs - v) ** 2 + self.turn_weight * (ws - w) ** 2
        ok = (vs == 0.0) | self.safe(points, vs, ws)
        best = int(np.argmin(np.where(ok, cost, np.inf))) if ok.any() else None
        out = (0.0, w) if best is None else (vs[best], ws[best])
        return np.array(out, dtype=np.float32), True


@register_agent("shielded")
class ShieldedAgent(Agent):
    """Any agent driving behind the depth-memory safety layer, with a turn-and-drive escape when stuck."""

    version = "1"
    default_agent: str | None = None  # a named subclass fixes the agent inside

    def __init__(self, agent: str | None = None, agent_kwargs: dict | None = None, margin: float = 0.06,
                 horizon: int = 3, keep_within: float = 3.0, stall_steps: int = 3, escape_length: float = 0.6):
        agent = agent if agent is not None else self.default_agent
        if agent is None:
            raise AgentError("shielded wraps another agent: give agent=NAME (and agent_kwargs={...}), "
                             "e.g. {\"agent\": \"lstm_dagger\"}")
        if agent_kwargs is not None and not isinstance(agent_kwargs, dict):
            raise AgentError(f"agent_kwargs must be a JSON object of the wrapped agent's arguments, got {agent_kwargs!r}")
        for name, value, low, high in (("margin", margin, 0.0, 0.5), ("horizon", horizon, 1, 20),
                                       ("keep_within", keep_within, 0.5, 10.0), ("stall_steps", stall_steps, 1, 100),
                                       ("escape_length", escape_length, 0.0, 3.0)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
                raise AgentError(f"{name} must be a number in [{low}, {high}], got {value!r}")
        for name, value in (("horizon", horizon), ("stall_steps", stall_steps)):
            if int(value) != value:
                raise AgentError(f"{name} must be a whole number of control steps, got {value!r}")
        self.inner = build_agent(agent, **(agent_kwargs or {}))
        # the layer itself reads the observation alone; what the agent inside may see, it still gets
        self.privileged, self.localized = bool(self.inner.privileged), bool(self.inner.localized)
        self.memory = DepthObstacleMemory(keep_within=keep_within)
        self.shield = SafetyShield(margin=margin, horizon=int(horizon))
        self.stall_steps, self.escape_length = int(stall_steps), float(escape_length)
        self._reset_layer()  # not the agent inside: a region model has no weights before bind_task

    def bind_task(self, task_id: str) -> None:
        self.inner.bind_task(task_id)

    @property
    def checkpoint_hash(self):
        return self.inner.checkpoint_hash

    def reset(self, seed=None):
        self.inner.reset(seed)
        self._reset_layer()

    def _reset_layer(self):
        self.memory.reset()
        self._stalled, self._turn_left, self._drive_left = 0, 0.0, 0
        self.vetoes = self.escapes = 0  # per episode, for whoever wants to look

    def act(self, observation, privileged=None):
        own = np.asarray(self.inner.act(observation, privileged), dtype=np.float32)  # every step: its memory follows
        points = self.memory.update(observation)
        dist, bearing = float(observation["target"][0]), float(observation["target"][1])
        goal = np.array([dist * math.cos(bearing), dist * math.sin(bearing)])
        points = points[((points - goal) ** 2).sum(1) > TARGET_CUBE_CLEARANCE ** 2]  # the cube is visual only
        if abs(self._turn_left) > 1e-3:  # escaping: first turn on the spot (always safe for the round base)
            w = float(np.clip(self._turn_left / DT, -ACTION_HIGH[1], ACTION_HIGH[1]))
            self._turn_left -= w * DT
            return np.array([0.0, w], dtype=np.float32)
        if self._drive_left > 0:  # ... then drive straight while that stays safe
            self._drive_left -= 1
            action, vetoed = self.shield.filter(points, np.array([ESCAPE_SPEED, 0.0], dtype=np.float32))
            if not vetoed:
                return action
            self._drive_left = 0
        action, vetoed = self.shield.filter(points, own)
        self.vetoes += vetoed
        self._stalled = self._stalled + 1 if vetoed and action[0] == 0.0 and own[0] > 0.0 else 0
        if self._stalled >= self.stall_steps and self.escape_length > 0:
            self._stalled, self.escapes = 0, self.escapes + 1
            self._turn_left = self.shield.free_heading(points, bearing, self.escape_length)
            self._drive_left = int(round(self.escape_length / (ESCAPE_SPEED * DT)))
        return action


@register_agent("lstm_dagger_shielded")
class LSTMDaggerShieldedAgent(ShieldedAgent):
    """`lstm_dagger` (the region's shipped DAgger student) behind the safety layer."""

    version = "1"
    default_agent = "lstm_dagger"
