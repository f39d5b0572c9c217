# TRPO on MountainCarContinuous-v0 (TanhNormal policy with state-independent log-std, observation
# normalization, orthogonal init, no shaping); sb3-contrib's TRPO defaults otherwise (GAE λ 0.95, 15 CG
# steps, damping 0.1, critic: 10 epochs of Adam 1e-3) but δ = 0.02. Seed 0 with default init and δ 0.01
# settled on doing nothing (return −0.0: the action cost wins before the flag is ever found). With these
# settings: ≥ 90 at 10k steps (seeds 0, 2) and 41k (seed 1).
algorithm: trpo
seed: 0
env:
  id: MountainCarContinuous-v0
  num_envs: 8
  normalize_obs: true
collector:
  frames_per_batch: 2048
  total_frames: 53248
estimator:
  name: gae
  gamma: 0.99
  lmbda: 0.95
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: tanh_normal
  init_log_std: 0.0
  init: orthogonal
trpo:
  max_kl: 0.02
  cg_iterations: 15
  damping: 0.1
optim:
  lr: 1.0e-3
  critic_lr: 1.0e-3
  epochs: 10
  num_minibatches: 16
  max_grad_norm: null
eval:
  interval: 5
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
