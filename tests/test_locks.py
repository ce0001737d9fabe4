"""The run lock with real processes: two race for one run folder and one trains; a holder paused
past the stale time and then continued stops before writing again, so the folder never has two
writers; the heartbeat notices a lost lock; a stale lock broken by three contenders leaves exactly
one holder at a time, and a break that comes late removes nothing of the new holder. Stale times
are shrunk to about a second; every step waits on a file, never on a guessed delay."""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import thesis_rl
from thesis_rl import locks, runs
from thesis_rl.locks import LOCK, LockLost, RunLock, RunLocked, run_lock

ROOT = Path(thesis_rl.__file__).resolve().parents[1]
#: The shrunk lock times of the tests that wait for a stale lock (seconds).
STALE, BEAT = 1.0, 0.1


def _env() -> dict:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }


@pytest.fixture
def python():
    """Start ``python -c script args...``; whatever is still running at the end is killed."""
    started = []

    def start(script: str, *args) -> subprocess.Popen:
        argv = [sys.executable, "-c", textwrap.dedent(script), *map(str, args)]
        started.append(subprocess.Popen(argv, env=_env()))
        return started[-1]

    yield start
    for proc in started:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait()


def _wait_for(path: Path, timeout: float = 60.0) -> None:
    start = time.monotonic()
    while not path.exists():
        assert time.monotonic() - start < timeout, f"{path} never appeared"
        time.sleep(0.02)


def _holder_file(folder: Path, host: str, pid: int, token: str = "old") -> Path:
    """A lock as a holder of ``host`` would have left it (its heartbeat no longer advancing)."""
    (folder / LOCK).mkdir(parents=True)
    path = folder / LOCK / token
    path.write_text(json.dumps({"host": host, "pid": pid, "token": token, "beat": 7}))
    return path


def _dead_pid() -> int:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    return dead.pid


# --- two processes, one run folder ---------------------------------------------------------------

TRAINER = """
import sys, time
from pathlib import Path
from thesis_rl import runs
from thesis_rl.locks import run_lock
root, go, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
config = {"agent": "x", "seed": 0}
while not go.exists():
    time.sleep(0.005)
with run_lock(runs.run_path("test", config, root), poll=0.02):
    if runs.find_run("test", config, root) is not None:
        out.write_text("reused")
    else:
        run = runs.get_run("test", config, root)
        run.log({"step": 1})
        run.finish({"trained_by": sys.argv[3]})
        out.write_text("trained")
"""


def test_two_processes_race_for_one_run_folder_and_exactly_one_trains(tmp_path, python):
    go = tmp_path / "go"
    procs = [python(TRAINER, tmp_path / "runs", go, tmp_path / f"out{k}") for k in (0, 1)]
    go.touch()  # both start the race at once
    assert [p.wait(60) for p in procs] == [0, 0]
    said = sorted((tmp_path / f"out{k}").read_text() for k in (0, 1))
    assert said == ["reused", "trained"]
    (run,) = (tmp_path / "runs").iterdir()
    assert runs.Run(run, {}).metrics() == [{"step": 1}]
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "metrics.jsonl", "summary.json"]


HOLDER = """
import sys, time
from pathlib import Path
from thesis_rl.locks import run_lock
folder, log, seconds = Path(sys.argv[1]), Path(sys.argv[2]), float(sys.argv[3])
with run_lock(folder, poll=0.05):
    start = time.time()
    time.sleep(seconds)
    log.open("a").write(f"{start} {time.time()}\\n")
"""


def test_a_grid_waits_for_a_run_folder_another_process_holds(tmp_path, python):
    from thesis_rl.car import variants as cv
    from thesis_rl.car.loop import run_car_grid

    (config,) = cv.Variant("smoke", (("draft", 0.2),), ("CVaR",), (0,)).configs()
    folder, log = runs.run_path(config.kind, config, tmp_path / "runs"), tmp_path / "log"
    holder = python(HOLDER, folder, log, 1.0)
    _wait_for(folder / LOCK)
    (run,) = run_car_grid([config], workers=1, root=tmp_path / "runs")
    assert holder.wait(60) == 0
    released = float(log.read_text().split()[1])
    assert (run.path / "config.json").stat().st_mtime >= released - 0.05  # trained after it
    assert run.done and not (run.path / LOCK).exists()


# --- a holder paused past the stale time ---------------------------------------------------------

WRITER = """
import sys, time
from pathlib import Path
from thesis_rl import runs
from thesis_rl.locks import LockLost, run_lock
folder, marks, me = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
stale, beat = float(sys.argv[4]), float(sys.argv[5])
log = folder / "writes.log"

def write(line):  # only while this process holds the lock: the token checked before each write
    lock.check()
    with log.open("a") as f:
        f.write(f"{me} {line}\\n")

with run_lock(folder, poll=0.02, stale_s=stale, heartbeat_s=beat) as lock:
    write("first")
    (marks / f"{me}-ready").touch()
    while not (marks / f"{me}-go").exists():  # the test pauses or lets it go here
        time.sleep(0.01)
    try:
        write("second")
    except LockLost as exc:
        (marks / f"{me}-lost").write_text(str(exc))
        try:
            runs.Run(folder, {}).save_json("late.json", {})  # a run's writes check it too
        except LockLost:
            sys.exit(3)
        sys.exit(4)
"""


def test_a_holder_paused_past_the_stale_time_stops_before_writing_again(tmp_path, python):
    folder = tmp_path / "runs" / "test-0"
    a = python(WRITER, folder, tmp_path, "A", STALE, BEAT)
    _wait_for(tmp_path / "A-ready")
    os.kill(a.pid, signal.SIGSTOP)  # holding the lock, between two writes; its heartbeat stops
    try:
        # A's pid lives: B judges it stale only once its heartbeat stood still for STALE seconds
        b = python(WRITER, folder, tmp_path, "B", STALE, BEAT)
        _wait_for(tmp_path / "B-ready")  # B broke A's lock and wrote
        (tmp_path / "A-go").touch()
    finally:
        os.kill(a.pid, signal.SIGCONT)
    assert a.wait(60) == 3  # A found the lock no longer its own, at its next write and the run's
    assert "no longer this process's" in (tmp_path / "A-lost").read_text()
    assert f"pid {b.pid}" in (tmp_path / "A-lost").read_text()
    (tmp_path / "B-go").touch()
    assert b.wait(60) == 0
    assert (folder / "writes.log").read_text().splitlines() == ["A first", "B first", "B second"]
    assert sorted(p.name for p in folder.iterdir()) == ["writes.log"]  # no lock, nothing of A's


def test_the_heartbeat_notices_a_lost_lock_and_the_run_keeps_its_checkpoint(tmp_path):
    folder = tmp_path / "run"
    with run_lock(folder, stale_s=STALE, heartbeat_s=0.02) as lock:
        run = runs.Run(folder, {})
        run.save_torch("checkpoint.pt", {"step": 1})
        before = (folder / "checkpoint.pt").read_bytes()
        start = time.monotonic()
        while lock.beats < 2:  # the heartbeat runs
            assert time.monotonic() - start < 30
            time.sleep(0.01)
        assert lock.lost is None
        os.unlink(folder / LOCK / lock.token)  # what a waiter that judged it stale does
        while lock.lost is None:  # the heartbeat, on its own, finds its file gone
            assert time.monotonic() - start < 30
            time.sleep(0.01)
        assert "no longer this process's" in lock.lost and "last checkpoint" in lock.lost
        with pytest.raises(LockLost, match="judged stale after 1 s"):
            run.save_torch("checkpoint.pt", {"step": 2})
        with pytest.raises(LockLost):
            run.log({"step": 2})
        assert (folder / "checkpoint.pt").read_bytes() == before
        assert sorted(p.name for p in folder.iterdir()) == ["checkpoint.pt", LOCK]
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoint.pt"]


# --- breaking a stale lock -----------------------------------------------------------------------

CONTENDER = """
import os, sys, time
from pathlib import Path
from thesis_rl.locks import run_lock
folder, go, me = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
log = folder.parent / "holders.log"
while not go.exists():
    time.sleep(0.005)
with run_lock(folder, poll=0.01) as lock:
    for what in ("start", "end"):
        lock.check()
        with log.open("a") as f:
            f.write(f"{what} {me}\\n")
        time.sleep(0.2) if what == "start" else None
"""


def test_a_stale_lock_broken_by_three_contenders_has_one_holder_at_a_time(tmp_path, python):
    folder, go = tmp_path / "run", tmp_path / "go"
    _holder_file(folder, socket.gethostname(), _dead_pid())  # stale at once on this host
    procs = [python(CONTENDER, folder, go, k) for k in "CDE"]
    go.touch()
    assert [p.wait(60) for p in procs] == [0, 0, 0]
    lines = (tmp_path / "holders.log").read_text().split("\n")[:-1]
    holders = [line.split()[1] for line in lines[::2]]
    assert sorted(holders) == ["C", "D", "E"]
    assert lines == [f"{what} {h}" for h in holders for what in ("start", "end")]  # one at a time
    assert list(folder.iterdir()) == []  # no lock left, and no contender's private folder


def test_a_late_break_removes_nothing_of_the_new_holder(tmp_path):
    """Two waiters judged the same holder stale; the first broke the lock and took it; the second's
    break comes late, then a third arrives: the first still holds the lock, alone."""
    folder = tmp_path / "run"
    _holder_file(folder, "another-host", 1, token="stale")
    first, second, third = (RunLock(folder) for _ in range(3))
    first._break("stale")
    assert first._take()
    second._break("stale")  # late: what it judged stale is gone
    assert not second._take() and not third._take()
    first.check()
    assert os.listdir(folder / LOCK) == [first.token]
    assert json.loads((folder / LOCK / first.token).read_bytes())["pid"] == os.getpid()


def test_stale_locks_are_taken_over_and_live_ones_from_other_hosts_are_not(tmp_path):
    _holder_file(tmp_path / "a", socket.gethostname(), _dead_pid())  # a dead process on this host
    with run_lock(tmp_path / "a", timeout=2) as lock:
        assert os.listdir(tmp_path / "a" / LOCK) == [lock.token]
    assert not (tmp_path / "a" / LOCK).exists()
    _holder_file(tmp_path / "b", "another-host", 1)  # its heartbeat may still advance there
    with pytest.raises(RunLocked, match="pid 1 on another-host"):
        with run_lock(tmp_path / "b", timeout=0.3, poll=0.05):
            pass
    with pytest.raises(RunLocked):
        with run_lock(tmp_path / "b", wait=False):
            pass
    start = time.monotonic()
    with run_lock(tmp_path / "b", poll=0.05, stale_s=STALE, heartbeat_s=BEAT):  # it did not
        assert time.monotonic() - start >= STALE  # judged on this process's own clock
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == []  # nothing left behind
    with run_lock(tmp_path / "fresh"):
        assert (tmp_path / "fresh" / LOCK).is_dir()
    assert not (tmp_path / "fresh").exists()  # the lock made the folder, and left it empty


def test_bad_lock_times_and_an_old_lock_file_fail_clearly(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="at least three heartbeats"):
        RunLock(tmp_path, stale_s=1.0, heartbeat_s=0.5)
    monkeypatch.setenv("THESIS_RL_LOCK_STALE_S", "-1")
    with pytest.raises(ValueError, match="positive seconds"):
        RunLock(tmp_path)
    monkeypatch.delenv("THESIS_RL_LOCK_STALE_S")
    (tmp_path / LOCK).write_text("{}")
    with pytest.raises(RunLocked, match="older version"):
        with run_lock(tmp_path):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == [LOCK]


def test_the_cluster_notes_name_the_file_systems_the_lock_needs():
    text = (ROOT / "docs" / "cluster.md").read_text()
    for name in ("NFS", "Lustre", "GPFS", "gcsfuse", "s3fs"):
        assert name in text and name in locks.__doc__
