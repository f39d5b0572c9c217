# TRPO on Walker2d-v5 at RL Zoo's settings: entry Walker2d-v4 of hyperparams/trpo.yml in
# rl-baselines3-zoo (DLR-RM) @ 22e3ff2 (2026-04-23); gymnasium 1.4 ships -v5 of the same robot (same spaces).
# RL Zoo's `normalize: true` (VecNormalize: running obs mean/std, clip 10, and return-based reward
# normalization with the algorithm's γ, clip 10) -> env.running_obs_norm + env.normalize_reward.
# SB3's default policy for a Box: a Normal with state-independent log-std, the action clipped to the box
# before the env, the unclipped sample's log-prob trained -> model.continuous_distribution: normal_clipped.
# VecNormalize counts the observations the policy acts on (each reset one, no terminal one) ->
# env.obs_norm_counts: policy (pg_torchrl/envs/obs_norm.py). Left different (small): the statistics are
# computed from float32 copies of MuJoCo's float64.
# RL Zoo's MuJoCo TRPO entries inherit its pybullet defaults: n_envs 2, n_steps 1024 ->
# collector.frames_per_batch 2048; gamma 0.99; gae_lambda 0.95; cg_max_steps 25 -> trpo.cg_iterations;
# sub_sampling_factor 1 -> trpo.fisher_subsample; target_kl 0.01 (sb3-contrib default) -> trpo.max_kl 0.06 and
# cg_damping 0.1 -> trpo.damping 0.6, both times Walker2d's 6 action dims: sb3-contrib's KL is the mean
# over the action dims (ours: their sum, the true KL), so its step solves (F/6 + 0.1·I) x = g within
# KL/6 ≤ 0.01, the same step as ours with these two (tests/test_sb3_parity.py);
# n_critic_updates 20 -> optim.epochs 20 over batch_size 128 -> optim.num_minibatches 16;
# learning_rate 1e-3 -> optim.critic_lr (the critic's Adam, eps 1e-5; sb3-contrib clips no
# gradient -> optim.max_grad_norm null); line search 0.8 × 10 (sb3-contrib defaults) -> trpo.backtrack_coeff /
# max_backtracks; normalize_advantage true (whole batch); policy: SB3's defaults (Tanh, [64, 64] separate,
# orthogonal init, log_std_init 0).
# n_timesteps 1e6 -> 1001472 (whole batches of 2048; sb3-contrib also finishes its last rollout there).
# Not mapped otherwise (small): sb3-contrib's line search reads KL(π_θ ‖ π_old), ours KL(π_old ‖ π_θ) (equal to
# second order); its conjugate gradient starts at 1e-4·N(0, I), ours at 0 (residual tolerance 1e-10 both).
algorithm: trpo
seed: 0
env:
  id: Walker2d-v5
  num_envs: 2
  running_obs_norm: true
  obs_norm_counts: policy
  normalize_reward: true
collector:
  frames_per_batch: 2048
  total_frames: 1001472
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
  continuous_distribution: normal_clipped
  init_log_std: 0.0
  init: orthogonal
trpo:
  max_kl: 0.06
  cg_iterations: 25
  damping: 0.6
  backtrack_coeff: 0.8
  max_backtracks: 10
  line_search: true
  fisher_subsample: 1
optim:
  name: adam
  lr: 1.0e-3
  critic_lr: 1.0e-3
  eps: 1.0e-5
  epochs: 20
  num_minibatches: 16
  max_grad_norm: null
eval:
  interval: 25  # every 51200 steps
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 10
