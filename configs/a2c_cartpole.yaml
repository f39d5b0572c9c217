# A2C on CartPole-v1 with Stable-Baselines3's A2C settings (RL Zoo: 8 envs, ent_coef 0; SB3 defaults:
# n_steps 5, RMSprop lr 7e-4 alpha 0.99 eps 1e-5, vf_coef 0.5, max_grad_norm 0.5, separate 64×64 tanh nets).
# One collector batch = 8 envs × 5 steps = one n-step rollout segment; advantages Rₜ⁽⁵⁾ − V(sₜ). Orthogonal
# init as SB3 (gain √2 hidden, 0.01 policy output, 1 value output).
algorithm: a2c
seed: 0
env:
  id: CartPole-v1
  num_envs: 8
collector:
  frames_per_batch: 40
  total_frames: 200000
estimator:
  name: n_step
  n: 5
  windows: rollout
  gamma: 0.99
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  shared: false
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
  interval: 250
  episodes: 10
logger:
  backend: csv
  run_dir: runs
  log_interval: 25  # short batches: one logger write per 25 updates
  checkpoint_interval: 500
