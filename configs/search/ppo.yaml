# RL Zoo's PPO search space (rl_zoo3/hyperparams_opt.py, sample_ppo_params), in our keys. Not mapped: n_steps
# and batch_size (here the batch is collector.frames_per_batch over env.num_envs, kept as the config sets it;
# its minibatch count is searched instead); RL Zoo's net_arch "tiny"/"small"/"medium" are [64]/[64, 64]/[256, 256].
optim.lr: {type: float, low: 1.0e-5, high: 2.0e-3, log: true}
estimator.gamma: {type: float, low: 1.0e-4, high: 0.03, log: true, one_minus: true}
estimator.lmbda: {type: float, low: 1.0e-4, high: 0.1, log: true, one_minus: true}
loss.entropy_coeff: {type: float, low: 1.0e-8, high: 0.1, log: true}
ppo.clip_epsilon: {type: categorical, choices: [0.1, 0.2, 0.3, 0.4]}
optim.epochs: {type: categorical, choices: [1, 5, 10, 20]}
optim.num_minibatches: {type: categorical, choices: [1, 2, 4, 8, 16, 32]}
optim.max_grad_norm: {type: float, low: 0.3, high: 2.0}
model.hidden_sizes: {type: categorical, choices: [[64], [64, 64], [256, 256]]}
model.activation: {type: categorical, choices: [tanh, relu]}
