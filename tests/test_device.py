"""One device default, the CPU unless asked: the agents' default, the device as part of a run's
identity (a CPU run keeps its hash, a CUDA run gets a folder of its own), --device on every command
that trains, and the provenance a run's summary records. Everything here runs without a GPU; the
runs on one are in test_cuda.py."""

from __future__ import annotations

import dataclasses
import json
import socket

import pytest
import torch

from thesis_rl.agents.common import default_device
from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.app import cli
from thesis_rl.car.loop import CarRunConfig, run_config, train_car
from thesis_rl.executors import on_device
from thesis_rl.identity import identity
from thesis_rl.offline import behaviour
from thesis_rl.offline import generate as gen
from thesis_rl.offline import loop as offline_loop
from thesis_rl.runs import Run, canonical_config, config_hash, run_path

torch.set_num_threads(1)


def test_the_agents_default_is_the_cpu_even_where_a_gpu_is(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.delenv("THESIS_RL_DEVICE", raising=False)
    assert default_device() == torch.device("cpu")
    monkeypatch.setenv("THESIS_RL_DEVICE", "cuda")
    assert default_device() == torch.device("cuda")  # asked for


def _configs(device: str) -> list:
    return [
        CarRunConfig(device=device),
        CarRunConfig(agent="ddpg", device=device),
        offline_loop.OfflineRunConfig(dataset_hash="ab" * 8, device=device),
        offline_loop.VAERunConfig("d", "ab" * 8, device=device),
    ]


def test_a_cpu_run_keeps_its_hash_and_a_cuda_run_gets_a_folder_of_its_own():
    """The committed runs' names are checked in test_run_hashes.py; here every run config leaves
    the device out of its identity on the CPU and counts it on CUDA."""
    for cpu, cuda in zip(_configs("cpu"), _configs("cuda"), strict=True):
        assert "device" not in identity(cpu) and identity(cuda)["device"] == "cuda"
        assert config_hash(cuda) != config_hash(cpu)
        assert identity(cuda) == {**identity(cpu), "device": "cuda"}
    vae = _configs("cpu")[-1]  # no retired fields: its data from before the field hashes as it
    assert config_hash(vae) == config_hash(
        {k: v for k, v in canonical_config(vae).items() if k != "device"}
    )
    behaviour = gen.behaviour_config("smoke")
    assert "device" not in behaviour.run_key()
    on_gpu = dataclasses.replace(behaviour, device="cuda")
    assert on_gpu.run_key()["device"] == "cuda"
    assert run_path(on_gpu.kind, on_gpu.run_key()) != run_path(behaviour.kind, behaviour.run_key())


def test_a_config_names_a_device_torch_knows():
    assert CarRunConfig(device="cuda:0").device == "cuda:0"
    for bad in ("gpu", None, "mps"):
        with pytest.raises(ValueError, match="device"):
            CarRunConfig(device=bad)
        with pytest.raises(ValueError, match="device"):
            offline_loop.OfflineRunConfig(device=bad)


def test_the_device_comes_back_from_the_run_folder(tmp_path):
    config = CarRunConfig(agent_config=DDACVaRConfig(alpha=0.1), device="cuda")
    stored = json.loads(json.dumps(canonical_config(config)))
    assert run_config(Run(tmp_path, stored)) == config
    offline = offline_loop.OfflineRunConfig(dataset_hash="ab" * 8, device="cuda")
    assert offline_loop.VAERunConfig.of(offline).device == "cuda"  # its VAE trains beside it
    stored = json.loads(json.dumps(canonical_config(offline)))
    assert offline_loop.run_config(Run(tmp_path, stored)) == offline


def test_a_grid_sets_every_run_to_its_device():
    config = CarRunConfig()
    assert on_device(config, "cpu") is config
    assert on_device(config, "cuda").device == "cuda"
    assert on_device({"seed": 0}, "cuda") == {"seed": 0}  # plain data has no device field


def test_a_run_summary_records_where_it_trained(tmp_path):
    config = CarRunConfig(
        max_steps=20, total_steps=60, warmup_steps=40, eval_every=1, eval_episodes=2,
        final_eval_episodes=2,
        agent_config=DDACVaRConfig(batch_size=8, critic_hidden=8, actor_hidden=(8, 8)),
    )  # fmt: skip
    run = train_car(config, progress=False, root=tmp_path)
    assert run.path.name == run_path(config.kind, config, tmp_path).name  # the CPU, by default
    prov = run.summary()["provenance"]
    assert prov["device"] == "cpu" and prov["torch"] == torch.__version__
    assert prov["host"] == socket.gethostname() and isinstance(prov["cpu"], str) and prov["cpu"]
    assert "gpu" not in prov


def test_the_dataset_ids_keep_cpu_and_gpu_datasets_apart():
    assert gen.dataset_id("quick") == "thesis_rl/halfcheetah/medium-200k-v1"
    assert gen.dataset_id("quick", 1, "cuda") == "thesis_rl/halfcheetah/medium-200k-seed1-cuda-v1"
    assert gen.dataset_id("smoke", 0, "cuda:1") == "thesis_rl/halfcheetah/medium-smoke-cuda1-v0"


def test_the_behaviour_learner_builds_on_the_run_device():
    config = behaviour.behaviour_config("smoke")
    assert config.device == "cpu"
    assert behaviour.make_learner(config, 17, 6).device == torch.device("cpu")


@pytest.mark.parametrize(
    "argv",
    [["figures"], ["car"], ["dataset", "generate"]],
    ids=["figures", "car", "dataset-generate"],
)
def test_every_command_that_trains_takes_a_device(argv):
    parser = cli.build_parser()
    assert parser.parse_args(argv).device is None  # the CPU unless $THESIS_RL_DEVICE says
    assert parser.parse_args([*argv, "--device", "cuda"]).device == "cuda"


def test_dataset_generate_passes_its_device_on(monkeypatch, capsys):
    seen = {}

    def submit(**kwargs):
        seen.update(kwargs)
        raise ValueError("stopped here")

    monkeypatch.setattr(gen, "submit_medium_dataset", submit)
    assert cli.main(["dataset", "generate", "--profile", "smoke", "--device", "cuda"]) == 2
    assert seen["device"] == "cuda" and "stopped here" in capsys.readouterr().err


def test_a_run_on_another_device_keeps_its_recipe():
    from thesis_rl.car import grid as cg
    from thesis_rl.car import records

    for config in [c for g in cg.chapter_grids("smoke").values() for c in g[:1]]:
        cpu = canonical_config(config)
        cuda = canonical_config(dataclasses.replace(config, device="cuda"))
        assert records.run_recipe(cuda) == records.run_recipe(cpu)
        assert records.run_objective(cuda) == records.run_objective(cpu)
