"""The Python API as a studio pipeline hook uses it (Houdini, Nuke, a Dask
worker): wrong keyword types are one DepthLightError line, and a call
leaves the host's process as it found it (stderr, the current folder,
signal actions, the lock). Each case is a failure hostile-input round 6
found (tests fail without the fix)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import SAMPLES, copy_shot, synthetic_photo, write_photo

import depthlight_usd
from depthlight_usd import ObjectSpec, pipeline
from depthlight_usd.core import interrupts, stderr
from depthlight_usd.core.lock import ShotLock, lock_path
from depthlight_usd.errors import DepthLightError, InvalidParameterError, ModelError

TINY_RENDER = {"width_px": 48, "spp": 1}
QUIET = {"log": lambda *_: None}


@pytest.fixture(scope="module")
def base_shot(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("api")
    photo = write_photo(folder / "photo.png", synthetic_photo())
    out = folder / "shot"
    depthlight_usd.run_shot(photo, out=out, camera_height_m=1.5, fov_deg=90.0, quality="draft",
                            objects=[ObjectSpec(str(SAMPLES / "bunny.ply"), (0.0, 0.0, 2.0), 1.5)],
                            methods={"light": "none"}, options={"render": dict(TINY_RENDER)}, **QUIET)
    return out


@pytest.fixture
def shot(base_shot, tmp_path) -> Path:
    return copy_shot(base_shot, tmp_path)


@pytest.fixture
def photo(base_shot) -> Path:
    return base_shot.parent / "photo.png"


def _fd2_target() -> str:
    return os.readlink("/proc/self/fd/2")


# ----------------------------------------------------------------- keyword types
BAD_RUN_SHOT = [
    ({"fov_deg": "abc"}, "fov_deg"), ({"fov_deg": [90]}, "fov_deg"), ({"fov_deg": True}, "fov_deg"),
    ({"camera_height_m": "abc"}, "camera_height_m"), ({"camera_height_m": True}, "camera_height_m"),
    ({"tilt_deg": "x"}, "tilt_deg"), ({"quality": ["draft"]}, "quality"),
    ({"out": None}, "out"), ({"out": b"/tmp/x"}, "bytes"), ({"out": 5}, "out"),
    ({"objects": "OBJ"}, "wrap it in [ ]"), ({"objects": {"path": "OBJ"}}, "wrap it in [ ]"),
    ({"objects": [{"path": "OBJ", "pos": (0, 0, 2)}]}, "unknown keys pos"),
    ({"objects": [ObjectSpec("OBJ", scale="2")]}, "scale"), ({"objects": [ObjectSpec("OBJ", at_m="123")]}, "at_m"),
    ({"objects": [ObjectSpec("OBJ", at_m=5)]}, "at_m"), ({"objects": [ObjectSpec(None)]}, "path"),
    ({"objects": [ObjectSpec("OBJ", name=3)]}, "name"), ({"objects": [ObjectSpec("OBJ", name="my bunny/1")]}, "prim name"),
    ({"methods": "depth=onnx"}, "methods"), ({"methods": [("depth", "room-prior")]}, "methods"),
    ({"options": {"depth": "x"}}, "options['depth']"), ({"options": ["depth"]}, "options"),
    ({"options": {"depth": {"ceiling_height_m": "tall"}}}, "ceiling_height_m"),
    ({"config": 3}, "config"), ({"log": "x"}, "log"), ({"force": "false"}, "force"),
    ({"force_overwrite": "false"}, "force_overwrite"), ({"wait": "no"}, "wait"),
    ({"frame_step": 1.5}, "frame_step"), ({"fps": "x"}, "fps"),
]


@pytest.mark.parametrize("bad, named", BAD_RUN_SHOT, ids=[f"{list(b)[0]}-{i}" for i, (b, _) in enumerate(BAD_RUN_SHOT)])
def test_a_keyword_of_the_wrong_type_is_one_line_naming_it(photo, tmp_path, bad, named):
    """Each raised a raw TypeError, ValueError or AttributeError (or, for a
    truthy string as a flag, was taken as True) before the check."""
    def real(value):
        return str(SAMPLES / "bunny.ply") if value == "OBJ" else value

    bad = dict(bad)
    if "objects" in bad and isinstance(bad["objects"], list):
        bad["objects"] = [ObjectSpec(**{**o.__dict__, "path": real(o.path)}) if isinstance(o, ObjectSpec)
                          else {**o, "path": real(o["path"])} for o in bad["objects"]]
    elif "objects" in bad and isinstance(bad["objects"], dict):
        bad["objects"] = {"path": real(bad["objects"]["path"])}
    kwargs = {"out": tmp_path / "new", "camera_height_m": 1.5, "fov_deg": 90.0, "quality": "draft", **QUIET, **bad}
    with pytest.raises(DepthLightError) as err:
        depthlight_usd.run_shot(photo, **kwargs)
    assert named in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert not (tmp_path / "new").exists()


def test_a_url_or_bytes_input_says_what_it_is(tmp_path):
    with pytest.raises(InvalidParameterError, match="URL"):
        depthlight_usd.run_shot("https://example.com/plate.jpg", out=tmp_path / "a", camera_height_m=1.5, **QUIET)
    with pytest.raises(InvalidParameterError, match="bytes"):
        depthlight_usd.run_shot(os.fsencode(SAMPLES / "classroom.jpg"), out=tmp_path / "a", camera_height_m=1.5,
                                **QUIET)


@pytest.mark.parametrize("call, named", [
    (lambda s: pipeline.run_stage(["depth"], s), "unknown stage"),
    (lambda s: pipeline.run_stage("depth", None), "shot_dir"),
    (lambda s: pipeline.run_stage("depth", s, method=["onnx"]), "method"),
    (lambda s: pipeline.run_stage("depth", s, methods={"depth": "room-prior"}), "method="),
    (lambda s: pipeline.run_stage("camera", s, camera_height_m="1.5"), "camera_height_m"),
    (lambda s: pipeline.run_stage("objects", s, objects=ObjectSpec(str(SAMPLES / "bunny.ply"))), "wrap it in [ ]"),
    (lambda s: pipeline.run_stage("depth", s, sequence={"a": 1}), "cannot override 'sequence'"),
    (lambda s: pipeline.run_stage("camera", s, source="../../../etc/passwd"), "cannot override 'source'"),
    (lambda s: pipeline.run_stage("depth", s, options="x"), "options"),
    (lambda s: pipeline.run_stage("depth", s, log=3), "log"),
    (lambda s: pipeline.run_stage("depth", s, force="yes"), "force"),
    (lambda s: pipeline.run_stage("panorama", s, method="command", options={"command": [3, 4]}), "list of strings"),
    (lambda s: pipeline.run_stage("emitter", s, options={"representation": "nope"}), "representation"),
])
def test_run_stage_keywords_of_the_wrong_type_are_one_line(shot, call, named):
    before = (shot / "shot.usda").read_bytes()
    with pytest.raises(DepthLightError) as err:
        call(shot)
    assert named in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert (shot / "shot.usda").read_bytes() == before


def test_a_string_force_overwrite_does_not_destroy_a_hand_edit(shot):
    """``force_overwrite="false"`` was truthy: the edited layer was replaced."""
    layer = shot / "layers" / "camera.usda"
    layer.write_text(layer.read_text() + "\n# hand edit by layout\n")
    with pytest.raises(InvalidParameterError, match="force_overwrite must be True or False"):
        pipeline.run_stage("camera", shot, fov_deg=80.0, force_overwrite="false", **QUIET)
    assert "hand edit by layout" in layer.read_text()


def test_numpy_scalars_and_paths_pass_as_the_values_they_hold(shot):
    """An option read from an array (``np.float32(3.0)``) was refused as
    "must be a number, got 3.0"; a None-default option took a numpy value
    and failed writing its record."""
    pipeline.run_stage("depth", shot, options={"wall_distance_m": np.float32(3.0),
                                               "ceiling_height_m": np.float64(2.75)}, **QUIET)
    recorded = pipeline.load_params(shot).options["depth"]
    assert recorded["wall_distance_m"] == 3.0 and recorded["ceiling_height_m"] == 2.75
    assert type(recorded["wall_distance_m"]) is float


def test_an_invalid_comp_view_lists_the_views(shot):
    with pytest.raises(InvalidParameterError, match="Un-tone-mapped"):
        pipeline.run_stage("comp", shot, options={"view": "nope"}, **QUIET)


# ----------------------------------------------------------------- the host's process
def test_the_library_leaves_the_hosts_stderr_alone():
    """Called from a hook, fd 2 is the host's: the library does not point
    it at /dev/null (another thread of the host would lose its lines)."""
    before = _fd2_target()
    with stderr.native_stderr_silenced():
        assert _fd2_target() == before


def test_concurrent_silenced_blocks_give_the_real_stderr_back(monkeypatch):
    """In the command, two threads inside overlapping blocks: the second
    saved /dev/null as "the real stderr" and put it back for good."""
    monkeypatch.setattr(stderr, "_owned", True)
    before = _fd2_target()
    first_in, second_in = threading.Event(), threading.Event()

    def first():
        with stderr.native_stderr_silenced():
            first_in.set()
            second_in.wait(5)

    def second():
        first_in.wait(5)
        with stderr.native_stderr_silenced():
            second_in.set()
            time.sleep(0.05)

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert _fd2_target() == before


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_an_interrupt_while_waiting_for_the_lock_lets_the_descriptor_go(shot):
    """A log callable raising (or Ctrl-C) at the "waiting" line leaked the
    lock file's descriptor: after a later wait the process held the shot's
    lock for good."""
    def interrupted(line):
        raise KeyboardInterrupt

    with ShotLock(shot, log=lambda *_: None):
        fds = _open_fds()
        waiting = ShotLock(shot, log=interrupted)
        with pytest.raises(KeyboardInterrupt):
            waiting.__enter__()
        assert waiting.fd is None and _open_fds() == fds
    with ShotLock(shot, wait=False, log=lambda *_: None):
        pass
    assert not lock_path(shot).exists()


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals go to the main thread")
def test_ctrl_c_breaks_a_wait_for_the_lock_even_with_restarting_system_calls(shot):
    """Where SIGINT restarts system calls (Mitsuba sets SA_RESTART), a
    blocking flock waited for the other writer to finish before Python could
    raise KeyboardInterrupt. The other writer is a thread that lets go after
    at most 15 s, so the old code makes this test slow and failing, not hung;
    SIGINT gets Python's handler for the test (a background CI job starts
    with SIGINT ignored)."""
    previous = signal.getsignal(signal.SIGINT)
    held, release = threading.Event(), threading.Event()

    def other_writer():
        with ShotLock(shot, log=lambda *_: None):
            held.set()
            release.wait(15)

    holder = threading.Thread(target=other_writer)
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.siginterrupt(signal.SIGINT, False)
    try:
        holder.start()
        assert held.wait(10)
        start = time.monotonic()
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            with ShotLock(shot, log=lambda *_: None):
                pass
        assert time.monotonic() - start < 5
    finally:
        timer.cancel()
        release.set()
        holder.join(20)
        signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)


def _sigint_flags() -> int:
    action = interrupts._SigAction.struct()()
    ctypes.CDLL(None).sigaction(int(signal.SIGINT), None, ctypes.byref(action))
    return action.flags


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads sigaction through glibc")
def test_a_render_leaves_the_signal_actions_as_it_found_them(shot):
    """Mitsuba put SIGINT back with C's signal(), adding SA_RESTART: a host's
    Ctrl-C then no longer broke its blocking calls."""
    before = _sigint_flags()
    pipeline.run_stage("render", shot, **QUIET)
    assert (shot / "render" / "aovs.exr").is_file()
    assert _sigint_flags() == before


def test_a_failed_ply_load_leaves_the_current_folder(photo, tmp_path, monkeypatch):
    """pymeshlab changes into the file's folder and stays there when the load fails."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "broken.ply").write_text("ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n"
                                    "end_header\n3 0 1 2\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(DepthLightError, match="broken.ply"):
        depthlight_usd.run_shot(photo, out=tmp_path / "s", camera_height_m=1.5, quality="draft",
                                objects=[ObjectSpec(str(bad / "broken.ply"))], **QUIET)
    assert os.getcwd() == str(tmp_path)


def test_a_host_inside_the_shot_stays_in_the_new_shot(shot, monkeypatch):
    """Each commit swaps the shot folder: a host whose current folder was the
    shot was left in a deleted folder (``os.getcwd()`` raised)."""
    monkeypatch.chdir(shot / "layers")
    pipeline.run_stage("depth", str(shot), options={"ceiling_height_m": 2.6}, **QUIET)
    assert os.getcwd() == str(shot / "layers") and Path("camera.usda").is_file()
    monkeypatch.chdir(shot)
    pipeline.run_stage("depth", ".", options={"ceiling_height_m": 2.7}, **QUIET)
    assert Path(os.getcwd()) == shot and Path("shot.usda").is_file()
    assert pipeline.load_params(Path(os.getcwd())).options["depth"]["ceiling_height_m"] == 2.7


def test_warnings_go_to_the_log_callable_not_to_the_hosts_stderr(photo, tmp_path, capfd):
    """A hook collecting lines through ``log=`` never saw the warnings, and a
    host with no logging set up got them on its terminal."""
    lines = []
    depthlight_usd.run_shot(photo, out=tmp_path / "w", camera_height_m=1.5, quality="draft", methods={"light": "none"},
                            objects=[ObjectSpec(str(SAMPLES / "bunny.ply"), (0.0, -0.5, 2.0), 1.5)], log=lines.append)
    assert any(line.startswith("warning:") and "under the floor" in line for line in lines)
    assert "under the floor" not in capfd.readouterr().err
