"""Throughput of one agent update (critic step + the delayed actor step) on the Car's shapes.

Run: ``python benchmarks/bench_updates.py [--updates 1000] [--threads 1]``. Prints updates per second
for DDACVaR (IQN critic) and DDPG with their default configs on a replay buffer of random transitions.
Not a test: the numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from thesis_rl.agents import DDPG, DDACVaR, DDACVaRConfig, DDPGConfig
from thesis_rl.agents.common import speed_setup
from thesis_rl.data import ReplayBuffer


def bench(agent, buffer: ReplayBuffer, n_updates: int, warmup: int = 100) -> float:
    """Updates per second of ``agent`` on minibatches drawn from ``buffer``."""
    size = agent.config.batch_size
    for _ in range(warmup):
        agent.update(buffer.sample(size))
    start = time.perf_counter()
    for _ in range(n_updates):
        agent.update(buffer.sample(size))
    return n_updates / (time.perf_counter() - start)


def main() -> None:
    """Benchmark both agents and print the results."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    speed_setup()
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(2, 1, capacity=20_000, seed=0)
    n = 20_000
    buffer.add(
        rng.uniform([0, -1], [2, 2], (n, 2)),
        rng.uniform(-1, 1, (n, 1)),
        rng.choice([-10.0, -30.0, 260.0], n),
        rng.uniform([0, -1], [2, 2], (n, 2)),
        rng.random(n) < 0.05,
    )
    for name, agent in (
        ("ddacvar", DDACVaR(2, 1, DDACVaRConfig(alpha=0.1), seed=0, device="cpu")),
        ("ddpg", DDPG(2, 1, DDPGConfig(), seed=0, device="cpu")),
        ("ddpg-td3", DDPG(2, 1, DDPGConfig(td3=True), seed=0, device="cpu")),
    ):
        print(
            f"{name:9s} {bench(agent, buffer, args.updates):7.1f} updates/s ({args.threads} thread)"
        )


if __name__ == "__main__":
    main()
