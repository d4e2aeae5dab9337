"""`lstm_ppo`: the local region model as a benchmark agent (greedy: the policy's mean action)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from factorynav.baselines.lstm_ppo.model import LocalRegionNet, NetConfig, as_numpy_action, preprocess
from factorynav.benchmark.agents import Agent, register_agent


@register_agent("lstm_ppo")
class LSTMPPOAgent(Agent):
    """The paper's local region model (CNN + stacked LSTM + PPO) from a checkpoint."""

    version = "0"

    def __init__(self, checkpoint: str | None = None):
        if checkpoint is None:
            raise ValueError("lstm_ppo needs checkpoint=PATH (a best.pt/last.pt written by "
                             "factorynav.baselines.lstm_ppo.train); no trained models ship yet")
        from factorynav.baselines.lstm_ppo.train import load_checkpoint

        ck = load_checkpoint(checkpoint)
        self.net = LocalRegionNet(NetConfig(**ck["config"]["net"]))
        self.net.load_state_dict(ck["model"])
        self._hash = hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest()
        self.net.eval()
        self.reset()

    @classmethod
    def from_network(cls, net: LocalRegionNet) -> "LSTMPPOAgent":
        agent = cls.__new__(cls)
        agent.net, agent._hash = net, None
        agent.reset()
        return agent

    @property
    def checkpoint_hash(self):
        return self._hash

    def reset(self, seed=None):
        self._state = self.net.initial_state(1)

    def act(self, observation, privileged=None):
        x = preprocess({k: v[None, None] for k, v in observation.items()})
        with torch.no_grad():
            feat, self._state = self.net.unroll(x, torch.zeros(1, 1, dtype=torch.bool), self._state)
            dist, _ = self.net.heads(feat[0])
        return as_numpy_action(dist.mean[0])
