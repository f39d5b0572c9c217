# REINFORCE with reward-to-go on Pendulum-v1 (continuous torque): TanhNormal policy with state-independent
# log-std, observation normalization, no critic, standardized advantages; γ 0.9 as RL Zoo's Pendulum entries.
# Does not reach −200: seed 0 stays between −900 and −1500 over 200k steps (also with 8000-step batches, lr
# 3e-3, γ 0.95 or orthogonal init). Without a baseline the swing-up's credit assignment is too noisy.
algorithm: reinforce
seed: 0
env:
  id: Pendulum-v1
  num_envs: 8
  normalize_obs: true
collector:
  frames_per_batch: 4000
  total_frames: 200000
estimator:
  name: reward_to_go
  gamma: 0.9
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: false
  continuous_distribution: tanh_normal
  init_log_std: -0.5
optim:
  lr: 1.0e-3
  max_grad_norm: 1.0
eval:
  interval: 5
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
