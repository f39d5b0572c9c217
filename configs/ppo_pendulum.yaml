# PPO-clip on Pendulum-v1 after RL Zoo's settings (hyperparams/ppo.yml, Pendulum-v1: 4 envs, n_steps 1024,
# gamma 0.9, gae_lambda 0.95, n_epochs 10, batch 64, lr 1e-3, clip 0.2, ent 0) without its gSDE exploration:
# a TanhNormal policy with a state-independent log-std instead, and observation normalization.
# Measured (seed 0, evaluation every 20k steps): −1016, −388, −180, −221, −283, −175, −118, −115, −249, −156
# over the 200k steps — the −200 threshold first at 61k, and not held steadily (RL Zoo's gSDE is absent).
algorithm: ppo
seed: 0
env:
  id: Pendulum-v1
  num_envs: 4
  normalize_obs: true
collector:
  frames_per_batch: 4096
  total_frames: 200704
estimator:
  name: gae
  gamma: 0.9
  lmbda: 0.95
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: tanh_normal
  init_log_std: -0.5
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
