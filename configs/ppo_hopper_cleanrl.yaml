# PPO-clip on Hopper-v5 at CleanRL's settings: ppo_continuous_action.py (vwxyzjn/cleanrl, its defaults), which
# CleanRL's benchmark reports at 2383 ± 272 on Hopper-v4 after 1M steps — a second PPO Hopper config beside
# RL Zoo's (configs/ppo_hopper.yaml), whose agent tends to learn to stand still (≈ 1000) on -v5.
# CleanRL -> ours: num_envs 1, num_steps 2048 -> collector.frames_per_batch 2048; total_timesteps 1e6 ->
# 1001472 (whole batches); learning_rate 3e-4 with anneal_lr -> optim.lr, ppo.anneal_lr (CleanRL's factor
# at update i of N is 1 − (i−1)/N, ours SB3's 1 − i/N: one batch apart); gamma 0.99, gae_lambda 0.95;
# num_minibatches 32, update_epochs 10; norm_adv (per minibatch); clip_coef 0.2 -> ppo.clip_epsilon, and
# clip_vloss with the same 0.2 -> ppo.clip_value (the pessimistic max of the two squared errors, as ours);
# ent_coef 0; vf_coef 0.5 on CleanRL's 0.5·mean((V − R)²) -> loss.critic_coeff 0.25 on our mean((V − R)²);
# max_grad_norm 0.5; one Adam, eps 1e-5, over both networks (ours too: one parameter group at the same rate).
# Wrappers: ClipAction -> model.continuous_distribution: normal_clipped (the sample's log-prob trained);
# NormalizeObservation + clip ±10 -> env.running_obs_norm (clip 10), counting what the wrapper counts on
# one env (every step's observation and every reset's) -> env.obs_norm_counts: all; NormalizeReward(γ) +
# clip ±10 -> env.normalize_reward (the same return-based rule, clip 10).
# Agent: two 64-64 tanh MLPs, orthogonal init (gain √2 hidden, 0.01 policy mean, 1 value) -> model.init:
# orthogonal; a state-independent log-std initialized at 0 -> model.init_log_std 0.
# Left different: CleanRL ends the GAE recursion at a time-limit truncation as at a termination (no bootstrap
# from V(s_T)); ours bootstraps truncated episodes.
algorithm: ppo
seed: 0
env:
  id: Hopper-v5
  num_envs: 1
  running_obs_norm: true
  obs_norm_counts: all
  normalize_reward: true
collector:
  frames_per_batch: 2048
  total_frames: 1001472
estimator:
  name: gae
  gamma: 0.99
  lmbda: 0.95
model:
  hidden_sizes: [64, 64]
  activation: tanh
  critic: true
  continuous_distribution: normal_clipped
  init_log_std: 0.0
  init: orthogonal
loss:
  entropy_coeff: 0.0
  critic_coeff: 0.25
  loss_critic_type: l2
  normalize_advantage: true  # per minibatch
ppo:
  clip_epsilon: 0.2
  clip_value: 0.2
  anneal_lr: true
optim:
  lr: 3.0e-4
  eps: 1.0e-5
  max_grad_norm: 0.5
  epochs: 10
  num_minibatches: 32
eval:
  interval: 25  # every 51200 steps
  episodes: 10
logger:
  backend: csv
  checkpoint_interval: 5
