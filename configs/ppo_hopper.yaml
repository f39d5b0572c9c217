# PPO-clip on Hopper-v5 at RL Zoo's settings: entry Hopper-v4 of hyperparams/ppo.yml in
# rl-baselines3-zoo (DLR-RM) @ 22e3ff2 (2026-04-23); gymnasium 1.4 ships -v5 of the same robot (same spaces).
# RL Zoo's `normalize: true` (VecNormalize: running obs mean/std, clip 10, and return-based reward
# normalization with the algorithm's γ, clip 10) -> env.running_obs_norm + env.normalize_reward.
# SB3's default policy for a Box: a Normal with state-independent log-std, the action clipped to the box
# before the env, the unclipped sample's log-prob trained -> model.continuous_distribution: normal_clipped.
# VecNormalize counts the observations the policy acts on (each reset one, no terminal one) ->
# env.obs_norm_counts: policy (pg_torchrl/envs/obs_norm.py). Left different (small): the statistics are
# computed from float32 copies of MuJoCo's float64.
# RL Zoo -> ours: n_envs 1, n_steps 512 -> collector.frames_per_batch 512; batch_size 32 ->
# optim.num_minibatches 16; n_epochs 5 -> optim.epochs; gamma 0.999; gae_lambda 0.99 -> estimator.lmbda;
# learning_rate 9.80828e-5 (constant) -> optim.lr and optim.critic_lr (SB3: one Adam, eps 1e-5, over both
# networks; ours: one Adam, one parameter group for both at the same rate); ent_coef -> loss.entropy_coeff;
# vf_coef -> loss.critic_coeff; clip_range 0.2 -> ppo.clip_epsilon; max_grad_norm 0.7; normalize_advantage
# (SB3 default true, per minibatch);
# policy_kwargs log_std_init=-2, ortho_init=False (PyTorch's default init -> model.init: default),
# activation_fn=nn.ReLU, net_arch pi=[256, 256], vf=[256, 256] (separate networks).
# n_timesteps 1e6 -> 1000448 (whole batches of 512; SB3 also finishes its last rollout there).
# Not mapped otherwise: nothing known (SB3's value loss is F.mse_loss: our l2, a mean over the minibatch).
algorithm: ppo
seed: 0
env:
  id: Hopper-v5
  num_envs: 1
  running_obs_norm: true
  obs_norm_counts: policy
  normalize_reward: true
collector:
  frames_per_batch: 512
  total_frames: 1000448
estimator:
  name: gae
  gamma: 0.999
  lmbda: 0.99
model:
  hidden_sizes: [256, 256]
  activation: relu
  critic: true
  continuous_distribution: normal_clipped
  init_log_std: -2.0
  init: default
loss:
  entropy_coeff: 2.29519e-3
  critic_coeff: 0.835671
  loss_critic_type: l2
  normalize_advantage: true  # per minibatch
ppo:
  clip_epsilon: 0.2
optim:
  lr: 9.80828e-5
  critic_lr: 9.80828e-5
  eps: 1.0e-5
  max_grad_norm: 0.7
  epochs: 5
  num_minibatches: 16
eval:
  interval: 100  # every 51200 steps
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 20
