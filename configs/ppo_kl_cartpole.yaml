# The KL-penalized surrogate (the seed's TRPO section; PPO paper §4: adaptive β, d_targ = 0.01, β₀ = 1)
# on CartPole-v1, with the rest of ppo_cartpole.yaml's settings (RL Zoo's PPO CartPole: 8 envs × 32 steps,
# 20 epochs of the whole 256-frame batch, GAE(0.98, 0.8), lr lin_1e-3, Adam eps 1e-5, max_grad_norm 0.5).
algorithm: ppo_kl
seed: 0
env:
  id: CartPole-v1
  num_envs: 8
collector:
  frames_per_batch: 256
  total_frames: 100096
estimator:
  name: gae
  gamma: 0.98
  lmbda: 0.8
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
  normalize_advantage: true  # per minibatch
ppo_kl:
  beta: 1.0
  target_kl: 0.01
  anneal_lr: true
optim:
  name: adam
  lr: 1.0e-3
  critic_lr: 1.0e-3
  eps: 1.0e-5
  max_grad_norm: 0.5
  epochs: 20
  num_minibatches: 1
eval:
  interval: 20
  episodes: 10
logger:
  backend: csv
  run_dir: runs
  log_interval: 4
  checkpoint_interval: 40
