# A2C on Pendulum-v1 at RL Zoo's settings (rl-baselines3-zoo hyperparams/a2c.yml, Pendulum-v1): 8 envs × 8
# steps, γ 0.9, GAE λ 0.9, RMSprop 7e-4, vf_coef 0.4, max_grad_norm 0.5, no advantage normalization, gSDE
# (new noise once per rollout), log_std_init −2, PyTorch's init (ortho_init=False), VecNormalize (running
# observation and return-based reward normalization, clip 10), 1e6 steps; a Normal policy whose
# actions reach the env clipped, the learning rate annealed linearly (lin_7e-4).
# env.obs_norm_counts stays step (each step's observation counted, the terminal one included), the count
# the figures here were measured with; VecNormalize's is policy (the MuJoCo configs).
algorithm: a2c
seed: 0
env:
  id: Pendulum-v1
  num_envs: 8
  running_obs_norm: true
  obs_norm_counts: step
  normalize_reward: true
collector:
  frames_per_batch: 64
  total_frames: 1000000
estimator:
  name: gae
  gamma: 0.9
  lmbda: 0.9
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: normal_clipped
  exploration: gsde
  init_log_std: -2.0
loss:
  entropy_coeff: 0.0
  critic_coeff: 0.4
  normalize_advantage: false
optim:
  name: rmsprop
  lr: 7.0e-4
  critic_lr: 7.0e-4
  eps: 1.0e-5
  max_grad_norm: 0.5
a2c:
  anneal_lr: true
eval:
  interval: 1000
  episodes: 10
logger:
  backend: csv
  log_interval: 25  # short batches: one logger write per 25 updates
  checkpoint_interval: 1000
