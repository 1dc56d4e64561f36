# The permutation-invariant set policy (training/set_policy.py; docs/training.md, "A policy for
# any team"): PPO from scratch, the difference reward of ppo_scratch.yml, and an observation
# whose size fixes neither the team nor the demand count:
#   supply-env train --hyperparams training/hyperparams/ppo_set.yml --scenario paper1 --seed 0
# demand_slots 4 is paper2's largest M, so one model reads paper1 and paper2 (both K = 2); with
# more demands than slots each robot sees its 4 nearest. The set policy scales its own inputs
# (normalize_obs false: per-entry statistics differ from slot to slot) and reads the centroid
# offsets from its demand tokens (obs_features none). comm_radius is left unset (every robot in
# reach, nearest 6); it is an ablation of issue 24. Not trained yet: no committed model uses it.

defaults:
  policy_arch: set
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
  max_cycles: 200
  n_envs: 4
  eval_episodes: 4
  eval_freq: 50000
  checkpoint_freq: 50000
