"""The files a command writes: one check of an output argument, and atomic, verified writes.

Contract, for every writer of the SDK and every command that writes:

- :func:`check_output` is called on an output argument *before* any work is done. It refuses, with
  an :class:`OutputError` that names the argument, says what is wrong and how to fix it: a path
  that is a folder where a file is wanted (or the other way round), a device/FIFO/socket, a path
  whose parent is a file, a folder in which no file can be created (read-only, /proc, no
  permission), and a NUL byte.
- :func:`atomic_output` yields a temporary path; the caller writes the file (or folder) there with
  any library. On success the result is flushed to disk (fsync), checked by the caller's
  ``verify`` and only then renamed over the destination, so a failed or interrupted write never
  leaves a truncated file and never replaces a good one. Every ``OSError`` on the way becomes an
  :class:`OutputError`.
- Temporary files live inside one hidden folder per write, ``.relight-partial-PID.HOST.XXXXXXXX``
  beside the destination, which also catches the temporary files that libraries make beside their
  target (usd-core's zip writer does). A process killed mid-write leaves that folder behind; the
  next write into the same folder removes it (:func:`sweep_stale`).
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import shutil
import socket
import stat
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

__all__ = ["OutputError", "check_output", "atomic_output", "write_bytes", "write_text", "sweep_stale"]

#: Prefix of the temporary folders; nothing else in the SDK uses it, so a sweep removes only ours.
PARTIAL_PREFIX = ".relight-partial-"
#: A temporary folder is stale after this long even when its owner cannot be checked (another host)
#: or its process id was reused: no single write of the SDK (the largest, a bundle of a few GB)
#: takes a day.
STALE_AFTER_S = 24 * 3600.0
_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname() or "host")[:64]
#: renameat2(2) flag: swap two paths atomically (Linux >= 3.15); used to replace a bundle folder.
_RENAME_EXCHANGE = 2


class OutputError(OSError):
    """A path given for output cannot be written, or writing it failed. ``str()`` is one line:
    ``ARG PATH: what is wrong; how to fix it``."""

    def __init__(self, path: str | os.PathLike, problem: str, fix: str, arg: str | None = None,
                 code: int | None = None) -> None:
        super().__init__(code or 0, problem)
        self.path, self.problem, self.fix, self.arg = os.fspath(path), problem, fix, arg

    def __str__(self) -> str:
        where = f"{self.arg} {self.path}" if self.arg else self.path
        return f"{where}: {self.problem}; {self.fix}"


def _why(e: OSError) -> str:
    return e.strerror or str(e)


def _fix_for(e: OSError) -> str:
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full: free some space or choose another folder"
    if e.errno == errno.EROFS:
        return "choose a folder on a writable file system"
    return "choose a folder you can write to"


def check_output(path: str | os.PathLike, arg: str | None = "-o", kind: str = "file", suffix: str = "") -> Path:
    """Check that ``path`` can be written as a ``kind`` ("file" or "dir") and return it as a Path.
    Creates nothing that stays (a probe folder is made and removed in the nearest existing
    folder). Raises :class:`OutputError` naming ``arg``; ``suffix`` (e.g. ".usdz") shapes the
    example file name of the message for a folder given where a file is wanted."""
    text = os.fspath(path)
    if not text:
        raise OutputError("''", "the path is empty", f"give a {'file' if kind == 'file' else 'folder'} name", arg)
    if "\0" in text:
        raise OutputError(repr(text), "the path contains a NUL byte", "remove it", arg)
    p = Path(text)
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):  # missing; a parent that is a file is found below
        st = None
    except OSError as e:
        raise OutputError(p, f"cannot be examined ({_why(e)})", "choose another path", arg, e.errno) from e
    if st is not None:
        if kind == "file" and stat.S_ISDIR(st.st_mode):
            raise OutputError(p, "is a folder, not a file", f"name a file in it, e.g. {p / ('out' + suffix)}", arg)
        if kind == "file" and not stat.S_ISREG(st.st_mode):
            raise OutputError(p, "exists and is not a regular file (a device, FIFO or socket)",
                              "choose a new file name", arg)
        if kind == "dir" and not stat.S_ISDIR(st.st_mode):
            raise OutputError(p, "exists and is a file, not a folder", "choose a folder name", arg)
    folder = p if kind == "dir" and st is not None else p.parent
    while not os.path.lexists(folder) and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise OutputError(p, f"its parent {folder} is a file, not a folder", "choose a path inside a folder", arg)
    try:
        os.rmdir(tempfile.mkdtemp(prefix=_partial_prefix(), dir=folder))
    except OSError as e:
        raise OutputError(p, f"cannot create files in {folder} ({_why(e)})", _fix_for(e), arg, e.errno) from e
    return p


def _partial_prefix() -> str:
    return f"{PARTIAL_PREFIX}{os.getpid()}.{_HOST}."


def _owner_gone(name: str, mtime: float) -> bool:
    pid_text, _, rest = name[len(PARTIAL_PREFIX):].partition(".")
    host = rest.rpartition(".")[0]
    if time.time() - mtime > STALE_AFTER_S:  # also a folder whose process id was reused
        return True
    if host != _HOST or not pid_text.isdigit():
        return False
    pid = int(pid_text)
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:  # alive, owned by another user
        return False
    return False


def sweep_stale(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary folders that killed writers left in ``folder`` (their process on this
    host is gone, or they are older than :data:`STALE_AFTER_S`). Returns what was removed."""
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        if not e.name.startswith(PARTIAL_PREFIX):
            continue
        try:
            gone = e.is_dir(follow_symlinks=False) and _owner_gone(e.name, e.stat(follow_symlinks=False).st_mtime)
        except OSError:
            continue
        if gone:
            shutil.rmtree(e.path, ignore_errors=True)
            removed.append(Path(e.path))
    return removed


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno != errno.EINVAL:  # EINVAL: the file system cannot sync this kind of file (fine)
            raise
    finally:
        os.close(fd)


#: Threads that fsync the files of a folder at once: the file system commits concurrent fsyncs
#: together (ext4/XFS group commit). Measured on the 2-core development VM (ext4), 20 fresh
#: write_bundle calls of a 64x48 room (~15 files and folders): 166 / 133 ms each with one thread,
#: 115 / 91 ms with 16 (the unsynced writer of before took ~61 ms).
_SYNC_THREADS = 16


def _fsync_tree(root: Path) -> None:
    """fsync a file, or every file and folder under a folder (concurrently)."""
    if not root.is_dir():
        _fsync(root)
        return
    paths = []
    for d, _dirs, names in os.walk(root):
        paths += [Path(d) / n for n in names] + [Path(d)]
    with ThreadPoolExecutor(min(_SYNC_THREADS, len(paths))) as pool:
        list(pool.map(_fsync, paths))


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically with renameat2(RENAME_EXCHANGE); False where unsupported."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), ctypes.c_uint(_RENAME_EXCHANGE))
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), os.fspath(b))


@contextmanager
def atomic_output(path: str | os.PathLike, arg: str | None = None, kind: str = "file",
                  verify: Callable[[Path], None] | None = None, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path with the same name as ``path`` (so libraries pick the format by
    extension); with ``kind="dir"`` it is an empty folder. After the block: fsync, ``verify(tmp)``
    (raise to refuse the result), then rename over ``path``. A folder that exists is replaced by an
    atomic exchange where the OS has one. Any failure removes the temporary data and leaves
    ``path`` as it was; OSErrors are raised as :class:`OutputError` naming ``arg``.

    Inside another write's temporary folder (a part of a bundle being written) the path is
    written in place and only verified: the outer write syncs and renames the whole."""
    dest = Path(path)
    parent = dest.parent
    if any(part.startswith(PARTIAL_PREFIX) for part in parent.parts):
        try:
            if kind == "dir":
                dest.mkdir()
            yield dest
            if verify is not None:
                verify(dest)
        except BaseException as e:
            if os.path.isdir(dest) and not os.path.islink(dest):
                shutil.rmtree(dest, ignore_errors=True)
            elif os.path.lexists(dest):
                os.unlink(dest)
            if isinstance(e, OSError) and not isinstance(e, OutputError):  # the outer write reports it
                raise OSError(e.errno or errno.EIO, f"{dest.name}: {_why(e)}") from e
            raise
        return
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        check_output(dest, arg, kind)  # says which component is wrong
        raise OutputError(dest, f"cannot create its folder ({_why(e)})", _fix_for(e), arg, e.errno) from e
    sweep_stale(parent)
    try:
        work = Path(tempfile.mkdtemp(prefix=_partial_prefix(), dir=parent))
    except OSError as e:
        raise OutputError(dest, f"cannot create files in {parent} ({_why(e)})", _fix_for(e), arg, e.errno) from e
    tmp = work / dest.name
    try:
        if kind == "dir":
            tmp.mkdir()
        yield tmp
        if not os.path.lexists(tmp):
            raise OutputError(dest, "the writer produced no file", "report this as a bug", arg)
        _fsync_tree(tmp)
        if verify is not None:
            verify(tmp)
        if kind == "dir" and dest.is_dir():
            if not overwrite:
                raise FileExistsError(errno.EEXIST, "exists", os.fspath(dest))
            if not _exchange(tmp, dest):
                os.rename(dest, work / ".replaced")
                os.rename(tmp, dest)
        elif not overwrite and os.path.lexists(dest):
            raise FileExistsError(errno.EEXIST, "exists", os.fspath(dest))
        else:
            os.replace(tmp, dest)
        _fsync(parent)
    except OutputError:
        raise
    except FileExistsError as e:
        raise OutputError(dest, "exists", "choose another name or allow overwriting it (--force)", arg, e.errno) from e
    except OSError as e:
        if _disk_full(e, parent):
            e.errno = errno.ENOSPC
        why = _why(e).replace(os.fspath(tmp), os.fspath(dest))
        raise OutputError(dest, f"writing failed ({why}); nothing was written", _fix_for(e), arg, e.errno) from e
    finally:
        shutil.rmtree(work, ignore_errors=True)


#: Free space under which a failed write counts as "disk full": the libraries write through
#: buffers of at most 64 KiB (OpenImageIO 8 KiB, OpenEXR one compressed line block, Python 8 KiB),
#: so a write that failed with less than that left most likely failed for want of space; their
#: errors often do not carry ENOSPC (OpenImageIO's only through geterror, usd-core's not at all).
_FULL_BELOW_BYTES = 64 * 1024


def _disk_full(e: OSError, folder: Path) -> bool:
    if e.errno in (errno.ENOSPC, errno.EDQUOT) or "No space left" in str(e):
        return True
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < _FULL_BELOW_BYTES


def write_bytes(path: str | os.PathLike, data: bytes, arg: str | None = None) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_output`); checks every write."""
    def verify(tmp: Path) -> None:
        if tmp.stat().st_size != len(data):
            raise OSError(errno.EIO, f"{tmp.stat().st_size} of {len(data)} bytes reached the disk")

    with atomic_output(path, arg, verify=verify) as tmp:
        with open(tmp, "xb") as f:
            f.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, arg: str | None = None) -> Path:
    """UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"), arg)
