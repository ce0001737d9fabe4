"""What runs on a worker: one task with its lock and environment, the preflight that checks a
remote worker sees the shared folders and the same code, and the outcome sent back
(:mod:`thesis_rl.executors`)."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pickle
import socket
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from .._io import atomic_write_text
from ..locks import run_lock
from ..paths import datasets_dir, runs_dir
from .settings import _TOKEN, PASSED_ENV, ExecutorError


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
    package = Path(__file__).resolve().parents[1]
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
        "package": str(Path(__file__).resolve().parents[1]),
        "torch": torch.__version__,
    }


def _expected() -> dict:
    """What every worker must run: this process's code and torch."""
    return {
        "code": code_fingerprint(),
        "package": str(Path(__file__).resolve().parents[1]),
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
