"""Compiled updates (thesis_rl.compiled): the same arithmetic as the eager DDACVaR update up to
rounding, the same draws, compiled once per process, and a run of their own."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from thesis_rl import compiled
from thesis_rl.agents import DDACVaR
from thesis_rl.agents.factory import ddacvar_config
from thesis_rl.car.grid import CAR_AGENT_CONFIG, car_grid, compile_requested
from thesis_rl.car.loop import CarRunConfig, train_car
from thesis_rl.identity import identity, same_identity
from thesis_rl.replay import ReplayBuffer
from thesis_rl.runs import TrainingInterrupted, config_hash

try:
    compiled.check_compiler("cpu")
    HAVE_COMPILER = True
except RuntimeError:
    HAVE_COMPILER = False
needs_compiler = pytest.mark.skipif(not HAVE_COMPILER, reason="torch.compile needs a C++ compiler")


def _car_buffer(n: int = 2000, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(2, 1, capacity=n, seed=seed)
    obs, next_obs = rng.uniform([0, -1], [2, 2], (n, 2)), rng.uniform([0, -1], [2, 2], (n, 2))
    rew = rng.choice([-10.0, -30.0, 260.0], n)
    buffer.add(obs, rng.uniform(-1, 1, (n, 1)), rew, next_obs, rng.random(n) < 0.05)
    return buffer


@pytest.fixture(scope="module")
def twins():
    """An eager and a compiled agent of one seed after 40 updates on the same batches, with
    their losses; the first compiled update pays this process's compile."""
    if not HAVE_COMPILER:
        pytest.skip("torch.compile needs a C++ compiler")
    buffer = _car_buffer()
    eager = DDACVaR(2, 1, CAR_AGENT_CONFIG, seed=0, device="cpu")
    comp = DDACVaR(2, 1, CAR_AGENT_CONFIG, seed=0, device="cpu")
    update = compiled.compiled_update(comp)
    losses = []
    with torch.random.fork_rng():
        for _ in range(40):
            batch = buffer.sample(128)
            losses.append((eager.update(batch), update(batch)))
    return eager, comp, losses


@needs_compiler
def test_compiled_update_is_the_eager_update_up_to_rounding(twins):
    eager, comp, losses = twins
    for le, lc in losses:  # both losses at every update: the same arithmetic, fused
        assert le.keys() == lc.keys()
        for k in le:
            assert float(lc[k]) == pytest.approx(float(le[k]), rel=1e-5, abs=1e-6)
    for name in ("critic", "actor", "critic_targ", "actor_targ"):
        pairs = zip(
            getattr(eager, name).parameters(), getattr(comp, name).parameters(), strict=True
        )
        for pe, pc in pairs:
            torch.testing.assert_close(pc, pe, rtol=1e-5, atol=1e-5)
    # the same draws in the same order: the generators end in the same state
    assert torch.equal(eager.generator.get_state(), comp.generator.get_state())
    assert comp.n_updates == eager.n_updates == 40


@needs_compiler
def test_a_second_agent_reuses_the_compiled_functions(twins):
    spent = dict(compiled.COMPILE_SECONDS)
    assert set(spent) == {"ddacvar_critic_loss", "risk_actor_loss"}
    assert all(s > 0 for s in spent.values())
    frames = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    other = DDACVaR(2, 1, dataclasses.replace(CAR_AGENT_CONFIG, alpha=0.1), seed=7, device="cpu")
    update, buffer = compiled.compiled_update(other), _car_buffer(seed=1)
    for _ in range(4):  # critic and actor steps of a new agent with another alpha
        update(buffer.sample(128))
    assert compiled.COMPILE_SECONDS == spent
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == frames


def test_compile_is_part_of_the_run_hash_and_eager_hashes_stay():
    eager = CarRunConfig(total_steps=500)
    data = json.loads(json.dumps(dataclasses.asdict(eager)))
    data.pop("compile")  # a config file written before compile was a field
    assert "compile" not in identity(eager) and same_identity(eager, data)
    assert identity(dataclasses.replace(eager, compile=True))["compile"] is True
    assert config_hash(dataclasses.replace(eager, compile=True)) != config_hash(eager)


def test_compile_needs_the_thesis_agent():
    with pytest.raises(ValueError, match="DDACVaR update only"):
        CarRunConfig(agent="ddpg", compile=True)
    option = ddacvar_config(CAR_AGENT_CONFIG, search_candidates=16)
    with pytest.raises(ValueError, match="DDACVaR update only"):
        CarRunConfig(agent_config=option, compile=True)
    with pytest.raises(ValueError, match="DDACVaR agent only"):
        compiled.compiled_update(object())


def test_the_grid_compiles_the_thesis_agent_on_request(monkeypatch):
    monkeypatch.delenv("THESIS_RL_COMPILE", raising=False)
    assert not compile_requested() and not any(c.compile for c in car_grid("smoke"))
    monkeypatch.setenv("THESIS_RL_COMPILE", "1")
    assert all(c.compile for c in car_grid("smoke"))
    option = ddacvar_config(CAR_AGENT_CONFIG, search_candidates=16)
    assert not any(c.compile for c in car_grid("smoke", agent_config=option))  # options: eager
    monkeypatch.setenv("THESIS_RL_COMPILE", "maybe")
    with pytest.raises(ValueError, match="THESIS_RL_COMPILE must be"):
        compile_requested()


@needs_compiler
def test_a_compiled_run_resumes_to_the_same_metrics(tmp_path, twins):
    config = CarRunConfig(
        total_steps=400, warmup_steps=100, max_steps=50, eval_every=2, eval_episodes=20,
        final_eval_episodes=50, compile=True, agent_config=CAR_AGENT_CONFIG,
    )  # fmt: skip
    whole = train_car(config, progress=False, root=tmp_path / "whole")
    with pytest.raises(TrainingInterrupted):
        train_car(config, progress=False, root=tmp_path / "parts", checkpoint_every=2,
                  interrupt_after=3)  # fmt: skip
    parts = train_car(config, progress=False, root=tmp_path / "parts", checkpoint_every=2)
    assert parts.metrics() == whole.metrics()
    summary = json.loads(whole.file("summary.json").read_text())
    assert summary["compile_seconds"] == 0.0  # compiled by the twins, earlier in this process
    assert json.loads(whole.file("config.json").read_text())["compile"] is True
    eager = dataclasses.replace(config, compile=False)
    assert whole.path.name != f"{eager.kind}-{config_hash(eager)}"


def test_figures_compile_reaches_the_chapters_and_no_further(monkeypatch):
    import os

    from thesis_rl.app import batch

    monkeypatch.delenv("THESIS_RL_COMPILE", raising=False)
    seen = []

    def run_chapters(*args, **kwargs):
        seen.append(os.environ.get("THESIS_RL_COMPILE"))
        return 0

    monkeypatch.setattr(batch, "_run_chapters", run_chapters)
    assert batch.run_batch("smoke", compile=True) == 0
    assert batch.run_batch("smoke") == 0
    assert seen == ["1", None] and "THESIS_RL_COMPILE" not in os.environ
