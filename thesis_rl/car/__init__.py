"""Chapter 04's wing: the Car experiments built on the core.

- :mod:`thesis_rl.car.loop`: the online training loop (evaluations, checkpoints, resume, model selection).
- :mod:`thesis_rl.car.evaluate`: noise-free batched Car rollouts and the critic's own estimates.
- :mod:`thesis_rl.car.results`: the run grid, the results records, the reproduction checks and the Car's plots.
- :mod:`thesis_rl.car.variants`: variants of the Car recipe over seeds (``thesis-rl car``).
- :mod:`thesis_rl.car.critic_study`: the IQN critic alone on fixed Car replays, where the answer is exact.

The environment itself is :mod:`thesis_rl.envs.car`, the agents are in :mod:`thesis_rl.agents`.
"""
