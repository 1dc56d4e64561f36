"""Environment ids for ``gymnasium.make`` and ``pettingzoo.make`` (registered on import).

Every id exists in three registries, with string entry points (nothing is imported until an
environment is made):

- Gymnasium: the centralised single-agent view `supply_env.gym_env.SupplyCoverageEnv` (made by
  `supply_env.gym_env.gym_env`, which names the accepted keywords on a typo),
  ``gymnasium.make("supply_env/SupplyCoverage-v0")``, with ``max_episode_steps``.
- PettingZoo, parallel: `supply_env.env.parallel_env`, ``pettingzoo.make("parallel", id)``.
- PettingZoo, AEC: `supply_env.env.aec_env`, ``pettingzoo.make("aec", id)``.

==================================  ==============  ===========
id (namespace ``supply_env/``)      scenario        steps
==================================  ==============  ===========
``SupplyCoverage-v0``               ``"paper1"``    500
``SupplyCoveragePaper1-v0``         ``"paper1"``    500
``SupplyCoveragePaper2-v0``         ``"paper2"``    500
``SupplyCoverageHardware1-v0``      ``"hardware1"`` 1000
``SupplyCoverageHardware2-v0``      ``"hardware2"`` 1000
==================================  ==============  ===========

The paper gives no horizon; 500 steps of 0.1 s (SPEC §6) let the cost settle on the 2 m
square. The hardware arena is 9 m wide and the robots start at its centre, about 3 m from
the demands: at 0.1 m/s the trip alone takes about 300 steps, hence twice the horizon.
"""

from __future__ import annotations

import gymnasium
import pettingzoo

__all__ = ["register_all", "ENV_IDS", "NAMESPACE"]

NAMESPACE = "supply_env"

#: id -> (scenario, episode length in steps).
ENV_IDS: dict[str, tuple[str, int]] = {
    f"{NAMESPACE}/SupplyCoverage-v0": ("paper1", 500),
    f"{NAMESPACE}/SupplyCoveragePaper1-v0": ("paper1", 500),
    f"{NAMESPACE}/SupplyCoveragePaper2-v0": ("paper2", 500),
    f"{NAMESPACE}/SupplyCoverageHardware1-v0": ("hardware1", 1000),
    f"{NAMESPACE}/SupplyCoverageHardware2-v0": ("hardware2", 1000),
}


def register_all() -> None:
    """Register every id of `ENV_IDS` with Gymnasium and PettingZoo (idempotent)."""
    for env_id, (scenario, steps) in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="supply_env.gym_env:gym_env",
                max_episode_steps=steps,
                # the env itself ends there too, so that stepping past the end raises
                kwargs={"scenario": scenario, "max_cycles": steps},
            )
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register(
                "parallel", env_id, "supply_env.env:parallel_env", max_cycles=steps, kwargs={"scenario": scenario}
            )
        if env_id not in pettingzoo.aec_registry:
            pettingzoo.register(
                "aec", env_id, "supply_env.env:aec_env", max_cycles=steps, kwargs={"scenario": scenario}
            )
