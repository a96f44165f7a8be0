"""The progress bar's count, bar and time left, with a clock we drive, as
lines through ``log`` and as one live line on a fake terminal."""

from __future__ import annotations

import io
import logging

import pytest

from depthlight_usd.core.progress import Progress, format_seconds, live_bar_cleared


class FakeStream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


@pytest.fixture
def wide_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")


def test_progress_lines_extrapolate_the_time_left():
    now = [100.0]
    lines = []
    progress = Progress(4, lines.append, prefix="[t]", width=8, clock=lambda: now[0], live=False)
    progress.step("a")
    now[0] += 30.0  # one step took 30 s
    progress.step("b")
    now[0] += 90.0  # two steps in 120 s: 60 s each, two to go
    progress.step("c")
    progress.done()
    assert lines[0] == "[t] [........] 0/4   0 %  0s elapsed: a"
    assert lines[1] == "[t] [##......] 1/4  25 %  30s elapsed, about 1m30s left: b"
    assert lines[2] == "[t] [####....] 2/4  50 %  2m00s elapsed, about 2m00s left: c"
    assert lines[3].startswith("[t] [########] 4/4 100 %")


def test_live_bar_is_redrawn_in_place_and_ended_with_a_newline(wide_terminal):
    now = [0.0]
    lines, stream = [], FakeStream(tty=False)
    progress = Progress(2, lines.append, prefix="[t]", width=4, clock=lambda: now[0], live=True, stream=stream)
    progress.step("a longer label")
    now[0] += 10.0
    progress.step("b")
    progress.done("ok")
    first = "[t] [....] 0/2   0 %  0s elapsed: a longer label"
    second = "[t] [##..] 1/2  50 %  10s elapsed, about 10s left: b"
    last = "[t] [####] 2/2 100 %  10s elapsed, about 0s left: ok"
    assert stream.getvalue() == "\r" + first + "\r" + second.ljust(len(first)) + "\r" + last.ljust(len(second)) + "\n"
    assert lines == []  # live: nothing through log


def test_live_line_is_cut_to_the_terminal_width(monkeypatch):
    monkeypatch.setenv("COLUMNS", "30")
    stream = FakeStream(tty=True)
    Progress(3, prefix="[t]", clock=lambda: 0.0, live=True, stream=stream).step("a label too long to fit")
    assert stream.getvalue() == "\r" + "[t] [....................] 0/3"[:29]


@pytest.mark.parametrize("tty", [True, False])
def test_auto_mode_is_live_on_a_terminal_only(tty, wide_terminal):
    lines, stream = [], FakeStream(tty=tty)
    Progress(2, lines.append, clock=lambda: 0.0, stream=stream).step("a")
    assert (stream.getvalue() != "") == tty and (lines != []) == (not tty)


@pytest.mark.parametrize("level, live", [(logging.INFO, True), (logging.WARNING, False)])
def test_auto_mode_is_not_live_when_the_log_drops_its_lines(level, live):
    logger = logging.getLogger("depthlight_usd.test_progress")
    logger.setLevel(level)
    assert Progress(2, logger.info, stream=FakeStream(tty=True)).live is live


def test_text_written_while_a_bar_is_live_lands_above_it(wide_terminal):
    stream = FakeStream(tty=True)
    progress = Progress(2, prefix="[t]", width=4, clock=lambda: 0.0, live=True, stream=stream)
    progress.step("a")
    bar = "[t] [....] 0/2   0 %  0s elapsed: a"
    with live_bar_cleared(stream):
        stream.write("a log line\n")
    assert stream.getvalue() == "\r" + bar + "\r" + " " * len(bar) + "\r" + "a log line\n" + "\r" + bar
    progress.done()
    with live_bar_cleared(stream):  # the bar is finished: nothing to clear or draw again
        stream.write("after\n")
    assert stream.getvalue().endswith("\nafter\n")


def test_format_seconds():
    assert [format_seconds(s) for s in (0, 59.4, 61, 3600 + 120)] == ["0s", "59s", "1m01s", "1h02m"]
