"""Output folders (docs/model.md section 8.2): a job's folder appears whole or not at all, one job at a
time writes it, and it is checked before anything is computed.

- `check(out, command)`: the refusals that need no writing: `out` is a file, a symlink or the current
  folder, holds files that `command` does not write (the folder is replaced as a whole, so tdyn never
  deletes what it did not make), lies under a file, cannot be written, or another job writes it;
- `staged(out, command)`: a context manager that takes the lock, makes the working folder
  `.NAME.partial` beside `out`, yields it for the job to write into and, when the job ends without
  an exception, renames it into place (the old folder is moved to `.NAME.old` and removed after);
  on a refusal (ParamError) it removes what it made, so the working folder is as it was;
- the lock is `.NAME.lock` beside `out`, held with flock(2) for the job's life: the kernel releases it
  when the process dies (even by SIGKILL), so a lock left by a killed job is stale and taken over;
  the file holds the pid of the job that holds it, for the refusal's message;
- temporaries of a killed job (`.NAME.partial`, `.NAME.old`) are cleaned up by the next job into the
  same folder; a `.NAME.old` without `NAME` (a kill between the two renames) is renamed back first.
  A resumable job (the fit) keeps its working folder when it is interrupted, and `resume=True`
  continues in it.

Errors are OutputError (a ParamError with argument "out"): one line on the command line, exit status 2.
"""

from __future__ import annotations

import contextlib
import fcntl
import fnmatch
import os
import shutil
import time
from pathlib import Path

from tdyn.params import ParamError

# What each command writes into its folder (fnmatch patterns); `report` redraws a fit's folder.
OUTPUT_FILES = {
    "simulate": ("timeseries.csv", "summary.json", "*.png"),
    "sweep": ("table.csv", "table.parquet", "manifest.json", "summary.json", "*.png"),
    "study": ("*.csv", "*.md", "results.json", "*.png"),
    "fit": ("fit.json", "fitted_vehicle.toml", "traces.npz", "checkpoint*.json", "*.png"),
    "synth": ("dataset.toml", "*.csv", "truth.toml", "noise.toml"),
    "degrade": ("dataset.toml", "*.csv", "truth.toml"),
    "design": ("design.json", "design.csv", "dataset.toml", "*.png"),
}
TEMPORARY = ".*.tmp"  # an interrupted atomic write (tdyn.files)


class OutputError(ParamError):
    """An output folder that cannot be written (argument "out")."""

    def __init__(self, detail: str):
        super().__init__(detail, "out")


def _beside(target: Path, kind: str) -> Path:
    """The hidden sibling of the output folder: .NAME.partial, .NAME.old or .NAME.lock."""
    return target.parent / f".{target.name}.{kind}"


def working(out) -> Path:
    """The working folder `.NAME.partial` of a job writing `out` (where the other processes of a
    distributed job write, once process 0 has made it with `staged`)."""
    return _beside(_absolute(out), "partial")


def _absolute(out) -> Path:
    target = Path(os.path.abspath(out))
    if target.name in ("", ".", ".."):
        raise OutputError(f"{out}: name a folder to write (e.g. out/run), not {str(out)!r}")
    return target


def _foreign(target: Path, command: str, out) -> list[str]:
    """The entries of an existing output folder that `command` does not write."""
    patterns = OUTPUT_FILES[command]
    try:
        entries = list(target.iterdir())
    except OSError as err:
        raise OutputError(f"{out}: cannot read the folder: {err.strerror}") from None
    ours = lambda p: p.is_file() and not p.is_symlink() and any(
        fnmatch.fnmatch(p.name, pat) for pat in (*patterns, TEMPORARY))
    return sorted(p.name for p in entries if not ours(p))


def _existing_ancestor(path: Path) -> Path:
    while not (path.exists() or path.is_symlink()):
        path = path.parent
    return path


def lock_holder(target: Path) -> str | None:
    """The pid (as text) of the job holding target's lock, or None when it is free."""
    try:
        fd = os.open(_beside(target, "lock"), os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return None
    except BlockingIOError:
        return os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
    finally:
        os.close(fd)


def check(out, command: str) -> Path:
    """Refuse an output folder that `command` cannot replace (OutputError), before anything is computed;
    returns its absolute path."""
    target = _absolute(out)
    if Path.cwd().resolve().is_relative_to(target.resolve()):
        raise OutputError(f"{out}: is the current folder or holds it; name a folder to write (e.g. out/run)")
    if target.is_symlink():
        raise OutputError(f"{out}: is a symlink; name the folder itself")
    if target.exists():
        if not target.is_dir():
            raise OutputError(f"{out}: is a file, not a folder")
        foreign = _foreign(target, command, out)
        if foreign:
            more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
            raise OutputError(f"{out}: holds {', '.join(foreign[:3])}{more}, which tdyn {command} does not write; "
                              "choose a new or empty folder (tdyn replaces the output folder as a whole)")
    ancestor = _existing_ancestor(target.parent)
    if not ancestor.is_dir():
        raise OutputError(f"{out}: {ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: cannot write in {ancestor} (permission denied)")
    holder = lock_holder(target)
    if holder is not None:
        raise OutputError(f"{out}: another tdyn job (pid {holder}) is writing this folder; wait for it to finish "
                          "or choose another folder")
    return target


def _make_parents(folder: Path, out) -> list[Path]:
    """mkdir -p folder; returns the folders it made, outermost first."""
    made = []
    for p in reversed([folder, *folder.parents]):
        if not p.exists():
            try:
                p.mkdir()
            except FileExistsError:
                continue
            except OSError as err:
                raise OutputError(f"{out}: cannot make the folder {p}: {err.strerror}") from None
            made.append(p)
    return made


def _try_lock(fd: int, tries: int = 3) -> bool:
    """flock(fd) exclusively, a few tries apart (check's brief shared lock must not refuse a job)."""
    for i in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if i + 1 < tries:
                time.sleep(0.05)
    return False


@contextlib.contextmanager
def locked(target: Path, out):
    """Hold target's lock (.NAME.lock, flock) for the body; OutputError when another job holds it."""
    path = _beside(target, "lock")
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise OutputError(f"{out}: cannot write in {target.parent}: {err.strerror}") from None
        if not _try_lock(fd):
            pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputError(f"{out}: another tdyn job (pid {pid}) is writing this folder; wait for it to "
                              "finish or choose another folder")
        if path.exists() and os.path.samestat(os.fstat(fd), os.stat(path)):
            break
        os.close(fd)  # the holder removed the file between our open and lock: open the new one
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    try:
        yield
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _recover(target: Path) -> None:
    """Undo what a killed job left: .NAME.old back into place when NAME is missing, else removed."""
    old = _beside(target, "old")
    if old.exists() and not target.exists():
        os.replace(old, target)
    elif old.exists() or old.is_symlink():
        _remove(old)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _commit(work: Path, target: Path) -> None:
    """Rename the working folder into place: the old folder aside, the new one in, the old one removed."""
    old = _beside(target, "old")
    if target.exists():
        os.replace(target, old)
    os.replace(work, target)
    _fsync_dir(target.parent)
    _remove(old)


def _unmake(made: list[Path]) -> None:
    for p in reversed(made):
        with contextlib.suppress(OSError):
            p.rmdir()


@contextlib.contextmanager
def staged(out, command: str, resume: bool = False, resumable: bool = False):
    """The working folder of a job writing `out` (see the module docstring). resumable: keep the
    working folder when the job is interrupted (not refused); resume: continue in the one a
    resumable job left."""
    target = check(out, command)
    made = _make_parents(target.parent, out)
    work = _beside(target, "partial")
    keep = False
    try:
        with locked(target, out):
            _recover(target)
            reused = resume and work.is_dir() and not work.is_symlink()
            if not reused and (work.exists() or work.is_symlink()):
                _remove(work)
            try:
                work.mkdir(exist_ok=reused)
            except OSError as err:
                raise OutputError(f"{out}: cannot make the working folder {work}: {err.strerror}") from None
            try:
                yield work
            except BaseException as err:
                keep = reused if isinstance(err, ParamError) else resumable
                if not keep:
                    _remove(work)
                raise
            _commit(work, target)
    except BaseException:
        if not keep:
            _unmake(made)
        raise
