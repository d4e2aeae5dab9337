"""factorynav.baselines: the agents that ship with FactoryNav (importing registers them)."""

from factorynav.baselines import oracle, random_agent, reactive  # noqa: F401
