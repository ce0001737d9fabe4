"""The local executor: spawned worker processes, one task each at a time; a worker that dies fails
only its own task (:mod:`thesis_rl.executors`)."""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import socket
import traceback
from collections.abc import Iterator, Sequence
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from .settings import Executor
from .tasks import _attempt, _Task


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
