# RL Zoo's A2C search space (rl_zoo3/hyperparams_opt.py, sample_a2c_params), in our keys. Not mapped: n_steps
# (collector.frames_per_batch over env.num_envs, kept as the config sets it); net_arch "small"/"medium" are
# [64, 64]/[256, 256]. λ is searched as RL Zoo does; it acts with estimator.name=gae.
optim.lr: {type: float, low: 1.0e-5, high: 2.0e-3, log: true}
estimator.gamma: {type: float, low: 1.0e-4, high: 0.03, log: true, one_minus: true}
estimator.lmbda: {type: float, low: 1.0e-4, high: 0.1, log: true, one_minus: true}
optim.max_grad_norm: {type: float, low: 0.3, high: 2.0}
loss.entropy_coeff: {type: float, low: 1.0e-8, high: 0.1, log: true}
model.hidden_sizes: {type: categorical, choices: [[64, 64], [256, 256]]}
model.activation: {type: categorical, choices: [tanh, relu]}
