"""Atomic output files and folders: the one mechanism every flotilla output goes through.

A **file** (:func:`atomic_path`, :func:`atomic_write`) is written under a unique
temporary name beside its target (``.<name>.<pid>.<random>.tmp``), flushed and
fsynced, given the mode the umask asks for (``0666 & ~umask``), renamed over the
target and the folder fsynced: a reader sees the old file or the new one, never
half of one.

A **folder** (:class:`OutputFolder`: run folders, reproductions, bench reports) is
written as a whole into a unique temporary sibling
(``.<name>.flotilla-tmp-<pid>-<random>``); on success every file and folder in it is
fsynced and given the umask's mode, a ``.flotilla`` marker is added, and it is renamed
into place under a lock (``flock`` on the parent folder). The policy for an existing
target is **replace whole**: an earlier flotilla folder of the same kind (or an empty
folder) is renamed aside and deleted after the new one is in place, so no file of the
old run survives beside the new one; a folder that is not a flotilla folder is never
written into or replaced (one-line error). Between the two renames the target is
briefly absent: it is complete or absent at every moment. Temporary siblings left by
a killed process (its pid no longer alive) are removed by the next writer.

A **live folder** (:func:`live_folder`) holds what a writer needs while it works but
must not publish (``flotilla agents``: the run spec, per-process logs, private keys):
a hidden sibling ``.<name>.flotilla-live-<pid>-<random>`` of mode 0700, found with
:func:`live_folders`; like a temporary folder it is removed by the next writer once
its process is dead.

A **sweep folder** (:class:`SweepFolder`) is long-lived (its ``runs/`` is what a rerun
resumes from): it is created atomically with its marker and locked for the whole
sweep (a second sweep on it is refused in one line); each file in it is an atomic file.

Every problem with an output path (a file where a folder should be, a path under a
file, no permission, a folder that is not flotilla's) raises
:class:`~flotilla.errors.ScenarioError` naming the option (``--out``), one line.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from types import FrameType, TracebackType
from typing import IO, Any

from flotilla import __version__
from flotilla.errors import ScenarioError

#: name of the marker file in every folder flotilla writes
MARKER = ".flotilla"
#: file names by which a folder written before the marker existed is recognised, per kind
LEGACY = {
    "run": ("scenario.toml", "result.json"),
    "reproduction": ("report.md", "summary.json"),
    "bench": ("bench.json", "bench.md"),
    "sweep": ("runs",),
}
_TMP_RE = re.compile(r"^\.(?P<name>.+)\.flotilla-(?:tmp|old|live)-(?P<pid>\d+)-[0-9a-f]+$")
_FILE_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]+\.tmp$")


# -- modes, names --------------------------------------------------------------------------
def umask() -> int:
    """The process umask (read from ``/proc/self/status`` where there is one, else set and reset)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)  # pragma: no cover - systems without /proc
    os.umask(old)  # pragma: no cover
    return old  # pragma: no cover


def file_mode() -> int:
    """Mode of a new file under the umask: ``0o666 & ~umask``."""
    return 0o666 & ~umask()


def dir_mode() -> int:
    """Mode of a new folder under the umask: ``0o777 & ~umask``."""
    return 0o777 & ~umask()


def slug(name: str, default: str = "run") -> str:
    """A file name made from ``name`` that stays inside its folder.

    Letters, digits, ``.``, ``_`` and ``-`` are kept, runs of anything else become
    one ``-``; leading dots and dashes are dropped (no hidden names, no ``..``), and
    the result is at most 100 characters.

    Examples
    --------
    >>> slug("../../x")
    'x'
    >>> slug("/etc/passwd")
    'etc-passwd'
    >>> slug("wang2011 sim 1")
    'wang2011-sim-1'
    >>> slug("..")
    'run'
    """
    s = re.sub(r"[^A-Za-z0-9._-]+", "-", name).lstrip(".-")[:100].rstrip("-")
    return s or default


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fsync_dir(path: str | Path) -> None:
    """fsync a folder (makes renames and new names in it durable)."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path: Path, mode: int) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fchmod(fd, mode)
        os.fsync(fd)
    finally:
        os.close(fd)


def seal_tree(root: str | Path) -> None:
    """fsync every file and folder under ``root`` (root included) and give them the umask's modes."""
    fmode, dmode = file_mode(), dir_mode()
    root = Path(root)
    for dirpath, _dirs, files in os.walk(root, topdown=False):
        for f in files:
            p = Path(dirpath) / f
            if not p.is_symlink():
                _fsync_file(p, fmode)
        os.chmod(dirpath, dmode)
        fsync_dir(dirpath)


# -- checking a place to write -------------------------------------------------------------
def _one_line(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_target(path: str | Path, key: str = "--out", want: str = "folder") -> Path:
    """Check that ``path`` can be written as a ``want`` (``"folder"`` or ``"file"``); its absolute Path.

    Creates no file or folder. Raises ScenarioError (one line naming ``key``) when
    ``path`` is a file and a folder is wanted (or the reverse), lies under a file,
    or its nearest existing parent folder cannot be written.
    """
    shown = str(path)
    p = Path(os.path.abspath(path))
    if shown == "" or p.name == "":
        raise ScenarioError(key, f"not a usable {want} name: {shown!r}")
    if p.exists() or p.is_symlink():
        if want == "folder" and not p.is_dir():
            raise ScenarioError(key, f"{shown!r} is a file, not a folder")
        if want == "file" and p.is_dir():
            raise ScenarioError(key, f"{shown!r} is a folder, not a file")
    parent = p.parent
    while not parent.exists():
        if parent.is_symlink():
            raise ScenarioError(key, f"{shown!r}: {str(parent)!r} is a broken link")
        parent = parent.parent
    if not parent.is_dir():
        raise ScenarioError(key, f"{shown!r} lies under {str(parent)!r}, which is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ScenarioError(key, f"cannot write in {str(parent)!r}: permission denied")
    return p


def _mkdirs(path: Path, key: str) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ScenarioError(key, f"{str(path)!r} is a file, not a folder") from None
    except NotADirectoryError:
        raise ScenarioError(key, f"{str(path)!r} lies under a file") from None
    except OSError as exc:
        raise ScenarioError(key, f"cannot create {str(path)!r}: {_one_line(exc)}") from None


def kind_of(path: str | Path) -> str | None:
    """The kind of flotilla folder ``path`` is (``"run"``, ``"sweep"``, …), ``"empty"``, or None."""
    p = Path(path)
    if not p.is_dir():
        return None
    try:
        names = set(os.listdir(p))
    except OSError:
        return None
    if not names:
        return "empty"
    if MARKER in names:
        try:
            return str(json.loads((p / MARKER).read_text()).get("kind", "run"))
        except (OSError, ValueError, AttributeError):
            return "run"
    for kind, files in LEGACY.items():
        if all(f in names for f in files):
            return kind
    return None


def _marker(kind: str) -> str:
    return json.dumps({"kind": kind, "flotilla": __version__}) + "\n"


def _check_replaceable(p: Path, kind: str, key: str) -> None:
    if not p.exists():
        return
    if not p.is_dir():
        raise ScenarioError(key, f"{str(p)!r} is a file, not a folder")
    found = kind_of(p)
    if found == "empty" or found == kind:
        return
    what = "not a flotilla folder" if found is None else f"a flotilla {found} folder, not a {kind} folder"
    raise ScenarioError(key, f"{str(p)!r} exists and is {what}; it is never written into (choose another)")


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block is done, then act on them as they would have.

    Only in the main thread (the only one Python runs signal handlers in); elsewhere a
    no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []

    def hold(signum: int, frame: FrameType | None) -> None:
        got.append(signum)

    old = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for signum in dict.fromkeys(got):
            h = old[signal.Signals(signum)]
            if callable(h):
                h(signum, None)  # Python's SIGINT handler raises KeyboardInterrupt here
            elif h == signal.SIG_DFL:
                signal.raise_signal(signum)


def remove_tree(p: Path) -> None:
    """Remove a folder whole, if it exists: a Ctrl-C during the removal waits until it is done.

    (An interrupted ``shutil.rmtree`` leaves part of the folder behind.)
    """
    with signals_deferred():
        shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def _locked(folder: Path, blocking: bool = True) -> Iterator[None]:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if blocking else fcntl.LOCK_EX | fcntl.LOCK_NB)
        yield
    finally:
        os.close(fd)  # releases the lock


def clean_stale(parent: Path, name: str | None = None) -> None:
    """Remove temporary siblings (folders and files) left in ``parent`` by dead processes."""
    try:
        entries = os.listdir(parent)
    except OSError:
        return
    for e in entries:
        m = _TMP_RE.match(e) or _FILE_TMP_RE.match(e)
        if m is None or (name is not None and m["name"] != name) or _alive(int(m["pid"])):
            continue
        p = parent / e
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()


def live_folder(target: str | Path, key: str = "--out") -> Path:
    """A new private (0700) hidden sibling of ``target`` for the files of a write in progress.

    Named ``.<name>.flotilla-live-<pid>-<random>`` beside ``target``: never inside the
    folder that is published, and removed by :func:`clean_stale` once this process is
    dead. The caller removes it when done.
    """
    p = Path(os.path.abspath(target))
    _mkdirs(p.parent, key)
    live = p.parent / f".{p.name}.flotilla-live-{os.getpid()}-{secrets.token_hex(4)}"
    made = False
    try:
        with signals_deferred():  # made and returned whole, or removed (see OutputFolder)
            try:
                live.mkdir(mode=0o700)
            except OSError as exc:
                raise ScenarioError(key, f"cannot write in {str(p.parent)!r}: {_one_line(exc)}") from None
            made = True
            os.chmod(live, 0o700)  # whatever the umask
    except BaseException:
        if made:
            remove_tree(live)
        raise
    return live


def live_folders(target: str | Path) -> list[Path]:
    """The live folders (:func:`live_folder`) of writers of ``target``, oldest first."""
    p = Path(os.path.abspath(target))
    try:
        entries = os.listdir(p.parent)
    except OSError:
        return []
    found = [
        p.parent / e
        for e in entries
        if (m := _TMP_RE.match(e)) is not None and m["name"] == p.name and ".flotilla-live-" in e
    ]
    return sorted(found, key=lambda q: q.stat().st_mtime if q.exists() else 0.0)


# -- files ---------------------------------------------------------------------------------
def _tmp_name(target: Path) -> Path:
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def publish(tmp: str | Path, target: str | Path) -> None:
    """fsync ``tmp``, give it the umask's mode and rename it over ``target``; fsync the folder."""
    tmp, target = Path(tmp), Path(target)
    _fsync_file(tmp, file_mode())
    os.replace(tmp, target)
    fsync_dir(target.parent)


@contextlib.contextmanager
def atomic_path(target: str | Path, key: str = "--out", suffix: bool = True) -> Iterator[Path]:
    """A unique temporary path beside ``target`` to write to; published on success, removed on error.

    With ``suffix`` the temporary name ends in the target's suffix too (for writers that
    pick the format from it, like ffmpeg or matplotlib).
    """
    target = check_target(target, key, "file")
    _mkdirs(target.absolute().parent, key)
    tmp = _tmp_name(target)
    if suffix and target.suffix:
        tmp = tmp.with_name(tmp.name + target.suffix)
    try:
        yield tmp
        publish(tmp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def atomic_write(target: str | Path, mode: str = "w", key: str = "--out") -> Iterator[IO[Any]]:
    """Open a file to write atomically (text by default; ``mode="wb"`` for bytes)."""
    with atomic_path(target, key, suffix=False) as tmp:
        kwargs: dict[str, Any] = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()


# -- folders -------------------------------------------------------------------------------
class OutputFolder:
    """Write a whole output folder atomically: ``with OutputFolder(out) as tmp: write into tmp``.

    Parameters
    ----------
    target : str or Path
        The folder to create or replace.
    kind : str
        ``"run"``, ``"reproduction"``, ``"bench"``…: an existing target must be a flotilla
        folder of this kind (or empty) to be replaced.
    key : str
        The option named in error lines.

    Notes
    -----
    The checks run on entry, before any work, so a bad ``--out`` fails at once. On an
    exception (Ctrl-C included) the temporary folder is removed and the target left as
    it was.
    """

    def __init__(self, target: str | Path, kind: str = "run", key: str = "--out") -> None:
        self.target = Path(target)
        self.kind = kind
        self.key = key
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        p = check_target(self.target, self.key, "folder")
        _check_replaceable(p, self.kind, self.key)
        parent = p.absolute().parent
        _mkdirs(parent, self.key)
        clean_stale(parent, p.name)
        tmp = parent / f".{p.name}.flotilla-tmp-{os.getpid()}-{secrets.token_hex(4)}"
        # a Ctrl-C between the mkdir and the caller's ``with`` body would leave the folder
        # behind (__exit__ is not called for a failed __enter__): held until it is recorded,
        # and the folder removed if one comes right after
        try:
            with signals_deferred():
                try:
                    tmp.mkdir()
                except OSError as exc:
                    raise ScenarioError(self.key, f"cannot write in {str(parent)!r}: {_one_line(exc)}") from None
                self.tmp = tmp
                self._abs = p
        except BaseException:
            if self.tmp is not None:
                remove_tree(tmp)
                self.tmp = None
            raise
        return tmp

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        tmp = self.tmp
        assert tmp is not None
        if exc_type is not None:
            remove_tree(tmp)
            return
        try:
            self._commit(tmp)
        except BaseException:
            remove_tree(tmp)
            raise

    def _commit(self, tmp: Path) -> None:
        (tmp / MARKER).write_text(_marker(self.kind))
        seal_tree(tmp)
        target = self._abs
        parent = target.parent
        old: Path | None = None
        # a Ctrl-C between the two renames would leave the old folder aside (and the
        # target absent); between the rename and the removal, the old folder behind:
        # signals wait until the swap is done
        with signals_deferred(), _locked(parent):
            _check_replaceable(target, self.kind, self.key)  # again: someone may have been quicker
            if target.exists():
                old = parent / f".{target.name}.flotilla-old-{os.getpid()}-{secrets.token_hex(4)}"
                os.rename(target, old)
            os.rename(tmp, target)
            fsync_dir(parent)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)


class SweepFolder:
    """A sweep folder: created atomically with its marker, locked while a sweep writes it.

    ``with SweepFolder(out) as d:`` refuses (one line) a folder that is not a flotilla
    sweep folder, or one that another sweep holds.
    """

    def __init__(self, target: str | Path, key: str = "--out") -> None:
        self.target = Path(target)
        self.key = key
        self._fd: int | None = None

    def __enter__(self) -> Path:
        p = check_target(self.target, self.key, "folder")
        _check_replaceable(p, "sweep", self.key)
        parent = p.absolute().parent
        _mkdirs(parent, self.key)
        if not p.exists():
            clean_stale(parent, p.name)
            tmp = parent / f".{p.name}.flotilla-tmp-{os.getpid()}-{secrets.token_hex(4)}"
            try:
                (tmp / "runs").mkdir(parents=True)
            except OSError as exc:
                raise ScenarioError(self.key, f"cannot write in {str(parent)!r}: {_one_line(exc)}") from None
            (tmp / MARKER).write_text(_marker("sweep"))
            seal_tree(tmp)
            try:
                os.rename(tmp, p)  # fails when another sweep created it meanwhile
                fsync_dir(parent)
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
                _check_replaceable(p, "sweep", self.key)
        fd = os.open(p, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise ScenarioError(
                    self.key, f"another flotilla sweep is writing {str(p)!r}; wait for it or choose another folder"
                ) from None
            raise
        self._fd = fd
        if not (p / MARKER).exists():  # an empty folder, or a sweep folder of an older flotilla
            with atomic_write(p / MARKER, key=self.key) as fh:
                fh.write(_marker("sweep"))
        _mkdirs(p / "runs", self.key)
        clean_stale(p / "runs")
        clean_stale(p)
        return p

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)  # also for pool workers that inherited the descriptor
            os.close(self._fd)
            self._fd = None


__all__ = [
    "MARKER",
    "OutputFolder",
    "SweepFolder",
    "atomic_path",
    "atomic_write",
    "check_target",
    "clean_stale",
    "dir_mode",
    "file_mode",
    "kind_of",
    "live_folder",
    "live_folders",
    "publish",
    "remove_tree",
    "seal_tree",
    "signals_deferred",
    "slug",
    "umask",
]
