"""Text progress bars for long commands (``depthlight eval``, benchmarks).

Each step shows a bar, the count, the elapsed time and the time left,
extrapolated from the mean time per finished step
(``left = elapsed / done * (total - done)``)::

    [eval] [######..............] 6/20  30 %  4m05s elapsed, about 9m32s left: room2 bunny far

Two modes:

lines
    one line per step through the caller's ``log``, so logs of CI runs and
    pipeline farms keep every step;
live
    one line on a terminal, drawn again in place with a carriage return at
    each step and ended with a newline at :meth:`Progress.done`. Other text
    written on the same stream inside :func:`live_bar_cleared` lands above
    the bar (the CLI's log handler does that).

``live=None`` picks live when the stream is a terminal and ``log`` would show
the lines (a :class:`logging.Logger` method whose level is enabled, or any
other callable).
"""

from __future__ import annotations

import logging
import shutil
import sys
import time
from contextlib import contextmanager

#: the live bar now drawn on each stream, by ``id(stream)``
_LIVE_BARS: dict = {}


def format_seconds(seconds: float) -> str:
    seconds = max(0, round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def _log_shows_lines(log) -> bool:
    """Whether ``log`` prints what it is given: ``False`` only for a method of
    a :class:`logging.Logger` (``info``, ``debug`` ...) whose level it drops."""
    logger = getattr(log, "__self__", None)
    level = logging.getLevelName(getattr(log, "__name__", "").upper())
    return not (isinstance(logger, logging.Logger) and isinstance(level, int) and not logger.isEnabledFor(level))


@contextmanager
def live_bar_cleared(stream):
    """Erase the live bar drawn on ``stream`` for the ``with`` block and draw it
    again after, so what the block writes gets lines of its own above the bar.

    Parameters
    ----------
    stream : file-like
        The stream the bar may be drawn on; without a live bar there this does
        nothing.
    """
    bar = _LIVE_BARS.get(id(stream))
    if bar is not None:
        bar._erase()
    try:
        yield
    finally:
        if bar is not None and _LIVE_BARS.get(id(stream)) is bar:
            bar._draw(*bar._shown)


class Progress:
    """A progress bar over ``total`` steps.

    Call :meth:`step` when a step is about to start (the first call shows 0
    done) and :meth:`done` at the end.

    Parameters
    ----------
    total : int
        Number of steps (at least 1).
    log : callable, default print
        Takes one line per step in lines mode.
    prefix : str, default "[eval]"
        Start of every line.
    width : int, default 20
        Characters of the bar itself.
    clock : callable, default time.monotonic
        Seconds now (a fake one in tests).
    live : bool or None, default None
        ``True``: one line drawn in place on ``stream``; ``False``: one line per
        step through ``log``; ``None``: live when ``stream`` is a terminal and
        ``log`` shows lines (module docstring).
    stream : file-like or None, default None
        Where the live bar is drawn; ``None``: ``sys.stdout`` at construction.
    """

    def __init__(self, total: int, log=print, prefix: str = "[eval]", width: int = 20, clock=time.monotonic,
                 live: bool | None = None, stream=None):
        self.total, self.log, self.prefix, self.width, self.clock = max(1, int(total)), log, prefix, width, clock
        self.stream = sys.stdout if stream is None else stream
        self.live = self.stream.isatty() and _log_shows_lines(log) if live is None else live
        self.started = clock()
        self.count = 0
        self._shown = (0, "")
        self._drawn_chars = 0

    def line(self, finished: int, label: str) -> str:
        elapsed = self.clock() - self.started
        filled = int(self.width * finished / self.total)
        left = f", about {format_seconds(elapsed / finished * (self.total - finished))} left" if finished else ""
        return (f"{self.prefix} [{'#' * filled}{'.' * (self.width - filled)}] {finished}/{self.total} "
                f"{100 * finished / self.total:3.0f} %  {format_seconds(elapsed)} elapsed{left}: {label}")

    def _draw(self, finished: int, label: str) -> None:
        """Draw the live line over the previous one, cut to the terminal's width
        (a wrapped line could not be drawn over)."""
        text = self.line(finished, label)[: max(1, shutil.get_terminal_size().columns - 1)]
        self.stream.write("\r" + text.ljust(self._drawn_chars))
        self.stream.flush()
        self._shown, self._drawn_chars = (finished, label), len(text)
        _LIVE_BARS[id(self.stream)] = self

    def _erase(self) -> None:
        self.stream.write("\r" + " " * self._drawn_chars + "\r")
        self.stream.flush()
        self._drawn_chars = 0

    def _show(self, finished: int, label: str) -> None:
        if self.live:
            self._draw(finished, label)
        else:
            self.log(self.line(finished, label))

    def step(self, label: str) -> None:
        self._show(self.count, label)
        self.count += 1

    def done(self, label: str = "done") -> None:
        self._show(self.total, label)
        if self.live:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn_chars = 0
            _LIVE_BARS.pop(id(self.stream), None)
