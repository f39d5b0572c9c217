# TRPO on MountainCar-v0 at RL Zoo's settings (rl-baselines3-zoo hyperparams/trpo.yml, MountainCar-v0): 2 envs
# × 1024 steps, 20 critic epochs, VecNormalize (running observation and return-based reward normalization,
# clip 10), 1e5 steps; sb3-contrib's TRPO defaults otherwise (γ 0.99, GAE λ 0.95, standardized
# advantages, δ = 0.01, 15 CG steps, damping 0.1, backtracking 0.8 × 10, critic Adam 1e-3 on 128-sample
# minibatches) and SB3's policy defaults (64×64 tanh, orthogonal init). Unshaped rewards: the shaped
# configs/trpo_mountaincar.yaml is tutorial 3's. Seed 0: −105.5 after 100k steps (with env.normalize_obs
# instead: −111.1).
# env.obs_norm_counts stays step (each step's observation counted, the terminal one included), the count
# the figures here were measured with; VecNormalize's is policy (the MuJoCo configs).
algorithm: trpo
seed: 0
env:
  id: MountainCar-v0
  num_envs: 2
  running_obs_norm: true
  obs_norm_counts: step
  normalize_reward: true
collector:
  frames_per_batch: 2048
  total_frames: 100352
estimator:
  name: gae
  gamma: 0.99
  lmbda: 0.95
loss:
  normalize_advantage: true
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  init: orthogonal
trpo:
  max_kl: 0.01
  cg_iterations: 15
  damping: 0.1
  backtrack_coeff: 0.8
  max_backtracks: 10
optim:
  lr: 1.0e-3
  critic_lr: 1.0e-3
  epochs: 20
  num_minibatches: 16
  max_grad_norm: null
eval:
  interval: 5
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
