"""Training loop: determinism, caching, resume after a kill, non-finite losses, the run grid."""

import math

import numpy as np
import pytest
import torch

from thesis_rl import speed
from thesis_rl.agents import DDACVaR, DDACVaRConfig, DDPGConfig, StaticCVaRConfig
from thesis_rl.car import loop as train
from thesis_rl.car.loop import (
    CarRunConfig,
    NonFiniteLossError,
    TrainingInterrupted,
    load_agent,
    run_car_grid,
    run_config,
    train_car,
)
from thesis_rl.runs import CHECKPOINT

torch.set_num_threads(1)  # small networks: one thread is fastest, and the machine is shared


def _config(**kw) -> CarRunConfig:
    """A tiny run: 30-step episodes, small networks, a few hundred updates (seconds)."""
    base = dict(
        penalty_prob=0.2,
        max_steps=30,
        total_steps=420,
        warmup_steps=100,
        eval_every=2,
        eval_episodes=20,
        final_eval_episodes=50,
        agent_config=DDACVaRConfig(
            alpha=0.1, batch_size=32, critic_hidden=32, actor_hidden=(32, 32)
        ),
    )
    base.update(kw)
    return CarRunConfig(**base)


def test_same_config_same_metrics(tmp_path):
    a = train_car(_config(), progress=False, device="cpu", root=tmp_path / "a")
    b = train_car(_config(), progress=False, device="cpu", root=tmp_path / "b")
    rows = a.metrics()
    assert len(rows) >= 6 and rows == b.metrics()  # ≥ 14 episodes of ≤ 30 steps, evaluated every 2
    assert a.summary()["final"] == b.summary()["final"]
    assert rows[0]["critic_loss"] is None  # still in the warm-up
    assert all(math.isfinite(r["critic_loss"]) for r in rows if r["step"] > 100 + 32)
    assert {"eval_mean", "eval_cvar", "eval_speeding", "critic_cvar", "exact_cvar"} <= set(rows[0])
    assert a.summary()["updates"] == 420 - 100 and a.summary()["steps"] == 420
    assert sum(a.summary()["final"]["histogram"]["counts"]) == 50
    c = train_car(_config(seed=1), progress=False, device="cpu", root=tmp_path / "a")
    assert c.metrics() != rows


def test_the_optimised_update_trains_exactly_the_reference_run(tmp_path):
    """The fast building blocks change no number: the same trajectories, losses and evaluations."""
    fast = train_car(_config(), progress=False, device="cpu", root=tmp_path / "fast")
    with speed.reference():
        plain = train_car(_config(), progress=False, device="cpu", root=tmp_path / "plain")
    assert fast.metrics() == plain.metrics()
    assert fast.summary()["final"] == plain.summary()["final"]


def test_finished_runs_are_cached(tmp_path, monkeypatch):
    run = train_car(_config(), progress=False, device="cpu", root=tmp_path)
    assert run.done and not run.file(CHECKPOINT).exists()

    def boom(*args, **kwargs):
        raise AssertionError("a finished run must not be retrained")

    monkeypatch.setattr(train, "_Loop", boom)
    again = train_car(_config(), progress=False, device="cpu", root=tmp_path)
    assert again.path == run.path and again.summary() == run.summary()
    agent = load_agent(run, device="cpu")
    assert isinstance(agent, DDACVaR) and run_config(run) == _config()


def test_killed_run_resumes_to_the_same_metrics(tmp_path):
    cfg = _config(random_start_prob=0.5)  # exploring starts: their generator is checkpointed too
    reference = train_car(cfg, progress=False, device="cpu", root=tmp_path / "ref")
    with pytest.raises(TrainingInterrupted):
        # checkpoint at episode 6; killed after episode 7 (its later rows must be discarded)
        train_car(
            cfg,
            progress=False,
            device="cpu",
            root=tmp_path / "kill",
            checkpoint_every=3,
            interrupt_after=7,
        )
    partial = train.get_run(cfg.kind, cfg, tmp_path / "kill")
    assert partial.file(CHECKPOINT).exists() and not partial.done
    resumed = train_car(
        cfg, progress=False, device="cpu", root=tmp_path / "kill", checkpoint_every=3
    )
    assert resumed.metrics() == reference.metrics()
    assert resumed.summary()["final"] == reference.summary()["final"]


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    real_update = DDACVaR.update
    calls = {"n": 0}

    def poisoned(self, batch):
        out = real_update(self, batch)
        calls["n"] += 1
        if calls["n"] >= 250:
            out["critic_loss"] = torch.tensor(float("nan"))  # updates return 0-d tensors
        return out

    monkeypatch.setattr(DDACVaR, "update", poisoned)
    cfg = _config()
    with pytest.raises(NonFiniteLossError, match="critic_loss became nan"):
        train_car(cfg, progress=False, device="cpu", root=tmp_path, checkpoint_every=2)
    run = train.get_run(cfg.kind, cfg, tmp_path)
    assert not run.done
    state = run.load_torch(CHECKPOINT)
    # update 250 happens at step 350; the last checkpoint is from the last even episode before it
    step, episode = state["counters"]["step"], state["counters"]["episode"]
    assert episode % 2 == 0 and 350 - 2 * 30 <= step < 350
    assert all(torch.isfinite(p).all() for p in state["agent"]["critic"].values())
    assert all(math.isfinite(v) for v in state["last_losses"].values() if v is not None)


def test_grid_is_independent_of_worker_count(tmp_path):
    configs = [_config(total_steps=240), _config(agent="ddpg", total_steps=240, agent_config=None)]
    configs[1] = _config(
        agent="ddpg", total_steps=240,
        agent_config=DDPGConfig(batch_size=32, critic_hidden=(32,), actor_hidden=(32,)),
    )  # fmt: skip
    serial = run_car_grid(configs, workers=1, root=tmp_path / "one")
    parallel = run_car_grid(configs, workers=2, root=tmp_path / "two")
    assert [r.metrics() for r in serial] == [r.metrics() for r in parallel]
    assert [r.path.name for r in serial] == [r.path.name for r in parallel]


def test_config_validation():
    with pytest.raises(ValueError, match="agent must be one of"):
        CarRunConfig(agent="sac")
    with pytest.raises(ValueError, match="DDPGConfig"):
        CarRunConfig(agent="ddpg", agent_config=DDACVaRConfig())
    with pytest.raises(TypeError, match="alpha"):
        CarRunConfig(alpha=0.1)  # the risk level is the agent's: agent_config.alpha
    assert CarRunConfig().agent_config == DDACVaRConfig()  # α = 1: the Mean agent
    with pytest.raises(ValueError, match="penalty_prob"):
        CarRunConfig(penalty_prob=1.5)


def test_exploring_starts_only_after_the_warm_up():
    loop = train._Loop(_config(random_start_prob=1.0, random_start_vmax=1.2), device="cpu")
    assert loop.start_state() is None  # still in the warm-up
    loop.step = 100
    starts = [loop.start_state() for _ in range(200)]
    xs, vs = np.array([s["x"] for s in starts]), np.array([s["v"] for s in starts])
    assert 0.0 <= xs.min() and xs.max() < 2.0 and 0.0 <= vs.min() and vs.max() <= 1.2
    assert xs.std() > 0.4 and vs.std() > 0.25  # spread over the box
    assert train._Loop(_config(), device="cpu").start_state() is None
    with pytest.raises(ValueError, match="random_start_prob"):
        _config(random_start_prob=2.0)


def test_epsilon_uniform_exploration_replaces_the_noisy_action():
    cfg = _config(explore_random_prob=1.0, warmup_steps=0)
    loop = train._Loop(cfg, device="cpu")
    rng = np.random.default_rng(cfg.seed + 4)  # the loop's warm-up generator, replayed
    for _ in range(5):
        assert rng.random() < 1.0
        expected = rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
        np.testing.assert_array_equal(loop.select_action(), expected)
    plain = train._Loop(_config(warmup_steps=0), device="cpu")
    noisy = (
        plain.agent.act(plain.obs[None])[0]
        + train.OUNoise(
            1, cfg.ou_theta, cfg.ou_sigma, cfg.ou_decay, cfg.ou_sigma_min, seed=cfg.seed + 3
        ).sample()
    )
    np.testing.assert_allclose(plain.select_action(), np.clip(noisy, -1, 1), rtol=1e-6)
    with pytest.raises(ValueError, match="explore_random_prob"):
        _config(explore_random_prob=-0.1)


def test_the_thesis_selection_keeps_the_best_windowed_checkpoint(tmp_path):
    cfg = _config(select_metric="eval_cvar", select_window=2)
    run = train_car(cfg, progress=False, device="cpu", root=tmp_path)
    rows, best = run.metrics(), run.summary()["best"]
    scores = [r["eval_cvar"] for r in rows]
    windows = [np.mean(scores[i - 1 : i + 1]) for i in range(1, len(scores))]
    k = int(np.argmax(windows)) + 1  # the first window with the best score; its last evaluation
    assert best["score"] == pytest.approx(max(windows))
    assert (best["episode"], best["step"]) == (rows[k]["episode"], rows[k]["step"])
    assert sum(best["histogram"]["counts"]) == 50  # re-evaluated on the final evaluation's size
    selected, final = load_agent(run, device="cpu", selection="best"), load_agent(run, device="cpu")
    assert selected.n_updates == rows[k]["updates"] and final.n_updates == 420 - 100
    # the same run without the selection trains the same way
    plain = train_car(_config(), progress=False, device="cpu", root=tmp_path / "plain")
    assert plain.metrics() == rows and plain.summary()["final"] == run.summary()["final"]
    assert "best" not in plain.summary()
    with pytest.raises(FileNotFoundError, match="select_metric"):
        load_agent(plain, device="cpu", selection="best")


def test_selection_patience_stops_looking_and_survives_a_resume(tmp_path):
    cfg = _config(select_metric="eval_mean", select_patience=2)
    reference = train_car(cfg, progress=False, device="cpu", root=tmp_path / "ref")
    rows, best = reference.metrics(), reference.summary()["best"]
    # the selection is that of early stopping: the best row before the first gap of > 2 episodes
    chosen, value = rows[0], rows[0]["eval_mean"]
    for r in rows[1:]:
        if r["episode"] - chosen["episode"] > 2:
            break
        if r["eval_mean"] > value:
            chosen, value = r, r["eval_mean"]
    assert (best["episode"], best["score"]) == (chosen["episode"], value)
    with pytest.raises(TrainingInterrupted):
        train_car(
            cfg,
            progress=False,
            device="cpu",
            root=tmp_path / "kill",
            checkpoint_every=3,
            interrupt_after=7,
        )
    resumed = train_car(
        cfg, progress=False, device="cpu", root=tmp_path / "kill", checkpoint_every=3
    )
    assert resumed.summary()["best"] == best
    with pytest.raises(ValueError, match="select_metric"):
        _config(select_metric="eval_speeding")


def test_the_curriculum_fines_every_speeding_step_first():
    loop = train._Loop(
        _config(penalty_prob=0.0, curriculum_steps=150, warmup_steps=300), device="cpu"
    )
    fined = []
    while loop.step < 300:
        before = loop.step
        loop.obs = np.array([0.0, 1.5], dtype=np.float32)  # always speeding: v' > 1 for any a
        loop.env._v = 1.5
        loop.env_step()
        fined.append((before, loop.buffer.rew[len(loop.buffer) - 1]))
    early = [r for t, r in fined if t < 150]
    late = [r for t, r in fined if t >= 150]
    # −10 and the certain fine, +270 on arrival; afterwards P = 0: never fined
    assert set(np.round(early)) == {-30.0, 240.0} and set(np.round(late)) == {-10.0, 260.0}
    assert loop.params.penalty_prob == 0.0 and loop.env.params.penalty_prob == 0.0


def test_a_static_agent_run_tracks_its_threshold(tmp_path):
    agent_cfg = StaticCVaRConfig(batch_size=32, critic_hidden=32, actor_hidden=(32, 32))
    run = train_car(_config(agent_config=agent_cfg), progress=False, device="cpu", root=tmp_path)
    rows = run.metrics()
    assert all("threshold" in r for r in rows)
    agent = load_agent(run, device="cpu")
    assert agent.threshold == rows[-1]["threshold"]
    final = run.summary()["final"]
    assert final["exact_mean"] is None or math.isfinite(final["exact_mean"])
    loop = train._Loop(_config(agent_config=agent_cfg, warmup_steps=0), device="cpu")
    c0 = loop.threshold
    loop.env_step()
    rew = float(loop.buffer.rew[0])
    assert loop.threshold == pytest.approx((c0 - rew) / agent_cfg.gamma)


def _old_layout_hash(config: CarRunConfig) -> str:
    """The hash as defined when CarRunConfig held alpha and distortion beside agent_config, the
    agent config in the single DDACVaR config's layout (every option a field), as plain data."""
    from thesis_rl.agents.factory import flat_settings
    from thesis_rl.runs import canonical_config, config_hash

    data = canonical_config(config)
    data["agent_config"] = flat_settings(config.agent_config)
    ddacvar = config.agent == "ddacvar"
    data["alpha"] = config.agent_config.alpha if ddacvar else 1.0
    data["distortion"] = config.agent_config.distortion if ddacvar else "cvar"
    del data["compile"], data["device"]  # not yet fields then
    return config_hash(data)  # plain data hashes as it is


def test_run_hashes_keep_the_layout_with_alpha_on_the_run():
    from thesis_rl.identity import same_identity
    from thesis_rl.runs import canonical_config, config_hash

    configs = [
        CarRunConfig(),
        CarRunConfig(agent_config=DDACVaRConfig(alpha=0.1, reward_scale=0.01)),
        CarRunConfig(agent_config=DDACVaRConfig(distortion="wang"), penalty_prob=1.0),
        CarRunConfig(agent="ddpg"),
    ]
    for c in configs:
        assert "alpha" not in canonical_config(c)  # stored once, in the agent's config
        assert config_hash(c) == _old_layout_hash(c)
    assert len({config_hash(c) for c in configs}) == len(configs)
    # a run folder's config written with the old layout holds the new config
    old = canonical_config(configs[1]) | {"alpha": 0.1, "distortion": "cvar"}
    assert same_identity(configs[1], old)
    assert not same_identity(configs[1], old | {"alpha": 0.2})


def test_a_run_folder_written_with_the_old_layout_is_reused(tmp_path):
    import json

    from thesis_rl.runs import canonical_config, get_run

    config = _config()
    run = get_run(config.kind, config, tmp_path)
    old = canonical_config(config) | {"alpha": 0.1, "distortion": "cvar"}
    (run.path / "config.json").write_text(json.dumps(old))
    assert get_run(config.kind, config, tmp_path).path == run.path  # no "different config" error
