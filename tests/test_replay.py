"""Replay buffer: storage, ring overwrite, sampling, and exact checkpoint round trips."""

import numpy as np
import pytest
import torch

from thesis_rl.replay import Batch, ReplayBuffer

torch.set_num_threads(1)  # small networks: one thread is fastest, and the machine is shared


def _transition(i: int):
    return [i, -i], [0.5 * i], float(i), [i + 1, -i - 1], float(i % 2)


def test_add_and_sample_shapes_and_dtypes():
    buf = ReplayBuffer(obs_dim=2, act_dim=1, capacity=100, seed=0)
    for i in range(10):
        buf.add(*_transition(i))
    assert len(buf) == 10
    batch = buf.sample(32)
    assert batch.obs.shape == (32, 2) and batch.next_obs.shape == (32, 2)
    assert batch.act.shape == (32, 1) and batch.rew.shape == (32,) and batch.done.shape == (32,)
    assert all(t.dtype == torch.float32 for t in (batch.obs, batch.act, batch.rew, batch.done))
    # every sampled row is one stored transition, fields kept together
    i = batch.rew.numpy()
    np.testing.assert_array_equal(batch.obs.numpy(), np.stack([i, -i], 1))
    np.testing.assert_array_equal(batch.act.numpy()[:, 0], 0.5 * i)
    np.testing.assert_array_equal(batch.done.numpy(), i % 2)


def test_ring_overwrites_the_oldest():
    buf = ReplayBuffer(2, 1, capacity=5, seed=0)
    for i in range(7):
        buf.add(*_transition(i))
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.rew.tolist()) == [2, 3, 4, 5, 6]


def test_batched_add_equals_single_adds():
    a, b = ReplayBuffer(2, 1, capacity=6, seed=0), ReplayBuffer(2, 1, capacity=6, seed=0)
    rows = [_transition(i) for i in range(9)]
    for r in rows:
        a.add(*r)
    for chunk in (rows[:4], rows[4:9]):
        b.add(*(np.array([r[k] for r in chunk]) for k in range(5)))
    for name in ("obs", "act", "rew", "next_obs", "done"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.pos, a.size) == (b.pos, b.size)


def test_state_dict_round_trip_reproduces_future_samples():
    buf = ReplayBuffer(2, 1, capacity=50, seed=3)
    for i in range(20):
        buf.add(*_transition(i))
    buf.sample(8)
    state = buf.state_dict()
    clone = ReplayBuffer(2, 1, capacity=50, seed=999)
    clone.load_state_dict(state)
    for _ in range(3):
        x, y = buf.sample(16), clone.sample(16)
        torch.testing.assert_close(x.obs, y.obs, rtol=0, atol=0)
    buf.add(*_transition(100))
    clone.add(*_transition(100))
    torch.testing.assert_close(buf.sample(64).rew, clone.sample(64).rew, rtol=0, atol=0)


def test_same_seed_same_samples():
    a, b = ReplayBuffer(2, 1, 10, seed=1), ReplayBuffer(2, 1, 10, seed=1)
    for i in range(10):
        a.add(*_transition(i))
        b.add(*_transition(i))
    assert torch.equal(a.sample(20).rew, b.sample(20).rew)


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(2, 1, capacity=0)
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(2, 1).sample(4)
    buf = ReplayBuffer(2, 1, capacity=10)
    with pytest.raises(ValueError, match="obs_dim"):
        buf.load_state_dict(ReplayBuffer(3, 1, capacity=10).state_dict())


def test_batch_from_arrays():
    batch = Batch.from_arrays([[0, 0], [1, 1]], [0.1, 0.2], [1, 2], [[1, 1], [2, 2]], [0, 1])
    assert batch.act.shape == (2, 1) and len(batch) == 2
