"""Where a grid's tasks run: local processes, a Ray cluster, or Slurm jobs through submitit.

Every grid of the chapters (the Car runs, the VAEs, the offline runs, and the dataset stage before
them) goes through :func:`run_grid`, so the same call trains on one machine or on a cluster:

- ``local`` (the default): ``workers`` processes started with "spawn", or this process with
  ``workers=1`` (or a single task); a worker killed mid-task (the OOM killer's SIGKILL) fails only
  that task, and a fresh worker takes the next;
- ``ray``: tasks on a Ray cluster, a local one started here (``ray.init(num_cpus=workers)``) or an
  existing one joined at ``address``; a task whose worker died is retried (``retries``, default
  :data:`DEFAULT_RAY_RETRIES`; the run resumes from its checkpoint), one whose run raised is not;
  the environment travels as the tasks' ``runtime_env``;
- ``submitit``: one Slurm job array per grid (``partition``; ``time_limit`` in minutes, default the
  partition's own limit; any other sbatch option in ``slurm_set``, shell lines before the run in
  ``slurm_setup``), at most ``workers`` array tasks running; a job preempted or timed out is
  requeued and its run resumes from its checkpoint. With ``cluster="local"`` the jobs are processes
  of this machine (what the tests use).

A task whose run raised is a failed task or job as the engine sees it (a failed Ray task, a FAILED
Slurm job); the grid still records the run's exception, traceback and host.

The executor is the argument, else ``$THESIS_RL_EXECUTOR`` (set by ``thesis-rl figures --executor``
for the chapters it runs), else ``local``; each option likewise has its variable (:data:`OPTION_ENV`).
A bad name fails at once; a missing package, an unreachable cluster, or workers that cannot see the
run folders fail before any task starts, saying what to install or start. Remote workers must see the
run folders and datasets at the same paths as this process (shared storage; ``THESIS_RL_RUNS``,
``THESIS_RL_DATASETS``): a preflight task on the workers reads a token file written here into each
shared folder and compares their ``thesis_rl`` code and torch with this process's, and every task
checks the tokens again before it starts. Each task can hold a run folder's lock
(:func:`thesis_rl.locks.run_lock`), so that two grids never train one config at once. A failing task
prints its traceback while the others go on; the grid then raises one :class:`GridError` naming
every failure. A bar counts finished tasks whatever the executor.

Which executor trained a run never enters its config: a run's folder and numbers are the same
everywhere (the tests train one grid with each executor and compare).

One job, one file: the three executors share one interface, the preflight and the task wrapper,
and read best side by side, hence its length.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import math
import multiprocessing
import os
import pickle
import shutil
import signal
import socket
import subprocess
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from ._io import atomic_write_text
from .locks import pid_alive, run_lock
from .paths import datasets_dir, runs_dir
from .runs import find_run, run_path

EXECUTORS = ("local", "ray", "submitit")
#: The variable naming the executor when a grid is not given one.
EXECUTOR_ENV = "THESIS_RL_EXECUTOR"
#: When set, the number of workers of every grid (the chapters otherwise ask for their profile's).
WORKERS_ENV = "THESIS_RL_WORKERS"
#: When set, the device of every grid's runs (cpu, cuda, cuda:N; default cpu).
DEVICE_ENV = "THESIS_RL_DEVICE"
#: Each executor option and the variable that sets it when a grid is not given it.
OPTION_ENV = {
    "address": "THESIS_RL_RAY_ADDRESS",
    "cluster": "THESIS_RL_SUBMITIT_CLUSTER",
    "partition": "THESIS_RL_SLURM_PARTITION",
    "time_limit": "THESIS_RL_SLURM_TIME",
    "gpus_per_task": "THESIS_RL_GPUS_PER_TASK",
    "folder": "THESIS_RL_SUBMITIT_FOLDER",
    "retries": "THESIS_RL_RAY_RETRIES",
    "slurm_set": "THESIS_RL_SLURM_SET",
    "slurm_setup": "THESIS_RL_SLURM_SETUP",
    "detach": "THESIS_RL_SUBMITIT_DETACH",
}
#: The options each executor takes.
OPTIONS = {
    "local": (),
    "ray": ("address", "gpus_per_task", "retries"),
    "submitit": (
        "cluster", "partition", "time_limit", "gpus_per_task", "folder", "slurm_set", "slurm_setup",
        "detach",
    ),
}  # fmt: skip
#: Variables a remote task receives from this process when they are set here (the paths resolved).
PASSED_ENV = ("THESIS_RL_DEVICE", "HF_HUB_OFFLINE")
#: A job's time limit, in minutes, when none is given and Slurm does not say its partition's (and
#: for submitit's local jobs, which submitit would otherwise stop after 2 minutes).
DEFAULT_TIME_LIMIT = 24 * 60
#: How often Ray reruns a run task whose worker died (the run resumes from its checkpoint).
DEFAULT_RAY_RETRIES = 2
#: sbatch options that have flags of their own (or that the array sets).
_OWN_FLAGS = {
    "time": "--time-limit", "partition": "--partition", "array": "the grid (one array per grid)",
    "cpus_per_task": "the grid (one CPU per run)", "gpus_per_node": "--device cuda",
    "job_name": "the grid",
}  # fmt: skip
#: Seconds the preflight waits for the Ray workers' answers.
PREFLIGHT_TIMEOUT = 300.0
INSTALL = {
    "ray": "pip install 'ray>=2.60,<3' (or the project's extra: pip install -e '.[cluster]')",
    "submitit": "pip install 'submitit>=1.5.4,<2' (or the project's extra: pip install -e '.[cluster]')",
}
_TOKEN = ".thesis-rl-preflight-"


class ExecutorError(RuntimeError):
    """The executor cannot run a grid (a missing package, an unreachable cluster, workers that do
    not see the shared folders); raised before any task starts, with what to install or start."""


@dataclass
class Failure:
    """One failed task of a grid: its position, label, exception (None when it could not travel
    back), the traceback as text and the host it ran on."""

    index: int
    label: str
    error: BaseException | None
    traceback: str
    host: str

    def line(self) -> str:
        """The label and the traceback's last line."""
        lines = self.traceback.strip().splitlines()
        return f"{self.label} (on {self.host}): {lines[-1] if lines else repr(self.error)}"


class Detached(RuntimeError):
    """The grid's jobs were submitted and this process left them running (submitit's ``detach``):
    the same command run again reuses the runs they finished and waits for the others."""


class GridError(RuntimeError):
    """Some tasks of a grid failed (the others finished); ``failures`` lists them and ``results``
    holds every task's result in order (None for the failed ones)."""

    def __init__(self, message: str, failures: list[Failure], results: list | None = None):
        super().__init__(message)
        self.failures = failures
        self.results = results


@dataclass(frozen=True)
class Executor:
    """A resolved choice: the executor's name, its number of workers and its options."""

    name: str
    workers: int
    options: dict = dataclasses.field(default_factory=dict)


def _number(value: Any, what: str, cast: Callable, low: float) -> Any:
    try:
        number = cast(value)
    except (TypeError, ValueError):
        number = None
    if number is None or number < low or isinstance(value, bool):
        raise ValueError(f"{what} must be a number ≥ {low:g}, got {value!r}")
    return number


def executor_from(executor: str | None = None, workers: int = 2, **options: Any) -> Executor:
    """The :class:`Executor` a grid runs on: ``executor`` (else ``$THESIS_RL_EXECUTOR``, else
    ``local``), ``workers`` (``$THESIS_RL_WORKERS`` overrides it when set) and the executor's
    options, each given or read from its variable (:data:`OPTION_ENV`). Checks names and values
    only; nothing is started."""
    name = executor if executor is not None else (os.environ.get(EXECUTOR_ENV) or "local")
    if name not in EXECUTORS:
        raise ValueError(
            f"unknown executor {name!r}: use one of {', '.join(EXECUTORS)} "
            f"(--executor, or ${EXECUTOR_ENV})"
        )
    unknown = sorted(set(options) - set(OPTION_ENV))
    if unknown:
        raise ValueError(
            f"unknown executor options {unknown}: the options are {sorted(OPTION_ENV)}"
        )
    wrong = sorted(k for k, v in options.items() if v is not None and k not in OPTIONS[name])
    if wrong:
        takes = ", ".join(OPTIONS[name]) or "none"
        raise ValueError(f"the {name} executor does not take {wrong} (its options: {takes})")
    if os.environ.get(WORKERS_ENV):
        workers = _number(os.environ[WORKERS_ENV], f"${WORKERS_ENV}", int, 1)
    elif not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    opts = {}
    for key in OPTIONS[name]:
        value = options.get(key)
        opts[key] = value if value is not None else (os.environ.get(OPTION_ENV[key]) or None)
    if opts.get("time_limit") is not None:
        opts["time_limit"] = _number(opts["time_limit"], "the time limit (minutes)", int, 1)
    if "retries" in opts:
        retries = DEFAULT_RAY_RETRIES if opts["retries"] is None else opts["retries"]
        opts["retries"] = _number(retries, "the Ray retries", int, 0)
    if "slurm_set" in opts:
        opts["slurm_set"] = slurm_settings(opts["slurm_set"])
    if "slurm_setup" in opts:
        opts["slurm_setup"] = _setup_lines(opts["slurm_setup"])
    if "detach" in opts:
        opts["detach"] = (
            str(opts["detach"]).lower() in ("1", "true", "yes") if opts["detach"] else None
        )
    if opts.get("gpus_per_task") is not None:
        opts["gpus_per_task"] = _number(opts["gpus_per_task"], "gpus_per_task", float, 0)
    if "cluster" in opts:
        opts["cluster"] = opts["cluster"] or "slurm"
        if opts["cluster"] not in ("slurm", "local"):
            raise ValueError(f"submitit's cluster must be slurm or local, got {opts['cluster']!r}")
    return Executor(name, workers, opts)


def slurm_settings(value: Any) -> dict[str, str]:
    """sbatch options as ``{name: value}`` from a mapping, ``"account=a qos=b"`` or a sequence of
    ``"name=value"`` (names with dashes or underscores, as in ``sbatch --mem-per-cpu``); options
    the grid sets itself are refused, naming the flag to use instead."""
    if not value:
        return {}
    if isinstance(value, str):
        value = value.split()
    pairs = list(value.items()) if isinstance(value, dict) else []
    if not isinstance(value, dict):
        for entry in value:
            name, sep, val = str(entry).partition("=")
            if not sep:
                raise ValueError(
                    f"--slurm-set takes name=value pairs (e.g. account=proj qos=normal), got "
                    f"{entry!r}"
                )
            pairs.append((name, val))
    out = {}
    for name, val in pairs:
        key = str(name).strip().lstrip("-").replace("-", "_")
        if not key or not key.replace("_", "").isalnum() or not str(val):
            raise ValueError(f"bad Slurm option {name}={val!r}: use name=value, e.g. mem=16G")
        if key in _OWN_FLAGS:
            raise ValueError(
                f"the Slurm option {name} is set by {_OWN_FLAGS[key]}, not --slurm-set"
            )
        out[key] = str(val)
    return out


def _setup_lines(value: Any) -> tuple[str, ...]:
    """Shell lines a Slurm job runs before its run: a sequence, or one string of lines."""
    if not value:
        return ()
    lines = value.splitlines() if isinstance(value, str) else [str(v) for v in value]
    return tuple(line for line in lines if line.strip())


def _option_text(key: str, value: Any) -> str:
    """An option's value as its variable holds it (:func:`executor_from` reads it back)."""
    if key == "slurm_set":
        return " ".join(f"{k}={v}" for k, v in value.items())
    if key == "slurm_setup":
        return "\n".join(value)
    return str(value)


def run_device(device: Any = None) -> str:
    """The device of a grid's runs: ``device``, else ``$THESIS_RL_DEVICE``, else ``cpu`` (the
    chapters' recorded results are CPU results; a GPU is asked for, never assumed)."""
    value = device if device is not None else (os.environ.get(DEVICE_ENV) or "cpu")
    try:
        dev = torch.device(value)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"unknown device {value!r}: use cpu, cuda or cuda:N") from exc
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"unknown device {value!r}: use cpu, cuda or cuda:N")
    return str(dev)


def config_device(value: Any) -> str:
    """A run config's ``device`` field checked and normalised: cpu, cuda or cuda:N (unlike
    :func:`run_device`, never read from the environment: the config says where it ran)."""
    if not isinstance(value, str):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'cuda:N', got {value!r}")
    return run_device(value)


def on_device(config: Any, device: str) -> Any:
    """``config`` with its ``device`` field set to ``device`` (the device is part of a run's
    identity: a run on another device has a folder of its own); a config without one as it is."""
    has = dataclasses.is_dataclass(config) and any(
        f.name == "device" for f in dataclasses.fields(config)
    )
    if not has or config.device == device:
        return config
    return dataclasses.replace(config, device=device)


# --- what runs on a worker -----------------------------------------------------------------------


@dataclass(frozen=True)
class _Task:
    fn: Callable[[Any], Any]
    item: Any
    lock: str | None = None
    env: dict | None = None
    tokens: dict | None = None
    expected: dict | None = None


class RunFailed(RuntimeError):
    """What a remote task raises when its run raised, so that the engine marks the task (Ray) or
    job (Slurm) failed: the run's ``error`` (None when it does not pickle), its ``traceback`` as
    text and the ``host`` it ran on, which the grid records as a :class:`Failure`."""

    def __init__(self, traceback: str, host: str, error: BaseException | None = None):
        lines = traceback.strip().splitlines()
        super().__init__(f"the run failed on {host}: {lines[-1] if lines else error!r}")
        self.traceback, self.host, self.error = traceback, host, error

    def __reduce__(self):
        return (RunFailed, (self.traceback, self.host, self.error))


def _attempt(task: _Task, portable: bool = True) -> tuple:
    """Run one task: ``("ok", result)`` or ``("error", exception, traceback, host)``; the exception
    is None when it cannot be pickled back (``portable``). A remote task first checks, as the
    preflight did, that its worker sees the shared folders and runs the same code."""
    try:
        if task.env:
            os.environ.update(task.env)
        if task.expected is not None:
            _check_answers([_preflight_task(task.tokens or {})], task.tokens or {}, task.expected)

        with run_lock(task.lock) if task.lock else contextlib.nullcontext():
            return ("ok", task.fn(task.item))
    except Exception as exc:
        text = traceback.format_exc()
        if portable:
            try:
                pickle.loads(pickle.dumps(exc))
            except Exception:
                exc = None
        return ("error", exc, text, socket.gethostname())


def _run_task(task: _Task) -> Any:
    """A remote task: the result of :func:`_attempt`, or :class:`RunFailed` raised."""
    outcome = _attempt(task)
    if outcome[0] == "ok":
        return outcome[1]
    raise RunFailed(outcome[2], outcome[3], outcome[1])


class _SubmititTask:
    """One run as a submitit job that can be requeued: on preemption or time-out submitit calls
    :meth:`checkpoint` and requeues the job with what it returns, this same task, and the run
    resumes from its checkpoint folder (the protocol of ``submitit.helpers.Checkpointable``). A
    failed run raises (the job FAILED) after leaving its :class:`RunFailed` beside the job's
    result file, where the grid reads the exception back (submitit keeps only its text)."""

    def __init__(self, task: _Task):
        self.task = task

    def __call__(self) -> Any:
        try:
            return _run_task(self.task)
        except RunFailed as failed:
            import submitit

            path = _failure_file(submitit.JobEnvironment().paths.result_pickle)
            with contextlib.suppress(Exception):
                data = pickle.dumps(failed)
                tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}")
                tmp.write_bytes(data)
                os.replace(tmp, path)
            raise

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        from submitit.helpers import DelayedSubmission

        return DelayedSubmission(self, *args, **kwargs)


def _failure_file(result_pickle: Path) -> Path:
    return result_pickle.with_name(result_pickle.name.replace("_result.pkl", "_failure.pkl"))


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A digest of this process's ``thesis_rl`` sources (every ``.py`` file of the package)."""
    package = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _preflight_task(tokens: dict[str, str]) -> dict:
    """On a worker: what it sees of the shared folders, and which code and torch it runs."""
    seen = {}
    for path, token in tokens.items():
        try:
            seen[path] = (Path(path) / f"{_TOKEN}{token}").read_text()
        except OSError as exc:
            seen[path] = f"{type(exc).__name__}: {exc}"
    return {
        "host": socket.gethostname(),
        "seen": seen,
        "code": code_fingerprint(),
        "package": str(Path(__file__).resolve().parent),
        "torch": torch.__version__,
    }


def _expected() -> dict:
    """What every worker must run: this process's code and torch."""
    return {
        "code": code_fingerprint(),
        "package": str(Path(__file__).resolve().parent),
        "torch": torch.__version__,
    }


def _check_answers(answers: list[dict], tokens: dict[str, str], expected: dict) -> None:
    """Raise :class:`ExecutorError` unless every answer of :func:`_preflight_task` saw each token
    and runs the ``expected`` code and torch."""
    for a in answers:
        for path, token in tokens.items():
            if a["seen"].get(path) != token:
                raise ExecutorError(
                    f"the workers on {a['host']} do not see {path} ({a['seen'].get(path)}): put "
                    "the runs and datasets on storage every worker mounts at the same path, and "
                    "point THESIS_RL_RUNS and THESIS_RL_DATASETS at it"
                )
        if a["code"] != expected["code"]:
            raise ExecutorError(
                f"the workers on {a['host']} run other thesis_rl code ({a['package']}) than the "
                f"grid's process ({expected['package']}): install the same version on every node, "
                "or share one environment"
            )
        if a["torch"] != expected["torch"]:
            raise ExecutorError(
                f"the workers on {a['host']} run torch {a['torch']}, the grid's process torch "
                f"{expected['torch']}: results would differ; install the same torch on every node"
            )


@contextlib.contextmanager
def _tokens(paths: Sequence[str | os.PathLike], keep: bool = False) -> Iterator[dict[str, str]]:
    """A token file in each shared folder for the block's duration (``keep``: and after, for jobs
    left running, which check it when they start): {folder: token}."""
    token, written = uuid.uuid4().hex, {}
    try:
        for p in dict.fromkeys(str(Path(p).absolute()) for p in paths):
            Path(p).mkdir(parents=True, exist_ok=True)
            atomic_write_text(Path(p) / f"{_TOKEN}{token}", token)
            written[p] = token
        yield written
    finally:
        for p in written if not keep else ():
            (Path(p) / f"{_TOKEN}{token}").unlink(missing_ok=True)


def _task_env() -> dict[str, str]:
    """The environment remote tasks run with: this process's run and dataset folders, resolved."""
    env = {"THESIS_RL_RUNS": str(runs_dir()), "THESIS_RL_DATASETS": str(datasets_dir())}
    if os.environ.get("MINARI_DATASETS_PATH"):
        env["MINARI_DATASETS_PATH"] = str(Path(os.environ["MINARI_DATASETS_PATH"]).absolute())
    env.update({k: os.environ[k] for k in PASSED_ENV if os.environ.get(k)})
    return env


def _outcome(
    get: Callable[[], Any], failed: Callable[[], RunFailed | None] = lambda: None
) -> tuple:
    """A remote task's outcome as ``("ok", result)`` or ``("error", exception, traceback, host)``:
    ``get`` returns the result or raises; a :class:`RunFailed` (found in the exception's ``cause``,
    Ray's wrapper, or by ``failed``) gives the run's own exception, traceback and host, anything
    else is the executor's own failure (a worker that died too often, a job Slurm killed)."""
    try:
        return ("ok", get())
    except Exception as exc:
        cause = getattr(exc, "cause", None)
        run = cause if isinstance(cause, RunFailed) else exc if isinstance(exc, RunFailed) else None
        run = run or failed()
        if run is not None:
            return ("error", run.error, run.traceback, run.host)
        return ("error", exc, "".join(traceback.format_exception(exc)), "the executor")


# --- the executors -------------------------------------------------------------------------------


class WorkerDied(RuntimeError):
    """A local worker process died while it ran a task (killed by a signal, the OOM killer's
    SIGKILL say, or exited); that task failed, the grid's others went on."""


def _local_worker(conn: Any) -> None:
    """A local worker: run each task received on ``conn`` and send its outcome back, until None."""
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        except Exception:  # the task did not unpickle here
            conn.send(("error", None, traceback.format_exc(), socket.gethostname()))
            continue
        if task is None:
            return
        outcome = _attempt(task)
        try:
            conn.send(outcome)
        except Exception:  # the result does not pickle
            conn.send(("error", None, traceback.format_exc(), socket.gethostname()))


def _died(proc: Any, task: _Task) -> tuple:
    """The outcome of a task whose worker ``proc`` ended without answering."""
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        how = f"was killed by {name}" + (
            " (the kernel's OOM killer sends it when memory runs out)" if name == "SIGKILL" else ""
        )
    else:
        how = f"exited with code {code} without an answer"
    what = f"run {Path(task.lock).name}" if task.lock else "this task"
    exc = WorkerDied(
        f"the worker process (pid {proc.pid}) running {what} {how}; the grid's other tasks went on"
    )
    return ("error", exc, f"{type(exc).__name__}: {exc}\n", socket.gethostname())


class _Local:
    """Worker processes started with "spawn" (or this process). Each worker runs one task at a
    time; a worker that dies fails only its task and is replaced."""

    remote = False

    def __init__(self, ex: Executor, shared: Sequence):
        self.ex = ex

    def start(self) -> None:
        pass

    def preflight(self, tokens: dict) -> None:
        pass

    def run(self, tasks: list[_Task]) -> Iterator[tuple[int, tuple]]:
        if self.ex.workers == 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                yield i, _attempt(task, portable=False)
            return

        ctx = multiprocessing.get_context("spawn")
        queue, idle, busy = list(enumerate(tasks))[::-1], [], {}  # busy: {conn: (proc, i)}

        def worker() -> tuple:
            while idle:
                conn, proc = idle.pop()
                if proc.is_alive():
                    return conn, proc
                conn.close()
            conn, child = ctx.Pipe()
            proc = ctx.Process(target=_local_worker, args=(child,))
            proc.start()
            child.close()
            return conn, proc

        try:
            while queue or busy:
                while queue and len(busy) < min(self.ex.workers, len(tasks)):
                    i, task = queue.pop()
                    conn, proc = worker()
                    try:
                        conn.send(task)
                    except Exception:  # a task that does not pickle: its own failure
                        idle.append((conn, proc))
                        yield i, ("error", None, traceback.format_exc(), socket.gethostname())
                        continue
                    busy[conn] = (proc, i)
                ready = set(wait([*busy, *(proc.sentinel for proc, _ in busy.values())]))
                for conn, (proc, i) in list(busy.items()):
                    if conn not in ready and proc.sentinel not in ready:
                        continue
                    try:
                        outcome = conn.recv() if conn.poll() else None
                    except (EOFError, OSError):
                        outcome = None
                    del busy[conn]
                    if outcome is None:
                        proc.join()
                        conn.close()
                        outcome = _died(proc, tasks[i])
                    else:
                        idle.append((conn, proc))
                    yield i, outcome
        finally:  # done, or interrupted: start nothing more, stop the workers
            for conn, _ in idle:
                with contextlib.suppress(OSError):
                    conn.send(None)
            for proc, _ in busy.values():
                proc.terminate()
            for conn, proc in [*idle, *((c, p) for c, (p, _) in busy.items())]:
                proc.join(10)
                if proc.is_alive():
                    proc.kill()
                    proc.join()
                conn.close()


def _probe(address: str) -> None:
    """Fail fast when nothing listens at a Ray address (``ray.init`` retries for minutes)."""
    if address == "auto":
        return
    client = address.startswith("ray://")
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep:
        host, port = hostport, "10001" if client else "6379"
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except (OSError, ValueError) as exc:
        raise ExecutorError(
            f"no Ray cluster answers at {address} ({exc}): start its head with "
            "`ray start --head --port=6379` and each worker with `ray start --address=HEAD:6379`, "
            "or leave out the address to start a local cluster"
        ) from exc


class _Ray:
    """Tasks on a Ray cluster, at most ``workers`` in flight, one CPU each. A task whose worker
    died (a lost node, the OOM killer) is retried up to ``retries`` times and its run resumes
    from its checkpoint; an exception in the run fails the task, with no retry. The environment
    (:func:`_task_env`) is the tasks' ``runtime_env``."""

    remote = True

    def __init__(self, ex: Executor, shared: Sequence):
        self.ex = ex

    def start(self):
        try:
            import ray
        except ImportError as exc:
            raise ExecutorError(f"the ray executor needs Ray: {INSTALL['ray']}") from exc
        self.ray = ray
        if ray.is_initialized():
            return
        address = self.ex.options.get("address")
        try:
            if address:
                _probe(address)
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.ex.workers, include_dashboard=False, log_to_driver=False)
        except ExecutorError:
            raise
        except Exception as exc:
            what = f"join the Ray cluster at {address}" if address else "start a local Ray cluster"
            raise ExecutorError(f"could not {what}: {exc}") from exc

    def preflight(self, tokens: dict) -> None:
        ray = self.ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        nodes = [n for n in ray.nodes() if n.get("Alive") and n["Resources"].get("CPU", 0) >= 1]
        if not nodes:
            raise ExecutorError("the Ray cluster has no live node with a CPU: start a worker")
        gpus = self.ex.options.get("gpus_per_task") or 0
        have = ray.cluster_resources().get("GPU", 0)
        if gpus > have:
            raise ExecutorError(
                f"each run asks for {gpus:g} GPU but the Ray cluster has {have:g}: start GPU "
                "workers (`ray start --num-gpus=N ...`), or train on the CPU (--device cpu)"
            )
        probe = ray.remote(_preflight_task)
        refs = [
            probe.options(
                num_cpus=0, max_retries=0,
                scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False),
            ).remote(tokens)
            for n in nodes
        ]  # fmt: skip
        try:
            answers = ray.get(refs, timeout=PREFLIGHT_TIMEOUT)
        except Exception as exc:
            raise ExecutorError(
                f"the preflight task failed on the Ray workers ({type(exc).__name__}: {exc}); every "
                "node needs this project installed, the same version as here"
            ) from exc
        _check_answers(answers, tokens, _expected())

    def run(self, tasks: list[_Task]) -> Iterator[tuple[int, tuple]]:
        ray = self.ray
        gpus = self.ex.options.get("gpus_per_task") or 0
        env = next((t.env for t in tasks if t.env), None)
        remote = ray.remote(_run_task).options(
            num_cpus=1, num_gpus=gpus, max_retries=self.ex.options.get("retries") or 0,
            retry_exceptions=False, **({"runtime_env": {"env_vars": env}} if env else {}),
        )  # fmt: skip
        queue, pending = list(enumerate(tasks))[::-1], {}
        try:
            while queue or pending:
                while queue and len(pending) < self.ex.workers:
                    i, task = queue.pop()
                    pending[remote.remote(dataclasses.replace(task, env=None))] = i
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    yield pending.pop(ref), _outcome(lambda ref=ref: ray.get(ref))
        finally:
            for ref in pending:
                ray.cancel(ref)


def _slurm_minutes(text: str) -> int | None:
    """A Slurm time (``2-00:00:00``, ``4:00:00``, ``30:00``, ``90``, ``1-12``) in whole minutes;
    None for ``UNLIMITED``, ``NONE`` or anything else."""
    days, sep, rest = text.strip().partition("-")
    if not sep:
        days, rest = "0", days
    try:
        d, nums = int(days), [int(x) for x in rest.split(":")]
    except ValueError:
        return None
    if sep:  # days-hours[:minutes[:seconds]]
        h, m, sec = (nums + [0, 0])[:3]
    else:  # minutes, minutes:seconds, hours:minutes:seconds
        h, m, sec = {1: (0, *nums, 0), 2: (0, *nums), 3: tuple(nums)}.get(len(nums), (0, 0, 0))
    minutes = d * 1440 + h * 60 + m + (1 if sec else 0)
    return minutes if minutes > 0 and len(nums) <= 3 else None


def partition_time_limit(partition: str | None) -> int | None:
    """The time limit, in minutes, a job on ``partition`` (else the default partition) gets when it
    asks for none: the partition's DefaultTime, else its MaxTime, as ``scontrol`` reports them
    (Slurm's own rule); None when Slurm does not say or the partition has no limit."""
    cmd = ["scontrol", "--oneliner", "show", "partition", *([partition] if partition else [])]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    for line in out.splitlines():
        fields = dict(tok.split("=", 1) for tok in line.split() if "=" in tok)
        if partition is None and fields.get("Default") != "YES":
            continue
        for key in ("DefaultTime", "MaxTime"):
            minutes = _slurm_minutes(fields.get(key, ""))
            if minutes is not None:
                return minutes
        return None
    return None


class _Submitit:
    """The grid's runs as one Slurm job array through submitit (at most ``workers`` array tasks
    running, ``slurm_array_parallelism``); with ``cluster="local"``, which has no arrays, at most
    ``workers`` local jobs at a time. Each job is a :class:`_SubmititTask`: requeued when
    preempted or timed out, its run resuming from its checkpoint."""

    remote = True

    def __init__(self, ex: Executor, shared: Sequence):
        self.ex = ex
        folder = ex.options.get("folder")  # job files and logs: on the shared storage too
        if folder:
            self.folder = Path(folder).absolute()
        else:
            self.folder = Path(shared[0] if shared else runs_dir()).absolute() / ".submitit"

    def start(self) -> None:
        try:
            import submitit
        except ImportError as exc:
            raise ExecutorError(
                f"the submitit executor needs submitit: {INSTALL['submitit']}"
            ) from exc
        o = self.ex.options
        self.slurm = o["cluster"] == "slurm"
        if self.slurm and shutil.which("sbatch") is None:
            raise ExecutorError(
                "the submitit executor submits Slurm jobs, but there is no `sbatch` here: run "
                "from a Slurm login node, or set THESIS_RL_SUBMITIT_CLUSTER=local to run the jobs "
                "as processes of this machine"
            )
        self.executor = submitit.AutoExecutor(folder=str(self.folder / "%j"), cluster=o["cluster"])
        limit = o.get("time_limit")
        if limit is None and self.slurm:
            limit = partition_time_limit(o.get("partition"))
            if limit is None:
                print(
                    f"Slurm does not say a time limit for partition {o.get('partition') or '(default)'}"
                    f": each job asks for {DEFAULT_TIME_LIMIT} minutes (--time-limit to change)",
                    file=sys.stderr,
                )
        params: dict[str, Any] = {"name": "thesis-rl", "timeout_min": limit or DEFAULT_TIME_LIMIT}
        params["cpus_per_task"] = 1
        if o.get("gpus_per_task"):
            params["gpus_per_node"] = math.ceil(o["gpus_per_task"])
        if self.slurm:
            params["slurm_array_parallelism"] = self.ex.workers
            if o.get("partition"):
                params["slurm_partition"] = o["partition"]
            if o.get("slurm_set"):
                params["slurm_additional_parameters"] = dict(o["slurm_set"])
            if o.get("slurm_setup"):
                params["slurm_setup"] = list(o["slurm_setup"])
        self.executor.update_parameters(**params)
        self.poll = 0.2 if not self.slurm else 5.0

    def preflight(self, tokens: dict) -> None:
        if not self.slurm:
            return  # this machine's processes (each task checks its view again anyway)
        job = self.executor.submit(_preflight_task, tokens)
        print(f"waiting for the preflight job {job.job_id} (Slurm's queue)", file=sys.stderr)
        try:
            answer = job.result()
        except Exception as exc:
            raise ExecutorError(
                f"the preflight job failed ({type(exc).__name__}: {exc}); its log is under "
                f"{self.folder}"
            ) from exc
        _check_answers([answer], tokens, _expected())

    def run(self, tasks: list[_Task]) -> Iterator[tuple[int, tuple]]:
        detach = bool(self.ex.options.get("detach"))
        if detach and any(t.lock is None for t in tasks):
            raise ValueError("a detached grid needs a run folder per task (its locks)")
        left = self._left_running()  # an earlier command's: waited for, never cancelled here
        pending = {left[t.lock]: i for i, t in enumerate(tasks) if t.lock in left}
        theirs = set(pending)
        new = [(i, _SubmititTask(t)) for i, t in enumerate(tasks) if t.lock not in left]
        if pending:
            print(
                f"waiting for {len(pending)} jobs an earlier command left running", file=sys.stderr
            )
        queue = []
        if self.slurm or detach:  # one array (Slurm starts at most `workers` of its tasks at once)
            jobs = self.executor.submit_array([job for _, job in new]) if new else []
            pending.update({job: i for job, (i, _) in zip(jobs, new, strict=True)})
        else:  # submitit's local executor has no arrays: at most `workers` jobs at a time
            queue = new[::-1]
        if detach:
            self._note_left({tasks[i].lock: str(job.job_id) for job, i in pending.items()})
            ids = sorted({str(job.job_id).split("_")[0] for job in pending})
            raise Detached(
                f"{len(pending)} jobs left running (job {', '.join(ids)}; logs under "
                f"{self.folder}): run the same command again to collect them"
            )
        collected: set = set()
        try:
            while queue or pending:
                while queue and len(pending) < self.ex.workers:
                    i, job = queue.pop()
                    pending[self.executor.submit(job)] = i
                done = [job for job in pending if job.done()]
                if not done:
                    time.sleep(self.poll)
                for job in done:
                    i = pending.pop(job)
                    yield i, _outcome(job.result, functools.partial(_failed, job))
                    collected.add(tasks[i].lock)
        finally:
            for job in set(pending) - theirs:
                with contextlib.suppress(Exception):
                    job.cancel(check=False)
            if left:
                self._note_left({}, collected)

    # --- jobs left running by a detached grid: <folder>/left-running.json, {run folder: job id} --
    def _read_left(self) -> dict[str, str]:
        try:
            left = json.loads((self.folder / LEFT_RUNNING).read_text())
        except (OSError, ValueError):
            return {}
        return left if isinstance(left, dict) else {}

    def _left_running(self) -> dict[str, Any]:
        """The jobs an earlier detached grid left, that have not ended: {run folder: job}."""
        import submitit

        left, jobs = self._read_left(), {}
        for lock, job_id in left.items():
            if self.slurm:
                job = submitit.SlurmJob(folder=self.folder / "%j", job_id=job_id)
            else:
                job = _LocalJobLeft(submitit.LocalJob(folder=self.folder / "%j", job_id=job_id))
            if not job.done():
                jobs[lock] = job
        return jobs

    def _note_left(self, jobs: dict[str, str], collected: set = frozenset()) -> None:
        """Add ``jobs`` to the file of jobs left running, and drop the runs ``collected``."""
        left = {k: v for k, v in {**self._read_left(), **jobs}.items() if k not in collected}
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.folder / LEFT_RUNNING, json.dumps(left, indent=1, sort_keys=True))


#: The file in the submitit folder naming the jobs a detached grid left running.
LEFT_RUNNING = "left-running.json"


class _LocalJobLeft:
    """A job of submitit's local executor that an earlier process started: its controller's pid
    is its id, so it runs while that pid lives (the job object of another process cannot poll it)."""

    def __init__(self, job: Any):
        self.job, self.paths, self.job_id = job, job.paths, job.job_id

    def done(self) -> bool:
        return self.paths.result_pickle.exists() or not pid_alive(int(self.job_id))

    def result(self) -> Any:
        return self.job.result()

    def cancel(self, check: bool = False) -> None:
        with contextlib.suppress(OSError):
            os.kill(int(self.job_id), signal.SIGINT)


def _failed(job: Any) -> RunFailed | None:
    """The :class:`RunFailed` a failed job left beside its result file, if any."""
    try:
        failed = pickle.loads(_failure_file(job.paths.result_pickle).read_bytes())
    except Exception:
        return None
    return failed if isinstance(failed, RunFailed) else None


_BACKENDS = {"local": _Local, "ray": _Ray, "submitit": _Submitit}


def _connected(ex: Executor, shared: Sequence) -> Any:
    backend = _BACKENDS[ex.name](ex, shared)
    backend.start()
    return backend


# --- the grid runner -----------------------------------------------------------------------------


def run_grid(
    fn: Callable[[Any], Any],
    items: Sequence,
    executor: str | Executor | None = None,
    workers: int = 2,
    progress: bool = False,
    desc: str = "runs",
    *,
    labels: Sequence[str] | None = None,
    locks: Sequence[str | os.PathLike | None] | None = None,
    shared: Sequence[str | os.PathLike] = (),
    report: bool = True,
    **options: Any,
) -> list:
    """``[fn(item) for item in items]`` on ``executor`` (local, ray or submitit; see the module's
    docstring), in the order given. ``fn`` and the items must be picklable (``fn`` a module-level
    function), and a script calling this needs the usual ``if __name__ == "__main__":`` guard.

    ``progress``: a bar counting finished items, titled ``desc``. ``labels``: the items' names in
    messages. ``locks``: per item a run folder whose lock the task holds while it runs (None: no
    lock). ``shared``: folders a remote executor's workers must see (checked by the preflight).
    A failing item's traceback is printed (``report``) while the others finish; then a
    :class:`GridError` lists every failure. ``options``: the executor's (:data:`OPTIONS`)."""
    ex = executor if isinstance(executor, Executor) else executor_from(executor, workers, **options)
    items = list(items)
    labels = (
        [str(x) for x in labels]
        if labels is not None
        else [f"{desc}[{i}]" for i in range(len(items))]
    )
    locks = list(locks) if locks is not None else [None] * len(items)
    if not len(labels) == len(locks) == len(items):
        raise ValueError("labels and locks need one entry per item")
    if not items:
        return []
    backend = _connected(ex, shared)
    out: list = [None] * len(items)
    failures: list[Failure] = []

    with contextlib.ExitStack() as stack:
        env = tokens = expected = None
        if backend.remote:
            left = ex.options.get("detach")  # detached jobs check the tokens when they start
            tokens = stack.enter_context(_tokens(shared, keep=True) if left else _tokens(shared))
            backend.preflight(tokens)
            env, expected = _task_env(), _expected()
        tasks = [
            _Task(
                fn,
                item,
                None if lock is None else str(Path(lock).absolute()),
                env,
                tokens,
                expected,
            )  # fmt: skip
            for item, lock in zip(items, locks, strict=True)
        ]
        bar = stack.enter_context(
            tqdm(total=len(items), disable=not progress, desc=desc, unit="run")
        )
        for i, outcome in backend.run(tasks):
            if outcome[0] == "ok":
                out[i] = outcome[1]
            else:
                failure = Failure(i, labels[i], *outcome[1:])
                failures.append(failure)
                if report:
                    tqdm.write(
                        f"{desc}: {failure.label} failed on {failure.host}:\n{failure.traceback}",
                        file=sys.stderr,
                    )
            bar.update(1)
    if failures:
        failures.sort(key=lambda f: f.index)
        lines = "\n  ".join(f.line() for f in failures)
        raise GridError(
            f"{len(failures)} of {len(items)} {desc} failed (the others finished; tracebacks "
            f"above):\n  {lines}",
            failures,
            out,
        ) from failures[0].error
    return out


def run_one(
    fn: Callable[[Any], Any],
    item: Any,
    executor: str | Executor | None = None,
    desc: str = "task",
    *,
    lock: str | os.PathLike | None = None,
    shared: Sequence[str | os.PathLike] = (),
    **options: Any,
) -> Any:
    """``fn(item)`` as a grid of one task on ``executor`` (locally: in this process); a failure is
    raised as the task's own exception, the remote traceback added as a note."""
    try:
        return run_grid(
            fn, [item], executor, 1, False, desc, labels=[desc], locks=[lock], shared=shared,
            report=False, **options,
        )[0]  # fmt: skip
    except GridError as err:
        (failure,) = err.failures
        if failure.error is None:
            raise
        if failure.host != "the executor" and failure.error.__traceback__ is None:
            failure.error.add_note(f"traceback on {failure.host}:\n{failure.traceback}")
        raise failure.error from None


def grid_executor(
    executor: str | None = None, workers: int = 2, device: Any = None, **options: Any
) -> tuple[Executor, str]:
    """The :class:`Executor` (:func:`executor_from`) and device (:func:`run_device`) of a grid of
    runs. On CUDA, a local grid needs a GPU here, and a remote task asks for one (Ray hides the
    GPUs from a task that does not): ``gpus_per_task``, default 1."""
    ex = executor_from(executor, workers, **options)
    device = run_device(device)
    if device.startswith("cuda"):
        if ex.name == "local":
            if not torch.cuda.is_available():
                raise ValueError(
                    f"device {device} asked for (--device, or ${DEVICE_ENV}), but torch sees no GPU"
                )
        elif ex.options.get("gpus_per_task") is None:
            ex = dataclasses.replace(ex, options={**ex.options, "gpus_per_task": 1.0})
    return ex, device


def _train_task(args: tuple) -> str:
    train, config, root, device = args
    return str(train(config, progress=False, root=root, device=device).path)


def train_runs(
    train: Callable[..., Any],
    configs: Sequence,
    root: str | os.PathLike | None = None,
    workers: int = 2,
    progress: bool = False,
    desc: str = "runs",
    kind: str | None = None,
    executor: str | None = None,
    device: Any = None,
    **options: Any,
) -> list:
    """Train, as one grid (:func:`run_grid`), every config whose run has not finished: each task
    calls ``train(config, progress=False, root=root, device=device)`` while holding the lock of
    the config's run folder. ``kind``: the run kind (default: each config's ``kind``); ``device``:
    :func:`run_device`, every run's (:func:`on_device`). Remote workers must see ``root`` and, if
    it exists, the datasets folder. Returns every config's finished run
    (:class:`thesis_rl.runs.Run`, its config on that device) in the order given."""
    ex, device = grid_executor(executor, workers, device, **options)
    configs = [on_device(c, device) for c in configs]
    base = Path(root).absolute() if root is not None else runs_dir()
    todo: dict[Path, Any] = {}
    for c in configs:
        k = kind or c.kind
        if find_run(k, c, base) is None:
            todo.setdefault(run_path(k, c, base), c)
    shared = [base] + ([datasets_dir()] if datasets_dir().exists() else [])
    run_grid(
        _train_task, [(train, c, str(base), device) for c in todo.values()], ex,
        progress=progress, desc=desc, labels=[p.name for p in todo], locks=list(todo),
        shared=shared,
    )  # fmt: skip
    return [find_run(kind or c.kind, c, base) for c in configs]


def batch_environment(
    executor: str | None = None,
    workers: int | None = None,
    device: Any = None,
    shared: Sequence[str | os.PathLike] = (),
    **options: Any,
) -> dict[str, str]:
    """Check that ``executor`` can run the chapters' grids (its package, its cluster, the workers'
    view of ``shared``) and return the variables that make every grid of the chapters use it
    (:data:`EXECUTOR_ENV`, :data:`WORKERS_ENV`, :data:`DEVICE_ENV`, :data:`OPTION_ENV`). With
    ``ray`` and no address, a local cluster is started in this process and the chapters join it."""
    ex = executor_from(executor, workers or 2, **options)
    env = {EXECUTOR_ENV: ex.name}
    if workers is not None:
        env[WORKERS_ENV] = str(ex.workers)
    if device is not None:
        env[DEVICE_ENV] = run_device(device)
        if env[DEVICE_ENV].startswith("cuda") and ex.name == "local":
            if not torch.cuda.is_available():
                raise ValueError(f"--device {device}: torch sees no GPU on this machine")
    env.update(
        {
            OPTION_ENV[k]: _option_text(k, v)
            for k, v in ex.options.items()
            if v not in (None, {}, ())
        }
    )
    if ex.name != "local":
        backend = _connected(ex, shared)
        with _tokens(shared) as tokens:
            backend.preflight(tokens)
        if ex.name == "ray" and not ex.options.get("address"):
            env[OPTION_ENV["address"]] = backend.ray.get_runtime_context().gcs_address
    return env
