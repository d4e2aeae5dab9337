"""The agents that run the DAgger recipe's models: the same network and observation as `lstm_ppo`,
other weights (`shipped/models/lstm_dagger/region<N>.pt`, see its README.md).

* `lstm_dagger`: on a region task, that region's shipped DAgger model (or any `checkpoint=PATH`);
* `distributed_lstm_dagger` ‡: the paper's distributed agent driving the four DAgger models, with the
  shared region classifier (`shipped/models/region_classifier.pt`);
* `lstm_dagger_ppo` and `distributed_lstm_dagger_ppo` ‡: the same on the DAgger models fine-tuned by
  PPO with the environment's reward (`fine_tune.py`, `shipped/models/lstm_dagger_ppo/`);
* `lstm_dagger_ensemble`: a region's DAgger models driving as one, the mean of their actions
  (`shipped/models/lstm_dagger_ensemble/region<N>/`, where it beat the single model on validation).

A student trained with a memory input (`--memory-beams`, beyond Fig. 1) runs as `lstm_dagger` with
`checkpoint=PATH`: the agent computes the scan its network reads.
"""

from __future__ import annotations

from factorynav.baselines.distributed.agent import DistributedLSTMPPOAgent
from factorynav.baselines.lstm_ppo.agent import LSTMEnsembleAgent, LSTMPPOAgent
from factorynav import shipped
from factorynav.benchmark.agents import register_agent

DAGGER_MODELS_DIR = shipped.models("lstm_dagger")
FINE_TUNED_MODELS_DIR = shipped.models("lstm_dagger_ppo")
ENSEMBLE_MODELS_DIR = shipped.models("lstm_dagger_ensemble")


@register_agent("lstm_dagger")
class LSTMDaggerAgent(LSTMPPOAgent):
    """The Fig. 1 network trained by DAgger from the privileged cost-to-go expert (vision only at test time)."""

    version = "1"
    models_dir = DAGGER_MODELS_DIR


@register_agent("distributed_lstm_dagger")
class DistributedLSTMDaggerAgent(DistributedLSTMPPOAgent):
    """The distributed agent (recognition, channel-graph route, hand-over) on the four DAgger region models."""

    version = "2"  # 2: the shared CNN region classifier (1: an MLP on the DAgger models' embeddings)
    default_models = DAGGER_MODELS_DIR


@register_agent("lstm_dagger_ppo")
class LSTMDaggerPPOAgent(LSTMPPOAgent):
    """The DAgger model of a region fine-tuned by PPO with the environment's reward (eq. 2)."""

    version = "1"
    models_dir = FINE_TUNED_MODELS_DIR


@register_agent("distributed_lstm_dagger_ppo")
class DistributedLSTMDaggerPPOAgent(DistributedLSTMPPOAgent):
    """The distributed agent on the four fine-tuned DAgger region models."""

    version = "1"
    default_models = FINE_TUNED_MODELS_DIR


@register_agent("lstm_dagger_ensemble")
class LSTMDaggerEnsembleAgent(LSTMEnsembleAgent):
    """A region's DAgger students (seeds and teacher variants) averaged: the mean of their actions."""

    version = "1"
    models_dir = ENSEMBLE_MODELS_DIR
