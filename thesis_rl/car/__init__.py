"""The Car chapter's experiment code (chapter 04).

- :mod:`thesis_rl.car.results`: the run grid, the results records, the reproduction checks and the Car's plots.
- :mod:`thesis_rl.car.variants`: variants of the Car recipe over seeds (``thesis-rl car``).
- :mod:`thesis_rl.car.critic_study`: the IQN critic alone on fixed Car replays, where the answer is exact.

The environment itself is :mod:`thesis_rl.envs.car`, the agents are in :mod:`thesis_rl.agents`.
"""
