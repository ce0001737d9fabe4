"""The offline loop: runs on a small real HalfCheetah dataset, reuse, resume, the NaN and explosion
guards, the shared pretrained VAE and the dataset fingerprint."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from thesis_rl.agents.bc import BC, BCConfig, bc_loss
from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.agents.offline import ODDACVaR, ODDACVaRConfig
from thesis_rl.identity import same_identity
from thesis_rl.offline import loop
from thesis_rl.offline_data import OfflineDataset
from thesis_rl.runs import (
    CHECKPOINT,
    NonFiniteLossError,
    TrainingInterrupted,
    canonical_config,
    config_hash,
    find_run,
)

torch.set_num_threads(1)

SMALL_O = ODDACVaRConfig(
    vae_hidden=(32, 32), actor_hidden=(32, 32), critic_hidden=32, batch_size=32
)
SMALL_T = DDACVaRConfig(actor_hidden=(32, 32), critic_hidden=32, batch_size=32)
SMALL_BC = BCConfig(actor_hidden=(32, 32), batch_size=32)


def make_cheetah_data() -> OfflineDataset:
    """300 transitions of HalfCheetah-v5 under random actions, in 3 episodes of 100 steps."""
    env = gym.make("HalfCheetah-v5")
    rng = np.random.default_rng(0)
    cols = {k: [] for k in ("obs", "act", "rew", "next_obs", "xv", "ep")}
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        for _ in range(100):
            act = rng.uniform(-1, 1, 6).astype(np.float32)
            nxt, rew, _, _, info = env.step(act)
            for k, v in zip(cols, (obs, act, rew, nxt, info["x_velocity"], ep), strict=True):
                cols[k].append(v)
            obs = nxt
    f32 = {k: np.asarray(v, np.float32) for k, v in cols.items()}
    return OfflineDataset(
        f32["obs"], f32["act"], f32["rew"], f32["next_obs"], np.zeros(300, np.float32),
        np.asarray(cols["ep"], np.int64), extras={"x_velocity": f32["xv"]},
        metadata={"name": "test", "env_id": "HalfCheetah-v5"},
    )  # fmt: skip


@pytest.fixture(scope="module")
def cheetah_data() -> OfflineDataset:
    """:func:`make_cheetah_data`, made once per module."""
    return make_cheetah_data()


def _config(agent="oddacvar", alpha=1.0, **kw) -> loop.OfflineRunConfig:
    small = {"oddacvar": SMALL_O, "ddacvar-no-vae": SMALL_T, "bc": SMALL_BC}
    base = kw.pop("agent_config", small[agent])
    if agent != "bc":  # behaviour cloning has no risk level
        base = dataclasses.replace(base, alpha=alpha)
    fields = dict(
        dataset="test-data", agent=agent, total_updates=40, eval_every=10, eval_episodes=2,
        episode_steps=15, final_eval_episodes=4, value_episodes=1, speed_limit=0.5,
        penalty_prob=0.5, agent_config=base,
    )  # fmt: skip
    fields.update(kw)
    return loop.OfflineRunConfig(**fields)


@pytest.fixture
def root(tmp_path):
    return tmp_path / "runs"


def _train(config, data, root, **kw):
    return loop.train_offline(config, base=data, root=root, progress=False, device="cpu", **kw)


@pytest.mark.parametrize("agent", ["oddacvar", "ddacvar-no-vae"])
def test_a_run_logs_every_evaluation_and_a_final_one(cheetah_data, root, agent):
    run = _train(_config(agent), cheetah_data, root)
    rows = run.metrics()
    assert [r["update"] for r in rows] == [10, 20, 30, 40]
    for key in ("eval_mean", "eval_cvar", "eval_speeding", "critic_value", "critic_loss"):
        assert all(np.isfinite(r[key]) for r in rows), key
    final = run.summary()["final"]
    assert len(final["returns"]) == 4 and final["eval_cvar"] <= final["eval_mean"]
    assert final["eval_cvar"] == pytest.approx(min(final["returns"]))  # CVaR_0.1 of 4 episodes
    assert len(final["value_check"]["critic_mean"]) == 1
    assert run.config["dataset_hash"] == loop.dataset_fingerprint(cheetah_data)
    assert not run.file(CHECKPOINT).exists() and run.file("agent.pt").exists()
    agent_obj = loop.load_agent(run, 17, 6, device="cpu")
    assert agent_obj.act(cheetah_data.observations[:3]).shape == (3, 6)
    again = _train(_config(agent), cheetah_data, root, interrupt_after=1)  # reused, not trained
    assert again.path == run.path


def test_behaviour_cloning_trains_like_the_others_without_a_critic(cheetah_data, root):
    run = _train(_config("bc"), cheetah_data, root)
    rows = run.metrics()
    assert run.path.name.startswith("offline-bc-") and [r["update"] for r in rows] == [
        10,
        20,
        30,
        40,
    ]
    assert all(np.isfinite(r["bc_loss"]) and r["critic_value"] is None for r in rows)
    final = run.summary()["final"]
    assert len(final["returns"]) == 4 and "value_check" not in final
    assert loop.load_agent(run, 17, 6).act(cheetah_data.observations[:2]).shape == (2, 6)


def test_behaviour_cloning_regresses_onto_the_data_actions():
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(size=(512, 5)), dtype=torch.float32)
    act = torch.tanh(obs[:, :2] * 0.8)  # a deterministic behaviour policy inside (-1, 1)
    agent = BC(5, 2, BCConfig(actor_hidden=(64, 64), batch_size=512), seed=0, device="cpu")
    from thesis_rl.replay import Batch

    batch = Batch(obs, act, torch.zeros(512), obs, torch.zeros(512))
    first = float(bc_loss(agent.actor, obs, act).detach())
    for _ in range(400):
        agent.update(batch)
    last = float(bc_loss(agent.actor, obs, act).detach())
    assert last < 0.02 * first  # the policy's action approaches a = tanh(0.8 x) in every state
    state = agent.state_dict()
    twin = BC(5, 2, agent.config, seed=1, device="cpu")
    twin.load_state_dict(state)
    assert torch.equal(twin.update(batch)["bc_loss"], agent.update(batch)["bc_loss"])


def test_an_interrupted_run_resumes_to_the_same_result(cheetah_data, root, tmp_path):
    cfg = _config(alpha=0.1)
    whole = _train(cfg, cheetah_data, tmp_path / "whole")
    with pytest.raises(TrainingInterrupted):
        _train(
            cfg, cheetah_data, root, interrupt_after=25
        )  # checkpoint at 20, rows past it dropped
    resumed = _train(cfg, cheetah_data, root)
    assert resumed.metrics() == whole.metrics()
    assert resumed.summary()["final"]["returns"] == whole.summary()["final"]["returns"]
    a, b = resumed.load_torch("agent.pt"), whole.load_torch("agent.pt")
    for name in ("actor", "critic", "vae"):
        for key in a[name]:
            assert torch.equal(a[name][key], b[name][key])


def test_a_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(
    cheetah_data, root, monkeypatch
):
    cfg = _config()
    original = ODDACVaR.update

    def poisoned(self, batch):
        out = original(self, batch)
        return {**out, "critic_loss": float("nan")} if self.n_updates == 23 else out

    monkeypatch.setattr(ODDACVaR, "update", poisoned)
    with pytest.raises(NonFiniteLossError, match="critic_loss became nan at update 23"):
        _train(cfg, cheetah_data, root)
    run = loop.get_run(cfg.kind, loop.with_fingerprint(cfg, cheetah_data), root)
    assert run.load_torch(CHECKPOINT)["agent"]["n_updates"] == 20
    assert not run.done


def test_an_exploding_critic_stops_the_run(cheetah_data, root, monkeypatch):
    def huge(agent, start_obs, alpha, n_levels=32):
        return {"mean": np.full(len(start_obs), 1e12), "cvar": np.full(len(start_obs), 1e12)}

    monkeypatch.setattr(loop, "critic_start_values", huge)
    with pytest.raises(NonFiniteLossError, match="the critic exploded"):
        _train(_config("ddacvar-no-vae"), cheetah_data, root)


def test_the_pretrained_vae_is_trained_once_and_shared_by_the_agents_of_a_seed(cheetah_data, root):
    pre = dataclasses.replace(SMALL_O, vae_pretrain_updates=30)
    configs = [
        loop.with_fingerprint(_config(alpha=a, agent_config=pre), cheetah_data) for a in (1.0, 0.1)
    ]
    vae_cfgs = {loop.VAERunConfig.of(c) for c in configs}
    assert len(vae_cfgs) == 1
    vae_run = loop.train_vae(vae_cfgs.pop(), cheetah_data, root, progress=False, device="cpu")
    assert [r["update"] for r in vae_run.metrics()] == [30]
    runs = [_train(c, cheetah_data, root) for c in configs]
    weights = vae_run.load_torch("vae.pt")
    for run in runs:
        assert run.summary()["vae_frozen_at"] == 0
        vae = run.load_torch("agent.pt")["vae"]
        assert all(torch.equal(vae[k], weights[k]) for k in weights)


def test_the_fingerprint_tells_datasets_apart_and_guards_the_config(cheetah_data):
    other = cheetah_data.replace(rewards=cheetah_data.rewards + 1.0)
    assert loop.dataset_fingerprint(other) != loop.dataset_fingerprint(cheetah_data)
    assert loop.dataset_fingerprint(cheetah_data.replace()) == loop.dataset_fingerprint(
        cheetah_data
    )
    cfg = loop.with_fingerprint(_config(), cheetah_data)
    with pytest.raises(ValueError, match="the dataset changed"):
        loop.with_fingerprint(cfg, other)


def test_the_training_dataset_carries_the_fines(cheetah_data):
    data = loop.training_dataset(_config(penalty_prob=1.0, speed_limit=0.5), cheetah_data)
    speeding = cheetah_data.extras["x_velocity"] > 0.5
    assert speeding.any() and (~speeding).any()
    np.testing.assert_allclose(
        data.rewards - cheetah_data.rewards, np.where(speeding, -100.0, 0.0), atol=1e-4
    )


def test_the_grid_trains_configs_in_order_and_reuses_them(cheetah_data, root, monkeypatch):
    monkeypatch.setattr(loop, "load_base_dataset", lambda source: (cheetah_data, "x"))
    configs = [
        loop.with_fingerprint(_config(agent, seed=s), cheetah_data)
        for agent in ("oddacvar", "ddacvar-no-vae")
        for s in (0, 1)
    ]
    runs = loop.run_offline_grid(configs, workers=1, root=root)
    assert [r.config["seed"] for r in runs] == [0, 1, 0, 1]
    assert all(find_run(c.kind, c, root) is not None for c in configs)
    with pytest.raises(ValueError, match="dataset_hash"):
        loop.run_offline_grid([_config()], workers=1, root=root)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"agent": "bcq"}, "agent must be"),
        ({"variant": "other"}, "variant"),
        ({"total_updates": 0}, "total_updates"),
        ({"agent_config": DDACVaRConfig()}, "needs agent_config of type ODDACVaRConfig"),
    ],
)
def test_config_validation(bad, match):
    fields = {"agent_config": None, **bad}
    with pytest.raises(ValueError, match=match):
        loop.OfflineRunConfig(**fields)


def test_alpha_lives_in_the_agent_config_and_the_run_hash_counts_it_where_it_was():
    cfg = loop.OfflineRunConfig(agent_config=dataclasses.replace(SMALL_O, alpha=0.1))
    data = canonical_config(cfg)
    assert "alpha" not in data and "distortion" not in data
    assert data["agent_config"]["alpha"] == 0.1
    # the layout the hashes were defined on: α and the distortion on the run as well (plain data
    # hashes as it is)
    old = {k: v for k, v in data.items() if k != "device"} | {"alpha": 0.1, "distortion": "cvar"}
    assert config_hash(cfg) == config_hash(old)
    assert config_hash(cfg) != config_hash({**old, "alpha": 1.0})
    assert config_hash(dataclasses.replace(cfg, agent_config=SMALL_O)) != config_hash(cfg)
    assert same_identity(cfg, old) and not same_identity(cfg, {**old, "alpha": 1.0})
    bc = loop.OfflineRunConfig(agent="bc")  # no risk level: nothing added
    assert config_hash(bc) == config_hash(
        {k: v for k, v in canonical_config(bc).items() if k != "device"}
    )


def test_checkpoint_interval_must_be_a_multiple_of_the_evaluations(cheetah_data, root):
    with pytest.raises(ValueError, match="multiple of eval_every"):
        _train(_config(), cheetah_data, root, checkpoint_every=15)


def test_decoded_actions_are_seeded_and_drawn_without_replacement(cheetah_data):
    from thesis_rl.nets import VAE
    from thesis_rl.offline.plots import decoded_actions

    torch.manual_seed(0)
    vae = VAE(17, 6, hidden=(16, 16))
    acts, decoded, mode = decoded_actions(vae, cheetah_data, 50, seed=3)
    assert acts.shape == decoded.shape == mode.shape == (50, 6)
    assert len(np.unique(acts, axis=0)) == 50  # distinct states of the dataset
    again = decoded_actions(vae, cheetah_data, 50, seed=3)
    for x, y in zip((acts, decoded, mode), again, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(decoded, mode)  # samples z ~ N(0, I), the mode z = 0
    assert decoded_actions(vae, cheetah_data, 10_000)[0].shape == (300, 6)  # at most every state
