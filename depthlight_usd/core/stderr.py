"""Native libraries' own messages on the process's stderr (USD's composition
warnings, libpng's ``libpng error: ...``), kept off the terminal while the
tool collects the same problem itself and reports it in one line."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager


@contextmanager
def native_stderr_silenced():
    """File descriptor 2 points at /dev/null for the ``with`` block (Python's
    buffered streams are flushed first; the interrupt line is written to a
    copy of the real stderr, :mod:`depthlight_usd.core.interrupts`)."""
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
