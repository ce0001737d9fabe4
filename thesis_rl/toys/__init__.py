"""Worked examples of the chapters: small problems with exact answers that show one idea at a time.

- :mod:`thesis_rl.toys.cvar`: chapter 01's running example, a reward with a heavy left tail and its
  closed-form mean and CVaR, and the chapter's figures;
- :mod:`thesis_rl.toys.distributional`: chapter 02's chain MDP solved exactly, quantile-regression
  TD on it, an IQN fitted to samples of a Gaussian mixture, and the chapter's figures;
- :mod:`thesis_rl.toys.ddpg_iqn`: the demos of chapter 03 (the deterministic policy gradient on a
  hand-made critic, OU noise, policy evaluation with the IQN critic, distorted expectations, target
  smoothing);
- :mod:`thesis_rl.toys.extrapolation`: chapter 05's one-state task, where an off-policy critic's
  extrapolation error can be measured against exact values.

The examples use the core alone (chapter 05's its fixed dataset and sampler,
:mod:`thesis_rl.offline_data`); the core imports none of them, so the files the chapters teach from hold only what the thesis defines.
"""
