# REINFORCE with reward-to-go on MountainCarContinuous-v0: TanhNormal policy with state-independent
# log-std, observation normalization, no critic, standardized advantages, no shaping. Not reliable: in the
# benchmark suite (docs/benchmarks.md) seeds 1 and 2 reach ≥ 90 (at 51k and 10k steps), seed 0 drifts to
# doing nothing (−0.0 … −1.3 over 100k steps; also with 8000-step batches of whole episodes, lr 3e-3 or
# orthogonal init) — the action cost is felt every step, the flag rarely. PPO, TRPO and A2C with a critic
# solve all three seeds (configs/*_mountaincar_continuous.yaml).
algorithm: reinforce
seed: 0
env:
  id: MountainCarContinuous-v0
  num_envs: 8
  normalize_obs: true
collector:
  frames_per_batch: 2048
  total_frames: 102400
estimator:
  name: reward_to_go
  gamma: 0.99
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: false
  continuous_distribution: tanh_normal
  init_log_std: 0.0
optim:
  lr: 1.0e-3
  max_grad_norm: 1.0
eval:
  interval: 5
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
