"""A crash-safe commit of a shot folder: never a moment without a complete
shot at its path, nothing a user added meanwhile lost.

Work happens in a sibling folder ``.NAME.tmp-PID-START-XXXX`` (PID and the
process's start time, so the folder of a dead process is told from that of
a live one whose PID was reused) holding either a full copy of the shot
(``copy``: the estimation stages rewrite files in place) or hard links to
its files (``link``: render and comp, whose writers all replace a file, so
only what they add takes space). The commit, under the shot's lock
(:mod:`depthlight_usd.core.lock`):

1. checks that the shot is as it was when the work began (no file added,
   removed or changed by someone else; else it refuses, the user's files
   kept);
2. swaps the work folder and the shot in one ``renameat2(RENAME_EXCHANGE)``
   (Linux >= 3.15, glibc >= 2.28 or the raw system call), so readers see the
   old shot or the new one and nothing between; checks the old one once
   more (a file created during the swap is swapped back with it);
3. removes the old shot, now at the work folder's name (outside the
   critical section: cut there, the next run removes it).

Where the exchange is not supported (another OS, a file system without it)
the fallback is two renames with a journal ``.NAME.commit`` written first:
the next run (:func:`recover`) rolls an interrupted commit forward (the new
shot complete) or back (the old one). A new shot is moved into place with
``RENAME_NOREPLACE`` (or a rename after a check) and refused if something
appeared at its path meanwhile.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import platform
import re
import shutil
import tempfile
from pathlib import Path

from depthlight_usd.core import interrupts
from depthlight_usd.errors import OutputPathError

_RENAME_NOREPLACE, _RENAME_EXCHANGE = 1, 2
_AT_FDCWD = -100
#: renameat2's system call number where glibc lacks the wrapper
_SYSCALL_RENAMEAT2 = {"x86_64": 316, "aarch64": 276}
#: room kept free beyond a working copy's size (bytes): the stages' new files and the file system's own needs
FREE_MARGIN_BYTES = 64 << 20
_WORK_NAME = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)-(?P<start>\d+)-[^.]+(?:\.old)?$")
_LEGACY_NAME = re.compile(r"^\.(?P<name>.+)\.(?:tmp-[^-]+|old-(?P<pid>\d+))$")


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def _renameat2(src: Path, dst: Path, flags: int) -> None:
    """``renameat2(src, dst, flags)``; OSError (ENOSYS / EINVAL where unsupported)."""
    libc = _libc()
    args = (_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags)
    if hasattr(libc, "renameat2"):
        fn = libc.renameat2
        fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
        result = fn(*args)
    elif platform.system() == "Linux" and platform.machine() in _SYSCALL_RENAMEAT2:
        fn = libc.syscall
        fn.argtypes = [ctypes.c_long, ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
        result = fn(_SYSCALL_RENAMEAT2[platform.machine()], *args)
    else:
        raise OSError(errno.ENOSYS, "renameat2 is not available")
    if result != 0:
        code = ctypes.get_errno()
        raise OSError(code, os.strerror(code), str(src), None, str(dst))


def exchange(a: Path, b: Path) -> None:
    """Swap two paths atomically (RENAME_EXCHANGE)."""
    _renameat2(a, b, _RENAME_EXCHANGE)


def _cwd_within(folder: Path) -> Path | None:
    """The process's current folder relative to ``folder`` when it is
    ``folder`` or inside it, else None (also when it is already gone)."""
    try:
        return Path(os.getcwd()).relative_to(os.path.realpath(folder))  # getcwd() has no symlinks in it
    except (OSError, ValueError):
        return None


def _unsupported(exc: OSError) -> bool:
    return exc.errno in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP)


def process_start(pid: int) -> int | None:
    """The start time of process ``pid`` (clock ticks since boot, field 22
    of ``/proc/PID/stat``); None when there is no such process. 0 where
    there is no ``/proc`` and the process exists."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return None
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return 0
    return int(stat[stat.rindex(")") + 2:].split()[19])


def _alive(pid: int, start: int) -> bool:
    now = process_start(pid)
    return now is not None and (now == start or now == 0 or start == 0)


def current_umask() -> int:
    """This process's umask (``/proc/self/status`` where it says, else set and put back)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def journal_path(out: Path) -> Path:
    return out.with_name(f".{out.name}.commit")


def needs_recovery(out: Path) -> bool:
    """Whether :func:`recover` has a commit to finish or a parked shot to
    restore for ``out`` (so a command on a shot that seems gone runs it first)."""
    if journal_path(out).exists():
        return True
    if out.exists() or not out.parent.is_dir():
        return False
    return any((m := _LEGACY_NAME.match(p.name)) and m["name"] == out.name and m["pid"] for p in out.parent.iterdir())


def recover(out: Path, log) -> None:
    """Under the lock, before a run: finish or roll back a commit a dead
    process left (its journal), and remove the work folders of dead
    processes (and those left by versions before this scheme)."""
    journal = journal_path(out)
    if journal.exists():
        try:
            entry = json.loads(journal.read_text())
            new, old = Path(entry["new"]), Path(entry["old"])
        except (OSError, ValueError, KeyError, TypeError):
            raise OutputPathError(f"{journal} is damaged; check {out} and the hidden .{out.name}.* folders next to it "
                                  f"by hand, then delete {journal.name}") from None
        if not out.exists():
            if new.is_dir():
                os.rename(new, out)
                log(f"note: finished the commit an interrupted run left: {out} is its new shot")
            elif old.is_dir():
                os.rename(old, out)
                log(f"note: rolled back the commit an interrupted run left: {out} is the shot as it was")
        journal.unlink()
    parent = out.parent
    if not parent.is_dir():
        return
    for entry in parent.iterdir():
        match = _WORK_NAME.match(entry.name)
        if match and match["name"] == out.name:
            if not _alive(int(match["pid"]), int(match["start"])):
                shutil.rmtree(entry, ignore_errors=True)
            continue
        legacy = _LEGACY_NAME.match(entry.name)
        if legacy and legacy["name"] == out.name and entry.is_dir():
            if legacy["pid"] and not out.exists():
                os.rename(entry, out)  # an old version's commit cut between its renames: the shot it parked
                log(f"note: restored {out} from {entry.name}, left by an interrupted run")
            else:
                shutil.rmtree(entry, ignore_errors=True)


def snapshot(out: Path) -> dict:
    """``relative path -> (inode, size, mtime_ns, is_dir)`` of everything under ``out`` ({} when absent)."""
    if not out.is_dir():
        return {}
    found = {}
    for root, dirs, files in os.walk(out):
        for name in dirs + files:
            path = Path(root) / name
            st = path.lstat()
            found[str(path.relative_to(out))] = (st.st_ino, st.st_size, st.st_mtime_ns, name in dirs)
    return found


def _first_difference(before: dict, after: dict) -> str | None:
    for rel in sorted(set(before) | set(after)):
        if rel not in before:
            return f"{rel} was added"
        if rel not in after:
            return f"{rel} was removed"
        if before[rel] != after[rel] and not before[rel][3]:
            return f"{rel} was changed"
    return None


def free_bytes(folder: Path) -> int:
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


def tree_bytes(folder: Path) -> int:
    return sum(p.lstat().st_size for p in folder.rglob("*") if p.is_file() and not p.is_symlink())


def clone_tree(src: Path, dst: Path, *, link: bool) -> None:
    """``dst`` (existing, empty) gets ``src``'s folders, its symlinks, and its
    files as hard links (``link``; a copy where the file system refuses
    links) or copies; the first error (a full disk) stops it."""
    for root, dirs, files in os.walk(src):
        rel = Path(root).relative_to(src)
        for name in dirs:
            target = dst / rel / name
            if (Path(root) / name).is_symlink():
                os.symlink(os.readlink(Path(root) / name), target)
            else:
                target.mkdir()
                shutil.copystat(Path(root) / name, target)
        dirs[:] = [d for d in dirs if not (Path(root) / d).is_symlink()]
        for name in files:
            source, target = Path(root) / name, dst / rel / name
            if source.is_symlink():
                os.symlink(os.readlink(source), target)
            elif link:
                try:
                    os.link(source, target)
                except OSError as exc:
                    if exc.errno not in (errno.EPERM, errno.EXDEV, errno.EMLINK, errno.ENOTSUP, errno.EOPNOTSUPP):
                        raise
                    shutil.copy2(source, target)
            else:
                shutil.copy2(source, target)


def detach(path: Path) -> None:
    """Give ``path`` (a hard link shared with the shot) a file of its own, so
    a writer that rewrites it in place cannot touch the shot."""
    if path.is_file() and not path.is_symlink() and path.stat().st_nlink > 1:
        tmp = path.with_name(f".{path.name}.detach{os.getpid()}")
        shutil.copy2(path, tmp)
        os.replace(tmp, path)


class WorkFolder:
    """The work folder of one transaction on ``out`` (module docstring).

    Parameters
    ----------
    out : Path
        The shot folder (absolute, not a symlink); its parent exists.
    mode : str
        ``copy`` (a full copy of an existing shot) or ``link`` (hard links).
    """

    def __init__(self, out: Path, mode: str):
        self.out = out
        start = process_start(os.getpid()) or 0
        self.before = snapshot(out)
        self.existed = out.is_dir()
        if mode == "copy" and self.existed:
            need, free = tree_bytes(out) + FREE_MARGIN_BYTES, free_bytes(out.parent)
            if need > free:
                raise OutputPathError(f"not enough free space in {out.parent} for the working copy of {out}: "
                                      f"{need / 2**20:.0f} MiB needed, {free / 2**20:.0f} MiB free (free some space)")
        self.path = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-{start}-", dir=out.parent))
        self.old: Path | None = None
        interrupts.set_work(self.path, out)  # from here an interrupt removes it
        try:
            if self.existed:
                shutil.copystat(out, self.path)
                clone_tree(out, self.path, link=mode == "link")
            else:
                os.chmod(self.path, 0o777 & ~current_umask())  # mkdtemp makes 0700: a new shot honours the umask
        except BaseException:
            self.abort()
            raise

    def _changed_by_others(self) -> str | None:
        return _first_difference(self.before, snapshot(self.out))

    def commit(self) -> None:
        """Put the work folder at ``out`` (module docstring, steps 1 and 2);
        OutputPathError when ``out`` changed meanwhile (the work folder is
        then left for :meth:`abort`). :meth:`discard_old` does step 3.

        A process whose current folder was the old shot (or in it: a hook
        that did ``os.chdir(shot)``, ``depthlight render .``) is moved to
        the same path in the new one: the old folder is deleted next, and a
        host whose current folder is gone breaks on every relative path."""
        here = _cwd_within(self.out)
        self._commit()
        if here is not None:
            target = self.out / here
            os.chdir(target if target.is_dir() else self.out)

    def _commit(self) -> None:
        out = self.out
        if self.existed != out.is_dir() or (self.existed and self._changed_by_others()):
            what = self._changed_by_others() if out.is_dir() else f"{out} was removed"
            if not self.existed:
                what = f"{out} was created"
            raise OutputPathError(f"{out} changed while this run worked ({what}); nothing was replaced and your "
                                  f"files are kept: run again")
        if not self.existed:
            self._move_new()
            return
        try:
            exchange(self.path, out)
        except OSError as exc:
            if not _unsupported(exc):
                raise
            self._commit_with_journal()
            return
        late = _first_difference(self.before, snapshot(self.path))
        if late:
            exchange(self.path, out)  # a file arrived during the swap: the user's version goes back
            raise OutputPathError(f"{out} changed while this run committed ({late}); nothing was replaced and "
                                  f"your files are kept: run again")
        self.old = self.path

    def _move_new(self) -> None:
        try:
            _renameat2(self.path, self.out, _RENAME_NOREPLACE)
        except OSError as exc:
            if exc.errno == errno.EEXIST:
                raise OutputPathError(f"{self.out} was created while this run worked; nothing was replaced: "
                                      f"run again (with --force to update it)") from None
            if not _unsupported(exc):
                raise
            if self.out.exists():
                raise OutputPathError(f"{self.out} was created while this run worked; nothing was replaced: "
                                      f"run again (with --force to update it)") from None
            os.rename(self.path, self.out)

    def _commit_with_journal(self) -> None:
        """The fallback: journal, then shot -> old, work -> shot (module docstring)."""
        old = self.path.with_name(self.path.name + ".old")
        journal = journal_path(self.out)
        tmp = journal.with_name(journal.name + f".{os.getpid()}")
        with open(tmp, "w") as fh:
            json.dump({"new": str(self.path), "old": str(old)}, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, journal)
        os.rename(self.out, old)
        try:
            os.rename(self.path, self.out)
        except BaseException:
            os.rename(old, self.out)  # alive to see it fail: put the old shot back now
            journal.unlink()
            raise
        journal.unlink()
        self.old = old

    def discard_old(self) -> None:
        """Remove the shot the commit replaced (nothing for a new shot)."""
        if self.old is not None:
            shutil.rmtree(self.old, ignore_errors=True)

    def abort(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
        interrupts.set_work(None, self.out)


def check_output_file(path: Path, *, force: bool, suffix: str | None = None) -> None:
    """A file a command is about to write (a package, a job spec): refused in
    one line (:class:`OutputPathError`) when its folder does not exist or is
    not writable, it is a folder, it lacks ``suffix``, or it exists and
    ``force`` is not given."""
    if suffix is not None and path.suffix.lower() != suffix:
        raise OutputPathError(f"{path} must end in {suffix}")
    if not path.parent.is_dir():
        raise OutputPathError(f"folder {path.parent} does not exist; create it or give another path")
    if path.is_dir():
        raise OutputPathError(f"{path} is a folder; give a file name{f' ending in {suffix}' if suffix else ''}")
    if path.exists() and not force:
        raise OutputPathError(f"{path} exists; add --force to replace it")
    if not os.access(path.parent, os.W_OK):
        raise OutputPathError(f"folder {path.parent} is not writable; give another path")
