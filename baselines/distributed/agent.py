"""`distributed_lstm_ppo`: navigation across the whole factory by handing over between region models.

The paper's Section III-C / Fig. 3. Each step:
1. recognise the region (the region classifier's CNN on the RGB-D frame, or with
   `region_source="true"` the region the robot really is in, for the ablation);
2. the global step: the route over the channel graph from the current region to the target's;
3. the current region's model drives to the next channel's sub-goal (1 m past the doorway), or to
   the target itself in the last region; the sub-goal is given to it exactly as a target is (polar
   coordinates, and an eq. (2) reward for its previous-reward input);
4. hand over once the robot has crossed: the sub-goal is reached, or, within `near_channel_m` of
   the channel, the next region is recognised for `confirm_frames` frames in a row (a glimpse of
   the office through a production-line window is not a crossing). The new model starts with a
   fresh LSTM state, as it was trained to (from entry poses inside the doorway).
Recovery: recognition that flips back at a channel is ignored for `cooldown_steps` after a hand-over;
a neighbouring region recognised off the route for `replan_frames` frames in a row, near the channel
to it, makes the global step re-plan from there (the robot can only have entered a region through
one of its channels, so a recognition anywhere else is a misrecognition).

The agent is *localized*: it sees its pose and the target's position (a GPS+compass), which it
needs to place the channel sub-goals in its own frame; it never sees the map.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import torch

from factorynav import shipped
from factorynav.baselines.distributed.channel_graph import ChannelGraph
from factorynav.baselines.depth_memory import memory_for
from factorynav.baselines.lstm_ppo.agent import MODELS_DIR, load_network, policy_action
from factorynav.baselines.lstm_ppo.model import LocalRegionNet, as_numpy_action, preprocess
from factorynav.benchmark.agents import Agent, AgentError, Localization, register_agent
from factorynav.tasks import factory_plan as fp
from factorynav.tasks.nav_env import ARRIVAL_RADIUS_M, RewardConfig

REGION_SOURCES = ("classifier", "true")


class RegionPolicy:
    """A region model as the distributed agent drives it: a fresh LSTM state per leg, greedy actions."""

    def __init__(self, net: LocalRegionNet, rng: torch.Generator | None = None):
        self.net, self.rng = net, rng  # rng: sample from the policy instead of its mean
        self.reset()

    def reset(self) -> None:
        self._state = self.net.initial_state(1)
        self._memory = memory_for(self.net)  # a leg starts with an empty memory, like its LSTM state

    def act(self, obs: dict) -> np.ndarray:
        if self._memory is not None:
            obs = self._memory.add_to(obs)
        x = preprocess({k: np.asarray(v)[None, None] for k, v in obs.items()})
        with torch.no_grad():
            feat, self._state = self.net.unroll(x, torch.zeros(1, 1, dtype=torch.bool), self._state)
            dist, _ = self.net.heads(feat[0])
        return as_numpy_action(policy_action(dist, self.rng)[0])


def load_region_models(models_dir=None) -> dict[int, LocalRegionNet]:
    folder = Path(models_dir) if models_dir else MODELS_DIR
    nets = {}
    for r in fp.REGION_BY_INDEX:
        path = folder / f"region{r}.pt"
        if not path.is_file():
            raise AgentError(f"no region model for region {r}: {path} is missing (a folder with region1.pt .. "
                             f"region{len(fp.REGIONS)}.pt is accepted)")
        nets[r] = load_network(path)[0]
    return nets


class HandoverTracker:
    """Where along the route the robot is; decides hand-overs and re-plans from recognised regions."""

    def __init__(self, graph: ChannelGraph, goal_region: int, confirm_frames: int = 3, cooldown_steps: int = 15,
                 replan_frames: int = 15):
        self.graph, self.goal = graph, goal_region
        self.confirm, self.cooldown, self.replan_frames = confirm_frames, cooldown_steps, replan_frames
        self.route: list[int] | None = None
        self.index = 0
        self._candidate, self._count, self._since = None, 0, 0

    @property
    def region(self) -> int:
        return self.route[self.index]

    @property
    def next_region(self) -> int | None:
        return self.route[self.index + 1] if self.index + 1 < len(self.route) else None

    def start(self, region: int, xy=None) -> None:
        self.route, self.index = self.graph.route(region, self.goal, xy), 0
        self._candidate, self._count, self._since = None, 0, self.cooldown

    def update(self, recognised: int, subgoal_reached: bool, near: set[int] | None = None, xy=None) -> str | None:
        """One step; returns "handover", "replan" or None. `near`: the neighbouring regions whose
        channel the robot is close to (None: all of them)."""
        near = set(self.graph.neighbours(self.region)) if near is None else near
        self._since += 1
        if recognised == self._candidate:
            self._count += 1
        else:
            self._candidate, self._count = recognised, 1
        nxt = self.next_region
        if nxt is not None and (subgoal_reached or (recognised == nxt in near and self._count >= self.confirm)):
            self.index += 1
            self._since, self._count = 0, 0
            return "handover"
        if (recognised not in (self.region, nxt) and recognised in near and self._count >= self.replan_frames
                and self._since >= self.cooldown):
            self.start(recognised, xy)
            return "replan"
        return None


@register_agent("distributed_lstm_ppo")
class DistributedLSTMPPOAgent(Agent):
    """One LSTM-PPO model per region, a channel-graph route between them, hand-over at the channels."""

    version = "3"  # 3: the region classifier is its own CNN on the frame (2: an MLP on the models' embeddings)
    localized = True
    default_models = MODELS_DIR  # region<N>.pt of a recipe; every recipe shares the region classifier

    def __init__(self, models: str | None = None, region_source: str = "classifier", classifier: str | None = None,
                 confirm_frames: int = 3, cooldown_steps: int = 15, near_channel_m: float = 3.0,
                 replan_frames: int = 15, sample: bool = False):
        if not isinstance(sample, bool):
            raise AgentError(f"sample must be true or false, got {sample!r}")
        if region_source not in REGION_SOURCES:
            raise AgentError(f"region_source must be one of {list(REGION_SOURCES)}, got {region_source!r}")
        self.nets = load_region_models(models or self.default_models)
        self.region_source = region_source
        self.classifier = None
        if region_source == "classifier":
            # imported here, not above: `python -m ...region_classifier` must not find itself imported already
            from factorynav.baselines.distributed import region_classifier

            path = Path(classifier) if classifier else shipped.REGION_CLASSIFIER
            try:
                self.classifier = region_classifier.load(path)
            except (FileNotFoundError, ValueError) as e:
                raise AgentError(f"{e} (or use region_source='true')") from None
        self._rng = torch.Generator() if sample else None  # one stream for all legs, seeded per episode
        self.policies = {r: RegionPolicy(net, self._rng) for r, net in self.nets.items()}
        self.graph = ChannelGraph.factory()
        self.reward = RewardConfig()
        self.confirm_frames, self.cooldown_steps = int(confirm_frames), int(cooldown_steps)
        self.replan_frames = int(replan_frames)
        self.near_channel_m = float(near_channel_m)
        h = hashlib.sha256()
        for r in sorted(self.nets):
            for v in self.nets[r].state_dict().values():
                h.update(v.numpy().tobytes())
        if self.classifier is not None:
            for v in self.classifier.state_dict().values():
                h.update(v.numpy().tobytes())
        self._hash = h.hexdigest()
        self.reset()

    @property
    def checkpoint_hash(self):
        return self._hash

    def bind_task(self, task_id: str) -> None:
        from factorynav.tasks.registration import TASKS

        if task_id not in TASKS:
            raise AgentError(f"unknown task {task_id!r}")

    def reset(self, seed=None):
        if self._rng is not None:
            self._rng.manual_seed(0 if seed is None else int(seed))
        self.tracker: HandoverTracker | None = None
        self._new_leg = True
        self._leg_prev_distance = None
        self.events: list[dict] = []  # hand-overs and re-plans, for route pictures
        self._t = 0

    # --- the three parts of a step -----------------------------------------------------------------
    def recognise(self, obs: dict, pose) -> int:
        if self.region_source == "true":
            return fp.region_of(pose[0], pose[1]) or (self.tracker.region if self.tracker else 1)
        return int(self.classifier.recognise(obs["rgb"][None], obs["depth"][None])[0])

    def _leg_target(self, obs: dict, pose) -> dict:
        """The observation the current region's model sees: the real target, or the channel sub-goal."""
        nxt = self.tracker.next_region
        if nxt is None:
            return obs
        gx, gy = self.graph.channel(self.tracker.region, nxt).subgoals[nxt]
        x, y, yaw = pose
        d = math.hypot(gx - x, gy - y)
        bearing = math.atan2(math.sin(math.atan2(gy - y, gx - x) - yaw), math.cos(math.atan2(gy - y, gx - x) - yaw))
        v, w = (float(a) for a in obs["prev_velocity"])
        if self._leg_prev_distance is None:
            r = 0.0
        else:
            r = self.reward.shaped(self._leg_prev_distance - d, v, w)
        self._leg_prev_distance = d
        return dict(obs, target=np.array([d, bearing], np.float32), prev_reward=np.array([r], np.float32))

    def act(self, observation, privileged=None):
        if not isinstance(privileged, Localization):
            raise AgentError(f"{self.name} is a localized agent: it needs a Localization (pose and target) "
                             "with every observation; run it through the benchmark's evaluator")
        pose, target = privileged.pose, privileged.target
        recognised = self.recognise(observation, pose)
        if self.tracker is None:
            goal = fp.region_of(*target)
            self.tracker = HandoverTracker(self.graph, goal, self.confirm_frames, self.cooldown_steps,
                                           self.replan_frames)
            self.tracker.start(recognised, pose[:2])
            self.events.append(dict(step=self._t, kind="start", region=recognised, pose=list(pose),
                                    route=list(self.tracker.route)))
        else:
            here, nxt = self.tracker.region, self.tracker.next_region
            reached = nxt is not None and math.dist(pose[:2], self.graph.channel(here, nxt).subgoals[nxt]) < ARRIVAL_RADIUS_M
            near = {n for n in self.graph.neighbours(here)
                    if math.dist(pose[:2], self.graph.channel(here, n).center) < self.near_channel_m}
            before = here
            event = self.tracker.update(recognised, reached, near, pose[:2])
            if event:
                self._new_leg, self._leg_prev_distance = True, None  # the next model starts afresh
                self.events.append(dict(step=self._t, kind=event, region=self.tracker.region, from_region=before,
                                        pose=list(pose), route=list(self.tracker.route)))
        policy = self.policies[self.tracker.region]
        if self._new_leg:
            policy.reset()
            self._new_leg = False
        self._t += 1
        return policy.act(self._leg_target(observation, pose))


@register_agent("distributed_lstm_ppo_corrected")
class DistributedLSTMPPOCorrectedAgent(DistributedLSTMPPOAgent):
    """The distributed agent on the four region models of the corrected PPO recipe (`lstm_ppo_corrected`)."""

    version = "1"
    default_models = shipped.models("lstm_ppo_corrected")
