# PPO-clip on MountainCar-v0 after RL Zoo's settings (hyperparams/ppo.yml, MountainCar-v0: 16 envs, n_steps 16,
# gamma 0.99, gae_lambda 0.98, n_epochs 4, batch 64, ent 0, VecNormalize) with observation normalization
# and no reward shaping: that measured better than adding the height shaping of the TRPO config
# (env.shaping=height env.shaping_scale=30: −200 throughout 300k steps for seed 0, against −103 at best
# and −120 at the end without it; docs/ppo_mountaincar.md has all seeds).
algorithm: ppo
seed: 0
env:
  id: MountainCar-v0
  num_envs: 16
  normalize_obs: true
  shaping: none
collector:
  frames_per_batch: 256
  total_frames: 300032
estimator:
  name: gae
  gamma: 0.99
  lmbda: 0.98
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  init: orthogonal
loss:
  entropy_coeff: 0.0
  critic_coeff: 0.5
  normalize_advantage: true  # per minibatch
ppo:
  clip_epsilon: 0.2
optim:
  lr: 3.0e-4
  critic_lr: 3.0e-4
  eps: 1.0e-5
  max_grad_norm: 0.5
  epochs: 4
  num_minibatches: 4
eval:
  interval: 40
  episodes: 10
logger:
  backend: csv
  log_interval: 4
  checkpoint_interval: 40
