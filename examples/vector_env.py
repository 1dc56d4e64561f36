"""Many copies at once: the vector env with the batched QP policy.

Run:  python examples/vector_env.py
`vector_env` steps E copies as (E, N, ...) arrays, one compiled coverage call per step, and
resets a copy in the step that ends its episode (same-step autoreset, as Gymnasium's vector
envs). Robots absent from a copy's team have zero observations and reward.
"""

import numpy as np

import supply_env
from supply_env.policies.scripted import BatchedQPPolicy

venv = supply_env.vector_env(scenario="paper1", num_envs=8, max_cycles=50)
policy = BatchedQPPolicy(venv)
observations, info = venv.reset(seed=0)
print(f"observations {observations.shape} (copies, robots, features); actions {venv.action_space.shape}")

episodes = 0
for _ in range(120):
    observations, rewards, terminations, truncations, info = venv.step(policy(observations))
    # rewards, terminations, truncations: (copies, robots); a copy's robots end together
    episodes += int(np.sum((terminations | truncations).all(axis=1)))
print(f"{episodes} episodes of 50 steps finished in 120 steps of 8 copies")
assert episodes == 16
