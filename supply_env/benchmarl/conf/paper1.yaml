# Table I scenario 1 (N = 5...15 robots, 15 roster slots); the keys are TaskConfig's
# (supply_env/benchmarl/__init__.py), passed to supply_env.vector_env.
scenario: paper1
max_steps: 500
reward: individual
reward_transform: log1p
tau: null
delivery: null
