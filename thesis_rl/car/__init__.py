"""The Car's wing (chapters 04 and 07): the experiments built on the core.

- :mod:`thesis_rl.car.loop`: the online training loop (evaluations, checkpoints, resume, model selection).
- :mod:`thesis_rl.car.evaluate`: noise-free batched Car rollouts and the critic's own estimates.
- :mod:`thesis_rl.car.grid`: the cases, the recipe and this project's variants, the run grids.
- :mod:`thesis_rl.car.records`: one record per finished run, the results file, selecting records.
- :mod:`thesis_rl.car.checks`: the thesis's numbers, the exact optima, the targets and the tables.
- :mod:`thesis_rl.car.plots`: every figure of chapters 04 and 07.
- :mod:`thesis_rl.car.diagnosis`: exact discounted laws and one-step deviations (chapter 07).
- :mod:`thesis_rl.car.critic_study`: the IQN critic alone on fixed Car replays, where the answer is exact.
- :mod:`thesis_rl.car.variants`: variants of the Car recipe over seeds (``thesis-rl car``).

The environment itself is :mod:`thesis_rl.envs.car`, the agents are in :mod:`thesis_rl.agents`, the
budgets in :mod:`thesis_rl.budgets`.
"""
