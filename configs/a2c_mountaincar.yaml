# A2C on MountainCar-v0 with the same potential-based height shaping (scale 30) and observation normalization
# as trpo_mountaincar.yaml (the seed shaped "all the algorithms"); evaluation reports the true, unshaped
# return. SB3's A2C settings otherwise (8 envs × 5 steps per batch, n-step returns with n = 5 inside each
# rollout segment, RMSprop 7e-4, vf_coef 0.5, max_grad_norm 0.5, ent_coef 0); not tuned for MountainCar.
algorithm: a2c
seed: 0
env:
  id: MountainCar-v0
  num_envs: 8
  normalize_obs: true
  shaping: height
  shaping_scale: 30.0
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
