"""Native libraries' own messages on the process's stderr (USD's composition
warnings, libpng's ``libpng error: ...``), kept off the terminal while the
tool collects the same problem itself and reports it in one line."""

from __future__ import annotations

import os
import sys
import threading
from contextlib import contextmanager

_lock = threading.Lock()
_owned = False      # inside the depthlight command's main(): fd 2 is the command's
_depth = 0          # blocks inside native_stderr_silenced, every thread's: fd 2 is restored when the last ends
_saved_fd = None    # the real stderr while silenced


@contextmanager
def owned_by_command():
    """The ``depthlight`` command's ``main`` runs inside this: its process's
    stderr is its own to silence (:func:`native_stderr_silenced`)."""
    global _owned
    previous, _owned = _owned, True
    try:
        yield
    finally:
        _owned = previous


@contextmanager
def native_stderr_silenced():
    """File descriptor 2 points at /dev/null for the ``with`` block, in the
    ``depthlight`` command only (it owns its process: :func:`owned_by_command`);
    Python's buffered streams are flushed first, and the interrupt line is
    written to a copy of the real stderr (:mod:`depthlight_usd.core.interrupts`).

    Called from the library (a pipeline hook in Houdini, Nuke, a Dask
    worker), it changes nothing: fd 2 is the host's, and a library must not
    take it away from the host's other threads, so USD's own warnings reach
    the host's stderr as any USD call's do. Nested and concurrent blocks
    share one redirection (a lock and a count): the first saves the real
    stderr, the last puts it back, so a second thread never saves
    /dev/null as the real one."""
    global _depth, _saved_fd
    if not _owned:
        yield
        return
    with _lock:
        if _depth == 0:
            for stream in (sys.stdout, sys.stderr):
                if stream is not None:
                    stream.flush()
            _saved_fd = os.dup(2)
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 2)
            os.close(null)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                os.dup2(_saved_fd, 2)
                os.close(_saved_fd)
                _saved_fd = None
