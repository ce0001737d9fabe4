"""On a GPU: a short Car run and a short O-DDACVaR run (its VAE trained on the GPU too, the batched
evaluation) follow their CPU twins within the tolerances below, and a GPU run resumes on the GPU.
Skipped without a CUDA device; nothing else in the suite needs one.

These tests have never run on a GPU here: the machines this project is developed on have none. The
tolerances are reasoned, not measured; the first run on a GPU may show them too tight or too loose,
and whoever adjusts them should say so here, with the GPU and torch version.

The agents draw every random number on the CPU (:mod:`thesis_rl.draws`), so a GPU run sees the same
τ levels, noise and minibatches as the CPU run of its config; what differs is floating-point
rounding (another summation order in the matrix products), which training feeds back from one update
to the next. The tolerances are for runs of about a hundred updates; TF32 stays off (torch's
default for float32 matrix products), so rounding stays at float32's scale. Rounding can tip one
evaluation episode the other way (one transition more or less above the speed limit, the goal a
step sooner): the counts averaged over episodes (speeding steps, transitions, the share reaching the
goal) are compared with an absolute tolerance of one such episode, the whole episode's count over
the number of episodes. A GPU run is a run of its own (the device is part of its identity), in a
folder beside the CPU run's.
"""

import dataclasses

import numpy as np
import pytest
import torch
from test_offline_loop import make_cheetah_data

from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.agents.offline import ODDACVaRConfig
from thesis_rl.car.loop import CarRunConfig, load_agent, train_car
from thesis_rl.offline import loop
from thesis_rl.runs import CHECKPOINT, TrainingInterrupted, find_run, get_run

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")

#: Losses and the critic's estimates: relative, with an absolute floor for values near 0.
LOSS_REL, LOSS_ABS = 1e-3, 1e-4
#: Evaluation statistics (returns, CVaR, speeding) of the noise-free policy.
EVAL_REL, EVAL_ABS = 1e-3, 1e-2
#: Every weight of the trained networks.
WEIGHT_ATOL = 1e-4
#: Actions of the trained policy on the same observations.
ACTION_ATOL = 1e-4
#: Per-episode counts averaged over the episodes of an evaluation, with each one's largest value
#: in one episode: one episode tipped the other way moves the average by at most that over n.
COUNTS = {"eval_speeding": "steps", "eval_transitions": "steps", "eval_reached": 1.0,
          "eval_fines": "steps"}  # fmt: skip


def _one_episode(key: str, episode_steps: int, n_episodes: int) -> float:
    """The change of the average count ``key`` when one of ``n_episodes`` episodes flips."""
    most = episode_steps if COUNTS[key] == "steps" else COUNTS[key]
    return most / n_episodes + 1e-9


def _close(got, want, rel, abs_):
    if want is None or isinstance(want, bool | str):
        return got == want
    return got == pytest.approx(want, rel=rel, abs=abs_)


def _compare_rows(gpu_rows, cpu_rows, counters, losses, evals, counts=(), episodes=(1, 1)):
    """Rows of two runs: counters equal, losses and evaluation statistics within their tolerances,
    ``counts`` within one flipped episode of ``episodes`` = (episode_steps, n_episodes)."""
    assert len(gpu_rows) == len(cpu_rows)
    for g, c in zip(gpu_rows, cpu_rows, strict=True):
        assert [g[k] for k in counters] == [c[k] for k in counters]
        wrong = {k: (g[k], c[k]) for k in losses if not _close(g[k], c[k], LOSS_REL, LOSS_ABS)}
        wrong |= {k: (g[k], c[k]) for k in evals if not _close(g[k], c[k], EVAL_REL, EVAL_ABS)}
        wrong |= {k: (g[k], c[k]) for k in counts if abs(g[k] - c[k]) > _one_episode(k, *episodes)}
        assert not wrong, f"(GPU, CPU) at {[c[k] for k in counters]}: {wrong}"


def _compare_weights(gpu_state: dict, cpu_state: dict, nets, exact=()):
    for net in nets:
        for key, want in cpu_state[net].items():
            got = gpu_state[net][key].cpu()
            assert got.device.type == "cpu"
            if net in exact:
                assert torch.equal(got, want), f"{net}.{key}"
            else:
                torch.testing.assert_close(got, want, atol=WEIGHT_ATOL, rtol=0, msg=f"{net}.{key}")


#: A short Car run: 30-step episodes, about a hundred updates.
CAR = CarRunConfig(
    penalty_prob=0.2, max_steps=30, total_steps=200, warmup_steps=100, eval_every=2,
    eval_episodes=20, final_eval_episodes=50,
    agent_config=DDACVaRConfig(alpha=0.1, batch_size=32, critic_hidden=32, actor_hidden=(32, 32)),
)  # fmt: skip
CAR_COUNTS = ("eval_speeding", "eval_transitions", "eval_reached")


def _compare_car_runs(gpu, cpu):
    _compare_rows(
        gpu.metrics(), cpu.metrics(), ("step", "episode", "updates"),
        ("critic_loss", "actor_loss", "critic_cvar"), ("eval_mean", "eval_cvar"),
        CAR_COUNTS, (CAR.max_steps, CAR.eval_episodes),
    )  # fmt: skip
    g, c = gpu.summary()["final"], cpu.summary()["final"]  # the batched final evaluation
    for key in ("eval_mean", "eval_cvar", "critic_cvar"):
        assert _close(g[key], c[key], EVAL_REL, EVAL_ABS), (key, g[key], c[key])
    for key in CAR_COUNTS:
        assert abs(g[key] - c[key]) <= _one_episode(key, CAR.max_steps, CAR.final_eval_episodes)


def test_a_short_car_run_on_the_gpu_follows_the_cpu(tmp_path):
    assert not torch.backends.cuda.matmul.allow_tf32
    config = CAR
    cpu = train_car(config, progress=False, root=tmp_path / "cpu", device="cpu")
    gpu = train_car(config, progress=False, root=tmp_path / "gpu", device="cuda")
    assert gpu.path.name != cpu.path.name  # the device is part of the run's identity
    assert gpu.config["device"] == "cuda" and cpu.config["device"] == "cpu"
    assert gpu.summary()["provenance"]["device"].startswith("cuda")
    assert gpu.summary()["provenance"]["gpu"] == torch.cuda.get_device_name()
    _compare_car_runs(gpu, cpu)
    _compare_weights(gpu.load_torch("agent.pt"), cpu.load_torch("agent.pt"), ("actor", "critic"))
    obs = np.stack([np.linspace(0.0, 10.0, 64), np.linspace(0.0, 2.0, 64)], 1).astype(np.float32)
    on_gpu = load_agent(gpu, device="cuda")
    assert on_gpu.device.type == "cuda"
    np.testing.assert_allclose(
        on_gpu.act(obs), load_agent(cpu, device="cpu").act(obs), atol=ACTION_ATOL, rtol=0
    )


def test_a_killed_gpu_run_resumes_on_the_gpu(tmp_path):
    """A GPU run killed after its checkpoint resumes on the GPU (the checkpoint is read onto the
    CPU and copied into the GPU's networks and optimisers) and ends as the uninterrupted GPU run:
    the same device and kernels, so within the tolerances and usually bit for bit."""
    whole = train_car(CAR, progress=False, root=tmp_path / "whole", device="cuda")
    with pytest.raises(TrainingInterrupted):  # checkpoint at episode 2, killed after episode 3
        train_car(
            CAR, progress=False, root=tmp_path / "kill", device="cuda", checkpoint_every=2,
            interrupt_after=3,
        )  # fmt: skip
    on_gpu = dataclasses.replace(CAR, device="cuda")
    partial = get_run(on_gpu.kind, on_gpu, tmp_path / "kill")
    assert partial.file(CHECKPOINT).exists() and not partial.done
    resumed = train_car(
        CAR, progress=False, root=tmp_path / "kill", device="cuda", checkpoint_every=2
    )
    assert resumed.path.name == whole.path.name == partial.path.name
    _compare_car_runs(resumed, whole)
    _compare_weights(
        resumed.load_torch("agent.pt"), whole.load_torch("agent.pt"), ("actor", "critic")
    )
    assert load_agent(resumed, device="cuda").device.type == "cuda"


def test_a_short_oddacvar_run_on_the_gpu_follows_the_cpu(tmp_path):
    """The GPU run pretrains its VAE on the GPU too (the VAE's device is part of its identity),
    then freezes it; its evaluations (batched rollouts, the critic at the start states) and its
    weights follow the CPU run's, and the frozen VAE is the GPU VAE run's, unchanged."""
    data = make_cheetah_data()
    agent = ODDACVaRConfig(
        vae_hidden=(32, 32), actor_hidden=(32, 32), critic_hidden=32, batch_size=32,
        vae_pretrain_updates=30, alpha=0.1,
    )  # fmt: skip
    config = loop.with_fingerprint(
        loop.OfflineRunConfig(
            dataset="test-data", total_updates=100, eval_every=25, eval_episodes=4,
            episode_steps=20, final_eval_episodes=8, value_episodes=1, speed_limit=0.5,
            penalty_prob=0.5, agent_config=agent,
        ),
        data,
    )  # fmt: skip
    cpu = loop.train_offline(config, data, tmp_path / "cpu", progress=False, device="cpu")
    gpu = loop.train_offline(config, data, tmp_path / "gpu", progress=False, device="cuda")
    assert gpu.path.name != cpu.path.name
    vae_runs = {  # trained by the runs above, one on each device
        d: find_run("vae", loop.VAERunConfig.of(dataclasses.replace(config, device=d)), root)
        for d, root in (("cpu", tmp_path / "cpu"), ("cuda", tmp_path / "gpu"))
    }
    assert vae_runs["cuda"] is not None and vae_runs["cpu"] is not None
    assert vae_runs["cuda"].path.name != vae_runs["cpu"].path.name
    counters = ("update", "vae_frozen")
    losses = ("critic_loss", "actor_loss", "critic_value", "critic_cvar")
    evals = ("eval_mean", "eval_cvar", "discounted_return")
    _compare_rows(
        gpu.metrics(), cpu.metrics(), counters, losses, evals, ("eval_speeding", "eval_fines"),
        (config.episode_steps, config.eval_episodes),
    )  # fmt: skip
    g, c = gpu.summary()["final"], cpu.summary()["final"]
    # one final episode may tip the other way: every other one agrees within the tolerances
    tipped = ~np.isclose(g["returns"], c["returns"], rtol=EVAL_REL, atol=EVAL_ABS)
    tipped |= np.asarray(g["speeding_steps"]) != np.asarray(c["speeding_steps"])
    assert tipped.sum() <= 1, f"episodes {np.flatnonzero(tipped)} differ between GPU and CPU"
    np.testing.assert_allclose(
        g["value_check"]["critic_mean"],
        c["value_check"]["critic_mean"],
        rtol=LOSS_REL,
        atol=LOSS_ABS,
    )
    # the frozen VAE is its VAE run's, unchanged; the trained networks within tolerance
    gs, cs = gpu.load_torch("agent.pt"), cpu.load_torch("agent.pt")
    for d, state in (("cuda", gs), ("cpu", cs)):
        _compare_weights(state, {"vae": vae_runs[d].load_torch("vae.pt")}, ("vae",), ("vae",))
    _compare_weights(gs, cs, ("vae", "actor", "critic"))
    vae = loop.load_vae(vae_runs["cuda"], 17, 6, device="cuda")
    assert next(vae.parameters()).device.type == "cuda"


def test_a_vae_trained_on_the_gpu_follows_the_cpu(tmp_path):
    data = make_cheetah_data()
    cfg = loop.VAERunConfig(
        dataset="test-data", dataset_hash=loop.dataset_fingerprint(data), updates=100,
        batch_size=32, vae_hidden=(32, 32), log_every=25,
    )  # fmt: skip
    cpu = loop.train_vae(cfg, data, tmp_path / "cpu", progress=False, device="cpu")
    gpu = loop.train_vae(cfg, data, tmp_path / "gpu", progress=False, device="cuda")
    _compare_rows(gpu.metrics(), cpu.metrics(), ("update",), ("vae_loss", "recon_loss", "kl"), ())
    for key, want in cpu.load_torch("vae.pt").items():
        torch.testing.assert_close(gpu.load_torch("vae.pt")[key], want, atol=WEIGHT_ATOL, rtol=0)


def test_a_grid_trains_on_the_device_it_is_given(tmp_path, monkeypatch):
    """``THESIS_RL_DEVICE`` (set by ``thesis-rl figures --device``) reaches a grid's runs."""
    from thesis_rl.car import variants as cv
    from thesis_rl.car.loop import run_car_grid

    configs = cv.Variant("smoke", (("draft", 0.2),), ("CVaR",), (0,)).configs()
    (cpu,) = run_car_grid(configs, workers=1, root=tmp_path / "cpu")
    monkeypatch.setenv("THESIS_RL_DEVICE", "cuda")
    (gpu,) = run_car_grid(configs, workers=1, root=tmp_path / "gpu")
    assert gpu.config["device"] == "cuda" and gpu.path.name != cpu.path.name
    state = torch.load(gpu.file("agent.pt"), weights_only=False)  # saved as trained: on the GPU
    assert next(iter(state["critic"].values())).device.type == "cuda"
    assert (
        next(iter(cpu.load_torch("agent.pt", map_location=None)["critic"].values())).device.type
        == "cpu"
    )


def test_the_agents_default_device_is_the_cpu_where_a_gpu_is(monkeypatch):
    from thesis_rl.agents.common import default_device

    monkeypatch.delenv("THESIS_RL_DEVICE", raising=False)
    assert default_device().type == "cpu"  # a GPU is there, and not asked for
    monkeypatch.setenv("THESIS_RL_DEVICE", "cuda")
    assert default_device().type == "cuda"
