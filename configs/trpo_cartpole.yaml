# TRPO on CartPole-v1 with sb3-contrib's TRPO defaults where they map onto ours: 2048 frames per update,
# GAE(γ 0.99, λ 0.95) with standardized advantages, δ = 0.01, 15 conjugate-gradient iterations, damping 0.1,
# backtracking 0.8 × 10; the critic fitted by Adam 1e-3 for 10 epochs of 128-sample minibatches.
algorithm: trpo
seed: 0
env:
  id: CartPole-v1
  num_envs: 8
collector:
  frames_per_batch: 2048
  total_frames: 100352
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
trpo:
  max_kl: 0.01
  cg_iterations: 15
  damping: 0.1
  backtrack_coeff: 0.8
  max_backtracks: 10
  line_search: true
optim:
  name: adam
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
  run_dir: runs
  checkpoint_interval: 10
