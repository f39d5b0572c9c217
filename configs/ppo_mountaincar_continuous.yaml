# PPO-clip on MountainCarContinuous-v0 (force in [-1, 1]; +100 at the flag minus 0.1·Σa² per episode): gSDE
# exploration (new noise once per 2048-step rollout, log-std 0) with a Normal policy whose actions reach the env
# clipped, observation normalization, orthogonal init, no shaping; RL Zoo's 20k-step budget. (RL Zoo's own
# settings — 1 env, 8-step rollouts, gSDE, log_std_init −3.29 — differ; ours are the CleanRL/SB3 PPO defaults
# with 8 envs.) Measured (python -m benchmarks.ablate ppo/MountainCarContinuous-v0, seeds 0–2): ≥ 90 at 4k, 4k
# and 8k steps, final 93.2, 32.2 (seed 1 fell from 92 at 16k), 91.5; with the TanhNormal policy instead
# (model.exploration=gaussian model.continuous_distribution=tanh_normal): ≥ 90 at 8k, 16k, 16k, final 97.6,
# −2.9, 98.2. The energy shaping (env.shaping=energy, scale 30) made seed 0 settle on doing nothing (−0.0 over
# 100k steps), so it is off.
algorithm: ppo
seed: 0
env:
  id: MountainCarContinuous-v0
  num_envs: 8
  normalize_obs: true
collector:
  frames_per_batch: 2048
  total_frames: 20480
estimator:
  name: gae
  gamma: 0.99
  lmbda: 0.95
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: normal_clipped
  exploration: gsde
  init_log_std: 0.0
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
  epochs: 10
  num_minibatches: 32
eval:
  interval: 2
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
