"""The application: the config, the registry of algorithms, building a run's parts, the run directory,
checkpoints, evaluation, the training loop, plotting and the ``pg-torchrl`` CLI. It reads the library
(``pg_torchrl.value``, ``objectives``, ``optim``, ``updates``, ``models``, ``envs``, ``data``); the library
never imports it (docs/architecture.md)."""
