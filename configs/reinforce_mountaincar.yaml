# REINFORCE with reward-to-go on MountainCar-v0, with the same potential-based height shaping (scale 30) and
# observation normalization as trpo_mountaincar.yaml (the seed shaped "all the algorithms"); evaluation
# reports the true, unshaped return. No critic; standardized advantages; Adam; the TRPO config's batch of
# 2048 env steps (8 envs × 256 steps: every episode of ≤ 200 steps ends inside one or two batches).
algorithm: reinforce
seed: 0
env:
  id: MountainCar-v0
  num_envs: 8
  normalize_obs: true
  shaping: height
  shaping_scale: 30.0
collector:
  frames_per_batch: 2048
  total_frames: 200704
estimator:
  name: reward_to_go
  gamma: 0.99
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: false
optim:
  lr: 3.0e-3
  max_grad_norm: 1.0
eval:
  interval: 7
  episodes: 10
logger:
  backend: csv
  run_dir: runs
  checkpoint_interval: 10
