"""Environment ids for ``gymnasium.make`` and ``pettingzoo.make`` (registered on import).

Every id of `ENV_IDS` and `DELIVERY_IDS` (README tables them) exists in three registries, with
string entry points (nothing is imported until an environment is made):

- Gymnasium: the centralised single-agent view `supply_env.envs.gym.SupplyCoverageEnv` (made by
  `supply_env.envs.gym.gym_env`, which names the accepted keywords on a typo),
  ``gymnasium.make("supply_env/SupplyCoverage-v0")``, with ``max_episode_steps``.
- PettingZoo, parallel: `supply_env.envs.parallel.parallel_env`, ``pettingzoo.make("parallel", id)``.
- PettingZoo, AEC: `supply_env.envs.parallel.aec_env`, ``pettingzoo.make("aec", id)``.

The hardware arena is 9 m wide and its robots start about 3 m from the demands, hence twice
the paper's 500 steps. There the cost starts near 1e52, beyond the float32 that RL libraries
store rewards in (a raw reward would become -inf), so those ids reward ``-log(1 + cost)``
(`ID_KWARGS`; ``info`` keeps the raw cost, ``reward_transform="none"`` the raw reward).
"""

from __future__ import annotations

import gymnasium
import pettingzoo

__all__ = ["register_all", "ENV_IDS", "DELIVERY_IDS", "ID_KWARGS", "NAMESPACE"]

NAMESPACE = "supply_env"

#: id -> (scenario, episode length in steps).
ENV_IDS: dict[str, tuple[str, int]] = {
    f"{NAMESPACE}/SupplyCoverage-v0": ("paper1", 500),
    f"{NAMESPACE}/SupplyCoveragePaper1-v0": ("paper1", 500),
    f"{NAMESPACE}/SupplyCoveragePaper2-v0": ("paper2", 500),
    f"{NAMESPACE}/SupplyCoverageHardware1-v0": ("hardware1", 1000),
    f"{NAMESPACE}/SupplyCoverageHardware2-v0": ("hardware2", 1000),
}

#: id -> (scenario, episode length in steps) of the delivery variant: ``delivery=True`` with the
#: `supply_env.control.delivery.Delivery` defaults (docs/delivery.md).
DELIVERY_IDS: dict[str, tuple[str, int]] = {
    f"{NAMESPACE}/SupplyDelivery-v0": ("paper1", 500),
    f"{NAMESPACE}/SupplyDeliveryPaper1-v0": ("paper1", 500),
    f"{NAMESPACE}/SupplyDeliveryPaper2-v0": ("paper2", 500),
}

#: id -> keywords the id passes beyond its scenario and length.
ID_KWARGS: dict[str, dict[str, str]] = {
    f"{NAMESPACE}/SupplyCoverageHardware1-v0": {"reward_transform": "log1p"},
    f"{NAMESPACE}/SupplyCoverageHardware2-v0": {"reward_transform": "log1p"},
}


def register_all() -> None:
    """Register every id of `ENV_IDS` and `DELIVERY_IDS` with Gymnasium and PettingZoo (idempotent)."""
    ids = [(env_id, steps, {"scenario": scenario}) for env_id, (scenario, steps) in ENV_IDS.items()]
    ids += [
        (env_id, steps, {"scenario": scenario, "delivery": True}) for env_id, (scenario, steps) in DELIVERY_IDS.items()
    ]
    for env_id, steps, base in ids:
        kwargs = {**base, **ID_KWARGS.get(env_id, {})}
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="supply_env.envs.gym:gym_env",
                max_episode_steps=steps,
                # the env itself ends there too, so that stepping past the end raises
                kwargs={**kwargs, "max_cycles": steps},
            )
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register(
                "parallel", env_id, "supply_env.envs.parallel:parallel_env", max_cycles=steps, kwargs=kwargs
            )
        if env_id not in pettingzoo.aec_registry:
            pettingzoo.register("aec", env_id, "supply_env.envs.parallel:aec_env", max_cycles=steps, kwargs=kwargs)
