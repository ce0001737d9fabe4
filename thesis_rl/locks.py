"""One trainer per run folder, also across the hosts of a cluster: the run lock.

The lock of a run folder is the directory ``<folder>/lock/`` holding one file, named by its holder's
token, in which the holder wrote its host, pid, token and a heartbeat counter.

- **Taking it.** A contender writes its file into a private directory ``<folder>/.lock-<token>/``
  and renames that directory onto ``lock``. ``rename(2)`` replaces a missing or empty directory and
  fails on one that is not empty, so of any number of contenders exactly one wins, and the lock
  appears with its holder's file already in it (never half written).
- **Holding it.** A thread of the holder opens its file by name every :data:`LOCK_HEARTBEAT_S`
  seconds (never creating it) and rewrites it in place with the counter one higher. A file that
  has gone means the lock was taken from this process (below): the lock counts as lost, and
  :meth:`RunLock.check`, which :class:`thesis_rl.runs.Run` calls before each write to a locked
  folder, raises :class:`LockLost`. A holder continued after a pause therefore stops before its next
  write, and the run keeps its last checkpoint.
- **Staleness**, judged by a waiter from what the holder wrote and the waiter's own clock only: the
  holder's file unchanged for :data:`LOCK_STALE_S` seconds of the waiter's monotonic clock (the
  holder crashed, lost its node, or was paused: SIGSTOP, a suspended Slurm job), or, on the
  waiter's host, a holder whose pid is dead (at once). No two machines' clocks are compared.
- **Breaking a stale lock** removes the stale holder's file by its own name ``lock/<token>``. No
  other holder's file has that name, so a break that comes late (another waiter broke the lock
  first and a new holder took it) removes nothing of the new holder; the emptied directory is
  free, and the rename race above picks exactly one new holder.

What it needs from the file system: an atomic ``rename`` of directories and a file's content seen
by other hosts once its writer closed it (close-to-open). Local disks, NFS (v3 and v4), Lustre and
GPFS (IBM Storage Scale) give both. Object-store mounts (gcsfuse, s3fs, goofys and the like) do not:
they emulate a rename by copy and delete and have no atomic create, so two holders are possible
there; keep run folders off them.

What it cannot do: a lock on files has no way to fence a writer, so a holder paused exactly between
its :meth:`~RunLock.check` and the write after it still lands that one write when it is continued
(the project's writes are whole-file renames, so that file is whole, not interleaved). A pid reused
on one host makes a dead holder look alive there; its lock then goes stale by the counter instead.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
import sys
import threading
import time
import uuid
from pathlib import Path

#: The lock directory inside a run folder while a process trains it (:func:`run_lock`).
LOCK = "lock"
#: Seconds between the holder's heartbeats.
LOCK_HEARTBEAT_S = 30.0
#: A holder whose file has not changed for this long (on the waiter's clock) is stale.
LOCK_STALE_S = 600.0
#: Variables that override the two times above (the tests shrink them to seconds).
HEARTBEAT_ENV, STALE_ENV = "THESIS_RL_LOCK_HEARTBEAT_S", "THESIS_RL_LOCK_STALE_S"
_PRIVATE = ".lock-"
#: The lock each locked folder of this process has, by resolved path (:func:`check_held`).
_HELD: dict[str, RunLock] = {}


class RunLocked(TimeoutError):
    """Another process holds the run folder's lock (and the caller asked not to wait, or no longer)."""


class LockLost(RuntimeError):
    """The run folder's lock was taken from this process (judged stale while it was paused or cut
    off); it stopped before writing more."""


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host exists (another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _seconds(value: float | None, env: str, default: float) -> float:
    if value is None:
        value = float(os.environ[env]) if os.environ.get(env) else default
    if not value > 0:
        raise ValueError(f"the lock's times must be positive seconds, got {value!r} ({env})")
    return float(value)


class RunLock:
    """The lock of one run folder (see the module's docstring). Use :func:`run_lock`."""

    def __init__(
        self, folder: Path, stale_s: float | None = None, heartbeat_s: float | None = None
    ):
        self.folder = Path(folder)
        self.path = self.folder / LOCK
        self.stale_s = _seconds(stale_s, STALE_ENV, LOCK_STALE_S)
        self.heartbeat_s = _seconds(heartbeat_s, HEARTBEAT_ENV, LOCK_HEARTBEAT_S)
        if self.stale_s < 3 * self.heartbeat_s:
            raise ValueError(
                f"the lock's stale time ({self.stale_s:g} s) must be at least three heartbeats "
                f"({self.heartbeat_s:g} s each), or live holders are taken for stale"
            )
        self.token = uuid.uuid4().hex
        self.me = {"host": socket.gethostname(), "pid": os.getpid(), "token": self.token}
        self.file = self.path / self.token
        self.beats = 0
        self.started = time.time()
        self.lost: str | None = None
        self._size = 0
        self._created_folder = False
        self._stop: threading.Event | None = None
        self._thread: threading.Thread | None = None

    # --- what the holder writes ----------------------------------------------------------------
    def _content(self) -> bytes:
        """The holder's file: JSON padded with spaces to one length, so a heartbeat rewrites it
        in place (the counter last: a reader that catches a rewrite sees other text, not less)."""
        info = {**self.me, "started": self.started, "mono": time.monotonic(), "beat": self.beats}
        data = json.dumps(info).encode()
        if not self._size:
            self._size = len(data) + 64
        return data.ljust(self._size)

    def _take(self) -> bool:
        """One try: the private directory with this holder's file, renamed onto ``lock``."""
        with contextlib.suppress(FileExistsError):
            self.folder.mkdir(parents=True)
            self._created_folder = True
        mine = self.folder / f"{_PRIVATE}{self.token}"
        try:
            mine.mkdir(exist_ok=True)
            (mine / self.token).write_bytes(self._content())
            os.rename(mine, self.path)
        except FileNotFoundError:  # a releasing holder just removed the empty folder: again
            return False
        except NotADirectoryError:
            shutil.rmtree(mine, ignore_errors=True)
            raise RunLocked(
                f"{self.path} is a lock file of an older version of this project: if no such "
                "process trains this run any more, delete the file"
            ) from None
        except OSError as exc:
            if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
            # held; or an NFS client resent a rename that had gone through, and the server's
            # answer to the repeat is "exists": then the holder file in the lock is this one's
            return self.file.exists()
        return True

    def _beat(self) -> None:
        """Rewrite this holder's file with the counter one higher, if it is still there."""
        self.beats += 1
        try:
            fd = os.open(self.file, os.O_RDWR)  # no O_CREAT: a taken lock is never recreated
        except FileNotFoundError:
            self._lose()
            return
        try:
            if self.token.encode() not in os.pread(fd, self._size, 0):
                self._lose()
                return
            os.pwrite(fd, self._content(), 0)
            os.fsync(fd)
        finally:
            os.close(fd)

    def _heartbeat(self, stop: threading.Event) -> None:
        while self.lost is None and not stop.wait(self.heartbeat_s):
            try:
                self._beat()
            except OSError as exc:  # the share went away (ESTALE, EIO): the lock cannot be kept
                self._lose(f"{type(exc).__name__}: {exc}")

    def _lose(self, why: str = "") -> None:
        if self.lost is None:
            now = self.holder()
            who = f"pid {now[1].get('pid')} on {now[1].get('host')}" if now and now[1] else None
            self.lost = (
                f"the lock of run folder {self.folder} is no longer this process's "
                f"({why or 'its holder file is gone'}; "
                f"{f'now held by {who}' if who else 'nobody holds it now'}): it was judged stale "
                f"after {self.stale_s:g} s without a heartbeat (the process paused, suspended or "
                "cut off from the share). This process stopped before writing more, so the run "
                "keeps its last checkpoint; run the grid again to reuse or resume it"
            )

    def check(self) -> None:
        """Raise :class:`LockLost` unless this holder's file is still in the lock (read afresh)."""
        if self.lost is None:
            try:
                if self.token.encode() not in self.file.read_bytes():
                    self._lose()
            except FileNotFoundError:
                self._lose()
        if self.lost is not None:
            raise LockLost(self.lost)

    # --- what a waiter reads -------------------------------------------------------------------
    def holder(self) -> tuple[str, dict | None, bytes] | None:
        """The current holder's file: its name, its content parsed (None if unreadable) and raw;
        None when nobody holds the lock (or its holder file just went); the name "" when the
        lock holds hidden files only (an NFS client's, while a holder that lost it closes)."""
        try:
            found = os.listdir(self.path)
        except (FileNotFoundError, NotADirectoryError):
            return None
        names = sorted(n for n in found if not n.startswith("."))
        if not names:
            return ("", None, b"") if found else None
        try:
            raw = (self.path / names[0]).read_bytes()
        except FileNotFoundError:
            return None
        try:
            info = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            info = None
        return names[0], (info if isinstance(info, dict) else None), raw

    def _dead_here(self, info: dict | None) -> bool:
        """A holder on this host whose process is gone."""
        if not info or info.get("host") != self.me["host"] or not isinstance(info.get("pid"), int):
            return False
        return not pid_alive(info["pid"])

    def _break(self, name: str) -> None:
        """Break the stale holder ``name``'s lock: remove its own file (nobody else's has its
        name, so this is harmless when another waiter broke it first and a new holder came)."""
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path / name)

    def acquire(self, wait: bool = True, timeout: float | None = None, poll: float = 0.5) -> None:
        """Take the lock, waiting (``poll`` seconds between looks) while a live process holds it
        and breaking it once stale; :class:`RunLocked` if ``wait`` is False or ``timeout`` seconds
        pass."""
        start, told = time.monotonic(), False
        seen, since = None, start  # the holder file as last read, and since when it is unchanged
        try:
            while not self._take():
                now = time.monotonic()
                current = self.holder()
                if current is None:
                    continue  # free, or released between our two looks: try again
                name, info, raw = current
                if (name, raw) != seen:
                    seen, since = (name, raw), now
                if name and (self._dead_here(info) or now - since >= self.stale_s):
                    self._break(name)
                    continue
                if not name and now - since >= self.stale_s:
                    raise RunLocked(
                        f"{self.path} holds no holder file but is not empty (files left by a "
                        "crashed NFS client): if no process trains this run, delete the folder"
                    )
                who = f"pid {info.get('pid')} on {info.get('host')}" if info else "a process"
                if not wait or (timeout is not None and now - start > timeout):
                    raise RunLocked(
                        f"{self.folder.name} is being trained by {who} (lock {self.path}); it "
                        f"counts as stale after {self.stale_s:g} s without a heartbeat, or at "
                        "once on its own host if its process is gone"
                    )
                if not told:
                    print(f"waiting for {self.folder.name}: {who} trains it", file=sys.stderr)
                    told = True
                time.sleep(poll)
        finally:
            shutil.rmtree(self.folder / f"{_PRIVATE}{self.token}", ignore_errors=True)
        _HELD[_key(self.folder)] = self
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._heartbeat, args=(self._stop,), daemon=True)
        self._thread.start()

    def release(self) -> None:
        """Stop the heartbeat and drop the lock if it is still ours; remove the folder if the lock
        made it and it is empty."""
        if self._stop is not None:
            self._stop.set()
            self._thread.join()
        _HELD.pop(_key(self.folder), None)
        with contextlib.suppress(FileNotFoundError):
            self.file.unlink()  # our own name: never another holder's file
        with contextlib.suppress(OSError):
            self.path.rmdir()  # only if empty (a new holder's is not)
        if self._created_folder:
            with contextlib.suppress(OSError):
                self.folder.rmdir()  # only if empty


def _key(folder: Path) -> str:
    return str(Path(folder).resolve())


def check_held(folder: str | os.PathLike) -> None:
    """Raise :class:`LockLost` if this process took the lock of ``folder`` and lost it since;
    nothing if it holds the lock or never took it."""
    lock = _HELD.get(_key(Path(folder)))
    if lock is not None:
        lock.check()


@contextlib.contextmanager
def run_lock(
    folder: str | os.PathLike,
    wait: bool = True,
    timeout: float | None = None,
    poll: float = 0.5,
    *,
    stale_s: float | None = None,
    heartbeat_s: float | None = None,
):
    """Hold the lock of run folder ``folder`` inside the block, so that two grids never train one
    config at once (the second waits, then finds the run finished). ``wait=False`` or ``timeout``
    (seconds): raise :class:`RunLocked` instead of waiting. ``stale_s``, ``heartbeat_s``: the
    lock's times (default :data:`LOCK_STALE_S`, :data:`LOCK_HEARTBEAT_S`, or their variables).
    Yields the :class:`RunLock`; see the module's docstring for how it works and where."""
    lock = RunLock(Path(folder), stale_s, heartbeat_s)
    lock.acquire(wait, timeout, poll)
    try:
        yield lock
    finally:
        lock.release()
