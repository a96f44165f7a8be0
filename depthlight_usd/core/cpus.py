"""How many CPU threads this process may use."""

from __future__ import annotations

import os


def cpu_threads() -> int:
    """The CPUs this process may run on (its affinity mask: a farm slot or a
    container limits it), at least 1; ``os.cpu_count()`` where the platform
    has no affinity (not Linux)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)
