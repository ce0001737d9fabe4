"""Generated offline data: the info convention, Minari round trip, atomic writes, the behaviour run
(resume, reuse, target, step cap, NaN guard), dataset reuse, the command and bad settings."""

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import torch

from thesis_rl.agents import DDPG, DDPGConfig
from thesis_rl.app import cli
from thesis_rl.budgets import HALFCHEETAH_BUDGETS
from thesis_rl.offline import behaviour
from thesis_rl.offline import generate as gen
from thesis_rl.offline.behaviour import (
    AGENT_FILE,
    BehaviourConfig,
    BehaviourTargetMissed,
    load_behaviour_agent,
    make_env,
    train_behaviour,
)
from thesis_rl.offline.datasets import D4RL_REF_SCORES, normalized_score
from thesis_rl.offline.generate import (
    clean_partial_datasets,
    load_generated_dataset,
    rollout_episodes,
    write_minari_dataset,
)
from thesis_rl.runs import CHECKPOINT, NonFiniteLossError, TrainingInterrupted, get_run

torch.set_num_threads(1)

TINY_AGENT = DDPGConfig(td3=True, batch_size=32, critic_hidden=(16, 16), actor_hidden=(16, 16))
DID = "thesis_rl/test/cheetah-v0"


@pytest.fixture(autouse=True)
def _tmp_roots(tmp_path, monkeypatch):
    """Every output of these tests goes to tmp: runs, datasets and Minari's own root."""
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    monkeypatch.setenv("THESIS_RL_DATASETS", str(tmp_path / "datasets"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def _tiny(**kw) -> BehaviourConfig:
    """A behaviour run of seconds: 50-step episodes, 16-16 networks, a few hundred updates."""
    base = dict(
        agent=TINY_AGENT, start_steps=100, episode_steps=50, eval_every=100, eval_episodes=2,
        target_return=None, max_steps=600, checkpoint_every=2, replay_capacity=10_000,
    )  # fmt: skip
    base.update(kw)
    return BehaviourConfig(**base)


def _linear_policy(seed: int = 0):
    """A fixed random linear policy tanh(W x): deterministic and far from zero actions."""
    w = np.random.default_rng(seed).normal(0.0, 0.5, size=(6, 17))
    return lambda obs: np.tanh(np.asarray(obs) @ w.T)  # (n, 17) -> (n, 6)


def _rows(run):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in run.metrics()]


def _same_agents(run_a, run_b) -> bool:
    a, b = run_a.load_torch(AGENT_FILE), run_b.load_torch(AGENT_FILE)
    return (
        all(torch.equal(a["actor"][k], b["actor"][k]) for k in a["actor"])
        and a["n_updates"] == b["n_updates"]
    )


# --- rollouts and the info convention ------------------------------------------------------------


def test_info_convention_reproduces_every_step():
    episodes = rollout_episodes(_linear_policy(), "HalfCheetah-v5", 120, 50, 0.1, 3, False)
    assert [len(e) for e in episodes] == [50, 50, 20]  # the last episode is cut short
    env = make_env("HalfCheetah-v5", 50)
    u = env.unwrapped
    for ep in episodes:
        T = len(ep)
        obs, qpos, qvel, xv = (
            ep.observations,
            ep.infos["qpos"],
            ep.infos["qvel"],
            ep.infos["x_velocity"],
        )
        assert obs.shape == (T + 1, 17) and ep.actions.shape == (T, 6)
        assert qpos.shape == (T + 1, 9) and qvel.shape == (T + 1, 9) and xv.shape == (T + 1,)
        assert xv[0] == 0.0
        assert ep.truncations[-1] and not ep.truncations[:-1].any() and not ep.terminations.any()
        # HalfCheetah observes qpos without x, then qvel: the stored state is the observed one
        np.testing.assert_array_equal(obs, np.concatenate([qpos[:, 1:], qvel], axis=1))
        # the reset info is the reset state of the recorded seed
        env.reset(seed=ep.seed)
        np.testing.assert_array_equal(u.data.qpos, qpos[0])
        for t in range(T):
            u.set_state(qpos[t], qvel[t])
            next_obs, rew, *_, info = env.step(ep.actions[t])
            np.testing.assert_allclose(next_obs, obs[t + 1], rtol=0, atol=1e-9)
            assert rew == pytest.approx(ep.rewards[t], abs=1e-9)
            assert info["x_velocity"] == pytest.approx(xv[t + 1], abs=1e-9)
            # x_velocity is the finite difference of x over the step (dt = 0.05)
            assert xv[t + 1] == pytest.approx((qpos[t + 1, 0] - qpos[t, 0]) / u.dt, abs=1e-9)


def test_rollout_noise_and_seeds():
    pol = _linear_policy()
    a = rollout_episodes(pol, "HalfCheetah-v5", 60, 30, 0.1, 0, False)
    b = rollout_episodes(pol, "HalfCheetah-v5", 60, 30, 0.1, 0, False)
    c = rollout_episodes(pol, "HalfCheetah-v5", 60, 30, 0.1, 1, False)
    clean = rollout_episodes(pol, "HalfCheetah-v5", 60, 30, 0.0, 0, False)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.observations, y.observations)
    assert not np.array_equal(a[0].observations, c[0].observations)
    # without noise the stored actions are the policy's; with noise 0.1 they differ by about 0.1
    np.testing.assert_allclose(clean[0].actions, pol(clean[0].observations[:-1]), atol=1e-6)
    diff = a[0].actions[0] - np.clip(pol(a[0].observations[:1])[0], -1, 1)
    assert 0.0 < np.abs(diff).max() < 0.5


def test_generated_data_load_and_report_through_the_loaders():
    from thesis_rl.offline.datasets import dataset_report, load_minari, normalized_score

    assert normalized_score(4228.0, "halfcheetah") == pytest.approx(36.31, abs=0.01)
    episodes = rollout_episodes(_linear_policy(1), "HalfCheetah-v5", 80, 40, 0.3, 0, False)
    write_minari_dataset(DID, episodes, "HalfCheetah-v5", episode_steps=40)
    report = dataset_report(load_minari(DID))
    returns = [float(np.sum(e.rewards)) for e in episodes]
    speeds = np.concatenate([e.infos["x_velocity"][1:] for e in episodes])
    assert (report["transitions"], report["episodes"]) == (80, 2)
    assert report["mean_return"] == pytest.approx(np.mean(returns), rel=1e-6)
    assert report["speeding_share"] == pytest.approx(np.mean(speeds > 4.0))


# --- writing Minari datasets ----------------------------------------------------------------------


def test_minari_round_trip(tmp_path):
    import minari

    episodes = rollout_episodes(_linear_policy(), "HalfCheetah-v5", 70, 40, 0.1, 0, False)
    meta = {"settings": {"seed": 0}, "note": "test"}
    ds = write_minari_dataset(
        DID, episodes, "HalfCheetah-v5", metadata=meta, episode_steps=40,
        ref_scores=D4RL_REF_SCORES["halfcheetah"],
    )  # fmt: skip
    assert ds.storage.data_path.parent == tmp_path / "datasets" / DID
    loaded = minari.load_dataset(DID)  # Minari's own loader, through MINARI_DATASETS_PATH
    assert loaded.total_steps == 70 and loaded.total_episodes == 2
    assert loaded.storage.metadata["thesis_rl"] == meta
    assert json.loads(loaded.storage.metadata["env_spec"])["max_episode_steps"] == 40
    for ep, back in zip(episodes, loaded.iterate_episodes(), strict=True):
        np.testing.assert_array_equal(back.observations, ep.observations)
        np.testing.assert_array_equal(back.actions, ep.actions)
        np.testing.assert_array_equal(back.rewards, ep.rewards)
        np.testing.assert_array_equal(back.terminations, ep.terminations)
        np.testing.assert_array_equal(back.truncations, ep.truncations)
        for key in ("qpos", "qvel", "x_velocity"):
            np.testing.assert_array_equal(back.infos[key], ep.infos[key])
    ret = float(np.sum(episodes[0].rewards))
    assert minari.get_normalized_score(loaded, np.array([ret]))[0] == pytest.approx(
        normalized_score(ret, "halfcheetah") / 100
    )
    assert list(minari.list_local_datasets()) == [DID]
    assert [p.name for p in (tmp_path / "datasets").iterdir()] == ["thesis_rl"]  # no leftovers


def _failing(episodes, after: int):
    yield from episodes[:after]
    raise KeyboardInterrupt  # Ctrl-C in the middle of writing


def test_interrupted_write_leaves_nothing(tmp_path):
    import minari

    episodes = rollout_episodes(_linear_policy(), "HalfCheetah-v5", 90, 30, 0.1, 0, False)
    with pytest.raises(KeyboardInterrupt):
        write_minari_dataset(DID, _failing(episodes, 2), "HalfCheetah-v5")
    root = tmp_path / "datasets"
    assert not (root / DID).exists()
    assert not [p for p in root.iterdir() if p.name.startswith(".")]  # the temp folder is gone
    assert minari.list_local_datasets() == {}
    with pytest.raises(FileNotFoundError, match="generate it first"):
        load_generated_dataset(DID)
    # an interrupted replacement keeps the complete old dataset
    write_minari_dataset(DID, episodes[:1], "HalfCheetah-v5", metadata={"v": 1})
    with pytest.raises(KeyboardInterrupt):
        write_minari_dataset(DID, _failing(episodes, 2), "HalfCheetah-v5", metadata={"v": 2})
    old = load_generated_dataset(DID)
    assert old.total_episodes == 1 and old.storage.metadata["thesis_rl"] == {"v": 1}
    # a finished replacement replaces it
    new = write_minari_dataset(DID, episodes, "HalfCheetah-v5", metadata={"v": 3})
    assert new.total_episodes == 3 and load_generated_dataset(DID).total_episodes == 3
    assert sorted(p.name for p in root.iterdir()) == ["thesis_rl"]


def test_killed_write_is_ignored_then_cleaned(tmp_path):
    import minari

    root = tmp_path / "datasets"
    ready = tmp_path / "ready"
    script = textwrap.dedent(
        f"""
        import time
        from pathlib import Path
        import numpy as np
        from thesis_rl.offline.generate import rollout_episodes, write_minari_dataset
        eps = rollout_episodes(lambda o: np.zeros((len(o), 6)), "HalfCheetah-v5", 40, 20, 0.0, 0, False)
        def slow():
            yield eps[0]
            Path({str(ready)!r}).touch()
            time.sleep(60)
            yield eps[1]
        write_minari_dataset({DID!r}, slow(), "HalfCheetah-v5", root={str(root)!r})
        """
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while not ready.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the writer never started"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)  # no handler runs: the temp folder stays behind
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    leftovers = [p for p in root.iterdir() if p.name.startswith(".partial-")]
    assert len(leftovers) == 1 and any(leftovers[0].rglob("main_data.hdf5"))
    assert not (root / DID).exists()
    assert minari.list_local_datasets() == {}  # hidden folders are not datasets
    with pytest.raises(FileNotFoundError):
        load_generated_dataset(DID)
    assert clean_partial_datasets(root) == leftovers  # its process is gone
    assert sorted(p.name for p in root.iterdir()) == []


# --- the behaviour run ----------------------------------------------------------------------------


def test_behaviour_run_is_deterministic_and_reused(tmp_path, monkeypatch):
    a = train_behaviour(_tiny(), root=tmp_path / "a", progress=False)
    b = train_behaviour(_tiny(), root=tmp_path / "b", progress=False)
    rows = _rows(a)
    assert len(rows) == 6 and rows == _rows(b) and _same_agents(a, b)
    assert [r["step"] for r in rows] == [100, 200, 300, 400, 500, 600]
    assert rows[0]["critic_loss"] is None and all(math.isfinite(r["critic_loss"]) for r in rows[1:])
    summary = a.summary()
    assert (summary["steps"], summary["episodes"], summary["updates"]) == (600, 12, 500)
    assert summary["reached_target"] is None and not a.file(CHECKPOINT).exists()
    assert a.path.name.startswith("behaviour-td3-")
    c = train_behaviour(_tiny(seed=1), root=tmp_path / "a", progress=False)
    assert _rows(c) != rows

    def boom(*args, **kw):
        raise AssertionError("a finished run must not train again")

    monkeypatch.setattr(behaviour, "_BehaviourLoop", boom)
    assert train_behaviour(_tiny(), root=tmp_path / "a", progress=False).path == a.path
    agent = load_behaviour_agent(a)
    assert isinstance(agent, DDPG) and agent.n_updates == 500


def test_resumed_run_ends_like_an_uninterrupted_one(tmp_path):
    config = _tiny(checkpoint_every=3)
    whole = train_behaviour(config, root=tmp_path / "whole", progress=False)
    with pytest.raises(TrainingInterrupted):
        train_behaviour(config, root=tmp_path / "cut", progress=False, interrupt_after=4)
    with pytest.raises(TrainingInterrupted):  # resumes at episode 3 (a checkpoint), stops again
        train_behaviour(config, root=tmp_path / "cut", progress=False, interrupt_after=5)
    cut = train_behaviour(config, root=tmp_path / "cut", progress=False)
    assert _rows(cut) == _rows(whole) and _same_agents(cut, whole)
    assert cut.summary()["updates"] == whole.summary()["updates"]


TINY_SAC = behaviour.SACConfig(batch_size=32, critic_hidden=(16, 16), actor_hidden=(16, 16))


def test_a_sac_behaviour_run_samples_its_policy_and_resumes_exactly(tmp_path):
    config = _tiny(agent=TINY_SAC, checkpoint_every=3)
    assert config.exploration_noise is None and config.kind == "behaviour-sac"
    whole = train_behaviour(config, root=tmp_path / "whole", progress=False)
    with pytest.raises(TrainingInterrupted):
        train_behaviour(config, root=tmp_path / "cut", progress=False, interrupt_after=4)
    cut = train_behaviour(config, root=tmp_path / "cut", progress=False)
    assert whole.path.name.startswith("behaviour-sac-")
    assert _rows(cut) == _rows(whole) and _same_agents(cut, whole)
    row = whole.metrics()[-1]
    assert {"alpha", "entropy", "behaviour_mean", "eval_mean"} <= row.keys()
    agent = load_behaviour_agent(whole)
    assert isinstance(agent, behaviour.SAC)
    # the dataset's actions are draws of the policy: reproducible per seed, not its mode
    a = rollout_episodes(
        agent.act, "HalfCheetah-v5", 40, 20, 0.0, 0, False, sampler=agent.sample_act
    )
    b = rollout_episodes(
        agent.act, "HalfCheetah-v5", 40, 20, 0.0, 0, False, sampler=agent.sample_act
    )
    assert all(np.array_equal(x.actions, y.actions) for x, y in zip(a, b, strict=True))
    mode = agent.act(a[0].observations[:-1])
    assert np.abs(a[0].actions - mode).mean() > 0.05
    with pytest.raises(ValueError, match="takes no extra action_noise"):
        rollout_episodes(
            agent.act, "HalfCheetah-v5", 10, 10, 0.1, 0, False, sampler=agent.sample_act
        )


def test_target_stops_at_first_evaluation_in_range(tmp_path):
    run = train_behaviour(_tiny(target_return=(-math.inf, math.inf)), root=tmp_path, progress=False)
    summary = run.summary()
    assert summary["reached_target"] is True and summary["steps"] == 100
    assert len(run.metrics()) == 1
    assert summary["final_eval"]["eval_mean"] == run.metrics()[0]["eval_mean"]
    # the stopping rule reads the behaviour policy's episodes (with its noise), not the mode's
    assert summary["final_behaviour"]["behaviour_mean"] == run.metrics()[0]["behaviour_mean"]
    assert run.metrics()[0]["behaviour_mean"] != run.metrics()[0]["eval_mean"]
    assert run.file(AGENT_FILE).exists()


def test_step_cap_keeps_the_run_and_a_higher_cap_resumes_it(tmp_path):
    unreachable = (1e9, 2e9)
    with pytest.raises(BehaviourTargetMissed, match="raise max_steps") as info:
        train_behaviour(_tiny(target_return=unreachable, max_steps=300), tmp_path / "a", False)
    assert "best" in str(info.value)
    (folder,) = (tmp_path / "a").iterdir()
    assert (folder / CHECKPOINT).exists() and len(_metrics(folder)) == 3
    with pytest.raises(BehaviourTargetMissed):  # same folder, resumed at step 300
        train_behaviour(_tiny(target_return=unreachable, max_steps=500), tmp_path / "a", False)
    assert [p.name for p in (tmp_path / "a").iterdir()] == [folder.name]
    with pytest.raises(BehaviourTargetMissed):
        train_behaviour(_tiny(target_return=unreachable, max_steps=500), tmp_path / "b", False)
    (other,) = (tmp_path / "b").iterdir()
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    assert strip(_metrics(folder)) == strip(_metrics(other))  # 300 then 500 = 500 at once


def _metrics(folder):
    return [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]


def test_non_finite_loss_stops_and_keeps_checkpoint(tmp_path, monkeypatch):
    real = DDPG.update

    def update(self, batch):
        out = real(self, batch)
        return {**out, "critic_loss": math.nan} if self.n_updates >= 150 else out

    monkeypatch.setattr(DDPG, "update", update)
    with pytest.raises(NonFiniteLossError, match="critic_loss became nan"):
        train_behaviour(_tiny(), root=tmp_path, progress=False)
    (folder,) = tmp_path.iterdir()
    assert (folder / CHECKPOINT).exists() and not (folder / "summary.json").exists()


# --- the profile's dataset and the command --------------------------------------------------------


@pytest.fixture
def tiny_profile(monkeypatch):
    """The smoke profile shrunk further: a tiny behaviour run and 60 transitions."""
    monkeypatch.setattr(gen, "behaviour_config", lambda profile, seed=0: _tiny(seed=seed))
    small = dataclasses.replace(HALFCHEETAH_BUDGETS["smoke"], dataset_transitions=60)
    monkeypatch.setitem(HALFCHEETAH_BUDGETS, "smoke", small)


def test_generate_reuses_matching_dataset(tiny_profile, tmp_path, monkeypatch):
    ds = gen.generate_medium_dataset("smoke", progress=False)
    assert ds.id == "thesis_rl/halfcheetah/medium-smoke-v0" and ds.total_steps == 60
    meta = ds.storage.metadata["thesis_rl"]
    run = train_behaviour(_tiny(), progress=False)  # the finished run the dataset came from
    assert meta["settings"] == {
        "env_id": "HalfCheetah-v5", "seed": 0, "n_transitions": 60, "episode_steps": 50,
        "action_noise": 0.1, "behaviour_run": run.path.name,
    }  # fmt: skip
    assert meta["behaviour"]["hash"] == run.path.name.rsplit("-", 1)[1]
    summary = run.summary()
    assert meta["behaviour"]["final_eval_return"] == summary["final_behaviour"]["behaviour_mean"]
    assert meta["behaviour"]["final_noise_free_return"] == summary["final_eval"]["eval_mean"]
    assert meta["behaviour"]["learner"] == "td3"
    assert meta["behaviour"]["steps"] == 600
    mtime = (tmp_path / "datasets" / ds.id / "data" / "main_data.hdf5").stat().st_mtime_ns

    def boom(*args, **kw):
        raise AssertionError("a matching dataset must be reused")

    monkeypatch.setattr(gen, "rollout_episodes", boom)
    again = gen.generate_medium_dataset("smoke", progress=False)
    assert again.id == ds.id
    assert (tmp_path / "datasets" / ds.id / "data" / "main_data.hdf5").stat().st_mtime_ns == mtime
    monkeypatch.setattr(gen, "rollout_episodes", rollout_episodes)
    with pytest.warns(UserWarning, match="other settings"):
        noisier = gen.generate_medium_dataset("smoke", progress=False, action_noise=0.2)
    assert noisier.storage.metadata["thesis_rl"]["settings"]["action_noise"] == 0.2
    other_seed = gen.generate_medium_dataset("smoke", seed=1, progress=False)
    assert other_seed.id == "thesis_rl/halfcheetah/medium-smoke-seed1-v0"


def test_cli_dataset_generate(tiny_profile, capsys):
    assert cli.main(["dataset", "generate", "--profile", "smoke"]) == 0
    out = capsys.readouterr().out
    assert "thesis_rl/halfcheetah/medium-smoke-v0" in out
    assert "60 in 2 episodes" in out and "D4RL-normalised score" in out
    assert "x_velocity > 4" in out and "behaviour-td3-" in out
    assert cli.main(["dataset", "generate", "--profile", "smoke", "--seed", "-1"]) == 2
    assert "seed must be a non-negative integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["dataset", "generate", "--profile", "medium"])


def test_cli_reports_a_missed_target(monkeypatch, capsys):
    unreachable = _tiny(target_return=(1e9, 2e9), max_steps=200)
    monkeypatch.setattr(gen, "behaviour_config", lambda profile, seed=0: unreachable)
    assert cli.main(["dataset", "generate", "--profile", "quick"]) == 1
    assert "raise max_steps" in capsys.readouterr().err


# --- bad settings ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"eval_every": 0}, "eval_every must be a positive integer"),
        ({"episode_steps": 2.5}, "episode_steps must be a positive integer"),
        ({"start_steps": 600}, "start_steps .* must be below max_steps"),
        ({"start_steps": -1}, "start_steps must be ≥ 0"),
        ({"target_return": (5.0, 1.0)}, "low ≤ high"),
        ({"target_return": (0.0, 1.0), "eval_every": 700}, "evaluate more often"),
        ({"exploration_noise": -0.1}, "exploration_noise must be ≥ 0"),
        ({"behaviour_noise": -0.1}, "behaviour_noise must be ≥ 0"),
        ({"agent": "td3"}, "agent must be a SACConfig .* or a DDPGConfig"),
        ({"agent": behaviour.SAC_AGENT, "exploration_noise": 0.1}, "SAC explores and collects by"),
        ({"agent": behaviour.SAC_AGENT, "behaviour_noise": 0.1}, "SAC explores and collects by"),
        ({"seed": -1}, "seed must be a non-negative integer"),
        ({"replay_capacity": 10}, "must hold at least one batch"),
        ({"checkpoint_every": 0}, "checkpoint_every must be a positive"),
    ],
)
def test_bad_behaviour_settings(changes, message):
    with pytest.raises(ValueError, match=message):
        _tiny(**changes)


def test_bad_envs_and_arguments():
    with pytest.raises(ValueError, match="cannot make env"):
        make_env("NoSuchEnv-v0", 10)
    with pytest.raises(ValueError, match="RescaleAction"):
        make_env("Pendulum-v1", 10)  # actions in [-2, 2]
    with pytest.raises(ValueError, match="not a MuJoCo env"):
        rollout_episodes(lambda o: np.zeros((len(o), 1)), "MountainCarContinuous-v0", 10)
    with pytest.raises(ValueError, match="n_transitions must be a positive integer"):
        rollout_episodes(_linear_policy(), "HalfCheetah-v5", 0)
    with pytest.raises(ValueError, match="action_noise must be ≥ 0"):
        rollout_episodes(_linear_policy(), "HalfCheetah-v5", 10, action_noise=-1.0)
    with pytest.raises(ValueError, match="Malformed dataset ID"):
        write_minari_dataset("no version", [], "HalfCheetah-v5")
    with pytest.raises(ValueError, match="unknown profile"):
        gen.generate_medium_dataset("medium")
    with pytest.raises(ValueError, match="train_behaviour needs a BehaviourConfig"):
        train_behaviour({"seed": 0})
    with pytest.raises(FileNotFoundError, match="has not finished"):
        load_behaviour_agent(get_run(_tiny().kind, _tiny().run_key()))
    with pytest.raises(FileNotFoundError, match="make the dataset first"):
        behaviour.finished_behaviour_run("smoke")
    with pytest.raises(ValueError, match="action_noise must be ≥ 0"):
        gen.generate_medium_dataset("smoke", action_noise=-0.5)


def test_run_key_leaves_out_what_cannot_change_the_result():
    assert _tiny(checkpoint_every=1).run_key() == _tiny(checkpoint_every=5).run_key()
    with_target = dict(target_return=(0.0, 1.0))
    assert (
        _tiny(max_steps=300, **with_target).run_key()
        == _tiny(max_steps=900, **with_target).run_key()
    )
    assert _tiny(max_steps=300).run_key() != _tiny(max_steps=900).run_key()  # no target: the length
    assert gen.dataset_id("quick") == "thesis_rl/halfcheetah/medium-200k-v1"
    assert gen.dataset_id("full", 2) == "thesis_rl/halfcheetah/medium-seed2-v1"
    assert (
        behaviour.behaviour_config("quick")
        == behaviour.behaviour_config("full")
        == BehaviourConfig()
    )


def test_cli_dataset_info_reports_a_d4rl_file_and_refuses_a_missing_one(tmp_path, capsys):
    import h5py

    rng = np.random.default_rng(0)
    path = tmp_path / "tiny.hdf5"
    with h5py.File(path, "w") as f:
        f["observations"] = rng.normal(size=(20, 17)).astype(np.float32)
        f["actions"] = rng.uniform(-1, 1, (20, 6)).astype(np.float32)
        f["rewards"] = np.ones(20, np.float32)
        f["terminals"] = np.zeros(20, bool)
        f["timeouts"] = np.arange(20) % 10 == 9
    assert cli.main(["dataset", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "transitions   18 in 2 episodes" in out and "mean return   9.0" in out
    assert cli.main(["dataset", "info", str(tmp_path / "none.hdf5")]) == 2
    assert "thesis-rl dataset info:" in capsys.readouterr().err
