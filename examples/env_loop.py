"""The PettingZoo loop: the paper's QP controller drives a team on paper scenario 1.

Run:  python examples/env_loop.py
Every robot is an agent; a robot reads its local observation and gets minus its own cost (eq. 9)
as reward. `QPPolicy` reads the env's true state instead of the observations (it is the
analytic reference), so it works with any observation layout.
"""

import supply_env
from supply_env.policies.scripted import QPPolicy

env = supply_env.parallel_env(scenario="paper1", max_cycles=100)
policy = QPPolicy(env)
observations, infos = env.reset(seed=0)
first_cost = next(iter(infos.values()))["team_cost"]

while env.agents:
    actions = policy(observations)  # {agent: (2,) velocity as a fraction of v_max}
    observations, rewards, terminations, truncations, infos = env.step(actions)

present = [agent for agent, info in infos.items() if info["present"]]
last_cost = infos[present[0]]["team_cost"]
print(f"{len(present)} robots drawn; team cost J: {first_cost:.4g} at reset -> {last_cost:.4g} after 100 steps")
assert last_cost < first_cost
