"""One writer per shot: an advisory lock file ``.NAME.lock`` next to the shot
folder ``NAME``, held with ``fcntl.flock`` for the whole run.

The kernel releases a ``flock`` when its holder dies (even by SIGKILL), so a
dead writer never leaves a stale lock (its file may stay; the next writer
takes it). The holder removes the file before it lets go, and a writer that
got the lock of a file removed meanwhile opens the new one and locks again,
so two writers never hold two different files. The file holds the holder's
PID, only for the waiting message.
"""

from __future__ import annotations

import errno
import fcntl
import os
import time
from pathlib import Path
from typing import Callable

from depthlight_usd.core import interrupts
from depthlight_usd.errors import OutputPathError


#: how often a waiting writer tries the lock again (seconds)
WAIT_POLL_S = 0.2


def lock_path(out: Path) -> Path:
    """``OUT``'s lock file: ``.OUT.lock`` in OUT's parent."""
    return out.with_name(f".{out.name}.lock")


class ShotLock:
    """``with ShotLock(out, wait=True, log=print): ...`` holds the lock of
    ``out``; a second writer waits (saying so once through ``log``) or, with
    ``wait=False``, fails at once with :class:`OutputPathError`.

    Parameters
    ----------
    out : Path
        The shot folder (absolute); its parent must exist.
    wait : bool
        Wait for the holder to finish (True) or fail fast (False, ``--no-wait``).
    log : callable of one str
        Where the "waiting for ..." line goes.
    """

    def __init__(self, out: Path, *, wait: bool = True, log: Callable = print):
        self.out, self.wait, self.log = out, wait, log
        self.fd: int | None = None

    def __enter__(self) -> ShotLock:
        try:
            return self._acquire()
        except BaseException:  # an interrupt or a failing log callable while waiting: the descriptor goes too
            self._close()
            raise

    def _acquire(self) -> ShotLock:
        path, said = lock_path(self.out), False
        while True:
            self.fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
            while not self._try_lock():
                holder = self._holder()
                if not self.wait:
                    self._close()
                    raise OutputPathError(f"{self.out} is being written by another depthlight{holder}; run again "
                                          f"when it is done (without --no-wait this waits for it)") from None
                if not said:
                    self.log(f"waiting for another depthlight{holder} writing {self.out} to finish "
                             f"(--no-wait fails instead)")
                    said = True
                # polled, not a blocking flock: a blocking flock is restarted after a signal where a library
                # (Mitsuba) set SA_RESTART, so a host's Ctrl-C would wait for the other writer to finish
                time.sleep(WAIT_POLL_S)
            if self._still_at(path):
                break
            self._close()  # the holder removed this file as it let go: lock the one at the path now
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)
        interrupts.held_lock(path, True)
        return self

    def _try_lock(self) -> bool:
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            return False
        return True

    def _still_at(self, path: Path) -> bool:
        try:
            now = os.stat(path)
        except FileNotFoundError:
            return False
        held = os.fstat(self.fd)
        return (now.st_dev, now.st_ino) == (held.st_dev, held.st_ino)

    def _holder(self) -> str:
        try:
            pid = os.pread(self.fd, 32, 0).decode().strip()
        except OSError:
            return ""
        if pid == str(os.getpid()):
            return " (another call in this process)"
        return f" (pid {pid})" if pid.isdigit() else ""

    def _close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the last descriptor releases the flock
            self.fd = None

    def __exit__(self, *exc) -> None:
        interrupts.held_lock(lock_path(self.out), False)
        try:
            os.unlink(lock_path(self.out))  # still held: no one else has this file locked
        except OSError:
            pass  # already gone, or a read-only folder: the next writer takes the file as it is
        self._close()
