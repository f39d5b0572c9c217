# A2C on MountainCarContinuous-v0, after RL Zoo's A2C settings for it where they map onto ours: 4 envs,
# 100-step rollouts with n-step returns over each rollout (SB3's gae_lambda = 1), RMSprop 7e-4,
# vf_coef 0.5, max_grad_norm 0.5, log-std initialized at 0, observation normalization, no shaping.
# (The Zoo also normalizes rewards and explores with gSDE, resampled every 16 steps; we do neither.)
# Measured: ≥ 90 at 10k steps for seeds 0 and 1, at 20k for seed 2.
algorithm: a2c
seed: 0
env:
  id: MountainCarContinuous-v0
  num_envs: 4
  normalize_obs: true
collector:
  frames_per_batch: 400
  total_frames: 100000
estimator:
  name: n_step
  n: 100
  windows: rollout
  gamma: 0.99
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: tanh_normal
  init_log_std: 0.0
loss:
  entropy_coeff: 0.0
  critic_coeff: 0.5
  normalize_advantage: false
optim:
  name: rmsprop
  lr: 7.0e-4
  critic_lr: 7.0e-4
  eps: 1.0e-5
  max_grad_norm: 0.5
eval:
  interval: 25
  episodes: 10
logger:
  backend: csv
  log_interval: 5
  checkpoint_interval: 50
