# PPO hyperparameters as data, RL Baselines3 Zoo style.
#
# Keys are TrainConfig.scenario values; "defaults" applies to every scenario and the
# scenario's entry overrides it. Command-line flags override both. Values are plain YAML
# (numbers, strings, lists, mappings) and are type-checked against TrainConfig; an unknown
# key is an error. Write floats with a dot or let the loader coerce them ("3e-4" is a string
# in YAML 1.1 and is converted to float for float fields).

defaults:
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  learning_rate: 3.0e-4
  net_arch: [64, 64]
  activation: tanh
  normalize_obs: true
  normalize_reward: true

# MPE2 simple_spread_v3 (N = 3, continuous): a well-known reference env to check the plumbing.
mpe2_simple_spread:
  max_cycles: 25
  n_envs: 8
  n_steps: 64
  batch_size: 512
  total_timesteps: 300000

# Paper scenario 1 (N drawn in [5, 15], K = 2, M = 2): 15 slots per copy, padding masked.
paper1:
  max_cycles: 500
  n_envs: 4
  total_timesteps: 2000000
