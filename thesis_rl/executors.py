"""Where a grid's tasks run: local processes, a Ray cluster, or Slurm jobs through submitit.

Every grid of the chapters (the Car runs, the VAEs, the offline runs, and the dataset stage before
them) goes through :func:`run_grid`, so the same call trains on one machine or on a cluster:

- ``local`` (the default): ``workers`` processes started with "spawn", or this process with
  ``workers=1`` (or a single task); a worker killed mid-task (the OOM killer's SIGKILL) fails only
  that task, and a fresh worker takes the next;
- ``ray``: tasks on a Ray cluster, a local one started here (``ray.init(num_cpus=workers)``) or an
  existing one joined at ``address``;
- ``submitit``: one job per task, on Slurm (``partition``, ``time_limit`` in minutes) or, with
  ``cluster="local"``, as processes of this machine (what the tests use).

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
import math
import multiprocessing
import os
import pickle
import shutil
import signal
import socket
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
from .locks import run_lock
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
}
#: The options each executor takes.
OPTIONS = {
    "local": (),
    "ray": ("address", "gpus_per_task"),
    "submitit": ("cluster", "partition", "time_limit", "gpus_per_task", "folder"),
}
#: Variables a remote task receives from this process when they are set here (the paths resolved).
PASSED_ENV = ("THESIS_RL_DEVICE", "HF_HUB_OFFLINE")
#: A Slurm job's time limit when none is given, in minutes.
DEFAULT_TIME_LIMIT = 24 * 60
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
    if "time_limit" in opts:
        limit = DEFAULT_TIME_LIMIT if opts["time_limit"] is None else opts["time_limit"]
        opts["time_limit"] = _number(limit, "the time limit (minutes)", int, 1)
    if opts.get("gpus_per_task") is not None:
        opts["gpus_per_task"] = _number(opts["gpus_per_task"], "gpus_per_task", float, 0)
    if "cluster" in opts:
        opts["cluster"] = opts["cluster"] or "slurm"
        if opts["cluster"] not in ("slurm", "local"):
            raise ValueError(f"submitit's cluster must be slurm or local, got {opts['cluster']!r}")
    return Executor(name, workers, opts)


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


def _run_task(task: _Task, portable: bool = True) -> tuple:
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
def _tokens(paths: Sequence[str | os.PathLike]) -> Iterator[dict[str, str]]:
    """A token file in each shared folder for the block's duration: {folder: token}."""
    token, written = uuid.uuid4().hex, {}
    try:
        for p in dict.fromkeys(str(Path(p).absolute()) for p in paths):
            Path(p).mkdir(parents=True, exist_ok=True)
            atomic_write_text(Path(p) / f"{_TOKEN}{token}", token)
            written[p] = token
        yield written
    finally:
        for p in written:
            (Path(p) / f"{_TOKEN}{token}").unlink(missing_ok=True)


def _task_env() -> dict[str, str]:
    """The environment remote tasks run with: this process's run and dataset folders, resolved."""
    env = {"THESIS_RL_RUNS": str(runs_dir()), "THESIS_RL_DATASETS": str(datasets_dir())}
    if os.environ.get("MINARI_DATASETS_PATH"):
        env["MINARI_DATASETS_PATH"] = str(Path(os.environ["MINARI_DATASETS_PATH"]).absolute())
    env.update({k: os.environ[k] for k in PASSED_ENV if os.environ.get(k)})
    return env


def _outcome(get: Callable[[], tuple]) -> tuple:
    """A task's outcome; an executor's own failure (a lost worker, a killed job) as an error."""
    try:
        return get()
    except Exception as exc:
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
        outcome = _run_task(task)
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
                yield i, _run_task(task, portable=False)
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
    """Tasks on a Ray cluster, at most ``workers`` in flight, one CPU each."""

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
        remote = ray.remote(_run_task).options(num_cpus=1, num_gpus=gpus, max_retries=0)
        queue, pending = list(enumerate(tasks))[::-1], {}
        try:
            while queue or pending:
                while queue and len(pending) < self.ex.workers:
                    i, task = queue.pop()
                    pending[remote.remote(task)] = i
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    yield pending.pop(ref), _outcome(lambda ref=ref: ray.get(ref))
        finally:
            for ref in pending:
                ray.cancel(ref)


class _Submitit:
    """One job per task through submitit, at most ``workers`` queued or running."""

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
        if o["cluster"] == "slurm" and shutil.which("sbatch") is None:
            raise ExecutorError(
                "the submitit executor submits Slurm jobs, but there is no `sbatch` here: run "
                "from a Slurm login node, or set THESIS_RL_SUBMITIT_CLUSTER=local to run the jobs "
                "as processes of this machine"
            )
        self.executor = submitit.AutoExecutor(folder=str(self.folder / "%j"), cluster=o["cluster"])
        params: dict[str, Any] = {"name": "thesis-rl", "timeout_min": o["time_limit"]}
        params["cpus_per_task"] = 1
        if o.get("gpus_per_task"):
            params["gpus_per_node"] = math.ceil(o["gpus_per_task"])
        if o.get("partition"):
            params["slurm_partition"] = o["partition"]
        self.executor.update_parameters(**params)
        self.poll = 0.2 if o["cluster"] == "local" else 5.0

    def preflight(self, tokens: dict) -> None:
        if self.ex.options["cluster"] == "local":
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
        queue, pending = list(enumerate(tasks))[::-1], {}
        try:
            while queue or pending:
                while queue and len(pending) < self.ex.workers:
                    i, task = queue.pop()
                    pending[self.executor.submit(_run_task, task)] = i
                done = [job for job in pending if job.done()]
                if not done:
                    time.sleep(self.poll)
                for job in done:
                    yield pending.pop(job), _outcome(job.result)
        finally:
            for job in pending:
                with contextlib.suppress(Exception):
                    job.cancel(check=False)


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
            tokens = stack.enter_context(_tokens(shared))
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
    env.update({OPTION_ENV[k]: str(v) for k, v in ex.options.items() if v is not None})
    if ex.name != "local":
        backend = _connected(ex, shared)
        with _tokens(shared) as tokens:
            backend.preflight(tokens)
        if ex.name == "ray" and not ex.options.get("address"):
            env[OPTION_ENV["address"]] = backend.ray.get_runtime_context().gcs_address
    return env
