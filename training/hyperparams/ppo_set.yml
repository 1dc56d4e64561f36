# The permutation-invariant set policy (training/set_policy.py; docs/training.md, "A policy for
# any team"): PPO from scratch, the difference reward of ppo_scratch.yml, and an observation
# whose size fixes neither the team nor the demand count. The run of docs/training.md is
#   supply-env train --hyperparams training/hyperparams/ppo_set.yml --scenario mixed --seed 0
# demand_slots 4 is paper2's largest M, so one model reads paper1 and paper2 (both K = 2); with
# more demands than slots each robot sees its 4 nearest. The set policy scales its own inputs
# (normalize_obs false: per-entry statistics differ from slot to slot) and reads the centroid
# offsets from its demand tokens (obs_features none), also as tanh(100 x offset), the step to
# the centroid in full-speed steps (set_centroid_gain; without it the first runs ended 3-6x
# higher on validation). Episodes of the held-out length (500 steps); tau 32 is the cheaper
# quadrature for training (the held-out table uses 16). comm_radius is left unset (every robot
# in reach, nearest 6); it is an ablation of issue 24. No committed model uses this recipe yet.

defaults:
  policy_arch: set
  set_centroid_gain: 100.0
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  learning_rate: 3.0e-4
  net_arch: [128, 128]
  activation: tanh
  normalize_obs: false
  normalize_reward: true
  bc_teacher: null
  log_std_init: 0.0
  reward: difference
  cost_transform: log_delta
  log_eps: 1.0e-5
  obs_features: none
  env_kwargs: {tau: 32.0, demand_slots: 4}
  max_cycles: 500
  learning_rate_schedule: linear
  n_envs: 4
  eval_episodes: 8
  eval_freq: 100000
  checkpoint_freq: 100000

mixed:
  total_timesteps: 1000000
