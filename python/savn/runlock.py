"""Ownership of a run directory: one writer at a time.

A run (`savn train`, `savn train --resume`) holds an exclusive `fcntl.flock` on `RUN/.lock` for
its whole life; the file names the owner (pid, host, start time, command). The kernel releases
the lock when the process exits, however it exits (a crash or SIGKILL included), so a lock is
never left held by a dead process; a lock file still naming an owner when it is taken (its
owner died without releasing it) is a stale lock, reported with the owner it names.

A second writer is refused with `RunLockError` naming the owner. Within one process the lock is
shared: trainers built one after another on one run directory (tests, notebooks) take it again
without refusing themselves; it is released when the last of them lets it go.

The lock file is never deleted (deleting it would let two processes lock two different files
of one name); an empty file means free.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import threading
import time
from pathlib import Path

from savn import SavnError

LOCK_NAME = ".lock"


class RunLockError(SavnError):
    """The run directory is owned by another process."""


_held: dict[str, list] = {}  # realpath of the lock file -> [fd, holders]
_mutex = threading.Lock()


def _describe(text: str) -> str:
    try:
        o = json.loads(text)
        return (
            f"pid {o.get('pid')} on host {o.get('host')} since {o.get('started')} "
            f"(`{o.get('command')}`)"
        )
    except (json.JSONDecodeError, AttributeError):
        return f"an unreadable owner record {text[:200]!r}"


def _alive(owner: dict) -> bool | None:
    """Whether the pid an owner record names runs (None: another host, cannot tell)."""
    if owner.get("host") != socket.gethostname() or not isinstance(owner.get("pid"), int):
        return None
    try:
        os.kill(owner["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RunLock:
    """A held lock on a run directory; `release()` (or the process's exit) lets it go."""

    def __init__(self, key: str, path: Path, stale: str | None):
        self._key = key
        self.path = path
        self.stale = stale  # a note on the stale lock taken over, if there was one
        self._released = False

    def release(self) -> None:
        with _mutex:
            if self._released:
                return
            self._released = True
            entry = _held.get(self._key)
            if entry is None:
                return
            entry[1] -= 1
            if entry[1] > 0:
                return
            del _held[self._key]
            fd = entry[0]
            try:
                os.ftruncate(fd, 0)  # free: no owner named
            except OSError:
                pass
            os.close(fd)  # closing the last descriptor releases the flock

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def acquire(run_dir, command: str | None = None) -> RunLock:
    """Takes the run directory's lock (creating the folder), or raises RunLockError naming its
    owner. A stale lock (named in the file, but no process holds it) is taken over and
    described in the returned lock's `stale`."""
    run_dir = Path(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise RunLockError(f"run directory {run_dir}: exists and is not a folder") from None
    path = run_dir / LOCK_NAME
    key = os.path.realpath(path)
    with _mutex:
        if key in _held:
            _held[key][1] += 1
            return RunLock(key, path, None)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            owner = _read(fd)
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunLockError(f"run directory {run_dir}: cannot lock {path}: {e}") from None
            raise RunLockError(
                f"run directory {run_dir}: in use by {_describe(owner)} (it holds {path}); "
                "wait for that run to end or stop it, or choose another --run-dir"
            ) from None
        stale = None
        old = _read(fd)
        if old.strip():
            try:
                rec = json.loads(old)
            except json.JSONDecodeError:
                rec = {}
            alive = _alive(rec) if isinstance(rec, dict) else None
            state = {
                False: "which has exited",
                True: "a pid that runs but no longer holds the lock (reused)",
                None: "which no longer holds it",
            }[alive]
            stale = (
                f"run directory {run_dir}: a stale lock of {_describe(old)} was left by a "
                f"process that ended without releasing it ({state}); taking it over"
            )
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "command": command or " ".join(["savn", *sys.argv[1:]])[:500],
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
        os.fsync(fd)
        _held[key] = [fd, 1]
        return RunLock(key, path, stale)


def _read(fd: int) -> str:
    try:
        return os.pread(fd, 4096, 0).decode("utf-8", "replace")
    except OSError:
        return ""


def owner(run_dir) -> dict | None:
    """The owner record of a run directory's lock while it is held, else None."""
    path = Path(run_dir) / LOCK_NAME
    if not path.is_file():
        return None
    fd = os.open(path, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            try:
                return json.loads(_read(fd))
            except json.JSONDecodeError:
                return {}
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)
