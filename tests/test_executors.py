"""The grid runner's executors: the same smoke grids trained in this process, on a real local Ray
cluster and as submitit's local jobs give the same runs; stage order; failures; bad choices fail
before anything trains; a local worker killed mid-task fails only its task (the run lock's own
tests are in test_locks.py)."""

import contextlib
import dataclasses
import functools
import json
import math
import operator
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import thesis_rl
from thesis_rl import executors
from thesis_rl.app.cli import main
from thesis_rl.car import variants as cv
from thesis_rl.car.loop import train_car
from thesis_rl.executors import ExecutorError, GridError, executor_from, run_grid
from thesis_rl.locks import LOCK, run_lock

with contextlib.suppress(ImportError):  # submitit configures logging when imported; imported
    import submitit  # noqa: F401  # first inside a test that captures, pytest's capture broke
torch.set_num_threads(1)
ROOT = Path(thesis_rl.__file__).resolve().parents[1]
#: The smoke Car grid of the tests: the CVaR agent on the draft Car at P = 0.2, seeds 0 and 1.
CAR_ARGS = ["car", "--profile", "smoke", "--case", "draft:0.2", "--agent", "CVaR", "--seeds", "0-1"]
TIMINGS = ("train_seconds", "updates_per_second", "seconds")


def _env() -> dict:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }


@pytest.fixture(scope="module")
def ray_cluster():
    """A real local Ray cluster of two CPUs for the module's tests (the grids join it)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _plain(obj):
    """Tensors as nested lists, so that two saved states compare with ==."""
    if isinstance(obj, torch.Tensor):
        return obj.tolist()
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return obj


def _run_folder(path: Path) -> dict:
    """Everything a run folder says except timings: metrics, summary and the agent's state."""
    summary = json.loads((path / "summary.json").read_text())
    return {
        "metrics": (path / "metrics.jsonl").read_text(),
        "summary": {k: v for k, v in summary.items() if k not in TIMINGS},
        "agent": _plain(torch.load(path / "agent.pt", weights_only=False)),
    }


def test_the_car_grid_trains_the_same_runs_locally_on_ray_and_with_submitit(
    tmp_path, ray_cluster, monkeypatch, capsys
):
    """`thesis-rl car` with each executor writes the same records, and the run folders hold the
    same metrics, summaries and weights (the local grid runs in this process)."""
    pytest.importorskip("submitit")
    monkeypatch.setenv("THESIS_RL_SUBMITIT_CLUSTER", "local")
    made = {}
    for name, extra in (("local", ["--workers", "1"]), ("ray", []), ("submitit", [])):
        runs, out = tmp_path / name / "runs", tmp_path / name / "car.json"
        argv = [*CAR_ARGS, "--executor", name, *extra, "--runs", str(runs), "--out", str(out)]
        assert main(argv) == 0, capsys.readouterr().err
        folders = sorted(p for p in runs.iterdir() if p.name.startswith("car-"))
        assert len(folders) == 2 and not any((p / LOCK).exists() for p in folders)
        made[name] = (json.loads(out.read_text()), {p.name: _run_folder(p) for p in folders})
    assert not list((tmp_path / "ray" / "runs").glob(".thesis-rl-preflight-*"))  # tokens removed
    assert made["ray"] == made["local"]
    assert made["submitit"] == made["local"]


def _d4rl_file(path: Path) -> Path:
    """300 transitions of HalfCheetah-v5 under random actions (3 episodes), as a D4RL file."""
    import gymnasium as gym
    import h5py

    env = gym.make("HalfCheetah-v5")
    rng = np.random.default_rng(0)
    cols = {k: [] for k in ("observations", "actions", "rewards", "next_observations", "xv")}
    timeouts = []
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        for t in range(100):
            act = rng.uniform(-1, 1, 6).astype(np.float32)
            nxt, rew, _, _, info = env.step(act)
            for k, v in zip(cols, (obs, act, rew, nxt, info["x_velocity"]), strict=True):
                cols[k].append(v)
            timeouts.append(t == 99)
            obs = nxt
    with h5py.File(path, "w") as f:
        for k in ("observations", "actions", "rewards", "next_observations"):
            f[k] = np.asarray(cols[k], np.float32)
        f["terminals"] = np.zeros(300, bool)
        f["timeouts"] = np.asarray(timeouts)
        f["infos/x_velocity"] = np.asarray(cols["xv"], np.float32)
    return path


def test_the_offline_grid_trains_the_vaes_first_and_the_same_runs_on_ray(
    tmp_path, ray_cluster, monkeypatch
):
    from thesis_rl.agents.offline import ODDACVaRConfig
    from thesis_rl.offline import loop

    data = _d4rl_file(tmp_path / "halfcheetah-tiny.hdf5")
    agent = ODDACVaRConfig(
        vae_hidden=(32, 32), actor_hidden=(32, 32), critic_hidden=32, batch_size=32,
        vae_pretrain_updates=20,
    )  # fmt: skip
    base, _ = loop.load_base_dataset(str(data))
    configs = [
        loop.with_fingerprint(loop.OfflineRunConfig(
            dataset=str(data), total_updates=20, eval_every=10, eval_episodes=2, episode_steps=10,
            final_eval_episodes=2, value_episodes=0, speed_limit=0.5, penalty_prob=0.5,
            agent_config=dataclasses.replace(agent, alpha=alpha),
        ), base)
        for alpha in (1.0, 0.1)
    ]  # fmt: skip
    stages, real = [], loop.train_runs

    def spy(train, stage_configs, root, *args, **kwargs):
        if train is loop.train_offline:  # every VAE has finished before an offline run starts
            vaes = {loop.VAERunConfig.of(c) for c in stage_configs}
            stages.append(("runs", all(loop.find_run("vae", v, root) for v in vaes)))
        else:
            stages.append(("VAEs", len(stage_configs)))
        return real(train, stage_configs, root, *args, **kwargs)

    monkeypatch.setattr(loop, "train_runs", spy)
    on_ray = loop.run_offline_grid(configs, root=tmp_path / "ray", executor="ray")
    assert stages == [("VAEs", 1), ("runs", True)]  # one VAE shared by both agents
    here = loop.run_offline_grid(configs, workers=1, root=tmp_path / "local", executor="local")
    for a, b in zip(on_ray, here, strict=True):
        assert a.path.name == b.path.name and a.metrics() == b.metrics()
        assert a.summary()["final"] == b.summary()["final"]
        wa, wb = a.load_torch("agent.pt"), b.load_torch("agent.pt")
        assert all(
            torch.equal(wa[n][k], wb[n][k]) for n in ("actor", "critic", "vae") for k in wa[n]
        )


def test_the_dataset_stage_runs_as_one_task_on_ray_and_makes_the_pinned_dataset(
    tmp_path, ray_cluster, monkeypatch, capsys
):
    """`thesis-rl dataset generate --executor ray` trains the behaviour run and rolls it out on a
    worker; the dataset it stores is the one the golden test pins."""
    from test_golden import GOLDEN_SMOKE_FINGERPRINT

    from thesis_rl.offline.datasets import load_dataset
    from thesis_rl.offline.generate import dataset_id
    from thesis_rl.offline.loop import dataset_fingerprint

    monkeypatch.setenv("THESIS_RL_DATASETS", str(tmp_path / "datasets"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    argv = ["dataset", "generate", "--profile", "smoke", "--executor", "ray", "--runs",
            str(tmp_path / "runs")]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    assert "transitions   3000" in capsys.readouterr().out
    assert dataset_fingerprint(load_dataset(dataset_id("smoke"))) == GOLDEN_SMOKE_FINGERPRINT
    (behaviour,) = (tmp_path / "runs").glob("behaviour-sac-*")
    assert not (behaviour / LOCK).exists()


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_a_failing_task_reports_its_traceback_while_the_others_finish(executor, request, capfd):
    if executor == "ray":
        request.getfixturevalue("ray_cluster")
    with pytest.raises(GridError) as info:
        run_grid(math.sqrt, [4.0, -1.0, 9.0], executor, workers=1, labels=["a", "b", "c"])
    err = info.value
    assert err.results == [2.0, None, 3.0]  # the others finished
    (failure,) = err.failures
    assert (failure.index, failure.label) == (1, "b") and isinstance(failure.error, ValueError)
    assert "1 of 3 runs failed" in str(err) and "b (on " in str(err)
    assert "math domain error" in capfd.readouterr().err  # the traceback, as it happened


def test_a_bad_executor_fails_within_seconds_without_writing_runs(tmp_path, monkeypatch):
    runs = tmp_path / "runs"
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "thesis_rl.app.cli", *CAR_ARGS, "--executor", "nope", "--runs", str(runs),
         "--out", str(tmp_path / "out.json")],
        capture_output=True, text=True, env=_env(), timeout=60,
    )  # fmt: skip
    assert time.perf_counter() - start < 30  # the interpreter's start included
    assert done.returncode == 2 and "invalid choice: 'nope'" in done.stderr
    monkeypatch.setenv("THESIS_RL_EXECUTOR", "nope")  # the chapters' grids read the variable
    from thesis_rl.car.loop import run_car_grid

    with pytest.raises(ValueError, match="unknown executor 'nope'"):
        run_car_grid(cv.Variant("smoke", (("draft", 0.2),), ("CVaR",), (0,)).configs(), root=runs)
    assert main([*CAR_ARGS, "--runs", str(runs)]) == 2
    assert not runs.exists() and not (tmp_path / "out.json").exists()


def test_options_and_missing_pieces_fail_before_any_task_starts(tmp_path, monkeypatch):
    marker = tmp_path / "ran"
    with pytest.raises(ValueError, match="does not take"):
        executor_from("local", address="head:6379")
    with pytest.raises(ValueError, match="time limit"):
        executor_from("submitit", time_limit=0)
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ExecutorError, match="pip install 'ray"):
        run_grid(marker.write_text, ["x"], "ray")
    monkeypatch.setenv("PATH", str(tmp_path))  # no sbatch anywhere
    with pytest.raises(ExecutorError, match="THESIS_RL_SUBMITIT_CLUSTER=local"):
        run_grid(marker.write_text, ["x"], "submitit")
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.perf_counter()
    with pytest.raises(ExecutorError, match="ray start --head"):
        executors._probe(f"127.0.0.1:{port}")
    assert time.perf_counter() - start < 10 and not marker.exists()


def test_the_preflight_refuses_workers_that_do_not_see_the_runs_or_run_other_code(
    tmp_path, ray_cluster, monkeypatch
):
    marker = tmp_path / "ran"

    @__import__("contextlib").contextmanager
    def unseen(paths):  # tokens the workers cannot find: as if the folder were not shared
        yield {str(tmp_path / "elsewhere"): "token"}

    with monkeypatch.context() as m:
        m.setattr(executors, "_tokens", unseen)
        with pytest.raises(ExecutorError, match="do not see .*elsewhere"):
            run_grid(marker.write_text, ["x"], "ray", shared=[tmp_path])
    other = {"code": "0", "package": "?", "torch": "?"}
    monkeypatch.setattr(
        executors.ray_cluster, "_expected", lambda: other
    )  # what the preflight reads
    with pytest.raises(ExecutorError, match="other thesis_rl code"):
        run_grid(marker.write_text, ["x"], "ray", shared=[tmp_path])
    assert not marker.exists()


def test_the_figure_batch_hands_its_executor_and_device_to_every_chapter(
    tmp_path, ray_cluster, monkeypatch, capsys
):
    from thesis_rl.app import batch

    env = executors.batch_environment("local", workers=3, device="cpu")
    assert env == {
        "THESIS_RL_EXECUTOR": "local",
        "THESIS_RL_WORKERS": "3",
        "THESIS_RL_DEVICE": "cpu",
    }
    on_ray = executors.batch_environment("ray", shared=[tmp_path])  # the chapters join this cluster
    assert on_ray["THESIS_RL_RAY_ADDRESS"] == ray_cluster.get_runtime_context().gcs_address
    seen = {}

    def chapters(*args):
        seen.update({k: os.environ.get(k) for k in env})
        return 0

    monkeypatch.setattr(batch, "_run_chapters", chapters)
    argv = ["figures", "--profile", "smoke", "--workers", "3", "--device", "cpu", "--quiet"]
    assert main(argv) == 0
    assert seen == env and os.environ["THESIS_RL_DEVICE"] == "cpu"  # (the tests' own setting)
    assert "THESIS_RL_WORKERS" not in os.environ  # restored after the batch
    with pytest.raises(SystemExit):
        main(["figures", "--executor", "nope"])
    if not torch.cuda.is_available():
        assert main(["figures", "--profile", "smoke", "--device", "cuda"]) == 2
        assert "torch sees no GPU" in capsys.readouterr().err


def test_a_local_worker_killed_mid_task_fails_only_its_task(tmp_path, monkeypatch, capfd):
    monkeypatch.delenv(executors.WORKERS_ENV, raising=False)  # two worker processes, not this one
    values = ["a", "die", "b", "bad", "c"]
    kill = functools.partial(signal.raise_signal, signal.SIGKILL)  # what the OOM killer sends
    tasks = [functools.partial(str, v) for v in values]
    tasks[1], tasks[3] = kill, functools.partial(math.sqrt, -1.0)
    locks = [tmp_path / f"run-{v}" for v in values]
    with pytest.raises(GridError) as info:
        run_grid(operator.call, tasks, "local", workers=2, labels=values, locks=locks)
    err = info.value
    assert err.results == ["a", None, "b", None, "c"]  # the grid went on
    died, bad = err.failures
    assert (died.index, died.label, bad.index, bad.label) == (1, "die", 3, "bad")
    assert isinstance(died.error, executors.WorkerDied) and isinstance(bad.error, ValueError)
    assert "run run-die was killed by SIGKILL" in str(died.error) and "OOM" in str(err)
    assert "2 of 5 runs failed" in str(err) and "math domain error" in str(err)
    assert "WorkerDied" in capfd.readouterr().err
    with run_lock(locks[1], timeout=5):  # its lock names a dead process: taken over at once
        pass
    assert [p.name for p in tmp_path.iterdir()] == ["run-die"]  # the others' folders went
    assert not list(locks[1].iterdir())


# --- the engines' own features: failed tasks, Ray's retries, submitit's requeue -------------------

for _pickler in ("cloudpickle", "ray.cloudpickle"):  # submitit's and Ray's: the tasks below
    with contextlib.suppress(ImportError):  # travel by value (the workers cannot import tests/)
        __import__("importlib").import_module(_pickler).register_pickle_by_value(
            sys.modules[__name__]
        )


def _interrupted_once(marker, how, config, progress=False, root=None, device=None):
    """``train_car``, but its first attempt checkpoints every episode, stops after two and then
    dies (``kill``: the process exits, as on a lost node) or is preempted (``preempt``: the
    process gets the signal Slurm sends before preemption); the next attempt writes to the marker
    whether it found the checkpoint, and trains the run to its end."""
    from thesis_rl.car.loop import TrainingInterrupted, train_car
    from thesis_rl.runs import CHECKPOINT, run_path

    marker = Path(marker)
    if not marker.exists():
        marker.write_text("first attempt")
        with contextlib.suppress(TrainingInterrupted):
            train_car(config, False, root, checkpoint_every=1, interrupt_after=2, device=device)
        if how == "kill":
            os._exit(1)
        os.kill(os.getpid(), signal.SIGUSR2)  # submitit's handler requeues the job from here
        time.sleep(120)
        raise AssertionError("the preempted job was not requeued")
    folder = run_path(config.kind, config, root)
    marker.write_text("resumed" if (folder / CHECKPOINT).exists() else "started afresh")
    return train_car(config, progress=False, root=root, device=device)


@pytest.fixture(scope="module")
def car_reference(tmp_path_factory):
    """The smoke Car run of seed 0, trained uninterrupted in this process: its config, folder."""
    from thesis_rl.executors import train_runs
    from thesis_rl.runs import run_path

    (config,) = cv.Variant("smoke", (("draft", 0.2),), ("CVaR",), (0,)).configs()
    root = tmp_path_factory.mktemp("reference")
    (run,) = train_runs(train_car, [config], root, workers=1, executor="local")
    assert run.path == run_path(config.kind, config, root)
    return config, _run_folder(run.path)


def test_a_ray_task_killed_once_is_retried_and_resumes_to_the_same_run(
    tmp_path, ray_cluster, car_reference
):
    from thesis_rl.executors import train_runs
    from thesis_rl.runs import run_path

    config, reference = car_reference
    marker, root = tmp_path / "attempts", tmp_path / "runs"
    train = functools.partial(_interrupted_once, str(marker), "kill")
    train_runs(train, [config], root, executor="ray", retries=1)
    assert marker.read_text() == "resumed"  # the retry found the first attempt's checkpoint
    folder = run_path(config.kind, config, root)
    assert _run_folder(folder) == reference and not (folder / LOCK).exists()
    marker.unlink()
    with pytest.raises(GridError, match="the executor"):  # no retries: the lost worker fails it
        train_runs(train, [config], tmp_path / "again", executor="ray", retries=0)


def test_a_preempted_submitit_job_is_requeued_and_resumes_to_the_same_run(
    tmp_path, monkeypatch, car_reference
):
    pytest.importorskip("submitit")
    from thesis_rl.executors import train_runs
    from thesis_rl.runs import run_path

    config, reference = car_reference
    marker, root = tmp_path / "attempts", tmp_path / "runs"
    train = functools.partial(_interrupted_once, str(marker), "preempt")
    train_runs(train, [config], root, executor="submitit", cluster="local")
    assert marker.read_text() == "resumed"  # the requeued job found the checkpoint
    folder = run_path(config.kind, config, root)
    assert _run_folder(folder) == reference and not (folder / LOCK).exists()
    log = "".join(f.read_text() for f in (root / ".submitit").glob("*/*_0_log.*"))
    assert "this job is preempted" in log and "Requeued job" in log  # submitit's own requeue


@pytest.mark.parametrize("executor", ["ray", "submitit"])
def test_a_failing_run_is_a_failed_task_of_the_engine_and_fails_the_grid(
    executor, request, tmp_path
):
    """A run that raises fails its Ray task (``ray.get`` raises) or its submitit job (submitit
    reports it failed); the grid still names the run's own exception and host."""
    task = executors._Task(math.sqrt, -1.0)
    if executor == "ray":
        ray = request.getfixturevalue("ray_cluster")
        ref = ray.remote(executors._run_task).options(max_retries=0).remote(task)
        with pytest.raises(ray.exceptions.RayTaskError) as info:
            ray.get(ref)
        run = info.value.cause
    else:
        submitit = pytest.importorskip("submitit")
        job = submitit.AutoExecutor(tmp_path / "jobs" / "%j", cluster="local").submit(
            executors._SubmititTask(task)
        )
        job.wait()
        assert isinstance(job.exception(), submitit.core.utils.FailedJobError)
        run = executors._failed(job)
    assert isinstance(run, executors.RunFailed) and isinstance(run.error, ValueError)
    assert run.host == socket.gethostname() and "math domain error" in run.traceback
    options = {"cluster": "local"} if executor == "submitit" else {}
    with pytest.raises(GridError) as info:
        run_grid(math.sqrt, [4.0, -1.0, -4.0], executor, workers=2, labels="abc",
                 shared=[tmp_path], report=False, **options)  # fmt: skip
    err = info.value
    assert err.results == [2.0, None, None]
    assert [(f.label, type(f.error), f.host) for f in err.failures] == [
        ("b", ValueError, socket.gethostname()),
        ("c", ValueError, socket.gethostname()),
    ]
    assert "2 of 3 runs failed" in str(err) and f"c (on {socket.gethostname()})" in str(err)


def test_slurm_options_reach_the_job_array(tmp_path, monkeypatch):
    """--slurm-set, --slurm-setup, the array's parallelism, and the time limit: given, else the
    partition's (DefaultTime, else MaxTime, as scontrol reports them)."""
    submitit = pytest.importorskip("submitit")
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    (bin_ / "sbatch").write_text("#!/bin/sh\nexit 1\n")
    (bin_ / "scontrol").write_text(
        "#!/bin/sh\necho 'PartitionName=cpu AllowGroups=ALL Default=YES DefaultTime=NONE "
        "MaxTime=2-12:00:00 State=UP'\n"
    )
    for f in bin_.iterdir():
        f.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_}{os.pathsep}{os.environ['PATH']}")
    seen = {}

    class Recorder:
        def __init__(self, folder, cluster):
            seen["cluster"] = cluster

        def update_parameters(self, **params):
            seen.update(params)

    monkeypatch.setattr(submitit, "AutoExecutor", Recorder)
    ex = executor_from(
        "submitit", 3, slurm_set="account=proj qos=low mem-per-cpu=4G",
        slurm_setup=["module load cuda", "source env/bin/activate"],
    )  # fmt: skip
    executors._Submitit(ex, [tmp_path]).start()
    assert seen["timeout_min"] == 3600  # the partition's MaxTime (it has no DefaultTime)
    assert seen["slurm_array_parallelism"] == 3
    assert seen["slurm_additional_parameters"] == {
        "account": "proj", "qos": "low", "mem_per_cpu": "4G",
    }  # fmt: skip
    assert seen["slurm_setup"] == ["module load cuda", "source env/bin/activate"]
    sbatch = submitit.slurm.slurm._make_sbatch_string(
        command="run", folder=tmp_path, time=seen["timeout_min"], map_count=10,
        array_parallelism=3, additional_parameters=seen["slurm_additional_parameters"],
        setup=seen["slurm_setup"],
    )  # fmt: skip
    for line in ("--account=proj", "--mem-per-cpu=4G", "--array=0-9%3", "--time=3600",
                 "module load cuda"):  # fmt: skip
        assert line in sbatch
    executors._Submitit(executor_from("submitit", 3, time_limit=90), [tmp_path]).start()
    assert seen["timeout_min"] == 90
    assert [executors._slurm_minutes(t) for t in ("4:00:00", "30:00", "90", "1-12", "UNLIMITED")] \
        == [240, 30, 90, 2160, None]  # fmt: skip
    for bad, match in (("account", "name=value"), ("time=10", "--time-limit")):
        with pytest.raises(ValueError, match=match):
            executor_from("submitit", slurm_set=bad)
    monkeypatch.setenv("THESIS_RL_SLURM_SET", "account=proj")
    monkeypatch.setenv("THESIS_RL_RAY_RETRIES", "5")
    assert executor_from("submitit").options["slurm_set"] == {"account": "proj"}
    assert executor_from("ray").options["retries"] == 5


def _once_allowed(go, config, progress=False, root=None, device=None):
    """``train_car`` once the file ``go`` exists."""
    while not Path(go).exists():
        time.sleep(0.1)
    return train_car(config, progress=False, root=root, device=device)


def test_a_detached_grid_is_collected_by_the_same_command_without_training_twice(
    tmp_path, monkeypatch, car_reference, capsys
):
    """`--detach` submits the jobs and returns; the same grid run again waits for the job still
    running (it submits none) and gets the same run as an uninterrupted local grid."""
    pytest.importorskip("submitit")
    from thesis_rl.executors import Detached, train_runs
    from thesis_rl.runs import run_path

    config, reference = car_reference
    root, go = tmp_path / "runs", tmp_path / "go"
    train = functools.partial(_once_allowed, str(go))
    with pytest.raises(Detached, match="1 jobs left running"):
        train_runs(train, [config], root, executor="submitit", cluster="local", detach=True)
    jobs = root / ".submitit" / executors.LEFT_RUNNING
    (job_id,) = json.loads(jobs.read_text()).values()
    real, seen = executors._Submitit._left_running, []

    def left_running(self):  # the job waits for `go`: it is still running when looked for
        left = real(self)
        seen.append(sorted(left))
        go.write_text("")
        return left

    monkeypatch.setattr(executors._Submitit, "_left_running", left_running)
    train_runs(train, [config], root, executor="submitit", cluster="local")
    folder = run_path(config.kind, config, root)
    assert seen == [[str(folder)]] and "waiting for 1 jobs" in capsys.readouterr().err
    assert [p.name for p in (root / ".submitit").glob("[0-9]*")] == [job_id]  # none resubmitted
    assert json.loads(jobs.read_text()) == {} and _run_folder(folder) == reference
    assert main([*CAR_ARGS, "--detach", "--runs", str(tmp_path / "x")]) == 2  # submitit only
    assert "does not take ['detach']" in capsys.readouterr().err


def test_the_engine_flags_reach_the_executor_options(tmp_path):
    cli = sys.modules[main.__module__]  # the command line's module, wherever it lives
    _executor_options, build_parser = cli._executor_options, cli.build_parser

    args = build_parser().parse_args([
        *CAR_ARGS, "--executor", "submitit", "--slurm-set", "account=proj", "qos=low",
        "--slurm-setup", "module load cuda", "--slurm-setup", "source env/bin/activate",
        "--detach",
    ])  # fmt: skip
    options = _executor_options(args)
    assert options == {
        "slurm_set": ["account=proj", "qos=low"],
        "slurm_setup": ["module load cuda", "source env/bin/activate"],
        "detach": True,
    }
    ex = executor_from("submitit", **options)
    assert ex.options["slurm_set"] == {"account": "proj", "qos": "low"} and ex.options["detach"]
    env = executors.batch_environment("submitit", shared=[tmp_path], cluster="local", **options)
    assert env["THESIS_RL_SLURM_SET"] == "account=proj qos=low"
    assert env["THESIS_RL_SLURM_SETUP"] == "module load cuda\nsource env/bin/activate"
    with pytest.MonkeyPatch.context() as m:  # the chapters read the options back
        for k, v in env.items():
            m.setenv(k, v)
        assert executor_from().options == {**ex.options, "cluster": "local"}
    retries = _executor_options(build_parser().parse_args([*CAR_ARGS, "--ray-retries", "0"]))
    assert executor_from("ray", **retries).options["retries"] == 0


def test_thesis_rl_car_detach_exits_and_the_same_command_collects(
    tmp_path, monkeypatch, car_reference, capsys
):
    pytest.importorskip("submitit")
    from thesis_rl.runs import run_path

    monkeypatch.setenv("THESIS_RL_SUBMITIT_CLUSTER", "local")
    config, reference = car_reference
    runs, out = tmp_path / "runs", tmp_path / "car.json"
    argv = [*CAR_ARGS, "--seeds", "0", "--executor", "submitit", "--runs", str(runs), "--out",
            str(out)]  # fmt: skip
    assert main([*argv, "--detach"]) == 0
    assert "1 jobs left running" in capsys.readouterr().err and not out.exists()
    assert main(argv) == 0, capsys.readouterr().err
    assert out.exists() and _run_folder(run_path(config.kind, config, runs)) == reference
