"""Known against hidden capacities (the paper's Fig. 2 question) on a few seeded episodes.

Run:  python examples/compare_policies.py
Runs the QP controller, its Hidden Capacity baseline and Lloyd on the same seeded paper-1
episodes through the PettingZoo env and prints the final team cost J of each (lower is better).
For many episodes, tables and plots use `supply-env evaluate` instead.
"""

import numpy as np

import supply_env
from supply_env.policies.scripted import LloydPolicy, QPPolicy

SEEDS = range(10000, 10003)  # held-out seeds, as `supply-env evaluate` uses
POLICIES = {
    "qp": lambda env: QPPolicy(env),
    "qp-hidden": lambda env: QPPolicy(env, hidden_capacity=True),
    "lloyd": lambda env: LloydPolicy(env),
}


def final_cost(make_policy, seed: int) -> float:
    env = supply_env.parallel_env(scenario="paper1", max_cycles=150)
    policy = make_policy(env)
    observations, infos = env.reset(seed=seed)
    while env.agents:
        observations, _, _, _, infos = env.step(policy(observations))
    return next(info["team_cost"] for info in infos.values() if info["present"])


table = {name: [final_cost(make, seed) for seed in SEEDS] for name, make in POLICIES.items()}
print("final J after 150 steps (lower is better)")
print("seed    " + "".join(f"{name:>12s}" for name in table))
for k, seed in enumerate(SEEDS):
    print(f"{seed:<8d}" + "".join(f"{costs[k]:12.4g}" for costs in table.values()))
ratio = np.median(np.array(table["qp-hidden"]) / np.array(table["qp"]))
print(f"median hidden / known: {ratio:.3g}")
