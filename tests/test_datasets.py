"""Offline datasets: validation, the D4RL and Minari loaders on files written here in their real
layouts, the stochastic-reward relabelling and the dataset report."""

import json

import gymnasium as gym
import h5py
import numpy as np
import pytest

import thesis_rl  # noqa: F401  (registers the envs)
from thesis_rl.envs.relabel import relabel_rewards, resimulate
from thesis_rl.envs.risky import RISKY_HALF_CHEETAH_ID
from thesis_rl.offline.datasets import (
    D4RL_REF_SCORES,
    dataset_report,
    infer_env_name,
    load_d4rl,
    load_dataset,
    load_minari,
    normalized_score,
)
from thesis_rl.offline_data import DatasetError, OfflineDataset


def record_episode(env_id, seed, steps, scale=1.0):
    """One real episode with the project's info convention: qpos, qvel after reset and each step,
    x_velocity 0 at reset; a noisy linear policy drives it."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    weights = rng.normal(size=(obs_dim, act_dim)) * 0.3
    obs, _ = env.reset(seed=seed)
    data = env.unwrapped.data
    ep = {
        "observations": [obs],
        "actions": [],
        "rewards": [],
        "terminations": [],
        "truncations": [],
    }
    ep.update(qpos=[data.qpos.copy()], qvel=[data.qvel.copy()], x_velocity=[0.0])
    for t in range(steps):
        noise = rng.normal(size=act_dim)
        action = np.clip(np.tanh(obs @ weights) + scale * noise, -1, 1).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        for key, value in (
            ("observations", obs),
            ("actions", action),
            ("rewards", reward),
            ("terminations", terminated),
            ("truncations", truncated or (t == steps - 1 and not terminated)),
            ("qpos", data.qpos.copy()),
            ("qvel", data.qvel.copy()),
            ("x_velocity", info["x_velocity"]),
        ):
            ep[key].append(value)
        if terminated:
            break
    return {k: np.array(v) for k, v in ep.items()}


@pytest.fixture(scope="module")
def cheetah():
    """Three truncated 60-step HalfCheetah-v5 episodes."""
    return [record_episode("HalfCheetah-v5", seed, 60) for seed in range(3)]


@pytest.fixture(scope="module")
def hopper():
    """Hopper-v5 episodes that end in a terminal state."""
    episodes = [record_episode("Hopper-v5", seed, 200, scale=1.5) for seed in range(3)]
    assert all(ep["terminations"][-1] for ep in episodes)
    return episodes


def d4rl_arrays(episodes):
    """The episodes as D4RL rows: o_t, a_t, r_t, terminal_t, timeout_t, o_{t+1}, state before t."""
    cat = np.concatenate
    return {
        "observations": cat([ep["observations"][:-1] for ep in episodes]).astype(np.float32),
        "actions": cat([ep["actions"] for ep in episodes]),
        "rewards": cat([ep["rewards"] for ep in episodes]).astype(np.float32),
        "terminals": cat([ep["terminations"] for ep in episodes]),
        "timeouts": cat([ep["truncations"] for ep in episodes]),
        "next_observations": cat([ep["observations"][1:] for ep in episodes]).astype(np.float32),
        "infos/qpos": cat([ep["qpos"][:-1] for ep in episodes]),
        "infos/qvel": cat([ep["qvel"][:-1] for ep in episodes]),
    }


def write_d4rl(path, episodes, drop=(), **replace):
    """A D4RL-style HDF5 file of the episodes, without the keys in ``drop``."""
    arrays = {**d4rl_arrays(episodes), **replace}
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            if key not in drop:
                f.create_dataset(key, data=value)
    return path


def write_minari(dataset_id, episodes, info_keys=("qpos", "qvel", "x_velocity")):
    """A Minari dataset of the episodes in $MINARI_DATASETS_PATH, built from EpisodeBuffers."""
    from minari import create_dataset_from_buffers
    from minari.data_collector import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            observations=ep["observations"],
            actions=ep["actions"],
            rewards=list(ep["rewards"]),
            terminations=list(ep["terminations"]),
            truncations=list(ep["truncations"]),
            infos={k: ep[k] for k in info_keys},
        )
        for ep in episodes
    ]
    return create_dataset_from_buffers(
        dataset_id,
        buffers,
        env="HalfCheetah-v5",
        eval_env="HalfCheetah-v5",
        algorithm_name="noisy linear policy",
        author="thesis_rl tests",
        author_email="tests@example.org",
        code_permalink="https://example.org/thesis_rl",
        description="a few HalfCheetah-v5 steps for the loader tests",
    )


@pytest.fixture
def minari_path(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    monkeypatch.setenv("THESIS_RL_DATASETS", str(tmp_path / "project-datasets"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return root


def small_dataset(n_per_episode=(3, 2, 4), obs_dim=3, act_dim=2, seed=0):
    rng = np.random.default_rng(seed)
    n = sum(n_per_episode)
    return OfflineDataset(
        observations=rng.normal(size=(n, obs_dim)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        rewards=rng.normal(size=n).astype(np.float32),
        next_observations=rng.normal(size=(n, obs_dim)).astype(np.float32),
        terminals=np.zeros(n, dtype=np.float32),
        episode_ids=np.repeat(np.arange(len(n_per_episode)), n_per_episode),
        extras={"x_velocity": rng.uniform(0, 8, size=n)},
        metadata={"name": "small"},
    )


# ---------------------------------------------------------------------------------------------
# OfflineDataset
# ---------------------------------------------------------------------------------------------


def test_validate_accepts_a_good_dataset_and_names_each_problem():
    good = small_dataset()
    assert good.validate(obs_dim=3, act_dim=2) is good
    rewards = good.rewards.copy()
    rewards[[4, 6]] = np.nan
    with pytest.raises(DatasetError, match=r"rewards has 2 non-finite .* first at row 4"):
        good.replace(rewards=rewards).validate()
    x_velocity = good.extras["x_velocity"].copy()
    x_velocity[7] = np.inf
    with pytest.raises(DatasetError, match=r"extras\['x_velocity'\] has 1 non-finite .* row 7"):
        good.replace(extras={"x_velocity": x_velocity}).validate()
    cases = [
        ({"actions": good.actions[:5]}, "actions has 5 rows but observations has 9"),
        ({"observations": good.rewards}, r"observations has shape \(9,\)"),
        ({"next_observations": good.next_observations[:, :2]}, "next_observations has shape"),
        ({"episode_ids": np.array([0, 0, 0, 2, 2, 3, 3, 3, 3])}, "row 3 has id 2"),
        ({"episode_ids": np.array([0, 0, 0, 1, 1, 0, 0, 0, 0])}, "row 5 has id 0"),
        ({"episode_ids": good.episode_ids + 1}, "row 0 has id 1"),
        ({"episode_ids": good.episode_ids.astype(float)}, "expected integers"),
        ({"terminals": np.full(9, 2.0)}, "terminals must be 0 or 1"),
        ({"extras": {"qpos": np.zeros((8, 9))}}, r"extras\['qpos'\] has shape \(8, 9\)"),
    ]
    for changes, match in cases:
        with pytest.raises(DatasetError, match=match):
            good.replace(**changes).validate()
    with pytest.raises(DatasetError, match="observations have 3 dimensions .* have 17"):
        good.validate(obs_dim=17)
    with pytest.raises(DatasetError, match="no transitions"):
        small_dataset(n_per_episode=()).validate()


def test_episode_returns_and_lengths():
    data = small_dataset()
    r = data.rewards.astype(np.float64)
    np.testing.assert_allclose(data.episode_returns(), [r[:3].sum(), r[3:5].sum(), r[5:].sum()])
    np.testing.assert_array_equal(data.episode_lengths(), [3, 2, 4])
    assert data.n_episodes == 3


# ---------------------------------------------------------------------------------------------
# D4RL files
# ---------------------------------------------------------------------------------------------


def check_within_episodes(data, episodes):
    """Every transition is (o_t, a_t, r_t, o_{t+1}) of one recorded episode, in order."""
    for e, ep in enumerate(episodes):
        rows = data.episode_ids == e
        t = rows.sum()
        np.testing.assert_array_equal(
            data.observations[rows], ep["observations"][:t].astype(np.float32)
        )
        np.testing.assert_array_equal(
            data.next_observations[rows], ep["observations"][1 : t + 1].astype(np.float32)
        )
        np.testing.assert_array_equal(data.actions[rows], ep["actions"][:t])
        np.testing.assert_array_equal(data.rewards[rows], ep["rewards"][:t].astype(np.float32))


def test_load_d4rl_with_timeouts_drops_each_timeout_step(tmp_path, cheetah):
    data = load_d4rl(
        write_d4rl(tmp_path / "c.hdf5", cheetah, drop=["next_observations"]), "HalfCheetah-v5"
    )
    assert len(data) == 3 * 59 and data.n_episodes == 3
    np.testing.assert_array_equal(data.episode_lengths(), [59, 59, 59])
    check_within_episodes(data, cheetah)
    for array in (
        data.observations,
        data.actions,
        data.rewards,
        data.next_observations,
        data.terminals,
    ):
        assert array.dtype == np.float32
    np.testing.assert_array_equal(data.extras["qpos"][59], cheetah[1]["qpos"][0])  # state before
    assert data.metadata["dropped_steps"] == 3 and data.metadata["partial_episodes"] == []
    assert data.metadata["episode_ends"] == "timeouts" and not data.terminals.any()


def test_load_d4rl_with_next_observations_keeps_every_step(tmp_path, cheetah):
    data = load_d4rl(write_d4rl(tmp_path / "c.hdf5", cheetah))
    assert len(data) == 180 and data.metadata["dropped_steps"] == 0
    check_within_episodes(data, cheetah)


def test_load_d4rl_without_timeouts(tmp_path, cheetah):
    # Old v0 files: episode ends every max_episode_steps steps, the step there has no next row.
    data = load_d4rl(
        write_d4rl(tmp_path / "v0.hdf5", cheetah, drop=["timeouts", "next_observations"]),
        max_episode_steps=60,
    )
    check_within_episodes(data, cheetah)
    assert len(data) == 177 and data.metadata["episode_ends"] == "every 60 steps"
    # The env's own time limit (1000) is the default: these 180 rows are one partial episode.
    long = load_d4rl(tmp_path / "v0.hdf5", env_id="HalfCheetah-v5")
    assert len(long) == 179 and long.n_episodes == 1 and long.metadata["partial_episodes"] == [0]
    # With next_observations the boundaries are where they stop matching the next row.
    data = load_d4rl(write_d4rl(tmp_path / "v0n.hdf5", cheetah, drop=["timeouts"]))
    assert len(data) == 180 and data.n_episodes == 3
    check_within_episodes(data, cheetah)


def test_load_d4rl_keeps_terminal_steps_and_marks_a_cut_episode(tmp_path, hopper):
    arrays = d4rl_arrays(hopper)
    data = load_d4rl(
        write_d4rl(tmp_path / "h.hdf5", hopper, drop=["next_observations"]), "Hopper-v5"
    )
    lengths = [len(ep["rewards"]) for ep in hopper]
    np.testing.assert_array_equal(data.episode_lengths(), lengths)
    ends = np.cumsum(lengths) - 1
    np.testing.assert_array_equal(np.flatnonzero(data.terminals), ends)
    # A terminal step has no next observation in this file: its own stands in (never bootstrapped).
    np.testing.assert_array_equal(data.next_observations[ends], data.observations[ends])
    assert data.metadata["partial_episodes"] == []
    # A file cut in the middle of an episode: its last step is dropped and the episode is partial.
    cut = {k: v[: ends[1] + 11] for k, v in arrays.items()}
    data = load_d4rl(write_d4rl(tmp_path / "cut.hdf5", hopper, drop=["next_observations"], **cut))
    assert data.n_episodes == 3 and data.episode_lengths()[2] == 9  # 10 rows, the last one dropped
    assert data.metadata["partial_episodes"] == [2]


def test_load_d4rl_reads_column_rewards_and_relative_paths(tmp_path, cheetah, monkeypatch):
    arrays = d4rl_arrays(cheetah)
    monkeypatch.setenv("THESIS_RL_DATASETS", str(tmp_path))
    (tmp_path / "d4rl").mkdir()
    write_d4rl(tmp_path / "d4rl" / "col.hdf5", cheetah, rewards=arrays["rewards"][:, None])
    data = load_dataset("d4rl/col.hdf5")  # found under datasets_dir()
    assert data.metadata["source"] == "d4rl" and data.rewards.shape == (180,)


def test_load_d4rl_drops_a_stored_state_that_does_not_match_the_observations(tmp_path, cheetah):
    # Some D4RL files hold wrong infos/qpos (D4RL issues 84, 100): here, the state one step later.
    after = np.concatenate([ep["qpos"][1:] for ep in cheetah])
    data = load_d4rl(write_d4rl(tmp_path / "bad.hdf5", cheetah, **{"infos/qpos": after}))
    assert "qpos" not in data.extras and "qvel" not in data.extras
    assert "do not match the observations" in data.metadata["dropped_extras"]
    assert resimulate(data)["state_from"] == "observations"
    good = load_d4rl(write_d4rl(tmp_path / "good.hdf5", cheetah))
    assert {"qpos", "qvel"} <= set(good.extras) and "dropped_extras" not in good.metadata


def test_load_d4rl_errors_name_the_problem_and_the_remedy(tmp_path, cheetah):
    with pytest.raises(DatasetError, match="thesis-rl dataset generate") as missing:
        load_d4rl(tmp_path / "nowhere.hdf5")
    assert "datasets/" in str(missing.value)
    with pytest.raises(DatasetError, match="lacks actions, terminals: a D4RL file holds"):
        load_d4rl(write_d4rl(tmp_path / "k.hdf5", cheetah, drop=["actions", "terminals"]))
    (tmp_path / "corrupt.hdf5").write_bytes(b"not an hdf5 file" * 100)
    with pytest.raises(DatasetError, match="corrupt.hdf5.*corrupt or incomplete"):
        load_d4rl(tmp_path / "corrupt.hdf5")
    obs = d4rl_arrays(cheetah)["observations"].copy()
    obs[5, 2] = np.nan
    with pytest.raises(DatasetError, match="observations has 1 non-finite .* row 5"):
        load_d4rl(write_d4rl(tmp_path / "nan.hdf5", cheetah, observations=obs))
    with pytest.raises(DatasetError, match="observations have 17 dimensions .* have 11"):
        load_d4rl(write_d4rl(tmp_path / "c.hdf5", cheetah), env_id="Hopper-v5")
    timeouts = np.zeros(180, dtype=bool)  # a file whose timeouts miss the episode ends
    with pytest.raises(DatasetError, match="runs 180 steps .* longer than the time limit of 100"):
        load_d4rl(
            write_d4rl(tmp_path / "t.hdf5", cheetah, timeouts=timeouts), max_episode_steps=100
        )
    actions = d4rl_arrays(cheetah)["actions"][:-4]
    with pytest.raises(DatasetError, match="180 rows but .*'actions': 176"):
        load_d4rl(write_d4rl(tmp_path / "short.hdf5", cheetah, actions=actions))


# ---------------------------------------------------------------------------------------------
# Minari datasets
# ---------------------------------------------------------------------------------------------


def test_load_minari_flattens_episodes_with_the_info_convention(minari_path, cheetah):
    write_minari("tests/cheetah/small-v0", cheetah)
    data = load_minari("tests/cheetah/small-v0", env_id="HalfCheetah-v5")
    assert len(data) == 180 and data.n_episodes == 3
    check_within_episodes(data, cheetah)
    np.testing.assert_array_equal(data.terminals, 0)
    for e, ep in enumerate(cheetah):
        rows = data.episode_ids == e
        np.testing.assert_array_equal(data.extras["qpos"][rows], ep["qpos"][:-1])  # before the step
        np.testing.assert_array_equal(data.extras["qvel"][rows], ep["qvel"][:-1])
        np.testing.assert_array_equal(data.extras["x_velocity"][rows], ep["x_velocity"][1:])
    assert data.metadata["env_id"] == "HalfCheetah-v5"
    assert data.metadata["algorithm_name"] == "noisy linear policy"
    assert load_dataset("tests/cheetah/small-v0").metadata["source"] == "minari"


def test_load_minari_terminals_and_missing_infos(minari_path, hopper):
    write_minari("tests/hopper/small-v0", hopper, info_keys=("qpos",))
    data = load_minari("tests/hopper/small-v0")
    ends = np.cumsum([len(ep["rewards"]) for ep in hopper]) - 1
    np.testing.assert_array_equal(np.flatnonzero(data.terminals), ends)
    assert set(data.extras) == {"qpos"}


def test_load_minari_looks_in_the_project_folder_first(minari_path, cheetah, monkeypatch, tmp_path):
    write_minari("tests/cheetah/small-v0", cheetah)  # Minari's own folder: three episodes
    project = tmp_path / "project-datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(project))
    write_minari("tests/cheetah/small-v0", cheetah[:1])  # the project's folder: one episode
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari_path))
    assert load_minari("tests/cheetah/small-v0").n_episodes == 1
    assert load_minari("tests/cheetah/small-v0", root=minari_path).n_episodes == 3


def test_load_minari_errors_and_incomplete_datasets(minari_path, cheetah):
    with pytest.raises(DatasetError, match="minari download .*thesis-rl dataset generate"):
        load_minari("tests/cheetah/absent-v0")
    write_minari("tests/cheetah/small-v0", cheetah)
    data = minari_path / "tests" / "cheetah" / "small-v0" / "data"
    meta = json.loads((data / "metadata.json").read_text())
    (data / "metadata.json").write_text(json.dumps({**meta, "total_steps": 999}))
    with pytest.raises(
        DatasetError, match="not a complete Minari dataset: .*promises 3 episodes and 999 steps"
    ):
        load_minari("tests/cheetah/small-v0")
    (data / "metadata.json").write_text(json.dumps(meta))
    (data / "main_data.hdf5").write_bytes(b"half-written" * 10)
    with pytest.raises(DatasetError, match="not a complete Minari dataset: reading it failed"):
        load_minari("tests/cheetah/small-v0")
    (data / "main_data.hdf5").unlink()
    with pytest.raises(DatasetError, match="main_data.hdf5 is missing"):
        load_minari("tests/cheetah/small-v0")
    (data / "metadata.json").unlink()
    with pytest.raises(DatasetError, match="metadata.json is missing"):
        load_minari("tests/cheetah/small-v0")


# ---------------------------------------------------------------------------------------------
# Re-simulation and relabelling
# ---------------------------------------------------------------------------------------------


def test_resimulation_reproduces_the_recorded_forward_velocity(tmp_path, cheetah):
    data = load_d4rl(write_d4rl(tmp_path / "c.hdf5", cheetah))
    recorded = np.concatenate([ep["x_velocity"][1:] for ep in cheetah])
    from_state = resimulate(data)
    assert from_state["state_from"] == "qpos/qvel"
    np.testing.assert_allclose(from_state["x_velocity"], recorded, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(from_state["reward_forward"], from_state["x_velocity"])
    # The observation alone (float32, x position set to 0) is a HalfCheetah state to about 1e-6.
    from_obs = resimulate(data.replace(extras={}))
    assert from_obs["state_from"] == "observations"
    np.testing.assert_allclose(from_obs["x_velocity"], recorded, rtol=0, atol=1e-5)
    with pytest.raises(DatasetError, match="cannot re-simulate in Hopper-v5"):
        resimulate(data.replace(extras={}), "Hopper-v5")


@pytest.mark.parametrize("variant", ["thesis", "oraac"])
def test_relabelling_an_episode_gives_the_fines_the_env_gave_with_that_seed(variant):
    settings = {"variant": variant, "penalty_prob": 0.5, "speed_limit": 0.3}
    env = gym.make(RISKY_HALF_CHEETAH_ID, **settings)
    obs, _ = env.reset(seed=21)
    rng = np.random.default_rng(0)
    rows = {
        "obs": [],
        "act": [],
        "plain": [],
        "risky": [],
        "x_velocity": [],
        "next": [],
        "fined": [],
    }
    for _ in range(150):
        action = rng.uniform(-1, 1, size=6).astype(np.float32)
        next_obs, reward, *_, info = env.step(action)
        for key, value in (
            ("obs", obs),
            ("act", action),
            ("plain", reward - info["penalty"]),
            ("risky", reward),
            ("x_velocity", info["x_velocity"]),
            ("next", next_obs),
            ("fined", info["fined"]),
        ):
            rows[key].append(value)
        obs = next_obs
    plain = OfflineDataset(
        observations=np.array(rows["obs"], dtype=np.float32),
        actions=np.array(rows["act"]),
        rewards=np.array(rows["plain"], dtype=np.float32),
        next_observations=np.array(rows["next"], dtype=np.float32),
        terminals=np.zeros(150, dtype=np.float32),
        episode_ids=np.zeros(150, dtype=np.int64),
        extras={"x_velocity": np.array(rows["x_velocity"])},
    )
    relabelled = relabel_rewards(plain, seed=21, **settings)
    np.testing.assert_array_equal(relabelled.extras["fined"], rows["fined"])
    np.testing.assert_allclose(relabelled.rewards, rows["risky"], rtol=0, atol=1e-4)
    assert 10 < sum(rows["fined"]) < 140


def test_relabel_from_velocity_and_from_resimulation_agree(minari_path, cheetah):
    write_minari("tests/cheetah/small-v0", cheetah)
    data = load_minari("tests/cheetah/small-v0")
    settings = {"speed_limit": 0.5, "penalty_prob": 0.5, "seed": 4}
    from_velocity = relabel_rewards(data, **settings)
    no_velocity = data.replace(extras={k: data.extras[k] for k in ("qpos", "qvel")})
    from_state = relabel_rewards(no_velocity, **settings)
    from_obs = relabel_rewards(data.replace(extras={}), **settings)
    assert np.abs(data.extras["x_velocity"] - 0.5).min() > 1e-4  # no step within float32 error
    for other in (from_state, from_obs):
        for key in ("speeding", "fined"):
            np.testing.assert_array_equal(other.extras[key], from_velocity.extras[key])
        np.testing.assert_array_equal(other.rewards, from_velocity.rewards)
    assert (
        from_state.metadata["relabel"]["speed_from"]
        == "re-simulated in HalfCheetah-v5 from qpos/qvel"
    )
    np.testing.assert_allclose(from_obs.extras["x_velocity"], data.extras["x_velocity"], atol=1e-5)
    assert 0 < from_velocity.extras["speeding"].mean() < 1 and from_velocity.extras["fined"].any()


def test_relabel_fine_rate_among_speeding_steps_matches_the_probability():
    n = 40_000
    data = small_dataset(n_per_episode=(n // 200,) * 200, obs_dim=2, act_dim=1, seed=1)
    for seed in range(3):
        out = relabel_rewards(data, seed=seed)  # the thesis: -100 w.p. 0.05 above 4
        speeding = out.extras["speeding"]
        np.testing.assert_array_equal(speeding, data.extras["x_velocity"] > 4.0)
        fined = out.extras["fined"]
        assert not fined[~speeding].any()
        # About 20,000 speeding steps: the standard error of the rate is 0.0015; allow 4 of them.
        assert abs(fined[speeding].mean() - 0.05) < 0.006
        np.testing.assert_array_equal(out.extras["penalty"], np.where(fined, -100.0, 0.0))
        np.testing.assert_allclose(out.rewards, data.rewards + out.extras["penalty"], atol=1e-5)


def test_relabel_oraac_settings_and_reproducibility():
    data = small_dataset(n_per_episode=(500, 500))
    oraac = relabel_rewards(data, variant="oraac", penalty_prob=0.5, seed=2)
    fined = oraac.extras["fined"]
    x_velocity = data.extras["x_velocity"]
    # A fined step loses the forward reward (weight 1 times x_velocity) and pays 70.
    np.testing.assert_allclose(
        oraac.rewards[fined], (data.rewards - 70.0 - x_velocity)[fined], atol=1e-4
    )
    np.testing.assert_array_equal(oraac.rewards[~fined], data.rewards[~fined])
    assert oraac.metadata["relabel"] == {
        "variant": "oraac",
        "penalty_prob": 0.5,
        "penalty": -70.0,
        "speed_limit": 4.0,
        "seed": 2,
        "speed_from": "x_velocity",
    }
    again = relabel_rewards(data, variant="oraac", penalty_prob=0.5, seed=2)
    np.testing.assert_array_equal(again.rewards, oraac.rewards)
    other = relabel_rewards(data, variant="oraac", penalty_prob=0.5, seed=3)
    assert not np.array_equal(other.extras["fined"], fined)
    with pytest.raises(DatasetError, match="already relabelled"):
        relabel_rewards(oraac)
    with pytest.raises(ValueError, match="variant"):
        relabel_rewards(data, variant="nested")
    with pytest.raises(ValueError, match="penalty_prob"):
        relabel_rewards(data, penalty_prob=2.0)


# ---------------------------------------------------------------------------------------------
# Dataset report
# ---------------------------------------------------------------------------------------------


def test_dataset_report_counts_complete_episodes_and_normalises_as_d4rl():
    data = small_dataset(n_per_episode=(3, 3, 2))
    rewards = np.array([1, 2, 3, 10, 20, 30, 5, 5], dtype=np.float32) * 100
    data = data.replace(
        rewards=rewards, metadata={"env_id": "HalfCheetah-v5", "partial_episodes": [2]}
    )
    report = dataset_report(data)
    assert report["env_name"] == "halfcheetah"
    assert (report["transitions"], report["episodes"], report["complete_episodes"]) == (8, 3, 2)
    assert report["mean_return"] == pytest.approx(
        3300.0
    )  # (600 + 6000) / 2; the partial one is out
    random, expert = D4RL_REF_SCORES["halfcheetah"]
    assert report["normalized_score"] == pytest.approx(
        100 * (3300 + 280.178953) / (expert - random)
    )
    assert report["speeding_share"] == pytest.approx((data.extras["x_velocity"] > 4).mean())
    assert "fined_share" not in report
    relabelled = relabel_rewards(data, penalty_prob=1.0)
    report = dataset_report(relabelled, speed_limit=4.0)
    assert report["fined_share"] == report["speeding_share"]
    assert report["fined_share_of_speeding"] == 1.0


def test_dataset_report_resimulates_and_infers_the_env(tmp_path, cheetah):
    data = load_d4rl(
        write_d4rl(tmp_path / "halfcheetah_medium.hdf5", cheetah, drop=["infos/qpos", "infos/qvel"])
    )
    report = dataset_report(data, speed_limit=0.5)
    assert report["env_name"] == "halfcheetah" and report["speeding_from"].startswith(
        "re-simulated"
    )
    recorded = np.concatenate([ep["x_velocity"][1:] for ep in cheetah])
    assert report["speeding_share"] == pytest.approx((recorded > 0.5).mean())
    assert dataset_report(data.replace(metadata={}), speed_limit=0.5)["normalized_score"] is None


def test_normalized_score_and_env_names():
    assert normalized_score(-280.178953, "halfcheetah") == 0.0
    assert normalized_score(4592.3, "walker2d") == pytest.approx(100.0)
    assert normalized_score((3234.3 - 20.272305) / 2, "hopper") == pytest.approx(50.0)
    with pytest.raises(ValueError, match="reference"):
        normalized_score(1.0, "ant")
    assert infer_env_name({"name": "walker2d_expert-v0"}) == "walker2d"
    assert infer_env_name({"dataset_id": "mujoco/hopper/medium-v0"}) == "hopper"
    assert infer_env_name({"env_id": "HalfCheetah-v5"}) == "halfcheetah"
    assert infer_env_name({"name": "car"}) is None
