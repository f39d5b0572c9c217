# A2C on MountainCar-v0 at RL Zoo's settings (rl-baselines3-zoo hyperparams/a2c.yml, MountainCar-v0): 16 envs,
# ent 0, VecNormalize (running observation and return-based reward normalization, clip 10), 1e6
# steps; SB3's A2C defaults otherwise (5-step rollouts with n-step returns inside each, γ 0.99, RMSprop 7e-4
# α 0.99 ε 1e-5, vf_coef 0.5, max_grad_norm 0.5, 64×64 tanh, orthogonal init). Unshaped rewards: the shaped
# configs/a2c_mountaincar.yaml is tutorial 3's. Seed 0: −108.8 after 1e6 steps, ≥ −110 first at 440k (with
# env.normalize_obs, statistics fitted once on random-policy steps, instead: −124.1, never).
# env.obs_norm_counts stays step (each step's observation counted, the terminal one included), the count
# the figures here were measured with; VecNormalize's is policy (the MuJoCo configs).
algorithm: a2c
seed: 0
env:
  id: MountainCar-v0
  num_envs: 16
  running_obs_norm: true
  obs_norm_counts: step
  normalize_reward: true
collector:
  frames_per_batch: 80
  total_frames: 1000000
estimator:
  name: n_step
  n: 5
  windows: rollout
  gamma: 0.99
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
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
  log_interval: 25  # short batches: one logger write per 25 updates
  checkpoint_interval: 500
