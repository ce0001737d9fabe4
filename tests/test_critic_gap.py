"""The offline wing's model selection and the critic-gap diagnostics, on a small real HalfCheetah
dataset; chapter 06's bound, speeding reference and claims on hand-made numbers."""

import dataclasses

import numpy as np
import pytest
import torch
from test_offline_loop import _config, make_cheetah_data

from thesis_rl.offline import critic_gap as cg
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline import loop
from thesis_rl.offline import plots as offline_plots

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data():
    return make_cheetah_data()


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    cfg = _config("oddacvar", alpha=0.1, dataset_hash=loop.dataset_fingerprint(data))
    run = loop.train_offline(cfg, base=data, root=root, progress=False, device="cpu")
    return cfg, run, root


def _train(cfg, data, root, **kw):
    return loop.train_offline(cfg, base=data, root=root, progress=False, device="cpu", **kw)


def test_selection_keeps_the_best_evaluation_by_the_agents_objective(data, trained):
    cfg, run, _ = trained
    assert loop.selection_key(cfg) == "eval_cvar"
    assert loop.selection_key(_config("oddacvar", alpha=1.0)) == "eval_mean"
    assert loop.selection_key(_config("bc")) == "eval_mean"
    rows, selected = run.metrics(), run.summary()["selected"]
    best = max(rows, key=lambda r: r["eval_cvar"])  # the first of equal bests
    assert selected["update"] == best["update"] and selected["selection_score"] == best["eval_cvar"]
    assert len(selected["returns"]) == cfg.final_eval_episodes and "value_check" in selected
    agent = loop.load_agent(run, data.obs_dim, data.act_dim, policy="selected")
    assert agent.n_updates == best["update"]
    record = hc.run_record(run)
    assert record["selected_update"] == best["update"] and record["selected_by"] == "eval_cvar"
    assert record["selected_cvar_0.1"] == selected["eval_cvar"]
    with pytest.raises(ValueError, match="'final' or 'selected'"):
        loop.load_agent(run, data.obs_dim, data.act_dim, policy="best")


def test_selection_leaves_the_final_policy_as_it_was_and_survives_a_resume(data, trained, tmp_path):
    cfg, run, _ = trained
    plain = _train(dataclasses.replace(cfg, selection=False), data, tmp_path / "plain")
    assert plain.path.name != run.path.name  # selection is part of what a run computes
    assert plain.summary()["final"]["returns"] == run.summary()["final"]["returns"]
    assert "selected" not in plain.summary() and not plain.file(loop.SELECTED).exists()
    with pytest.raises(FileNotFoundError, match="without model selection"):
        loop.load_agent(plain, data.obs_dim, data.act_dim, policy="selected")
    root = tmp_path / "resumed"
    with pytest.raises(loop.TrainingInterrupted):
        _train(cfg, data, root, interrupt_after=25)
    resumed = _train(cfg, data, root)
    assert resumed.summary()["selected"] == run.summary()["selected"]


def test_return_to_go_matches_the_closed_form():
    rtg, left = cg.return_to_go(np.array([1.0, 1.0, 1.0, 2.0, 2.0]), np.array([0, 0, 0, 1, 1]), 0.5)
    np.testing.assert_allclose(rtg, [1.75, 1.5, 1.0, 3.0, 2.0])
    np.testing.assert_array_equal(left, [2, 1, 0, 1, 0])


def test_distance_to_data_is_the_nearest_neighbour_in_scaled_units():
    ref = np.array([[0.0, 0.0], [10.0, 0.0]])
    d = cg.distance_to_data(np.array([[3.0, 4.0], [10.0, 2.0]]), ref, np.array([1.0, 2.0]))
    np.testing.assert_allclose(d, [np.hypot(3.0, 2.0), 1.0], rtol=1e-6)


def test_the_diagnostics_run_on_a_trained_agent(data, trained):
    cfg, run, root = trained
    agent = loop.load_agent(run, data.obs_dim, data.act_dim)
    relabelled = loop.training_dataset(cfg, data)
    rows = cg.data_values_by_speed(agent, relabelled, 0.99, n_states=100, horizon=20)
    assert sum(r["states"] for r in rows) == 100
    assert all(np.isfinite([r["return_to_go"], r["critic_data"], r["critic_policy"]]).all()
               for r in rows)  # fmt: skip
    with pytest.raises(ValueError, match="lower horizon"):
        cg.data_values_by_speed(agent, relabelled, 0.99, horizon=100)
    out = cg.rollout_values(agent, cfg, relabelled, n_episodes=1, steps=30, horizon=10,
                            n_reference=200)  # fmt: skip
    assert out["states"] == 20 and out["distance"] > 0 and out["data_distance"] >= 0
    obs = relabelled.observations[:50]
    law = cg.law_at_actions(agent, obs, {"data": relabelled.actions[:50],
                                         "policy": agent.act(obs)})  # fmt: skip
    assert [r["actions"] for r in law] == ["data", "policy"]
    assert all(r["z05"] <= r["z95"] + 1e-6 and r["psi_norm"] >= 0 for r in law)
    assert 0.0 <= cg.share_at_bound(agent, obs) <= 1.0
    only = cg.CriticOnlyConfig(source=run_cfg(run), polyak=0.05, updates=30, eval_every=10)
    c_run = cg.train_critic_only(only, root=root, base=data)
    assert [r["update"] for r in c_run.metrics()] == [10, 20, 30]
    assert c_run.summary()["obtained"] == pytest.approx(
        np.mean(run.summary()["final"]["value_check"]["discounted_return"])
    )
    assert cg.plateau(c_run.metrics(), 0.5) == pytest.approx(
        np.mean([r["critic_value"] for r in c_run.metrics()[-2:]])
    )
    with pytest.raises(ValueError, match="O-DDACVaR"):
        cg.CriticOnlyConfig(source=_config("bc"))


def run_cfg(run):
    return loop.run_config(run)


def test_which_explanation_selects_among_the_stated_outcomes():
    law = [{"actions": "data", "psi_norm": 2.0}, {"actions": "policy", "psi_norm": 1.5}]
    near = {"return_to_go": 100.0, "critic": 95.0, "distance": 1.0, "data_distance": 1.0}
    far = {"return_to_go": 100.0, "critic": 30.0, "distance": 3.0, "data_distance": 1.0}
    assert cg.which_explanation(100.0, {0.005: 40.0, 0.05: 98.0}, near, law)[0] == "time-constant"
    assert cg.which_explanation(100.0, {0.005: 40.0, 0.05: 45.0}, far, law)[0] == "data-value"
    narrow = [law[0], {"actions": "policy", "psi_norm": 0.5}]
    assert cg.which_explanation(100.0, {0.005: 40.0, 0.05: 45.0}, near, narrow)[0] == "narrow-law"
    key, numbers = cg.which_explanation(100.0, {0.005: 40.0, 0.05: 45.0}, near, law)
    assert key == "none" and numbers["plateau-fast"] == 45.0 and key in cg.EXPLANATIONS
    # a critic alone still rising at its end leaves the time constant open, whatever (a) says
    rising = {0.005: False, 0.05: True}
    assert cg.which_explanation(100.0, {0.005: 40.0, 0.05: 45.0}, far, law, rising=rising)[0] == (
        "unsettled"
    )
    assert cg.which_explanation(100.0, {0.005: 40.0, 0.05: 98.0}, far, law, rising=rising)[0] == (
        "time-constant"
    )


def test_a_critic_still_rising_is_told_from_one_that_settled():
    flat = [{"critic_value": v} for v in [1.0, 5.0, 9.0, 10.0, 10.0, 10.1, 10.0, 10.0, 10.1, 10.0]]
    climbing = [{"critic_value": float(v)} for v in range(10, 110, 10)]
    assert not cg.still_rising(flat) and cg.still_rising(climbing)
    assert not cg.still_rising(climbing[:1])  # too short to tell


def test_the_bound_the_break_even_speed_and_the_speeding_from_rest():
    assert hc.fine_free_bound(200) == 800.0
    assert hc.speeding_pays_above(4.0, 100.0, 0.05) == pytest.approx(9.0)
    base = make_cheetah_data()
    speed = np.zeros(300, np.float32)
    speed[[0, 1, 5, 150, 299]] = 5.0  # episodes are rows 0-99, 100-199, 200-299
    base = base.replace(extras={"x_velocity": speed})
    assert hc.speeding_from_rest(base, 10) == pytest.approx(1.0)  # 2 + 1 + 0 over 3 episodes
    with pytest.raises(ValueError, match="101 steps"):
        hc.speeding_from_rest(base, 101)
    lines = offline_plots.training_reference_lines(
        "eval_speeding", {"speeding_from_rest": 12.0}, 200
    )
    assert lines[0][0] == 12.0 and "from rest" in lines[0][1]
    assert (
        offline_plots.training_reference_lines("eval_speeding", {"speeding_share": 0.8}, 200) == []
    )


def test_chapter_claims_state_uncertainty_and_need_enough_seeds():
    def rec(agent, seed, mean, tail, speeding, est, got):
        return {"agent": agent, "seed": seed, "mean": mean, "cvar_0.1": tail,
                "speeding_steps": speeding, "critic_estimate": est, "discounted_return": got,
                "selected_mean": mean + 1.0, "selected_cvar_0.1": tail + 10.0,
                "selected_update": 1000}  # fmt: skip

    recs = [rec("Mean", s, 100.0 + s, -100.0, 30.0, 40.0, 50.0) for s in range(5)]
    recs += [rec("CVaR", s, 280.0 + s, 200.0 + s, 1.0, 5.0, 120.0) for s in range(5)]
    recs += [rec("BC", s, 100.0 + 2 * s - 4, -400.0, 150.0, 0.0, 0.0) for s in range(5)]
    recs += [rec("DDACVaR-no-VAE", s, -110.0, -120.0, 0.0, 150.0, -55.0) for s in range(5)]
    claims = hc.chapter_claims({"profile": "quick", "records": recs}, bound=800.0)
    by = {c.name: c for c in claims}
    assert len(by) == len(claims) and all(c.key.startswith("06-") for c in claims)
    for name in ("cvar-speeds-less", "cvar-tail-above-mean", "cvar-tail-above-bc",
                 "no-vae-critic-overestimates", "cvar-critic-underestimates",
                 "cvar-selected-above-final", "agents-below-half-the-bound"):  # fmt: skip
        assert by[name].holds is True, name
    assert by["mean-above-bc"].holds is None  # BC's seeds straddle the Mean agent's
    assert by["mean-above-bc"].values["p-low"] < 0.5 < by["mean-above-bc"].values["p-high"]
    checks = hc.reproduction_checks({"profile": "quick", "records": recs})
    assert [c["holds"] for c in checks] == [by[n].holds for n, _ in hc.REPRODUCTION_TARGETS]
    few = [r for r in recs if r["seed"] < 2]
    assert all(c.holds is None for c in hc.chapter_claims({"profile": "quick", "records": few})
               if c.name != "agents-below-half-the-bound")  # fmt: skip
