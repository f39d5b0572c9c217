# RL Zoo's TRPO search space (rl_zoo3/hyperparams_opt.py, sample_trpo_params), in our keys: learning_rate is the
# critic's optimizer (optim.lr), n_critic_updates the critic's epochs over each batch (optim.epochs), cg_max_steps
# trpo.cg_iterations, target_kl the trust region trpo.max_kl (sb3-contrib's KL is the mean over a Box action's d
# dims, ours their sum: on MuJoCo the same regions are these choices × d, see configs/trpo_hopper.yaml). Not
# mapped: n_steps and batch_size (the config's batch and its minibatch count are kept); net_arch "small"/
# "medium" are [64, 64]/[256, 256].
estimator.gamma: {type: categorical, choices: [0.9, 0.95, 0.98, 0.99, 0.995, 0.999, 0.9999]}
optim.lr: {type: float, low: 1.0e-5, high: 1.0, log: true}
optim.epochs: {type: categorical, choices: [5, 10, 20, 25, 30]}
trpo.cg_iterations: {type: categorical, choices: [5, 10, 20, 25, 30]}
trpo.max_kl: {type: categorical, choices: [0.1, 0.05, 0.03, 0.02, 0.01, 0.005, 0.001]}
estimator.lmbda: {type: categorical, choices: [0.8, 0.9, 0.92, 0.95, 0.98, 0.99, 1.0]}
model.hidden_sizes: {type: categorical, choices: [[64, 64], [256, 256]]}
model.activation: {type: categorical, choices: [tanh, relu]}
