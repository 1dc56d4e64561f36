# Table I scenario 1 with the delivery variant at its defaults (docs/delivery.md); the keys are
# TaskConfig's (supply_env/benchmarl/__init__.py), passed to supply_env.vector_env.
scenario: paper1
max_steps: 500
reward: individual
reward_transform: log1p
tau: null
delivery: {}
