"""`lstm_ppo`: the local region model as a benchmark agent (greedy: the policy's mean action;
`sample=True` draws from the policy's Gaussian instead, seeded by `reset(seed)`).

Without `checkpoint=`, evaluating it on a region task loads the model that ships for that region
(`models/region<N>.pt`, see `models/README.md`). `lstm_ppo_corrected` is the same agent on the
models of the corrected recipe (`models/lstm_ppo_corrected/`), so both recipes have their own row.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

from factorynav import shipped
from factorynav.baselines.depth_memory import memory_for
from factorynav.baselines.lstm_ppo.model import LocalRegionNet, NetConfig, as_numpy_action, preprocess
from factorynav.benchmark.agents import Agent, AgentError, register_agent

MODELS_DIR = shipped.models("lstm_ppo")


def shipped_checkpoint(region: int, models_dir: Path = MODELS_DIR) -> Path:
    path = models_dir / f"region{region}.pt"
    if not path.is_file():
        shipped = sorted(p.name for p in models_dir.glob("region*.pt"))
        raise AgentError(f"no shipped model for region {region} ({path}); shipped: {shipped}")
    return path


def task_region(task_id: str) -> int | None:
    """The region a task is confined to, or None (the full map, or a task id that is not registered)."""
    from factorynav.tasks.registration import TASKS

    return TASKS[task_id].region if task_id in TASKS else None


def load_network(checkpoint: str | Path) -> tuple[LocalRegionNet, str]:
    from factorynav.baselines.lstm_ppo.train import load_checkpoint

    ck = load_checkpoint(checkpoint)
    net_cfg = ck["config"].get("net")
    if not isinstance(net_cfg, dict):
        raise ValueError(f"{checkpoint}: the checkpoint's config has no 'net' (the network's shape, a dict of "
                         "NetConfig fields), so its weights cannot be placed: not a FactoryNav LSTM-PPO model")
    try:
        net = LocalRegionNet(NetConfig(**net_cfg))
    except TypeError as e:
        raise ValueError(f"{checkpoint}: the checkpoint's network config {net_cfg} does not fit NetConfig: {e}") from None
    try:
        net.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise ValueError(f"{checkpoint}: the weights do not fit the network in its config: {e}") from None
    net.eval()
    return net, hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest()


@register_agent("lstm_ppo")
class LSTMPPOAgent(Agent):
    """The paper's local region model (CNN + stacked LSTM + PPO); the shipped one per region, or a checkpoint."""

    version = "1"
    models_dir = MODELS_DIR  # where bind_task finds region<N>.pt; a recipe's agent names its own

    def __init__(self, checkpoint: str | None = None, sample: bool = False):
        if not isinstance(sample, bool):
            raise AgentError(f"sample must be true or false, got {sample!r}")
        self.sample = sample
        self.net, self._hash, self._explicit = None, None, checkpoint is not None
        if checkpoint is not None:
            self.net, self._hash = load_network(checkpoint)
            self.reset()

    @classmethod
    def from_network(cls, net: LocalRegionNet) -> "LSTMPPOAgent":
        agent = cls.__new__(cls)
        agent.net, agent._hash, agent._explicit, agent.sample = net, None, True, False
        agent.reset()
        return agent

    def bind_task(self, task_id: str) -> None:
        if self._explicit:
            return
        region = task_region(task_id)
        if region is None:
            raise AgentError(f"{self.name} is a local region model: on {task_id} give checkpoint=PATH, "
                             "or evaluate a distributed agent, which hands over between the region models")
        self.net, self._hash = load_network(shipped_checkpoint(region, self.models_dir))
        self.reset()

    @property
    def checkpoint_hash(self):
        return self._hash

    def reset(self, seed=None):
        self._require_model()
        self._state = self.net.initial_state(1)
        self._memory = memory_for(self.net)
        self._rng = torch.Generator().manual_seed(0 if seed is None else int(seed))

    def _require_model(self):
        if self.net is None:
            raise AgentError(f"{self.name} has no model yet: give checkpoint=PATH, or evaluate it on a region task")

    def act(self, observation, privileged=None):
        self._require_model()
        if self._memory is not None:
            observation = self._memory.add_to(observation)
        x = preprocess({k: v[None, None] for k, v in observation.items()})
        with torch.no_grad():
            feat, self._state = self.net.unroll(x, torch.zeros(1, 1, dtype=torch.bool), self._state)
            dist, _ = self.net.heads(feat[0])
        return as_numpy_action(policy_action(dist, self._rng if self.sample else None)[0])


@register_agent("lstm_ppo_corrected")
class LSTMPPOCorrectedAgent(LSTMPPOAgent):
    """The same network and PPO from scratch with the corrected recipe: per-action std in normalised
    units, an entropy bonus, value bootstrap at time-limit cuts, geodesic potential shaping of the
    training reward only; checkpoints chosen on validation episodes."""

    version = "1"
    models_dir = shipped.models("lstm_ppo_corrected")


class LSTMEnsembleAgent(Agent):
    """Several Fig. 1 networks driving as one: each keeps its own recurrent state on the same
    observations, and the command is the mean (or, `combine="median"`, the per-component median)
    of their mean actions. The median exists because members that pass an obstacle on different
    sides average into driving between the two ways; with three or more it follows the majority.
    Without `checkpoints=`, on a region task it loads the members that ship for that region
    (`<models_dir>/region<N>/member*.pt`, in the order of their numbers: float sums depend on it)
    and the rule in that folder's `meta.json` (`combine`, "mean" when absent)."""

    version = "1"
    models_dir: Path  # a recipe's ensemble agent names its own

    COMBINE_RULES = ("mean", "median")

    def __init__(self, checkpoints: list[str] | None = None, combine: str | None = None):
        self.nets, self._hash, self._explicit = None, None, checkpoints is not None
        self._combine_arg = combine if combine is None else check_combine_rule(combine)
        if checkpoints is not None:
            if (not isinstance(checkpoints, list) or len(checkpoints) < 2
                    or not all(isinstance(c, str) and c for c in checkpoints)):
                raise AgentError(f"checkpoints must be a list of at least two checkpoint paths, got {checkpoints!r}")
            self._load(checkpoints, combine or "mean")

    def _load(self, paths, combine: str) -> None:
        loaded = [load_network(p) for p in paths]
        with_memory = [p for p, (net, _) in zip(paths, loaded) if net.cfg.memory_beams]
        if with_memory:
            raise AgentError(f"an ensemble drives Fig. 1 networks; {with_memory} read a memory scan (memory_beams), "
                             "which the ensemble does not compute: evaluate each on its own")
        self.nets = [net for net, _ in loaded]
        self.combine = combine
        # The mean keeps the hash it always had; another rule is part of what drove.
        members = " ".join(h for _, h in loaded)
        self._hash = hashlib.sha256((members if combine == "mean" else f"{members} {combine}").encode()).hexdigest()
        self.reset()

    def bind_task(self, task_id: str) -> None:
        if self._explicit:
            return
        region = task_region(task_id)
        members = ensemble_members(self.models_dir / f"region{region}") if region is not None else []
        if not members:
            shipped_for = sorted(p.name for p in self.models_dir.glob("region*") if ensemble_members(p))
            raise AgentError(f"{self.name} ships no ensemble for {task_id} (it has one for {shipped_for}); "
                             "give checkpoints=[PATH, PATH, ...]")
        self._load(members, self._combine_arg or shipped_combine_rule(members[0].parent))

    @property
    def checkpoint_hash(self):
        return self._hash

    def _require_models(self):
        if self.nets is None:
            raise AgentError(f"{self.name} has no models yet: give checkpoints=[...], or evaluate it on a region task")

    def reset(self, seed=None):
        self._require_models()
        self._states = [net.initial_state(1) for net in self.nets]

    def act(self, observation, privileged=None):
        self._require_models()
        x = preprocess({k: v[None, None] for k, v in observation.items()})
        means = []
        with torch.no_grad():
            for i, net in enumerate(self.nets):
                feat, self._states[i] = net.unroll(x, torch.zeros(1, 1, dtype=torch.bool), self._states[i])
                means.append(net.heads(feat[0])[0].mean)
        stacked = torch.stack(means)
        combined = stacked.mean(0) if self.combine == "mean" else torch.quantile(stacked, 0.5, dim=0)
        return as_numpy_action(combined[0])


def shipped_combine_rule(folder: Path) -> str:
    """The `combine` rule a shipped ensemble folder's meta.json names ("mean" when it names none)."""
    meta = folder / "meta.json"
    try:
        rule = json.loads(meta.read_text()).get("combine", "mean") if meta.exists() else "mean"
    except (json.JSONDecodeError, AttributeError) as exc:
        raise AgentError(f"{meta} is not a JSON object ({exc})") from None
    return check_combine_rule(rule, where=f"{meta}: ")


def check_combine_rule(rule, where: str = "") -> str:
    """The one check of an ensemble's `combine` rule (kwarg, shipped meta.json, packaging)."""
    if rule not in LSTMEnsembleAgent.COMBINE_RULES:
        raise AgentError(f"{where}combine must be one of {list(LSTMEnsembleAgent.COMBINE_RULES)}, got {rule!r}")
    return rule


def ensemble_members(folder: Path) -> list[Path]:
    """member1.pt, member2.pt, ... of a shipped ensemble folder (`<models_dir>/region<N>/`), by number."""
    found = [(p.stem[len("member"):], p) for p in folder.glob("member*.pt")]
    return [p for n, p in sorted((int(n), p) for n, p in found if n.isdigit())]


def policy_action(dist, rng: torch.Generator | None) -> torch.Tensor:
    """The greedy action, or with a generator a draw from the policy (what training acts with);
    `dist` is what `LocalRegionNet.heads` returns."""
    if rng is None:
        return dist.mean
    return dist.to_action(dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=rng))
