# TRPO on Pendulum-v1 at RL Zoo's settings (rl-baselines3-zoo hyperparams/trpo.yml, Pendulum-v1): 2 envs ×
# 1024 steps, γ 0.9, 15 critic epochs, gSDE resampled every 4 steps, 1e5 steps; sb3-contrib's TRPO defaults
# otherwise (GAE λ 0.95, standardized advantages, δ = 0.01, 15 CG steps, damping 0.1, backtracking 0.8 × 10,
# critic Adam 1e-3 on 128-sample minibatches) and SB3's policy defaults (64×64 tanh, orthogonal init,
# log_std_init 0, a Normal policy whose actions reach the env clipped).
algorithm: trpo
seed: 0
env:
  id: Pendulum-v1
  num_envs: 2
collector:
  frames_per_batch: 2048
  total_frames: 102400
estimator:
  name: gae
  gamma: 0.9
  lmbda: 0.95
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: normal_clipped
  exploration: gsde
  sde_sample_freq: 4
  init_log_std: 0.0
  init: orthogonal
trpo:
  max_kl: 0.01
  cg_iterations: 15
  damping: 0.1
  backtrack_coeff: 0.8
  max_backtracks: 10
optim:
  lr: 1.0e-3
  critic_lr: 1.0e-3
  epochs: 15
  num_minibatches: 16
  max_grad_norm: null
eval:
  interval: 10
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
