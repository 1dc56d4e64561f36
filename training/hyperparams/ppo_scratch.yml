# PPO from scratch (no imitation, no teacher, no scripted policy in the loop):
#   supply-env train --hyperparams training/hyperparams/ppo_scratch.yml --scenario paper1 --seed 0
# The recipe and the ablations behind each choice: docs/training.md, "PPO from scratch".
#
# Reward: a difference reward on the team's log cost, log(J_t+1^-i + eps) - log(J_t+1 + eps) for
# robot i, where J_t+1^-i is the team cost had robot i alone stood still (training/shaping.py):
# robot i is credited with what its own move did to the paper's team cost J, and the other
# robots' moves cancel out of its reward. Observation: the env's layout plus the mass-weighted
# centroid offset of the robot's own cells (obs_features: centroid).
# Timesteps count robot slots (15 per env step on paper1). Training uses quadrature tau = 32
# (ppo.yml explains why); evaluation uses the env default.

defaults:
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
  normalize_obs: true
  normalize_reward: true
  bc_teacher: null
  log_std_init: 0.0
  reward: difference
  cost_transform: log_delta
  log_eps: 1.0e-5
  obs_features: centroid
  env_kwargs: {tau: 32.0}
  max_cycles: 200
  n_envs: 4
  eval_episodes: 4
  eval_freq: 50000
  checkpoint_freq: 50000

paper1:
  total_timesteps: 600000

paper2:
  total_timesteps: 600000
