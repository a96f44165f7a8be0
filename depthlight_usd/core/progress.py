"""Text progress bars for long commands (``depthlight eval``, benchmarks).

Each step writes one line through the caller's ``log``: a bar, the count,
the elapsed time and the time left, extrapolated from the mean time per
finished step (``left = elapsed / done * (total - done)``)::

    [eval] [######..............] 6/20  30 %  4m05s elapsed, about 9m32s left: room2 bunny far

Lines, not carriage returns, so logs of CI runs and pipeline farms read the
same as a terminal.
"""

from __future__ import annotations

import time


def format_seconds(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


class Progress:
    """``Progress(total, log, prefix="[eval]")``; call ``step(label)`` when a step
    is about to start (the first call shows 0 done) and ``done(label)`` at the end."""

    def __init__(self, total: int, log=print, prefix: str = "[eval]", width: int = 20, clock=time.monotonic):
        self.total, self.log, self.prefix, self.width, self.clock = max(1, int(total)), log, prefix, width, clock
        self.started = clock()
        self.count = 0

    def line(self, finished: int, label: str) -> str:
        elapsed = self.clock() - self.started
        filled = int(self.width * finished / self.total)
        left = f", about {format_seconds(elapsed / finished * (self.total - finished))} left" if finished else ""
        return (f"{self.prefix} [{'#' * filled}{'.' * (self.width - filled)}] {finished}/{self.total} "
                f"{100 * finished / self.total:3.0f} %  {format_seconds(elapsed)} elapsed{left}: {label}")

    def step(self, label: str) -> None:
        self.log(self.line(self.count, label))
        self.count += 1

    def done(self, label: str = "done") -> None:
        self.log(self.line(self.total, label))
