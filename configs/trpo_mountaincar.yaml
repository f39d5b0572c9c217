# TRPO on MountainCar-v0 with potential-based height shaping (pg_torchrl.envs.shaping) and observation
# normalization; evaluation reports the true, unshaped return. Not tuned yet, and not reliably solving
# (≥ −110): within 100k frames no seed of 0–2 (docs/benchmarks.md), within 307k
# one seed of 4 (tutorials/03_trpo_mountaincar.py). sb3-contrib with RL Zoo's settings solves it in ~50–80k.
# Without the shaping (env.shaping=none, observation normalization kept) it measured better: ≥ −110 in 3 of 3
# seeds, at 92k / 123k / 174k steps (tutorials/04_ppo_mountaincar.py, docs/ppo_mountaincar.md). The shaping
# stays here because tutorial 3 studies it (the seed's Figure 2 "reward shaping tricks").
algorithm: trpo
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
  name: gae
  gamma: 0.99
  lmbda: 0.98
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
trpo:
  max_kl: 0.01
  cg_iterations: 15
  damping: 0.1
optim:
  lr: 1.0e-3
  critic_lr: 1.0e-3
  epochs: 10
  num_minibatches: 16
  max_grad_norm: null
eval:
  interval: 7
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
