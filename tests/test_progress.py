"""The progress bar's count, bar and time left, with a clock we drive."""

from __future__ import annotations

from depthlight_usd.core.progress import Progress, format_seconds


def test_progress_lines_extrapolate_the_time_left():
    now = [100.0]
    lines = []
    progress = Progress(4, lines.append, prefix="[t]", width=8, clock=lambda: now[0])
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


def test_format_seconds():
    assert [format_seconds(s) for s in (0, 59.4, 61, 3600 + 120)] == ["0s", "59s", "1m01s", "1h02m"]
