# The any-team set policy as residual RL on Lloyd's step (training/residual_policy.py;
# docs/training.md, "Residual on Lloyd"): ppo_set.yml's recipe, with the step features in the
# observation (env_kwargs step_features: Lloyd's step, the coupling step, the rest of the local
# descent direction of J, and the episode's clock; docs/maths.md §5.4) and the mean action
# (1 + alpha) lloyd + beta coupling + r, the gains (alpha, beta) and r read out of the network
# from zero: the untrained policy is Lloyd's controller, and PPO learns the correction.
# log_std_init -2.5 explores around it (std 0.08 of v_max). The gains explore too
# (residual_gain_noise 0.3: noise on alpha and beta, along Lloyd's and the coupling step) and
# have a learned schedule over the episode's clock (residual_gain_bins 11); target_kl 0.05
# brakes the first updates, where one seed diverged without it. Nothing is imitated. 600k
# timesteps (docs/training.md, "Residual on Lloyd"). The committed any-team is
#   supply-env train --hyperparams training/hyperparams/ppo_set_residual.yml --scenario mixed --seed 1

defaults:
  policy_arch: set
  set_centroid_gain: 100.0
  residual_lloyd: true
  residual_gain_noise: 0.3
  residual_gain_bins: 11
  target_kl: 0.05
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
  log_std_init: -2.5
  reward: difference
  cost_transform: log_delta
  log_eps: 1.0e-5
  obs_features: none
  env_kwargs: {tau: 32.0, demand_slots: 4, step_features: true}
  max_cycles: 500
  learning_rate_schedule: linear
  n_envs: 4
  eval_episodes: 8
  eval_freq: 50000
  checkpoint_freq: 50000

mixed:
  total_timesteps: 600000
