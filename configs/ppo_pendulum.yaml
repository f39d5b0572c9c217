# PPO-clip on Pendulum-v1 at RL Zoo's settings (rl-baselines3-zoo hyperparams/ppo.yml, Pendulum-v1): 4 envs ×
# 1024 steps, γ 0.9, GAE λ 0.95, 10 epochs of 64-sample minibatches, Adam 1e-3, clip 0.2, ent 0, 1e5 steps,
# gSDE resampled every 4 steps; SB3's defaults otherwise (64×64 tanh, orthogonal init, vf_coef 0.5,
# max_grad_norm 0.5, log_std_init 0, Adam ε 1e-5, a Normal policy whose actions reach the env clipped).
algorithm: ppo
seed: 0
env:
  id: Pendulum-v1
  num_envs: 4
collector:
  frames_per_batch: 4096
  total_frames: 102400
estimator:
  name: gae
  gamma: 0.9
  lmbda: 0.95
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: normal_clipped
  exploration: gsde
  sde_sample_freq: 4
  init_log_std: 0.0
  init: orthogonal
loss:
  entropy_coeff: 0.0
  critic_coeff: 0.5
  normalize_advantage: true  # per minibatch
ppo:
  clip_epsilon: 0.2
optim:
  lr: 1.0e-3
  critic_lr: 1.0e-3
  eps: 1.0e-5
  max_grad_norm: 0.5
  epochs: 10
  num_minibatches: 64
eval:
  interval: 5
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
