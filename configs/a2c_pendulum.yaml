# A2C on Pendulum-v1 (continuous torque), after RL Zoo's A2C Pendulum settings where they map onto ours:
# 8 envs, 8-step rollouts, γ 0.9, RMSprop 7e-4, vf_coef 0.4, max_grad_norm 0.5, observation normalization,
# log-std initialized at −2, return-based reward normalization (VecNormalize's, clip 10). (The Zoo also uses
# gSDE; we do not.) Seed 0, 1M steps: final eval −1705.4 without reward normalization, −148.8 with it.
algorithm: a2c
seed: 0
env:
  id: Pendulum-v1
  num_envs: 8
  normalize_obs: true
  normalize_reward: true
collector:
  frames_per_batch: 64
  total_frames: 1000000
estimator:
  name: n_step
  n: 8
  windows: rollout
  gamma: 0.9
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: tanh_normal
  init_log_std: -2.0
loss:
  entropy_coeff: 0.0
  critic_coeff: 0.4
  normalize_advantage: false
optim:
  name: rmsprop
  lr: 7.0e-4
  critic_lr: 7.0e-4
  eps: 1.0e-5
  max_grad_norm: 0.5
eval:
  interval: 1000
  episodes: 10
logger:
  backend: csv
  log_interval: 25  # short batches: one logger write per 25 updates
  checkpoint_interval: 1000
