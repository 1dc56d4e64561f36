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
  cost_transform: none
  total_timesteps: 300000

# Paper scenario 1 (N drawn in [5, 15], K = 2, M = 2): 15 slots per copy, padding masked.
# Reward: team cost J on a log scale, -log(J + 1e-5) for every robot (envs.LogCostReward).
# PPO from scratch did not learn within the budget, with either reward tried:
#   * individual cost on a log scale: robots learn to shed their cell's mass onto the others
#     (own J_i falls, the held-out team J rose from ~2 to ~4e4 within 150k timesteps);
#   * team cost on a log scale (below, with --bc-teacher none): held-out J rose from 2.3 to 29
#     within 450k timesteps, worse than staying put.
# (A from-scratch recipe that does learn, with a log-delta reward and a centroid feature:
# ppo_scratch.yml.)
# So the actor is warm-started by DAgger imitation of the Lloyd baseline (training/imitation.py;
# Lloyd's move is a function of the local observation), then fine-tuned by PPO with a small
# step size and exploration. Episodes of 250 steps (teams settle within about 200; the policy
# sees no clock, so the time limit is bootstrapped); evaluation uses the paper's 500.
# Quadrature tau = 32 for training speed (about 3x faster than tau = 8; measured against
# tau = 2 on paper-1 draws: team cost within 4e-5 relative, centroids within 3e-4 of the
# region's half-width, far below a step of v_max dt = 0.01); evaluation uses the env default.
# Timesteps count robot slots (15 per env step).
paper1:
  env_kwargs: {tau: 32.0}
  max_cycles: 250
  reward: team
  cost_transform: log
  log_eps: 1.0e-5
  n_envs: 4
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  net_arch: [128, 128]
  log_std_init: -0.5
  bc_teacher: lloyd
  bc_rounds: 4
  bc_episodes: 6
  bc_epochs: 30
  bc_log_std: -1.5
  learning_rate: 3.0e-5
  clip_range: 0.1
  learning_rate_schedule: linear
  total_timesteps: 1200000
  checkpoint_freq: 150000
  eval_freq: 150000
