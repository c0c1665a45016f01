"""How a run's files are written: whole or not at all, and by one process at a time.

Every file a run rewrites goes through :func:`atomic_write`: write a temporary sibling, fsync it, rename it over
the old file, fsync the folder. A kill or a power cut at any moment leaves the old version or the new one, never
half of either. A write that fails (disk full, permissions, a file-size limit) removes its temporary file, keeps
the old version and raises :class:`WriteError`: one line naming the file and the reason.

:class:`RunLock` makes one process the owner of a run directory: an ``flock`` on ``RUN/.lock``. The kernel drops
the lock whenever the process ends, SIGKILL included, so a lock is never left stale; the file itself stays (a
lock file removed while others may open it would let two owners lock two different files).

:func:`mark_run_dir` gives a run directory its identity: ``RUN/.softac-run``, a small file naming the run's id,
written by every run that trains there (a new run, a resumed one, one resumed into a new directory). ``--force``
clears only a directory that holds it, and only the files softac writes (see ``softac.train.loop``).
"""

from __future__ import annotations

import contextlib
import errno
import os
import uuid
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no flock; runs there are not guarded against a second process
    fcntl = None

LOCK = ".lock"
TMP = ".tmp"  # suffix of the temporary file a write goes to before its rename
MARKER = ".softac-run"  # a run directory's identity: softac wrote it, with the run's id


class WriteError(RuntimeError):
    """A file of the run could not be written; its previous version is kept. Worded as one line."""


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used, worded as one line. (Defined here, below :mod:`softac.train.checkpoint`,
    which re-exports it, so that what refuses a policy (:mod:`softac.nonfinite`) need not import training.)"""


def os_error(e: BaseException) -> OSError | None:
    """The OSError behind a failed write: ``e`` itself, or the one a writer (torch's zip writer, TensorBoard's
    writer thread) raised as it failed and then wrapped in an error of its own."""
    if isinstance(e, OSError):
        return e
    inner = e.__cause__ or e.__context__
    return inner if isinstance(e, RuntimeError) and isinstance(inner, OSError) else None


def write_failure(path: Path, e: OSError) -> WriteError:
    reason = e.strerror or str(e) or type(e).__name__
    return WriteError(f"cannot write {path}: {reason}{f' (errno {e.errno})' if e.errno else ''}")


def sync_dir(folder: Path) -> None:
    """fsync a folder, so that a rename in it survives a power cut (where the file system can sync folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # a folder that cannot be opened for reading (Windows) cannot be synced either
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise write_failure(folder, e) from None
    finally:
        os.close(fd)


def atomic_write(path: str | Path, data) -> None:
    """Replace ``path`` by ``data``: bytes, a str (UTF-8), or a function that writes into the open binary file.

    Raises :class:`WriteError` if the write fails, with ``path`` as it was before the call."""
    path = Path(path)
    tmp = path.with_name(path.name + TMP)
    try:
        with open(tmp, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        # A partial temporary file would take the room the next try needs (a full disk stays full).
        with contextlib.suppress(OSError):
            tmp.unlink()
        cause = os_error(e)
        if cause is None or isinstance(e, KeyboardInterrupt):
            raise
        raise write_failure(path, cause) from None
    sync_dir(path.parent)


def append(path: str | Path, data: bytes) -> None:
    """Append ``data`` to ``path`` whole or not at all: a failed append cuts the file back to its old length, so a
    log never ends in half a row. Raises :class:`WriteError`."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
    except OSError as e:
        raise write_failure(path, e) from None
    try:
        size = os.lseek(fd, 0, os.SEEK_END)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    except OSError as e:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, size)  # frees what the failed write took
        raise write_failure(path, e) from None
    finally:
        os.close(fd)


def fsync_file(path: str | Path) -> None:
    """fsync a file written by appends (a log), where it exists."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return
    try:
        os.fsync(fd)
    except OSError as e:
        raise write_failure(Path(path), e) from None
    finally:
        os.close(fd)


def name_problem(path: str | Path) -> str | None:
    """Why the file system cannot hold a file named ``path`` (a part of it, or the whole, longer than it allows),
    in words; None where it can."""
    path = Path(path)
    above = next((p for p in path.absolute().parents if p.is_dir()), Path("/"))
    try:
        name_max, path_max = os.pathconf(above, "PC_NAME_MAX"), os.pathconf(above, "PC_PATH_MAX")
    except (OSError, ValueError, AttributeError):
        name_max, path_max = 255, 4096
    for part in path.parts:
        if len(os.fsencode(part)) > name_max:
            return f"the name {part[:24]}... is {len(os.fsencode(part))} bytes long, over the {name_max} the file " \
                   f"system allows"
    if len(os.fsencode(str(path.absolute()))) >= path_max:
        return f"the path is {len(os.fsencode(str(path.absolute())))} bytes long, over the {path_max - 1} the " \
               f"file system allows"
    return None


def run_marker(run_dir: str | Path) -> dict | None:
    """The fields of ``RUN/.softac-run`` (``id``, ``kind``), None where the directory holds no such file (or one
    that does not read as softac's)."""
    try:
        text = (Path(run_dir) / MARKER).read_text()
    except (OSError, UnicodeDecodeError):
        return None
    fields = dict(line.split(": ", 1) for line in text.splitlines() if ": " in line and not line.startswith("#"))
    return fields if fields.get("id") else None


def mark_run_dir(run_dir: str | Path, kind: str = "train", fresh: bool = False) -> str:
    """Give ``run_dir`` its identity, ``RUN/.softac-run`` with a new run id, where it holds none yet (or, with
    ``fresh``, a new run replacing the old one there: always); returns the run's id (the one already there, if
    any and not ``fresh``). Every run that trains in a directory calls this before it writes its other files.
    Raises :class:`WriteError`."""
    marker = run_marker(run_dir)
    if marker is not None and not fresh:
        return marker["id"]
    run_id = uuid.uuid4().hex
    atomic_write(Path(run_dir) / MARKER, f"# softac run directory: written by softac, read by --force before it "
                                         f"clears anything\nid: {run_id}\nkind: {kind}\n")
    return run_id


class RunDirInUse(RuntimeError):
    """Another process holds the run directory's lock."""


def in_use(run_dir: Path, who: str) -> RunDirInUse:
    return RunDirInUse(f"run directory {run_dir} is in use by {who} (it holds {run_dir / LOCK}); wait for that "
                       f"run to end or stop it, or give another --run-dir")


def _holder(fd: int) -> str:
    pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
    return f"process {pid}" if pid.isdigit() else "another process"


def check_not_in_use(run_dir: str | Path) -> None:
    """Raise :class:`RunDirInUse` where another process holds ``run_dir``'s lock; creates nothing."""
    if fcntl is None:
        return
    try:
        fd = os.open(Path(run_dir) / LOCK, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return  # no lock file: nobody has trained here since locks were kept
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        raise in_use(Path(run_dir), _holder(fd)) from None
    finally:
        os.close(fd)  # a shared lock taken just to look is dropped with the descriptor


class RunLock:
    """The lock that makes this process the one owner of ``run_dir`` (made here, with its parents, if missing).

    ``created``: whether this lock made the directory (a refused new run removes it again). Raises
    :class:`RunDirInUse` naming the process that holds it."""

    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        self.created = False
        # The parents this lock's mkdir makes too (nearest first): a refused new run takes away the empty ones.
        self.made_parents = [p for p in self.run_dir.parents if not p.exists()]
        self._fd: int | None = None
        if fcntl is None:
            self.created = not self.run_dir.exists()
            self.run_dir.mkdir(parents=True, exist_ok=True)
            return
        for _ in range(100):
            if not self.run_dir.exists():
                self.run_dir.mkdir(parents=True, exist_ok=True)
                self.created = True
            try:
                fd = os.open(self.run_dir / LOCK, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
            except FileNotFoundError:
                continue  # the directory went between the two calls: make it again
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                who = _holder(fd)
                os.close(fd)
                raise in_use(self.run_dir, who) from None
            # The lock counts only if it is on the file that is there now: a refused run that made the directory
            # removes it, lock file and all, and whoever locked the removed file must start again.
            try:
                same = os.stat(self.run_dir / LOCK).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fd = fd
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                return
            os.close(fd)
        raise RunDirInUse(f"run directory {self.run_dir} keeps being removed while it is locked; is another "
                          f"process making and removing it?")

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter exit os may be gone; the kernel drops the lock then
            self.release()


class TurnLock:
    """An exclusive lock on ``path`` (made if missing, with its parents) that processes take in turn: ``acquire``
    waits for whoever holds it; ``release`` may be called more than once. Where fcntl is missing it does nothing."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fd: int | None = None

    def acquire(self) -> None:
        if fcntl is None or self._fd is not None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the descriptor drops the lock
