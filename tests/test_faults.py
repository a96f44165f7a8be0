"""Nothing lost, ever (issue 13): every scenario of the issue as a case.

The fault-injection helpers: :func:`_enospc_after` (a writer or copier
patched to fail with ENOSPC, EROFS or EACCES), :data:`DRIVER` (the
``depthlight`` command in a child process with a signal sent to itself at
a chosen point: a stage, the commit's exchange), :func:`_command` (the
real command, to interrupt from outside or to race with another), and
:class:`~depthlight_usd.core.lock.ShotLock` held by the test (a writer
that holds the shot). Every case checks what the user sees (one line, no
Python traceback: :func:`_one_line`) and what is on disk (the shot as it
was or complete, no work folder left, the user's files kept).
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, SAMPLES, copy_shot, synthetic_photo, write_photo

import depthlight_usd
from depthlight_usd import pipeline
from depthlight_usd.console.main import main
from depthlight_usd.core import commit, image_io, layout
from depthlight_usd.core.lock import ShotLock, lock_path
from depthlight_usd.errors import ModelError, OutputPathError

#: the render options recorded in the base shot: the smallest render that still goes through Mitsuba
TINY_RENDER = {"width_px": 48, "spp": 1}
#: seconds a child process gets before it counts as hung (the slowest case, a draft run, takes ~15 s on 2 busy cores)
HANG_S = 120

DRIVER = r"""
import os, signal, sys, time
signal.pthread_sigmask(signal.SIG_BLOCK, (signal.SIGINT, signal.SIGTERM, signal.SIGHUP))  # as depthlight_command
sys.path.insert(0, sys.argv.pop(1))
point, sig = os.environ["FAULT_POINT"], getattr(signal, os.environ["FAULT_SIGNAL"])
from depthlight_usd import pipeline
from depthlight_usd.core import commit

def hit():
    os.kill(os.getpid(), sig)

if point.startswith("stage:"):
    name, original = point.split(":", 1)[1], pipeline.execute
    def execute(stage_name, *args, **kwargs):
        if stage_name == name:
            hit()
            time.sleep(10)  # the watcher ends the process long before; a run that goes on fails the test
        return original(stage_name, *args, **kwargs)
    pipeline.execute = execute
elif point == "between-renames":  # the fallback commit (no RENAME_EXCHANGE), the process killed in its middle
    def unsupported(a, b):
        raise OSError(22, "Invalid argument")
    commit.exchange, renames, real_rename = unsupported, [], os.rename
    def rename(src, dst):
        renames.append(dst)
        if len(renames) == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        real_rename(src, dst)
    commit.os.rename = rename
elif point == "exchange":
    original = commit.exchange
    def exchange(a, b):
        hit()
        time.sleep(0.5)  # the signal is taken while the commit is in its critical section
        original(a, b)
    commit.exchange = exchange
from depthlight_command import entry
entry()
"""


def _digests(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _leftovers(out: Path) -> list:
    """Work folders, old shots or journals of ``out`` left next to it."""
    return sorted(p.name for p in out.parent.iterdir()
                  if p.name.startswith(f".{out.name}.") and p.name != lock_path(out).name)


def _one_line(text: str, *expected: str) -> str:
    """The one ``depthlight:`` line of ``text`` (stderr), holding each of
    ``expected``; never a Python traceback, never a work folder's path."""
    assert "Traceback" not in text, text
    lines = [line for line in text.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("depthlight: "), lines
    assert ".tmp-" not in lines[0], lines[0]
    for part in expected:
        assert part in lines[0], (part, lines[0])
    return lines[0]


def _run_main(args, capsys) -> tuple[int, str, str]:
    code = main(args)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.out + captured.err
    return code, captured.out, captured.err


def _command(*args) -> list:
    """The ``depthlight`` command as installed (its launcher), in a child process."""
    return [sys.executable, str(ROOT / "depthlight_command.py"), *map(str, args)]


def _default_signals() -> None:
    """In the child, before it runs: SIGINT, SIGTERM and SIGHUP at their
    defaults, as under a terminal, even when the test run itself was started
    with them ignored (``nohup``, ``cmd &`` in a script: a child inherits an
    ignored signal, and depthlight rightly keeps it ignored)."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)


def _popen(*args) -> subprocess.Popen:
    """:func:`_command` started, its output unbuffered (a test reads its lines as they come)."""
    return subprocess.Popen(_command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=_default_signals)


def _wait_for_line(proc: subprocess.Popen, text: str) -> None:
    for line in proc.stdout:
        if text in line:
            return
    raise AssertionError(f"{text!r} never printed; stderr: {proc.stderr.read()}")


def _driver(point: str, signame: str, *args) -> subprocess.CompletedProcess:
    env = {**os.environ, "FAULT_POINT": point, "FAULT_SIGNAL": signame}
    return subprocess.run([sys.executable, "-c", DRIVER, str(ROOT), *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=HANG_S, preexec_fn=_default_signals)


@pytest.fixture(scope="session")
def base_shot(tmp_path_factory) -> Path:
    """A draft shot of a small synthetic photo with the bunny on the floor,
    no light fit (the slowest stage, not what is tested here), its render
    options recorded (:data:`TINY_RENDER`)."""
    folder = tmp_path_factory.mktemp("faults")
    photo = write_photo(folder / "photo.png", synthetic_photo())
    out = folder / "shot"
    depthlight_usd.run_shot(photo, out=out, camera_height_m=1.5, fov_deg=90.0, quality="draft",
                            objects=[depthlight_usd.ObjectSpec(str(SAMPLES / "bunny.ply"), (0.0, 0.0, 2.0), 1.5)],
                            methods={"light": "none"}, options={"render": dict(TINY_RENDER)}, log=lambda *_: None)
    return out


@pytest.fixture(scope="session")
def rendered_shot(base_shot, tmp_path_factory) -> Path:
    out = copy_shot(base_shot, tmp_path_factory.mktemp("rendered"))
    pipeline.run_stage("render", out, log=lambda *_: None)
    return out


@pytest.fixture
def shot(base_shot, tmp_path) -> Path:
    return copy_shot(base_shot, tmp_path)


def _run_args(shot_dir: Path, *extra, out: Path | None = None) -> list:
    """``depthlight run`` arguments that rebuild ``shot_dir``'s parameters (into ``out``, default ``shot_dir``)."""
    params = pipeline.load_params(shot_dir)
    obj = params.objects[0]
    return ["run", params.input_path, "--camera-height", "1.5", "--quality", "draft", "--light-method", "none",
            "--object", obj.path,
            "--at", ",".join(map(str, obj.at_m)), "--scale", str(obj.scale), "--out", str(out or shot_dir), *extra]


# ---------------------------------------------------------------- data loss


def test_a_file_added_to_the_shot_during_a_run_is_kept(shot, monkeypatch, capsys):
    before = _digests(shot)
    original = pipeline.execute

    def execute(name, *args, **kwargs):
        if name == "preview":
            (shot / "notes.txt").write_text("the artist's notes")
        return original(name, *args, **kwargs)

    monkeypatch.setattr(pipeline, "execute", execute)
    code, _, err = _run_main(_run_args(shot, "--force", "--set", "catcher.support_gap_m=0.05", "--quiet"), capsys)
    assert code == 1
    _one_line(err, "changed while this run worked", "notes.txt was added")
    assert (shot / "notes.txt").read_text() == "the artist's notes"
    assert {k: v for k, v in _digests(shot).items() if k != "notes.txt"} == before
    assert _leftovers(shot) == []


def test_a_folder_made_at_a_new_shots_path_during_the_run_is_kept(base_shot, tmp_path, monkeypatch, capsys):
    """Without --force too: what a user puts at OUT while the run works is never replaced."""
    out = tmp_path / "new"
    original = pipeline.execute

    def execute(name, *args, **kwargs):
        if name == "shot":
            out.mkdir()
            (out / "notes.txt").write_text("mine")
        return original(name, *args, **kwargs)

    monkeypatch.setattr(pipeline, "execute", execute)
    code, _, err = _run_main(_run_args(base_shot, "--quiet", out=out), capsys)
    assert code == 1
    _one_line(err, f"{out} changed while this run worked", "was created")
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and _leftovers(out) == []


def test_two_new_runs_race_one_writes_the_other_is_refused(base_shot, tmp_path):
    out = tmp_path / "new"
    args = _run_args(base_shot, "--quiet", out=out)
    runs = [_popen(*args) for _ in range(2)]
    results = [(p.wait(timeout=HANG_S), p.stdout.read(), p.stderr.read()) for p in runs]
    codes = sorted(code for code, _, _ in results)
    assert codes == [0, 1], results
    _one_line(next(err for code, _, err in results if code == 1), "already exists", "--force")
    assert (out / layout.SHOT).is_file() and _leftovers(out) == []
    assert all(row["state"] in ("ok", "not run") for row in pipeline.shot_status(out)["stages"])


def test_two_writers_of_one_shot_wait_and_both_changes_stay(shot):
    """Without the lock the second commit replaced the first's change (last
    writer wins). Both start while the test holds the shot, so both wait."""
    with ShotLock(shot):
        writers = [_popen("stage", "depth", shot, "--set", "depth.ceiling_height_m=3.1"),
                   _popen("stage", "emitter", shot, "--set", "emitter.face_budget=3000")]
        for proc in writers:
            _wait_for_line(proc, f"waiting for another depthlight (pid {os.getpid()})")
    for proc in writers:
        assert proc.wait(timeout=HANG_S) == 0, proc.stderr.read()
    options = pipeline.load_params(shot).options
    assert options["depth"]["ceiling_height_m"] == 3.1 and options["emitter"]["face_budget"] == 3000


def test_no_wait_fails_fast_naming_the_holder(shot, capsys):
    with ShotLock(shot):
        start = time.monotonic()
        code, _, err = _run_main(["render", str(shot), "--no-wait"], capsys)
    assert code == 1 and time.monotonic() - start < 30  # fast: no render ran (one takes ~5 s)
    # the holder is this process (the test holds the lock): said so, not "pid <our own pid>"
    _one_line(err, "being written by another depthlight", "(another call in this process)")


def test_the_exchange_commit_leaves_no_moment_without_a_shot(shot, monkeypatch):
    """Between the old commit's two renames there was no shot at OUT; the
    exchange is one system call: the folder at OUT is always a whole shot."""
    seen = []
    original = commit.exchange

    def exchange(a, b):
        seen.append((shot / layout.SHOT).is_file())
        original(a, b)
        seen.append((shot / layout.SHOT).is_file())

    monkeypatch.setattr(commit, "exchange", exchange)
    pipeline.run_stage("catcher", shot, options={"support_gap_m": 0.05}, log=lambda *_: None)
    assert seen == [True, True]
    assert pipeline.load_params(shot).options["catcher"]["support_gap_m"] == 0.05
    assert _leftovers(shot) == []


def test_the_journal_fallback_rolls_an_interrupted_commit_forward(shot):
    """Where RENAME_EXCHANGE is unsupported: a process killed between the
    two renames leaves a journal; the next writer finishes the commit."""
    done = _driver("between-renames", "SIGINT", "stage", "catcher", shot, "--set", "catcher.support_gap_m=0.05")
    assert done.returncode == -signal.SIGKILL
    assert not shot.exists() and commit.journal_path(shot).exists()
    notes = []
    pipeline.run_stage("preview", shot, log=notes.append)  # the next writer, under the lock
    assert any("finished the commit an interrupted run left" in n for n in notes), notes
    assert pipeline.load_params(shot).options["catcher"]["support_gap_m"] == 0.05  # the new shot, whole
    assert _leftovers(shot) == []


def test_the_journal_fallback_puts_the_shot_back_when_the_second_rename_fails(shot, monkeypatch):
    before = _digests(shot)
    monkeypatch.setattr(commit, "exchange", lambda a, b: (_ for _ in ()).throw(OSError(errno.EINVAL, "no")))
    renames, real_rename = [], os.rename

    def failing_rename(src, dst):
        renames.append(dst)
        if len(renames) == 2:
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(src))
        real_rename(src, dst)

    monkeypatch.setattr(commit.os, "rename", failing_rename)
    with pytest.raises(OutputPathError, match="Input/output error"):
        pipeline.run_stage("catcher", shot, options={"support_gap_m": 0.05}, log=lambda *_: None)
    assert _digests(shot) == before and _leftovers(shot) == []


def test_the_journal_fallback_commits_when_nothing_fails(shot, monkeypatch):
    monkeypatch.setattr(commit, "exchange", lambda a, b: (_ for _ in ()).throw(OSError(errno.ENOSYS, "no")))
    pipeline.run_stage("catcher", shot, options={"support_gap_m": 0.05}, log=lambda *_: None)
    assert pipeline.load_params(shot).options["catcher"]["support_gap_m"] == 0.05 and _leftovers(shot) == []


def test_an_old_versions_parked_shot_is_restored(shot):
    """The previous commit parked OUT at .OUT.old-PID; cut there, no shot was at OUT."""
    parked = shot.with_name(f".{shot.name}.old-{os.getpid()}")  # a PID alive now: reused, as in the issue
    shot.rename(parked)
    notes = []
    with pytest.raises(OutputPathError):
        pipeline.run_shot(pipeline.load_params(parked).input_path, out=shot, camera_height_m=1.5, quality="draft",
                          log=notes.append)  # recovers, then refuses: the shot exists again, no --force
    assert (shot / layout.SHOT).is_file() and not parked.exists()
    assert any("restored" in n for n in notes)


@pytest.mark.parametrize("point", ["stage:camera", "stage:light", "stage:shot", "exchange"])
def test_a_signal_at_any_point_of_a_run_gives_one_line_and_a_whole_shot(shot, point):
    before = _digests(shot)
    signame = "SIGTERM" if point == "stage:light" else "SIGINT"
    done = _driver(point, signame, *_run_args(shot, "--force", "--set", "catcher.support_gap_m=0.05", "--quiet"))
    assert done.returncode == 128 + getattr(signal, signame), done
    assert "Traceback" not in done.stdout
    if point == "exchange":
        _one_line(done.stderr, f"interrupted ({signame}) after the commit", "holds the new, complete shot")
        assert pipeline.load_params(shot).options["catcher"]["support_gap_m"] == 0.05
    else:
        _one_line(done.stderr, f"interrupted ({signame}); nothing was written", "is as it was")
        assert _digests(shot) == before
    assert _leftovers(shot) == []


def test_a_signal_during_a_new_run_leaves_no_shot_and_no_work_folder(base_shot, tmp_path):
    out = tmp_path / "new"
    done = _driver("stage:depth", "SIGTERM", *_run_args(base_shot, "--quiet", out=out))
    assert done.returncode == 143
    _one_line(done.stderr, "interrupted (SIGTERM); nothing was written")
    assert not out.exists() and _leftovers(out) == []


def test_a_signal_while_importing_is_one_line(shot):
    before = _digests(shot)
    proc = _popen("render", shot, "--force")
    time.sleep(0.5)  # after Python's own start (~0.05 s); numpy, USD and Mitsuba take ~0.5-1.5 s to import
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 130
    # on an idle machine the imports may be done and the render's transaction begun: then the line says the
    # shot is as it was; either way one line, and the shot untouched
    line = _one_line(err, "interrupted (SIGINT)")
    assert "no shot was being written" in line or "nothing was written" in line, line
    assert _digests(shot) == before


def test_a_signal_while_waiting_for_the_lock_is_one_line(shot):
    with ShotLock(shot):
        proc = _popen("render", shot, "--force")
        _wait_for_line(proc, "waiting for another depthlight")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 143
    _one_line(err, "interrupted (SIGTERM)")


@pytest.mark.parametrize("delay_s", [0.0, 0.4, 1.0])
def test_sigint_inside_mitsuba_never_hangs(shot, delay_s):
    """Mitsuba's own SIGINT handler deadlocked 1 time in 9 (malloc inside a
    realloc); now it never sees the signal. Sent after the render started."""
    before = _digests(shot)
    proc = _popen("render", shot, "--force")
    _wait_for_line(proc, "Mitsuba")  # the render stage chose its variant: Mitsuba is loaded and compiling
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    start = time.monotonic()
    _, err = proc.communicate(timeout=HANG_S)
    assert time.monotonic() - start < 10  # the watcher ends it at once; the tiny render alone takes ~4 s
    assert proc.returncode == 130, err
    line = _one_line(err, "interrupted (SIGINT)")
    assert _leftovers(shot) == []
    assert not lock_path(shot).exists()  # the interrupted holder's lock file goes too (os._exit skips its exit)
    if "after the commit" in line:  # an idle machine can finish the tiny render within the delay
        assert (shot / "render" / "aovs.exr").is_file(), line
    else:
        assert "nothing was written" in line, line
        assert _digests(shot) == before


def test_a_truncated_jpeg_is_one_line_naming_it(tmp_path, capsys):
    photo = tmp_path / "half.jpg"
    full = tmp_path / "full.jpg"
    pixels = (synthetic_photo(width=320, height=240) * 255).astype(np.uint8)
    out = image_io._oiio().ImageOutput.create(str(full))
    out.open(str(full), image_io._oiio().ImageSpec(320, 240, 3, image_io._oiio().UINT8))
    out.write_image(pixels)
    out.close()
    photo.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    code, _, err = _run_main(["run", str(photo), "--camera-height", "1.5", "--quality", "draft", "--out",
                              str(tmp_path / "shot")], capsys)
    assert code == 1
    _one_line(err, str(photo), "damaged or truncated", "Premature end of JPEG")
    assert not (tmp_path / "shot").exists()


@pytest.mark.parametrize("suffix", [".png", ".exr"])
def test_a_truncated_png_or_exr_is_one_line_naming_it(tmp_path, capfd, suffix):
    full = tmp_path / f"full{suffix}"
    if suffix == ".png":
        write_photo(full, synthetic_photo())
    else:
        image_io.write_exr(full, np.ones((32, 64, 3), np.float32), force_float=True)
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size * 2 // 3])
    # capfd: the file descriptors, where libpng printed "libpng error: ..." of its own before
    code, _, err = _run_main(["run", str(cut), "--camera-height", "1.5", "--quality", "draft", "--out",
                              str(tmp_path / "shot")], capfd)
    assert code == 1
    _one_line(err, str(cut), "damaged or truncated")


def test_a_truncated_layer_is_refused_by_render_in_one_line(shot, capsys):
    emitter = shot / layout.EMITTER_LAYER
    emitter.write_bytes(emitter.read_bytes()[: emitter.stat().st_size // 2])
    before = _digests(shot)
    code, _, err = _run_main(["render", str(shot)], capsys)
    assert code == 1
    # the shot stage, which now runs first, names the layer and the stage that writes it
    _one_line(err, f"{shot / layout.EMITTER_LAYER} cannot be read", f"depthlight stage emitter {shot} --force-overwrite")
    assert _digests(shot) == before


def test_a_symlinked_out_is_followed_and_stays_a_link(shot, tmp_path, capsys):
    link = tmp_path / "link"
    link.symlink_to(shot)
    code, out, _ = _run_main(_run_args(shot, "--force", "--set", "catcher.support_gap_m=0.05", out=link), capsys)
    assert code == 0 and f"{link} is a symlink" in out
    assert link.is_symlink() and Path(os.readlink(link)) == shot
    assert pipeline.load_params(shot).options["catcher"]["support_gap_m"] == 0.05


def test_exif_orientation_is_applied_and_the_shot_honours_the_umask(tmp_path, capsys):
    """A portrait phone photo is stored sideways with Orientation 6: the plate
    is used upright (64 wide, 96 high), and --fov is across those 64 pixels."""
    oiio = image_io._oiio()
    stored = (synthetic_photo(width=96, height=64) * 255).astype(np.uint8)
    stored[:4, :48] = 255  # a mark at the stored top left: shown, the top of the right column
    photo = tmp_path / "portrait.jpg"
    spec = oiio.ImageSpec(96, 64, 3, oiio.UINT8)
    spec.attribute("Orientation", 6)
    out = oiio.ImageOutput.create(str(photo))
    out.open(str(photo), spec)
    out.write_image(stored)
    out.close()
    previous = os.umask(0o027)
    try:
        code, printed, _ = _run_main(["run", str(photo), "--camera-height", "1.5", "--quality", "draft",
                                      "--light-method", "none", "--out", str(tmp_path / "shot")], capsys)
    finally:
        os.umask(previous)
    assert code == 0 and "EXIF orientation 6" in printed
    from pxr import Usd

    stage = Usd.Stage.Open(str(tmp_path / "shot" / layout.CAMERA_LAYER))
    camera = stage.GetPrimAtPath(layout.CAMERA_PATH)
    assert tuple(camera.GetAttribute("depthlight:plateResolution").Get()) == (64, 96)
    upright = image_io.read_image(photo)
    # Orientation 6 = stored rotated 90 degrees counter-clockwise: shown, stored row 0 is the right column
    assert upright.shape[:2] == (96, 64)
    np.testing.assert_allclose(upright[:, -1, 0], stored[0, :, 0] / 255.0, atol=0.1)  # JPEG ringing at the mark
    assert (tmp_path / "shot").stat().st_mode & 0o777 == 0o750


def test_a_hand_edit_is_reported_kept_and_replaced_only_when_asked(shot, capsys):
    emitter = shot / layout.EMITTER_LAYER
    edited = emitter.read_text() + "\n# lit by hand\n"
    emitter.write_text(edited)
    code, out, _ = _run_main(["status", str(shot)], capsys)
    assert code == 3 and "emitter   edited: layers/emitter.usda" in out
    code, out, _ = _run_main(_run_args(shot, "--force"), capsys)  # same parameters: kept
    assert code == 0 and "layers/emitter.usda was edited since the emitter stage wrote it: kept" in out
    assert emitter.read_text() == edited
    code, _, err = _run_main(_run_args(shot, "--force", "--set", "emitter.face_budget=3000"), capsys)
    assert code == 1 and emitter.read_text() == edited
    _one_line(err, "was edited since the emitter stage wrote it", "--force-overwrite")
    code, _, _ = _run_main(_run_args(shot, "--force", "--set", "emitter.face_budget=3000", "--force-overwrite"),
                           capsys)
    assert code == 0 and "# lit by hand" not in emitter.read_text()
    code, out, _ = _run_main(["status", str(shot)], capsys)
    assert code == 0 and "edited" not in out


def test_status_lists_missing_and_stale_files(shot, capsys):
    (shot / layout.DEPTH).unlink()
    code, out, _ = _run_main(["status", str(shot)], capsys)
    assert code == 3
    assert "depth     missing: textures/depth.exr" in out
    assert "emitter   stale: textures/depth.exr is missing" in out


# ---------------------------------------------------------------- tracebacks that are now one line


def _enospc_after(count: int, code: int = errno.ENOSPC):
    """A file operation that works ``count`` times, then fails with ``code`` (a disk filling up)."""
    calls = {"n": 0}

    def fail(real):
        def wrapped(src, dst, *args, **kwargs):
            calls["n"] += 1
            if calls["n"] > count:
                raise OSError(code, os.strerror(code), str(dst))
            return real(src, dst, *args, **kwargs)
        return wrapped
    return fail


def test_a_full_disk_while_copying_the_shot_is_one_line(shot, monkeypatch, capsys):
    before = _digests(shot)
    monkeypatch.setattr(shutil, "copy2", _enospc_after(3)(shutil.copy2))  # the work copy's copier
    code, _, err = _run_main(_run_args(shot, "--force", "--set", "catcher.support_gap_m=0.05"), capsys)
    assert code == 1
    _one_line(err, "No space left on device", "free some space", f"{shot} is as it was")
    assert _digests(shot) == before and _leftovers(shot) == []


def test_too_little_free_space_is_said_before_copying(shot, monkeypatch, capsys):
    monkeypatch.setattr(commit, "free_bytes", lambda folder: 1 << 20)
    code, _, err = _run_main(_run_args(shot, "--force", "--set", "catcher.support_gap_m=0.05"), capsys)
    assert code == 1
    _one_line(err, "not enough free space", "MiB needed, 1 MiB free")
    assert _leftovers(shot) == []


@pytest.mark.parametrize("code_errno, said", [(errno.ENOSPC, "No space left on device"),
                                              (errno.EROFS, "read-only"), (errno.EACCES, "permission denied")])
def test_a_failing_writer_is_one_line_naming_the_users_path(shot, monkeypatch, capsys, code_errno, said):
    """The preview PNG's writer fails; the error names OUT/preview/..., not the work folder."""
    before = _digests(shot)
    real = image_io._write_atomic

    def failing(path, spec, pixels):
        if Path(path).name == "contact.png":
            raise OSError(code_errno, os.strerror(code_errno), str(path))
        return real(path, spec, pixels)

    monkeypatch.setattr(image_io, "_write_atomic", failing)
    code, _, err = _run_main(["stage", "preview", str(shot)], capsys)
    assert code == 1
    _one_line(err, str(shot / layout.CONTACT_SHEET), said)
    assert _digests(shot) == before and _leftovers(shot) == []


def test_a_full_disk_on_a_fresh_run_writes_nothing(base_shot, tmp_path, monkeypatch, capsys):
    out = tmp_path / "new"

    def failing(path, spec, pixels):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(image_io, "_write_atomic", failing)
    code, _, err = _run_main(_run_args(base_shot, out=out), capsys)
    assert code == 1
    _one_line(err, "No space left on device", str(out))
    assert not out.exists() and _leftovers(out) == []


@pytest.mark.parametrize("code_errno, said", [(errno.EROFS, "read-only"), (errno.EACCES, "permission denied")])
def test_an_unwritable_output_folder_is_one_line(base_shot, tmp_path, monkeypatch, capsys, code_errno, said):
    """Root ignores permissions, so the file system's refusal is injected at the lock file, the first write."""
    out = tmp_path / "new"
    real_open = os.open

    def refusing(path, flags, *args, **kwargs):
        if str(path).endswith(".lock"):
            raise OSError(code_errno, os.strerror(code_errno), str(path))
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", refusing)
    code, _, err = _run_main(_run_args(base_shot, out=out), capsys)
    assert code == 1
    _one_line(err, said, str(out.parent))
    assert not out.exists()


def test_stale_work_folders_of_dead_processes_are_removed(shot):
    dead = _dead_pid()
    own_start = commit.process_start(os.getpid())
    stale = shot.with_name(f".{shot.name}.tmp-{dead}-123-abc")
    reused = shot.with_name(f".{shot.name}.tmp-{os.getpid()}-{own_start + 1}-abc")  # our PID, another start
    alive = shot.with_name(f".{shot.name}.tmp-{os.getpid()}-{own_start}-abc")
    for folder in (stale, reused, alive):
        folder.mkdir()
        (folder / "big.exr").write_bytes(b"x" * 1000)
    pipeline.run_stage("preview", shot, log=lambda *_: None)
    assert not stale.exists() and not reused.exists()
    assert alive.exists()  # a live process's work is never touched
    shutil.rmtree(alive)


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


@pytest.mark.parametrize("content, said", [
    ('#usda 1.0\ndef Xform "A" { float x = \n', "Expected"),
    ('#usda 1.0\n(\n subLayers = [@missing.usda@]\n)\ndef Xform "A" {}\n', "missing.usda"),
    ('#usda 1.0\ndef Xform "A" ( references = @other.usda@</A> ) {}\n', "Cycle detected"),
])
def test_a_usd_object_that_does_not_compose_is_refused_in_one_line(photo_file, tmp_path, capsys, content, said):
    obj = tmp_path / "asset.usda"
    obj.write_text(content)
    (tmp_path / "other.usda").write_text('#usda 1.0\ndef Xform "A" ( references = @asset.usda@</A> ) {}\n')
    code, _, err = _run_main(["run", str(photo_file), "--camera-height", "1.5", "--object", str(obj), "--out",
                              str(tmp_path / "shot")], capsys)
    assert code == 1
    _one_line(err, f"object {obj} does not compose in USD", said)
    assert not (tmp_path / "shot").exists()


@pytest.mark.parametrize("config, said", [('[run]\ncamera_height_m = "tall"\n', "camera_height_m"),
                                          ('[render]\nspp = "many"\n', "render.spp")])
def test_a_bad_config_value_is_one_line_before_anything_runs(photo_file, tmp_path, capsys, config, said):
    path = tmp_path / "studio.toml"
    path.write_text(config)
    code, _, err = _run_main(["run", str(photo_file), "--camera-height", "1.5", "--config", str(path), "--out",
                              str(tmp_path / "shot")], capsys)
    assert code == 1
    _one_line(err, said)
    assert not (tmp_path / "shot").exists()


# ---------------------------------------------------------------- orphans


def test_a_timed_out_command_takes_its_children_with_it(tmp_path):
    from depthlight_usd.models.command import run_outpainter

    pid_file = tmp_path / "grandchild.pid"
    command = ["sh", "-c", f"sleep 300 & echo $! > {pid_file}; sleep 300; echo {{output}}"]
    seen = np.full((8, 16, 3), 0.2, np.float32)
    with pytest.raises(ModelError, match="did not finish within 1 s"):
        run_outpainter(seen, np.ones((8, 16), np.float32), 90.0, command, timeout_s=1.0)
    grandchild = int(pid_file.read_text())
    assert _gone(grandchild), "the wrapper's child outlived the timeout"


def _gone(pid: int, wait_s: float = 5.0) -> bool:
    """True once ``pid`` is no process, or a zombie (killed, not yet reaped by init)."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            return True
        if state == "Z":
            return True
        time.sleep(0.05)
    return False


def test_an_interrupt_kills_the_running_command_group(shot, tmp_path):
    pid_file, input_file = tmp_path / "grandchild.pid", tmp_path / "input.path"
    command = f"sh -c 'echo {{input}} > {input_file}; sleep 300 & echo $! > {pid_file}; sleep 300; echo {{output}}'"
    proc = _popen(*_run_args(shot, "--force", "--panorama-command", command))
    deadline = time.monotonic() + HANG_S
    while not pid_file.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.1)  # the pid is written
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 143
    _one_line(err, "interrupted (SIGTERM); nothing was written")
    assert _gone(int(pid_file.read_text()))
    # the command's files (in the system's temp folder, outside the work) went with it
    scratch = Path(input_file.read_text().strip()).parent
    assert scratch.name.startswith("depthlight-outpaint-") and not scratch.exists()


# ---------------------------------------------------------------- unclear messages


def test_a_nan_exr_names_the_users_file(tmp_path, capsys):
    pano = np.ones((32, 64, 3), np.float32)
    pano[3, 4, 1] = np.nan
    bad = tmp_path / "bad.exr"
    image_io.write_exr(bad, pano, force_float=True)
    code, _, err = _run_main(["run", str(bad), "--camera-height", "1.6", "--out", str(tmp_path / "shot")], capsys)
    assert code == 1
    _one_line(err, str(bad), "NaN")


def test_a_missing_texture_names_the_shots_file(shot, capsys):
    # the texture the emitter's material emits (the render reads it, not pano_hdr.exr)
    (shot / layout.PANO_EMISSION).unlink()
    code, _, err = _run_main(["render", str(shot)], capsys)
    assert code == 1
    _one_line(err, str(shot / layout.PANO_EMISSION), "is missing")


def test_an_obj_with_a_nan_vertex_names_the_line(photo_file, tmp_path, capsys):
    obj = tmp_path / "broken.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 nan 1\nf 1 2 3\n")
    code, _, err = _run_main(["run", str(photo_file), "--camera-height", "1.5", "--object", str(obj), "--out",
                              str(tmp_path / "shot")], capsys)
    assert code == 1
    _one_line(err, str(obj), "NaN or infinite coordinates at line 3")


@pytest.mark.parametrize("size", [(1, 1), (30000, 200)])
def test_a_degenerate_photo_is_one_line_naming_its_size(tmp_path, capsys, size):
    width, height = size
    photo = write_photo(tmp_path / "odd.png", np.full((height, width, 3), 0.5, np.float32))
    code, _, err = _run_main(["run", str(photo), "--camera-height", "1.5", "--out", str(tmp_path / "shot")], capsys)
    assert code == 1
    _one_line(err, f"{width}x{height} pixels")


@pytest.mark.parametrize("placement, said", [
    (("0,0,2", "1e-9"), "1.56e-10 m across"),
    (("0,0,2", "1e9"), "1.56e+08 m across"),
    (("0,0,2", "70000"), "1.09e+04 m across"),  # a 10 km object
])
def test_an_absurd_object_size_is_one_line_naming_it(shot, capsys, placement, said):
    args = _run_args(shot, "--force")
    args[args.index("--at") + 1], args[args.index("--scale") + 1] = placement
    code, _, err = _run_main(args, capsys)
    assert code == 1
    _one_line(err, "object bunny", said, "it is 0.156 m at --scale 1")


@pytest.mark.parametrize("at, said", [("0,-1,2", "under the floor"), ("0,0,-3", "covers 0 pixels"),
                                      ("0,-1,2", "covers 0 pixels")])
def test_an_object_out_of_view_or_under_the_floor_is_warned_with_the_number(shot, capsys, at, said):
    args = _run_args(shot, "--force")
    args[args.index("--at") + 1] = at
    code, out, _ = _run_main(args, capsys)
    assert code == 0
    warnings = [line for line in out.splitlines() if line.startswith("warning: object bunny") and said in line]
    assert len(warnings) == 1, out


# ---------------------------------------------------------------- cosmetic


def test_force_with_nothing_changed_touches_nothing_and_keeps_the_render_options(shot, capsys):
    shot_layer = shot / layout.SHOT
    inode, mtime = shot_layer.stat().st_ino, shot_layer.stat().st_mtime_ns
    code, _, _ = _run_main(_run_args(shot, "--force"), capsys)
    assert code == 0
    assert (shot_layer.stat().st_ino, shot_layer.stat().st_mtime_ns) == (inode, mtime)
    assert pipeline.load_params(shot).options["render"] == TINY_RENDER


def test_force_refuses_a_folder_that_is_not_a_shot(photo_file, tmp_path, capsys):
    folder = tmp_path / "holiday"
    folder.mkdir()
    (folder / "IMG_0001.jpg").write_bytes(b"a photo")
    code, _, err = _run_main(["run", str(photo_file), "--camera-height", "1.5", "--out", str(folder), "--force"],
                             capsys)
    assert code == 1
    _one_line(err, "not a shot", "choose another --out")
    assert [p.name for p in folder.iterdir()] == ["IMG_0001.jpg"]


def test_render_writes_only_what_it_adds(shot):
    """render works on hard links: no file of the shot is copied (each keeps its inode) but those it writes."""
    inodes = {p: p.stat().st_ino for p in shot.rglob("*") if p.is_file()}
    pipeline.run_stage("render", shot, log=lambda *_: None)
    changed = {str(p.relative_to(shot)) for p, ino in inodes.items() if p.stat().st_ino != ino}
    assert changed <= {".depthlight/outputs.json", layout.SHOT, layout.RENDER_LAYER}, changed
    assert (shot / layout.AOVS).is_file() and _leftovers(shot) == []


def test_comp_writes_only_what_it_adds(rendered_shot, tmp_path, capsys):
    """comp works on hard links: the shot's other files keep their inodes
    (nothing was copied); only comp/ and the manifest are new."""
    shot_dir = tmp_path / "shot"
    shutil.copytree(rendered_shot, shot_dir)
    inodes = {p: p.stat().st_ino for p in shot_dir.rglob("*") if p.is_file()}
    code, _, _ = _run_main(["comp", str(shot_dir)], capsys)
    assert code == 0 and (shot_dir / layout.COMP).is_file()
    changed = {str(p.relative_to(shot_dir)) for p, ino in inodes.items() if p.stat().st_ino != ino}
    # the comp records its options in shot.usda (the shot stage) and its outputs' hashes in the manifest
    assert changed <= {".depthlight/outputs.json", layout.SHOT, layout.RENDER_LAYER}, changed
    assert _leftovers(shot_dir) == []


def test_a_full_disk_during_comp_keeps_the_shot(rendered_shot, tmp_path, monkeypatch, capsys):
    shot_dir = tmp_path / "shot"
    shutil.copytree(rendered_shot, shot_dir)
    before = _digests(shot_dir)
    real = image_io._write_atomic

    def failing(path, spec, pixels):
        if Path(path).name == "comp.png":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, spec, pixels)

    monkeypatch.setattr(image_io, "_write_atomic", failing)
    code, _, err = _run_main(["comp", str(shot_dir)], capsys)
    assert code == 1
    _one_line(err, str(shot_dir / layout.COMP_PNG), "No space left on device")
    assert _digests(shot_dir) == before and _leftovers(shot_dir) == []
