"""Interrupts (SIGINT, SIGTERM, SIGHUP) as one line and a clean rollback, in
every phase, including inside Mitsuba, ONNX Runtime or OpenImageIO.

:func:`install` (called by the ``depthlight`` command, never by the
library) blocks the three signals in the main thread, so every thread
started after it (Mitsuba's, ONNX Runtime's, OpenImageIO's) inherits the
block, and a C signal handler of a library never runs on them (Mitsuba
installs one for SIGINT during a render that logs, i.e. allocates: run on
the main thread inside ``realloc`` it deadlocked 1 time in 9). A watcher
thread, the one thread that takes them, gets each signal through Python's
async-signal-safe handler writing its number to a wakeup pipe (threads
that existed before :func:`install`, e.g. OpenBLAS's, may take a signal
too; they write the same pipe). Outside a critical section the watcher
kills the process groups of running commands, removes the work folder of
the transaction in progress, prints one line and ends the process with
``os._exit`` (no interpreter shutdown, no C++ destructor that could wait on
a lock). A signal inside a critical section (the commit) waits for its end
and the line says whether the shot was written.

Exit status: 128 + the signal number (130 for SIGINT, 143 for SIGTERM), as
shells report a command killed by that signal.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class _State:
    """What the watcher must undo: the work folder and its shot, running
    command groups, scratch folders outside the work, whether a commit is
    in progress."""

    def __init__(self):
        self.lock = threading.Lock()
        self.installed = False
        self.work: Path | None = None
        self.out: Path | None = None
        self.committed = False
        self.groups: set = set()
        self.scratch: set = set()
        self.locks: set = set()
        self.critical = 0
        self.pending: int | None = None
        self.stderr_fd = 2  # a copy of the process's stderr, made at install: fd 2 may point elsewhere a moment


_STATE = _State()


def installed() -> bool:
    """True in the ``depthlight`` process after :func:`install`."""
    return _STATE.installed


def install() -> None:
    """Route :data:`SIGNALS` to the watcher thread (module docstring). Call
    once, from the main thread, before the work starts."""
    if _STATE.installed:
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    for signum in SIGNALS:
        if signal.getsignal(signum) != signal.SIG_IGN:  # one ignored from the start (nohup, a script's `cmd &`) stays so
            signal.signal(signum, _noted)
    signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    _STATE.stderr_fd = os.dup(2)
    _STATE.installed = True
    threading.Thread(target=_watch, args=(read_fd,), name="depthlight-signals", daemon=True).start()


def _noted(signum, frame) -> None:
    """The Python-level handler, run by the main thread whenever it gets to
    it: nothing to do, the watcher acts on the wakeup pipe."""


def _watch(read_fd: int) -> None:
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)  # this thread takes them
    while True:
        signum = os.read(read_fd, 1)[0]
        with _STATE.lock:
            if _STATE.critical:
                _STATE.pending = signum
                continue
            _finish(signum, written=False)


def _write_line(text: str) -> None:
    """One line on stderr without Python's buffered streams (whose lock the
    interrupted thread may hold)."""
    if sys.stdout is not None and sys.stdout.isatty():
        os.write(1, b"\n")  # end a live progress bar's line first
    os.write(_STATE.stderr_fd, f"depthlight: {text}\n".encode(errors="replace"))


def _finish(signum: int, written: bool) -> None:
    """Kill the command groups, remove the folder registered (the work, or
    after a commit the shot it replaced), say what state the shot is in,
    end the process."""
    name = signal.Signals(signum).name
    kill_groups()
    for folder in list(_STATE.scratch):  # os._exit runs no context manager's cleanup
        shutil.rmtree(folder, ignore_errors=True)
    for lock in list(_STATE.locks):  # still held (the flock goes with the process): as ShotLock's exit removes it
        try:
            os.unlink(lock)
        except OSError:
            pass
    if _STATE.work is not None:
        shutil.rmtree(_STATE.work, ignore_errors=True)
    if written or _STATE.committed:
        _write_line(f"interrupted ({name}) after the commit: {_STATE.out} holds the new, complete shot")
    elif _STATE.work is not None:
        _write_line(f"interrupted ({name}); nothing was written, {_STATE.out} is as it was")
    else:
        _write_line(f"interrupted ({name}); no shot was being written")
    os._exit(128 + signum)


def set_work(work: Path | None, out: Path | None = None, committed: bool = False) -> None:
    """The folder an interrupt removes (the work folder; after a commit the
    shot it replaced; None: none), the shot it is for, and whether that shot
    was just committed (what the line says)."""
    with _STATE.lock:
        _STATE.work, _STATE.out, _STATE.committed = work, out, committed


@contextmanager
def critical():
    """A block a signal does not cut (the commit): a signal that arrives
    inside ends the process right after it, saying whether the shot was
    written (the block ended without an exception) or not."""
    with _STATE.lock:
        _STATE.critical += 1
    done = False
    try:
        yield
        done = True
    finally:
        with _STATE.lock:
            _STATE.critical -= 1
            if not _STATE.critical and _STATE.pending is not None:
                _finish(_STATE.pending, written=done)


def register_group(pgid: int) -> None:
    """A command's process group, killed on an interrupt (:func:`kill_groups`)."""
    with _STATE.lock:
        _STATE.groups.add(pgid)


def unregister_group(pgid: int) -> None:
    with _STATE.lock:
        _STATE.groups.discard(pgid)


@contextmanager
def temporary_folder(prefix: str = "depthlight-"):
    """A folder in the system's temp folder for the block (``tempfile.TemporaryDirectory``),
    removed by an interrupt too: ``os._exit`` runs no context manager's cleanup."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        folder = Path(tmp)
        with _STATE.lock:
            _STATE.scratch.add(folder)
        try:
            yield folder
        finally:
            with _STATE.lock:
                _STATE.scratch.discard(folder)


def held_lock(path: Path | None, held: bool) -> None:
    """A writer's lock file this process holds (``held``) or let go: an
    interrupt removes the held ones, as their holder would."""
    with _STATE.lock:
        (_STATE.locks.add if held else _STATE.locks.discard)(Path(path))


def kill_groups() -> None:
    """SIGKILL every registered process group (the lock is held or not needed)."""
    for pgid in list(_STATE.groups):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    _STATE.groups.clear()


def blocked() -> bool:
    """Whether this thread has the interrupt signals blocked (a child started
    from here inherits that mask, see :mod:`depthlight_usd.models.command`)."""
    return bool(set(SIGNALS) & signal.pthread_sigmask(signal.SIG_BLOCK, []))


class _SigAction:
    """``struct sigaction`` of glibc on Linux (x86-64 and AArch64 alike):
    handler, a 1024-bit mask, flags, restorer; read and written whole."""

    @staticmethod
    def struct():
        import ctypes

        class SigAction(ctypes.Structure):
            _fields_ = [("handler", ctypes.c_void_p), ("mask", ctypes.c_ulong * 16), ("flags", ctypes.c_int),
                        ("restorer", ctypes.c_void_p)]
        return SigAction


@contextmanager
def signal_actions_kept(signums=SIGNALS):
    """The process's actions for ``signums`` (handler *and* flags) as they
    were before the ``with`` block, put back after it.

    Mitsuba puts the SIGINT handler it found back with C's ``signal()``,
    which sets ``SA_RESTART``: after a render a host application's Ctrl-C
    no longer breaks a blocking system call (a ``read``, a ``flock``), and
    Python cannot run its handler until that call returns. Read and
    restored with ``sigaction(2)`` through ctypes (any thread may do it: the
    actions are the process's); where that is not available (not Linux)
    the block runs as it is."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        action = _SigAction.struct()
        saved = {}
        for signum in signums:
            old = action()
            if sys.platform.startswith("linux") and libc.sigaction(int(signum), None, ctypes.byref(old)) == 0:
                saved[signum] = old
    except (OSError, AttributeError):
        saved = {}
    try:
        yield
    finally:
        for signum, old in saved.items():
            libc.sigaction(int(signum), ctypes.byref(old), None)
