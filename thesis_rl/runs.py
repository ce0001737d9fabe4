"""Run folders keyed by a hash of the run's config: config, metrics table, artefacts, a done marker.

``runs/<kind>-<hash>/`` holds ``config.json``, ``metrics.jsonl`` (one row per evaluation),
artefacts such as checkpoints, and ``summary.json`` once the run has finished. A run is a pure function
of its config (seed included), so a finished run with the same config is reused instead of retrained.
Every file is written atomically (temporary file, then rename). While a grid's task trains a run, the
folder also holds ``lock`` (:func:`run_lock`), so that two grids never train one config at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from ._io import atomic_write, atomic_write_json, atomic_write_text
from .paths import runs_dir


def _to_jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {k: _to_jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, Mapping):
        return {str(k): _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy / torch scalars
        return obj.item()
    if isinstance(obj, float | int | str | bool) or obj is None:
        return obj
    raise TypeError(f"config value {obj!r} of type {type(obj).__name__} is not JSON-serialisable")


def canonical_config(config: Any) -> dict:
    """The config (a dataclass or mapping) as plain JSON data."""
    data = _to_jsonable(config)
    if not isinstance(data, dict):
        raise TypeError(
            f"a run config must be a dataclass or a mapping, got {type(config).__name__}"
        )
    return data


#: Rules that map a config's canonical data to the layout its run hash was first defined on. When a
#: field moves (say from the run's config into the agent's), its module registers a rule that puts
#: it back for hashing, so finished runs keep their folders and results files keep naming them.
_HASH_LAYOUTS: list[Callable[[dict], dict]] = []


def register_hash_layout(rule: Callable[[dict], dict]) -> Callable[[dict], dict]:
    """Register ``rule``: it receives every (nested) mapping of a config's canonical data, inner
    ones first, and returns it unchanged unless it recognises it. Usable as a decorator."""
    if rule not in _HASH_LAYOUTS:
        _HASH_LAYOUTS.append(rule)
    return rule


def hash_layout(data: Any) -> Any:
    """``data`` (canonical config data) in the layout the run hashes are defined on."""
    if isinstance(data, dict):
        out = {k: hash_layout(v) for k, v in data.items()}
        for rule in _HASH_LAYOUTS:
            out = rule(out)
        return out
    if isinstance(data, list):
        return [hash_layout(v) for v in data]
    return data


def config_hash(config: Any, length: int = 12) -> str:
    """A stable hex digest of the config: key order and tuple-vs-list do not matter, and fields
    that moved since hashing began count where they were (:func:`register_hash_layout`)."""
    data = hash_layout(canonical_config(config))
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


class NonFiniteLossError(FloatingPointError):
    """A training loss became NaN or infinite; the run stopped and kept its last good checkpoint."""


class TrainingInterrupted(RuntimeError):
    """Raised by a training loop called with ``interrupt_after=n``: a stand-in for a killed process in tests."""


class Run:
    """One run folder. Create it with :func:`get_run`."""

    def __init__(self, path: Path, config: dict):
        self.path = path
        self.config = config

    def __repr__(self) -> str:
        return f"Run({self.path})"

    @property
    def done(self) -> bool:
        """True once :meth:`finish` has written ``summary.json``."""
        return (self.path / "summary.json").exists()

    def file(self, name: str) -> Path:
        """Path of an artefact inside the run folder."""
        return self.path / name

    # --- metrics -------------------------------------------------------------------------------
    def metrics(self) -> list[dict]:
        """All metric rows logged so far (empty if none)."""
        f = self.path / "metrics.jsonl"
        if not f.exists():
            return []
        return [json.loads(line) for line in f.read_text().splitlines() if line.strip()]

    def write_metrics(self, rows: list[dict]) -> None:
        """Replace the metrics table with ``rows`` (atomic)."""
        text = "".join(json.dumps(_to_jsonable(r), sort_keys=True) + "\n" for r in rows)
        atomic_write_text(self.path / "metrics.jsonl", text)

    def log(self, row: Mapping[str, Any]) -> None:
        """Append one metrics row (rewrites the table atomically; tables are small)."""
        self.write_metrics([*self.metrics(), dict(row)])

    # --- artefacts -----------------------------------------------------------------------------
    def save_json(self, name: str, obj: Any) -> Path:
        """Write a JSON artefact atomically."""
        return atomic_write_json(self.path / name, _to_jsonable(obj))

    def load_json(self, name: str) -> Any:
        """Read a JSON artefact."""
        return json.loads((self.path / name).read_text())

    def save_torch(self, name: str, obj: Any) -> Path:
        """``torch.save`` an artefact atomically (a checkpoint is never half-written)."""
        return atomic_write(self.path / name, lambda tmp: torch.save(obj, tmp))

    def load_torch(self, name: str, map_location: Any = "cpu") -> Any:
        """``torch.load`` an artefact written by :meth:`save_torch`."""
        return torch.load(self.path / name, map_location=map_location, weights_only=False)

    def finish(self, summary: Mapping[str, Any]) -> None:
        """Mark the run finished with its summary; a later :func:`find_run` will reuse it."""
        self.save_json("summary.json", dict(summary))

    def summary(self) -> dict:
        """The summary written by :meth:`finish`."""
        if not self.done:
            raise FileNotFoundError(f"run {self.path} has not finished (no summary.json)")
        return self.load_json("summary.json")


# --- one trainer per run folder ------------------------------------------------------------------

#: The lock file inside a run folder while a process trains it (:func:`run_lock`).
LOCK = "lock"
#: Seconds between the holder's refreshes of its lock file's modification time.
LOCK_HEARTBEAT_S = 30.0
#: A lock file not refreshed for this long is stale whoever holds it (a crashed host cannot say).
LOCK_STALE_S = 600.0


class RunLocked(TimeoutError):
    """Another process holds the run folder's lock (and the caller asked not to wait, or no longer)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


class _RunLock:
    """A lock file created with ``O_CREAT | O_EXCL`` (atomic on local disks and on NFS) that names
    its holder (host, pid, token); a thread refreshes its modification time while it is held."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.path = self.folder / LOCK
        self.me = {"host": socket.gethostname(), "pid": os.getpid(), "token": uuid.uuid4().hex}
        self._created_folder = False
        self._stop = None

    def holder(self) -> tuple[dict | None, float | None]:
        """The lock file's content (None while it is being written) and its modification time
        (None once the file is gone)."""
        try:
            text, mtime = self.path.read_text(), self.path.stat().st_mtime
        except FileNotFoundError:
            return None, None
        try:
            info = json.loads(text)
        except json.JSONDecodeError:
            info = None
        return (info if isinstance(info, dict) else None), mtime

    def stale(self, info: dict | None, mtime: float) -> bool:
        """A lock not refreshed for :data:`LOCK_STALE_S`, or one of a dead process on this host."""
        if time.time() - mtime > LOCK_STALE_S:
            return True
        if not info or info.get("host") != self.me["host"] or not isinstance(info.get("pid"), int):
            return False
        return not _pid_alive(info["pid"])

    def _try_create(self) -> bool:
        if not self.folder.exists():
            self.folder.mkdir(parents=True, exist_ok=True)
            self._created_folder = True
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        except FileNotFoundError:  # a releasing holder just removed the empty folder: again
            return False
        with os.fdopen(fd, "w") as f:
            json.dump({**self.me, "since": time.time()}, f)
        return True

    def _break(self, info: dict | None) -> None:
        """Remove the stale lock ``info``: rename it aside (atomic, so one process wins), then
        check that what moved is the stale lock and not a new one taken meanwhile (put back)."""
        aside = self.path.with_name(f"{LOCK}.stale-{self.me['token']}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return
        try:
            moved = json.loads(aside.read_text())
        except (json.JSONDecodeError, OSError):
            moved = None
        if moved is not None and (info is None or moved.get("token") != info.get("token")):
            with contextlib.suppress(FileExistsError):
                os.link(aside, self.path)  # a live lock: restore it
        aside.unlink(missing_ok=True)

    def acquire(self, wait: bool = True, timeout: float | None = None, poll: float = 0.5) -> None:
        """Take the lock, waiting (``poll`` seconds between looks) while a live process holds it;
        :class:`RunLocked` if ``wait`` is False or ``timeout`` seconds pass."""
        start, told = time.monotonic(), False
        while not self._try_create():
            info, mtime = self.holder()
            if mtime is None:
                continue  # released between our two looks
            if self.stale(info, mtime):
                self._break(info)
                continue
            who = "a process" if info is None else f"pid {info.get('pid')} on {info.get('host')}"
            if not wait or (timeout is not None and time.monotonic() - start > timeout):
                raise RunLocked(
                    f"{self.folder.name} is being trained by {who} (lock file {self.path}); "
                    f"if that process is gone, delete the lock file (it counts as stale after "
                    f"{LOCK_STALE_S:.0f} s without a refresh)"
                )
            if not told:
                print(f"waiting for {self.folder.name}: {who} trains it", file=sys.stderr)
                told = True
            time.sleep(poll)
        self._stop = threading.Event()
        threading.Thread(target=self._heartbeat, args=(self._stop,), daemon=True).start()

    def _heartbeat(self, stop) -> None:
        while not stop.wait(LOCK_HEARTBEAT_S):
            try:
                os.utime(self.path)
            except FileNotFoundError:
                return

    def release(self) -> None:
        """Drop the lock if it is still ours, and the folder if the lock made it and it is empty."""
        if self._stop is not None:
            self._stop.set()
        info, _ = self.holder()
        if info is not None and info.get("token") == self.me["token"]:
            self.path.unlink(missing_ok=True)
        if self._created_folder:
            with contextlib.suppress(OSError):
                self.folder.rmdir()  # only if empty


@contextlib.contextmanager
def run_lock(
    folder: str | os.PathLike, wait: bool = True, timeout: float | None = None, poll: float = 0.5
):
    """Hold the lock of run folder ``folder`` inside the block, so that two grids never train one
    config at once (the second waits, then finds the run finished). The lock is the file ``lock``
    in the folder, created atomically and naming its host and pid. A lock left by a dead process
    on this host is taken over at once; one from another host only once its holder has stopped
    refreshing it for :data:`LOCK_STALE_S` seconds (a host cannot see another's processes).
    ``wait=False`` or ``timeout`` (seconds): raise :class:`RunLocked` instead of waiting."""
    lock = _RunLock(Path(folder))
    lock.acquire(wait, timeout, poll)
    try:
        yield lock
    finally:
        lock.release()


def run_path(kind: str, config: Any, root: str | os.PathLike | None = None) -> Path:
    """Where the run of ``kind`` with ``config`` lives."""
    if not kind or "/" in kind or kind.startswith("."):
        raise ValueError(f"run kind must be a plain name like 'car-ddacvar', got {kind!r}")
    return Path(root or runs_dir()) / f"{kind}-{config_hash(config)}"


def get_run(kind: str, config: Any, root: str | os.PathLike | None = None) -> Run:
    """The run folder for ``config``, created (with ``config.json``) if new."""
    data = canonical_config(config)
    path = run_path(kind, data, root)
    cfg_file = path / "config.json"
    if cfg_file.exists():
        stored = json.loads(cfg_file.read_text())
        if hash_layout(stored) != hash_layout(data):
            raise RuntimeError(
                f"run folder {path} holds a different config (hash collision or edited file); "
                "delete the folder to start afresh"
            )
    else:
        path.mkdir(parents=True, exist_ok=True)
        atomic_write_json(cfg_file, data)
    return Run(path, data)


def find_run(kind: str, config: Any, root: str | os.PathLike | None = None) -> Run | None:
    """The finished run for ``config``, or ``None`` if it has not been run to the end."""
    path = run_path(kind, config, root)
    if (path / "summary.json").exists():
        return Run(path, canonical_config(config))
    return None
