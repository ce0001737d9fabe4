"""Chapters 05–06's wing: training from a fixed dataset, and the HalfCheetah results.

- :mod:`thesis_rl.offline.datasets`: D4RL HDF5 files and local Minari datasets loaded as the core's
  :class:`~thesis_rl.offline_data.OfflineDataset`, and D4RL-style dataset reports;
- :mod:`thesis_rl.offline.behaviour`: the behaviour agent (SAC) of the dataset, trained online;
- :mod:`thesis_rl.offline.generate`: the medium HalfCheetah dataset generated here from it (the
  rollout, the Minari writer, reuse, the task on the grids' executor);
- :mod:`thesis_rl.offline.loop`: the offline training loop (O-DDACVaR and the plain offline baseline),
  the VAE pretraining run, evaluation on the risky HalfCheetah, checkpoints and the run grid;
- :mod:`thesis_rl.offline.plots`: chapter 05's figures (its one-state example is in
  :mod:`thesis_rl.toys.extrapolation`);
- :mod:`thesis_rl.offline.halfcheetah`: chapter 06's grid, results file, checks and figures.

The wing imports the core only (budgets in :mod:`thesis_rl.budgets`, run folders in
:mod:`thesis_rl.runs`, the dataset form and its sampler in :mod:`thesis_rl.offline_data`, the
relabelling to the fined task in :mod:`thesis_rl.envs.relabel`, seed summaries in
:mod:`thesis_rl.stats`).
"""
