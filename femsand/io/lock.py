"""One run per output: a lock file beside the output (``PREFIX.lock``, ``CHECKPOINT.lock``)
holding the process id, the host and the process start time of the run that owns it.

A second run on the same output is refused.  A lock left by a process that is gone
(killed, crashed machine) is *stale*: on the same host femsand sees that its process
no longer exists (or that its pid now belongs to a younger process) and takes the lock
over with a warning.  A lock from another host cannot be checked and is refused with
the way out (delete the lock if that run is dead).
"""

from __future__ import annotations

import json
import os
import socket
import time
import warnings
from pathlib import Path

from femsand.errors import InputError

__all__ = ["RunLock"]


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """State letter and start time (clock ticks since boot) of process ``pid`` from
    ``/proc`` (Linux), else None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return fields[0], int(fields[19])


def _start_ticks(pid: int) -> int | None:
    """Start time of process ``pid`` in clock ticks since boot (Linux), else None."""
    stat = _proc_stat(pid)
    return None if stat is None else stat[1]


def _alive(pid: int, ticks: int | None) -> bool:
    """Whether process ``pid`` (started at ``ticks``, if known) still runs on this host:
    it exists, is not a zombie (exited, not yet reaped) and, where known, started at
    ``ticks`` (not a younger process that reuses the pid)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        pass
    stat = _proc_stat(pid)
    if stat is None:
        return True
    state, now = stat
    return state not in ("Z", "X") and (ticks is None or now == ticks)


class RunLock:
    """The lock of one output path, held for the duration of a run.

    Parameters
    ----------
    target : path-like
        The output it protects (a PVD prefix or a checkpoint file); the lock file is
        ``target + ".lock"``.
    what : str
        How messages name the output ("output", "checkpoint").

    Raises
    ------
    InputError
        From :meth:`acquire`, when a live run (or a run on another host) holds the lock.
    """

    def __init__(self, target: str | os.PathLike, what: str = "output"):
        self.path = Path(str(target) + ".lock")
        self.what = what
        self.held = False

    def _owner(self) -> dict:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}

    def acquire(self) -> None:
        """Create the lock file, or take over a stale one; refuse a live owner."""
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "start_ticks": _start_ticks(os.getpid()),
            "since": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner()
                pid, host = owner.get("pid"), owner.get("host")
                who = f"pid {pid} on {host}, since {owner.get('since', '?')}"
                if not isinstance(pid, int) or host != me["host"]:
                    raise InputError(
                        f"{self.what} {self.path.with_suffix('')} is in use by another run "
                        f"({who}; lock file {self.path}); if that run is dead, delete the "
                        "lock file"
                    ) from None
                if _alive(pid, owner.get("start_ticks")):
                    raise InputError(
                        f"{self.what} {self.path.with_suffix('')} is in use by another run "
                        f"({who}; lock file {self.path})"
                    ) from None
                warnings.warn(
                    f"taking over the stale lock {self.path} of a run that is gone ({who})",
                    RuntimeWarning,
                    stacklevel=3,
                )
                self.path.unlink(missing_ok=True)
                continue
            except OSError as exc:
                raise InputError(
                    f"cannot create the lock file {self.path}: {exc.strerror or exc}"
                ) from exc
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self.held = True
            return
        raise InputError(f"cannot take the lock {self.path}: another run keeps creating it")

    def release(self) -> None:
        """Remove the lock file if this run holds it."""
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False
