"""The CLI's parsing: usage mistakes as one line and exit 1, negative numbers
as option values, the log flags, and what ``depthlight methods`` lists."""

from __future__ import annotations

import argparse
import importlib
import logging
from pathlib import Path

import pytest

from depthlight_usd.console.main import LOGGER, build_parser, join_negative_values, main


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == "" and len(lines) == 1, captured
    assert lines[0].startswith("depthlight: error: ") and "Traceback" not in captured.err
    return lines[0]


def test_missing_arguments_are_one_line_naming_them_and_the_help(capsys):
    assert main(["run"]) == 1
    assert _one_error_line(capsys) == ("depthlight: error: the following arguments are required: input, --out "
                                       "(see 'depthlight run --help')")


@pytest.mark.parametrize("argv, expected", [
    (["render-all"], ["'render-all'", "(see 'depthlight --help')"]),
    (["run", "p.jpg", "--out", "o", "--quality", "ultra"], ["--quality", "'ultra'", "(see 'depthlight run --help')"]),
    (["run", "p.jpg", "--out", "o", "--fov", "abc"], ["--fov", "'abc'"]),
    (["run", "p.jpg", "--out", "o", "--at", "1,2,3"], ["--at must follow an --object"]),
    (["run", "p.jpg", "--out", "o", "--object", "b.ply", "--at", "1,2"], ["--at", "'1,2'"]),
    (["run", "p.jpg", "--out", "o", "--bogus", "7"], ["unrecognized arguments: --bogus 7",
                                                      "(see 'depthlight run --help')"]),
    (["stage", "lighting", "shot"], ["'lighting'", "(see 'depthlight stage --help')"]),
    (["render", "shot", "--spp", "many"], ["--spp", "'many'"]),
    (["--log-level", "loud", "methods"], ["--log-level", "'loud'"]),
    (["methods", "--log-level", "loud"], ["--log-level", "'loud'", "(see 'depthlight methods --help')"]),
])
def test_usage_mistakes_are_one_line_naming_the_flag_and_value(argv, expected, capsys):
    assert main(argv) == 1
    line = _one_error_line(capsys)
    assert "usage:" not in line
    for text in expected:
        assert text in line


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["eval", "--help"]])
def test_help_is_printed_whole_with_status_0(argv, capsys):
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("usage: depthlight") and "--log-level" in captured.out and captured.err == ""


def test_version_is_printed_with_status_0(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("depthlight-usd ")


def test_negative_numbers_are_option_values():
    args = build_parser().parse_args(["run", "p.jpg", "--out", "o", "--tilt", "-10", "--object", "b.ply",
                                      "--at", "-0.5,0,2", "--rotate-y", "-1e-3", "--scale", "-.5",
                                      "--set", "depth.x=-3"])
    assert args.tilt_deg == -10.0
    assert args.objects == [{"path": "b.ply", "at_m": (-0.5, 0.0, 2.0), "rotate_y_deg": -0.001, "scale": -0.5}]
    assert args.options == [("depth", "x", -3)]


def test_floating_marks_the_object_it_follows():
    args = build_parser().parse_args(["run", "p.jpg", "--out", "o", "--object", "a.ply", "--object", "b.ply",
                                      "--floating", "--at", "0,1.5,2"])
    assert args.objects == [{"path": "a.ply"}, {"path": "b.ply", "floating": True, "at_m": (0.0, 1.5, 2.0)}]


def test_only_values_of_options_that_take_one_are_joined():
    parser = argparse.ArgumentParser()
    parser.add_argument("input")
    parser.add_argument("--force", action="store_true")
    for option in ("--at", "--out", "--fov", "--tilt"):
        parser.add_argument(option)
    argv = ["p.jpg", "--force", "-5", "--at", "-1,-2,-3", "--out", "-x", "--fov", "-2e1", "--", "--tilt", "-1"]
    assert join_negative_values(parser, argv) == ["p.jpg", "--force", "-5", "--at=-1,-2,-3", "--out", "-x",
                                                  "--fov=-2e1", "--", "--tilt", "-1"]


def test_a_negative_position_reaches_the_input_check(tmp_path, capsys):
    code = main(["run", str(tmp_path / "nope.jpg"), "--camera-height", "1.2", "--object", "b.ply",
                 "--at", "-0.5,0,2", "--out", str(tmp_path / "shot")])
    assert code == 1 and "input not found" in _one_error_line(capsys)


def test_stage_with_another_stage_option_returns_1(tmp_path, capsys):
    assert main(["stage", "depth", str(tmp_path), "--set", "hdr.light_gain=3"]) == 1
    assert "runs stage 'depth' only" in _one_error_line(capsys)


def _fake_run_shot(calls):
    def run_shot(input_path, *, out, log, **_):
        calls.append(log)
        log("[    depth] a progress line")
        Path(out).mkdir()
        (Path(out) / "shot.usda").write_text("#usda 1.0\n")
        return {"shot": str(Path(out) / "shot.usda")}

    return run_shot


@pytest.mark.parametrize("flags, shown", [([], True), (["--quiet"], False), (["--log-level", "warning"], False),
                                          (["--log-level", "debug"], True), (["--quiet", "--log-level", "info"], True),
                                          (["--log-level", "info", "--quiet"], False)])
@pytest.mark.parametrize("where", ["root", "subcommand"])
def test_log_flags_choose_what_is_printed_and_the_summary_stays(flags, shown, where, tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(importlib.import_module("depthlight_usd.pipeline"), "run_shot", _fake_run_shot(calls))
    run = ["run", "p.jpg", "--out", str(tmp_path / "shot")]
    assert main(flags + run if where == "root" else run + flags) == 0
    out = capsys.readouterr().out
    assert ("a progress line" in out) == shown
    assert "shot.usda" in out and f"shot: {tmp_path / 'shot' / 'shot.usda'}" in out
    assert calls == [LOGGER.info]
    # main leaves the logger as it found it: the package's NullHandler only
    assert [type(h) for h in LOGGER.handlers] == [logging.NullHandler] and LOGGER.level == 0


@pytest.mark.parametrize("module, function, argv", [
    ("depthlight_usd.pipeline", "run_stage", ["stage", "depth", "{shot}"]),
    ("depthlight_usd.pipeline", "run_stage", ["render", "{shot}"]),
    ("depthlight_usd.pipeline", "run_stage", ["comp", "{shot}"]),
    ("depthlight_usd.eval.suite", "eval_scenes", ["eval", "--out", "{shot}"]),
    ("depthlight_usd.eval.hdri", "eval_hdri", ["eval", "--suite", "hdri", "--out", "{shot}"]),
])
def test_commands_log_through_the_package_logger(module, function, argv, tmp_path, monkeypatch, capsys):
    def fake(*args, log, **kwargs):
        log("a progress line")
        return {"stale": [], "shot": "shot.usda"}

    monkeypatch.setattr(importlib.import_module(module), function, fake)
    (tmp_path / "render").mkdir()
    (tmp_path / "render" / "aovs.exr").write_bytes(b"")  # what comp checks for first
    argv = [a.format(shot=tmp_path) for a in argv]
    assert main(argv) == 0
    assert "a progress line" in capsys.readouterr().out
    assert main(["--quiet", *argv]) == 0
    assert "a progress line" not in capsys.readouterr().out


def test_hdri_suite_without_panoramas_says_what_to_pass(tmp_path, monkeypatch, capsys):
    import depthlight_usd.eval.hdri

    monkeypatch.setattr(depthlight_usd.eval.hdri, "SHARED_HDRI", tmp_path / "no-such-folder")
    out = tmp_path / "report"
    assert main(["eval", "--suite", "hdri", "--out", str(out)]) == 1
    line = _one_error_line(capsys)
    assert "no HDR panoramas" in line and "--panorama" in line
    assert not out.exists()


def test_methods_lists_render_and_comp(capsys):
    from depthlight_usd.core.layout import ORDER

    assert main(["methods"]) == 0
    lines = capsys.readouterr().out.splitlines()
    stages = [line.split()[0] for line in lines if not line.startswith(" ")]
    assert stages == [*ORDER, "render", "comp"]
    render = lines[lines.index(next(line for line in lines if line.startswith("render "))):]
    assert render[1] == "    sampling (--sampling):"
    assert [line.split()[0] for line in render[2:5]] == ["objects", "texture", "uniform"]
    assert [line.endswith("(default)") for line in render[2:5]] == [True, False, False]
    assert "    light (--light): mesh (default), mesh-only, envmap" in render
    assert render[-1].startswith("    options: bleeding, view")
    assert not any("(default) (default)" in line for line in lines)


def _screen(text: str) -> list:
    """What a terminal shows after ``text``: ``\\r`` goes back to the line's start."""
    rows, row, column = [], [], 0
    for char in text:
        if char == "\n":
            rows.append("".join(row).rstrip())
            row, column = [], 0
        elif char == "\r":
            column = 0
        else:
            row[column:column + 1] = [char]
            column += 1
    return rows + (["".join(row).rstrip()] if "".join(row).strip() else [])


@pytest.mark.parametrize("quiet", [False, True])
def test_log_lines_land_above_a_live_progress_bar(quiet, tmp_path, monkeypatch):
    import sys

    from test_progress import FakeStream

    from depthlight_usd.core.progress import Progress

    def fake_eval_scenes(out, *, log, **_):
        progress = Progress(2, log, prefix="[t]", width=4, clock=lambda: 0.0)
        progress.step("case a")
        log("case a: RMSE 0.1")
        progress.step("case b")
        log("case b: RMSE 0.2")
        progress.done()

    terminal = FakeStream(tty=True)
    monkeypatch.setattr(sys, "stdout", terminal)
    monkeypatch.setenv("COLUMNS", "200")
    monkeypatch.setattr(importlib.import_module("depthlight_usd.eval.suite"), "eval_scenes", fake_eval_scenes)
    assert main(["eval", "--out", str(tmp_path), *(["--quiet"] if quiet else [])]) == 0
    if quiet:
        assert terminal.getvalue() == ""
    else:
        assert "\r" in terminal.getvalue()
        assert _screen(terminal.getvalue()) == ["case a: RMSE 0.1", "case b: RMSE 0.2",
                                                "[t] [####] 2/2 100 %  0s elapsed, about 0s left: done"]


def test_eval_emitter_choice_reaches_the_suite(tmp_path, monkeypatch):
    """``--emitter``: the hybrid unless told, the uniform mesh when asked."""
    seen = []
    monkeypatch.setattr(importlib.import_module("depthlight_usd.eval.suite"), "eval_scenes",
                        lambda out, **kwargs: seen.append(kwargs["emitter"]))
    assert main(["eval", "--out", str(tmp_path / "a")]) == 0
    assert main(["eval", "--out", str(tmp_path / "b"), "--emitter", "uniform"]) == 0
    assert seen == ["hybrid", "uniform"]
