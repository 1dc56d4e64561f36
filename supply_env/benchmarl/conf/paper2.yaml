# Table I scenario 2 (M = 2...4 demand masses); the keys are TaskConfig's
# (supply_env/benchmarl/__init__.py), passed to supply_env.vector_env.
scenario: paper2
max_steps: 500
reward: individual
reward_transform: log1p
tau: null
delivery: null
