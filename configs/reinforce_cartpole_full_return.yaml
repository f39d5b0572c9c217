# REINFORCE with the full-episode return R(τ) on CartPole-v1 (the seed's Figure 1, full-return curve).
algorithm: reinforce
seed: 0
env:
  id: CartPole-v1
  num_envs: 8
collector:
  frames_per_batch: 4000
  total_frames: 200000
estimator:
  name: full_return
  gamma: 0.99
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: false
optim:
  lr: 1.0e-2
  max_grad_norm: 1.0
eval:
  interval: 5
  episodes: 10
logger:
  backend: csv
  run_dir: runs
  checkpoint_interval: 5
