"""The agent interface and the agent registry.

An agent, in the spirit of Habitat's, is reset at the start of each episode and maps observations to
actions:

    class MyAgent(Agent):
        name = "my_agent"
        def reset(self, seed=None): ...
        def act(self, observation) -> np.ndarray: ...   # [linear m/s, angular rad/s]

It sees only the observation the task returns (`rgb`, `depth`, `target`, `prev_velocity`,
`prev_reward`). An agent that sets `privileged = True` also receives a `PrivilegedState` (robot
pose, target position, the occupancy map); one that sets `localized = True` receives a `Localization`
(its pose and the target's position in the world frame, like a GPS+compass, but no map). Tables mark
both. `bind_task(task_id)` is called once before a task's episodes (e.g. to pick that region's model). `act_batch` is the optional
batched form for vector envs; by default it calls `act` per env on per-env copies.

Three ways to register an agent:
  * the `@register_agent("name")` decorator;
  * a `module:Class` string wherever an agent name is accepted (CLI included);
  * a Python entry point in the group `factorynav.agents` of any installed distribution, e.g. in a
    plug-in's pyproject.toml:  [project.entry-points."factorynav.agents"]  my_agent = "my_pkg:MyAgent"
"""

from __future__ import annotations

import copy
import importlib
import inspect
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, ClassVar

import numpy as np

ENTRY_POINT_GROUP = "factorynav.agents"  # FactoryNav's own agents are entry points of this group too


class AgentError(ValueError):
    """An agent that cannot be found, loaded or built; the message says what is accepted."""


@dataclass(frozen=True)
class PrivilegedState:
    """What a privileged agent may see besides the observation."""

    pose: tuple[float, float, float]  # x, y (m), yaw (rad) in the world frame
    target: tuple[float, float]
    occupancy: Any  # factorynav.tasks.occupancy.OccupancyMap
    episode: dict


@dataclass(frozen=True)
class Localization:
    """What a localized agent may see besides the observation: no map."""

    pose: tuple[float, float, float]  # x, y (m), yaw (rad) in the world frame
    target: tuple[float, float]


class Agent:
    name: ClassVar[str] = ""
    version: ClassVar[str] = "0"
    privileged: ClassVar[bool] = False
    localized: ClassVar[bool] = False

    def bind_task(self, task_id: str) -> None:
        """Called once before the episodes of `task_id`; raise AgentError if the agent cannot do that task."""

    def reset(self, seed: int | None = None) -> None:
        """Start of an episode. `seed` makes a stochastic agent repeatable."""

    def act(self, observation: dict, privileged: PrivilegedState | None = None) -> np.ndarray:
        raise NotImplementedError

    # --- optional batched form -------------------------------------------------------------------
    def act_batch(self, observations: dict, privileged: list[PrivilegedState] | None = None) -> np.ndarray:
        """Actions (N, 2) for a batch of observations (dict of arrays with a leading N)."""
        n = len(next(iter(observations.values())))
        if not hasattr(self, "_copies") or len(self._copies) != n:
            self._copies = [copy.deepcopy(self) for _ in range(n)]
        return np.stack([c.act({k: v[i] for k, v in observations.items()},
                               None if privileged is None else privileged[i]) for i, c in enumerate(self._copies)])

    def reset_batch(self, mask, seeds=None) -> None:
        """Reset the envs where `mask` is true (call after `act_batch` created the copies)."""
        for i, m in enumerate(mask):
            if m and hasattr(self, "_copies"):
                self._copies[i].reset(None if seeds is None else seeds[i])

    # --- provenance for results files -------------------------------------------------------------------
    @property
    def checkpoint_hash(self) -> str | None:
        """Hash of the weights this agent runs, or None for agents without learned parameters."""
        return None


@dataclass(frozen=True)
class AgentEntry:
    name: str
    factory: Callable[..., Agent]
    source: str  # "builtin", "decorator", "entry point <dist>", "module:Class"


_REGISTRY: dict[str, AgentEntry] = {}


def register_agent(name: str | None = None, *, override: bool = False):
    """Class decorator: `@register_agent("my_agent")` makes the agent available by that name."""

    def deco(cls):
        if not (inspect.isclass(cls) and issubclass(cls, Agent)):
            raise AgentError(f"@register_agent expects a subclass of factorynav.benchmark.agents.Agent, got {cls!r}")
        own_name = cls.__dict__.get("name", "")  # not a parent's: a subclass registered anew has its own name
        key = name or own_name or cls.__name__
        if key in _REGISTRY and not override and _REGISTRY[key].factory is not cls:
            raise AgentError(f"an agent named {key!r} is already registered ({_REGISTRY[key].source}); "
                             "pass override=True to replace it")
        if not own_name:
            cls.name = key
        source = "builtin" if cls.__module__.startswith("factorynav.") else "decorator"
        _REGISTRY[key] = AgentEntry(key, cls, source)
        return cls

    return deco


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def list_agents() -> list[AgentEntry]:
    """Every agent reachable by name: entry points (the built-ins among them) and decorated classes."""
    out = dict(_REGISTRY)
    for name, ep in _entry_points().items():
        if name not in out:
            dist = getattr(ep, "dist", None)
            source = "builtin" if dist is not None and dist.name == "factorynav" else \
                f"entry point {dist.name if dist else ep.value}"
            out[name] = AgentEntry(name, ep.load, source)
    return sorted(out.values(), key=lambda e: e.name)


def resolve_agent(spec: str) -> Callable[..., Agent]:
    """An agent class from a registered name, an entry point, or a `module:Class` string."""
    if not isinstance(spec, str) or not spec:
        raise AgentError(f"an agent is named by a string (a registered name or 'module:Class'), got {spec!r}")
    if ":" in spec:
        module_name, _, attr = spec.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as e:
            raise AgentError(f"cannot import module {module_name!r} for agent {spec!r}: {e}") from None
        cls = getattr(module, attr, None)
        if cls is None:
            raise AgentError(f"module {module_name!r} has no attribute {attr!r} (agent {spec!r})")
        _check_agent_class(cls, spec)
        return cls
    if spec in _REGISTRY:
        return _REGISTRY[spec].factory
    eps = _entry_points()
    if spec in eps:
        try:
            cls = eps[spec].load()
        except Exception as e:  # a broken plug-in must not look like a missing one
            raise AgentError(f"entry point {spec!r} ({eps[spec].value}) failed to load: {e}") from None
        _check_agent_class(cls, spec)
        return cls
    known = [e.name for e in list_agents()]
    raise AgentError(f"unknown agent {spec!r}; registered agents: {known} "
                     "(or give 'module:Class', or install a package with a 'factorynav.agents' entry point)")


def _check_agent_class(cls, spec: str) -> None:
    if not (inspect.isclass(cls) and issubclass(cls, Agent)):
        raise AgentError(f"{spec!r} is {cls!r}, not a subclass of factorynav.benchmark.agents.Agent")


def build_agent(spec: str, **kwargs) -> Agent:
    cls = resolve_agent(spec)
    try:
        agent = cls(**kwargs)
    except TypeError as e:
        raise AgentError(f"agent {spec!r} cannot be built with arguments {kwargs}: {e}") from None
    if not getattr(agent, "name", ""):
        agent.name = spec
    return agent
