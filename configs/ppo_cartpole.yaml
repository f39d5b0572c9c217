# PPO-clip on CartPole-v1 with RL Zoo's hyperparameters (rl-baselines3-zoo hyperparams/ppo.yml, CartPole-v1:
# 8 envs, n_steps 32, batch_size 256, n_epochs 20, gamma 0.98, gae_lambda 0.8, ent_coef 0, lr lin_1e-3,
# clip_range lin_0.2, 1e5 steps) and SB3's PPO defaults for the rest (vf_coef 0.5, max_grad_norm 0.5,
# Adam eps 1e-5, per-minibatch advantage normalization, separate 64×64 tanh nets, orthogonal init).
# One batch = 8 envs × 32 steps = 256 frames; 20 epochs × 1 minibatch of 256 = 20 Adam steps per batch.
algorithm: ppo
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
ppo:
  clip_epsilon: 0.2
  anneal_lr: true
  anneal_clip: true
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
