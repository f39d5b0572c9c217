# A2C on Hopper-v5 at RL Zoo's settings: entry Hopper-v4 of hyperparams/a2c.yml in
# rl-baselines3-zoo (DLR-RM) @ 22e3ff2 (2026-04-23); gymnasium 1.4 ships -v5 of the same robot (same spaces).
# RL Zoo's `normalize: true` (VecNormalize: running obs mean/std, clip 10, and return-based reward
# normalization with the algorithm's γ, clip 10) -> env.running_obs_norm + env.normalize_reward.
# SB3's default policy for a Box: a Normal with state-independent log-std, the action clipped to the box
# before the env, the unclipped sample's log-prob trained -> model.continuous_distribution: normal_clipped.
# VecNormalize counts the observations the policy acts on (each reset one, no terminal one) ->
# env.obs_norm_counts: policy (pg_torchrl/envs/obs_norm.py). Left different (small): the statistics are
# computed from float32 copies of MuJoCo's float64.
# RL Zoo's MuJoCo A2C entries set only normalize and n_timesteps 1e6; the rest is SB3's A2C defaults:
# n_envs 1 (RL Zoo's default), n_steps 5 -> collector.frames_per_batch 5 and the n-step estimator with
# n 5 over rollout windows (gae_lambda 1.0 over a 5-step rollout is exactly that); gamma 0.99;
# RMSprop lr 7e-4 (constant), alpha 0.99, eps 1e-5 -> optim.*; vf_coef 0.5 -> loss.critic_coeff;
# ent_coef 0; max_grad_norm 0.5; normalize_advantage false; policy: SB3's defaults (Tanh, [64, 64] separate,
# orthogonal init, log_std_init 0).
# n_timesteps 1e6 -> 1000000 (200000 updates of 5 steps).
# Not mapped otherwise: nothing known.
algorithm: a2c
seed: 0
env:
  id: Hopper-v5
  num_envs: 1
  running_obs_norm: true
  obs_norm_counts: policy
  normalize_reward: true
collector:
  frames_per_batch: 5
  total_frames: 1000000
estimator:
  name: n_step
  n: 5
  windows: rollout
  gamma: 0.99
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: normal_clipped
  init_log_std: 0.0
  init: orthogonal
loss:
  entropy_coeff: 0.0
  critic_coeff: 0.5
  loss_critic_type: l2
  normalize_advantage: false
optim:
  name: rmsprop
  lr: 7.0e-4
  critic_lr: 7.0e-4
  eps: 1.0e-5
  rmsprop_alpha: 0.99
  max_grad_norm: 0.5
eval:
  interval: 10240  # every 51200 steps
  episodes: 10
logger:
  backend: csv
  log_interval: 100  # short batches: one logger write per 100 updates
  checkpoint_interval: 2000
