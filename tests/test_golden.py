"""Golden pins: the exact outcome of a tiny deterministic Car run and of the smoke dataset.

The maths tests pin each formula against its closed form, and ``test_speed.py`` pins the optimised
kernels against the plain reference. Neither catches a change that keeps every piece
self-consistent but changes what a run computes (a reordered update, a different seed stream, a
changed default): these pins do. A run is a pure function of its config and seed, so its numbers are
fixed.

Where the numbers come from: recorded from this version of the code (torch's CPU kernels, MuJoCo
4.0.1 as pinned in pyproject.toml), not derived. Change a pin only with a stated reason in the
commit message (an intended change of the algorithm, its defaults or its seeding), never to make a
failing run pass. The Car run's network outputs are compared to a relative 1e-5, which admits the
last-bit differences of another CPU's float kernels and nothing an algorithm change would produce;
everything else is compared exactly.
"""

from __future__ import annotations

import dataclasses

import pytest

from thesis_rl import speed
from thesis_rl.car.grid import CAR_AGENT_CONFIG
from thesis_rl.car.loop import CarRunConfig, train_car
from thesis_rl.offline.datasets import load_dataset
from thesis_rl.offline.generate import generate_medium_dataset
from thesis_rl.offline.loop import dataset_fingerprint

# --------------------------------------------------------------------------------------------------
# A tiny Car run: about 5 seconds on one core, both code paths
# --------------------------------------------------------------------------------------------------

ALPHA = 0.1
#: The CVaR agent on the draft Car in the risk case (P = 0.2), the chapter's DDACVaR settings, cut
#: to 240 steps of 50-step episodes: 100 warm-up steps, then 140 steps with 113 updates.
GOLDEN_CAR = CarRunConfig(
    preset="draft", penalty_prob=0.2, max_steps=50, seed=0, total_steps=240,
    warmup_steps=100, eval_every=2, eval_episodes=10, final_eval_episodes=100,
    agent_config=dataclasses.replace(CAR_AGENT_CONFIG, alpha=ALPHA),
)  # fmt: skip

#: The run's two evaluation rows (after episodes 2 and 4), as recorded. The car has not yet learned
#: to reach the goal (−10 per step for 50 steps); the network outputs (critic and actor losses,
#: the critic's CVaR at the start state and its W1 to the exact law) carry the pin.
GOLDEN_ROWS = [
    {"actor_loss": None, "critic_cvar": 4.3180012702941895, "critic_loss": None,
     "critic_w1": 503.30765587866307, "episode": 2, "eval_cvar": -500.0, "eval_mean": -500.0,
     "eval_reached": 0.0, "eval_speeding": 0.0, "eval_transitions": 50.0, "exact_cvar": -500.0,
     "exact_mean": -500.0, "noise_scale": 0.29402999999999996, "step": 93,
     "train_return": -330.0, "updates": 0},
    {"actor_loss": 0.07494610548019409, "critic_cvar": -8.330589294433594,
     "critic_loss": 0.5384606719017029, "critic_w1": 493.0193458080292, "episode": 4,
     "eval_cvar": -500.0, "eval_mean": -500.0, "eval_reached": 0.0, "eval_speeding": 0.0,
     "eval_transitions": 50.0, "exact_cvar": -500.0, "exact_mean": -500.0,
     "noise_scale": 0.288178803, "step": 193, "train_return": -500.0, "updates": 66},
]  # fmt: skip
#: The final policy's evaluation (100 episodes) and its first three actions from the start state.
GOLDEN_FINAL = {
    "eval_mean": -500.0, "eval_cvar": -500.00000000000006, "eval_speeding": 0.0,
    "eval_transitions": 50.0, "eval_reached": 0.0, "critic_cvar": -11.867412567138672,
    "critic_w1": 490.0038990354538, "T": 50, "n_speeding": 0, "reached": False,
}  # fmt: skip
GOLDEN_ACTIONS = [-0.8507682681083679, -0.84459388256073, -0.8390488624572754]
GOLDEN_UPDATES, GOLDEN_EPISODES = 113, 4
#: Values computed by the networks (compared to rel 1e-5); every other value is compared exactly.
NETWORK_KEYS = {"actor_loss", "critic_loss", "critic_cvar", "critic_w1"}


def _same(key: str, got, want) -> bool:
    if key in NETWORK_KEYS and want is not None:
        return got == pytest.approx(want, rel=1e-5)
    return got == want


@pytest.mark.parametrize("reference", [False, True], ids=["optimised", "reference"])
def test_tiny_car_run_is_pinned(tmp_path, reference):
    with speed.reference(reference):
        run = train_car(GOLDEN_CAR, progress=False, root=tmp_path, device="cpu")
    rows, summary = run.metrics(), run.summary()
    assert [sorted(r) for r in rows] == [sorted(r) for r in GOLDEN_ROWS]
    for i, (got, want) in enumerate(zip(rows, GOLDEN_ROWS, strict=True)):
        wrong = {k: (got[k], v) for k, v in want.items() if not _same(k, got[k], v)}
        assert not wrong, f"evaluation row {i}: (got, pinned) {wrong}"
    final = summary["final"]
    wrong = {k: (final[k], v) for k, v in GOLDEN_FINAL.items() if not _same(k, final[k], v)}
    assert not wrong, f"final evaluation: (got, pinned) {wrong}"
    assert final["trajectory"]["a"][:3] == pytest.approx(GOLDEN_ACTIONS, rel=1e-5)
    assert (summary["updates"], summary["episodes"]) == (GOLDEN_UPDATES, GOLDEN_EPISODES)


# --------------------------------------------------------------------------------------------------
# The smoke dataset: about 15 seconds (a 1000-step SAC behaviour run, 3000 sampled transitions)
# --------------------------------------------------------------------------------------------------

#: The fingerprint (thesis_rl.offline.loop.dataset_fingerprint) of the dataset that
#: ``generate_medium_dataset("smoke")`` makes from scratch, as recorded; with its size and the sum
#: of its rewards, readable companions that say what changed when the fingerprint does.
GOLDEN_SMOKE_FINGERPRINT = "6c9726afaf649d64"
GOLDEN_SMOKE_TRANSITIONS = 3000
GOLDEN_SMOKE_REWARD_SUM = -902.838134765625


def test_smoke_dataset_fingerprint_is_pinned(tmp_path, monkeypatch):
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    monkeypatch.setenv("THESIS_RL_DATASETS", str(tmp_path / "datasets"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    made = generate_medium_dataset("smoke", progress=False, runs_root=tmp_path / "runs")
    data = load_dataset(made.id)  # read back from disk, not from the process's dataset cache
    assert len(data.rewards) == GOLDEN_SMOKE_TRANSITIONS
    assert float(data.rewards.sum()) == pytest.approx(GOLDEN_SMOKE_REWARD_SUM, rel=1e-6)
    assert dataset_fingerprint(data) == GOLDEN_SMOKE_FINGERPRINT
