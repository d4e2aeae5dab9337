"""factorynav.baselines: the agents that ship with FactoryNav (importing registers them)."""

from factorynav.baselines import oracle, random_agent, reactive  # noqa: F401
from factorynav.baselines.lstm_ppo import agent as lstm_ppo_agent  # noqa: F401
from factorynav.baselines.distributed import agent as distributed_agent  # noqa: F401
from factorynav.baselines.dagger import agent as dagger_agent, expert as dagger_expert  # noqa: F401
