# TRPO on Pendulum-v1 (continuous torque, TanhNormal policy with state-independent log-std), with
# observation normalization; sb3-contrib's TRPO defaults otherwise (GAE λ 0.95, δ 0.01, 15 CG steps).
algorithm: trpo
seed: 0
env:
  id: Pendulum-v1
  num_envs: 8
  normalize_obs: true
collector:
  frames_per_batch: 2048
  total_frames: 200704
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
  init_log_std: -0.5
trpo:
  max_kl: 0.01
  cg_iterations: 15
  damping: 0.1
optim:
  lr: 1.0e-3
  critic_lr: 1.0e-3
  epochs: 10
  num_minibatches: 16
  max_grad_norm: null
eval:
  interval: 10
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
