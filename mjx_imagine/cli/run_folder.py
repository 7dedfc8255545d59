"""The folder a run is written to (plan --out DIR), replaced as a whole.

    folder = RunFolder("runs/x")   # checks it; raises InputError with one line
    ... write into folder.work ...
    folder.commit()                # the new run is DIR now; folder.abandon() keeps what was there

A new or empty DIR is written in place. A DIR holding an earlier run (RUN_FILES, and the hidden
temporaries of their atomic writers) gets the new run in a sibling, .DIR.tmp-PID, which commit()
swaps in for the old one, whose files are then removed: no file of the old run survives, and
whatever stops the process leaves either the old run or the new one at DIR. The swap is one
renameat2(RENAME_EXCHANGE) where Linux and the file system offer it, else two renames. A DIR
holding anything else is refused: it is not ours to replace. One run at a time per DIR: each holds
a lock on DIR (flock on the folder itself, so no lock file joins the run's files) from the check
to its commit or abandon, and a second run into the same DIR is refused while the first goes on.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pathlib
import re
import shutil

from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_dir, given_path

RUN_FILES = ("run.json", "run.mp4", "run.gif", "memory.json")
# Temporaries of io.write_json (.run.json.PID.tmp), the video writer (.run.PID.tmp.mp4) and
# io.check_out_dir's probe (.write-check-XXXX), left behind by a process that was killed.
_OURS = re.compile(r"^\.(run|memory)\.[\w.]*tmp[\w.]*$|^\.write-check-")


_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")
NAME_LIMIT = 64  # characters of a folder name made from a user's text


def safe_name(text: str, fallback: str = "course") -> str:
    """`text` as one folder name that stays where it is put: runs of other characters than letters,
    digits and ._+- become one "-" (so "/" and ".." cannot climb out), no leading dot or dash (no
    hidden folder, no flag), at most NAME_LIMIT characters; `fallback` when nothing is left."""
    name = _UNSAFE.sub("-", text).lstrip(".-")[:NAME_LIMIT].rstrip(".-")
    return name or fallback


def _listing(path: pathlib.Path) -> list[str]:
    try:
        return sorted(os.listdir(path))
    except OSError as e:
        raise InputError(f"cannot read output directory {str(path)!r} ({e.strerror})") from None


class RunFolder:
    """Where a run goes: `path` as given, `work` the folder written now, `replaces` the earlier
    run's files (empty when there is none)."""

    def __init__(self, path):
        self.path = given_path(path, "output directory")
        existed = self.path.is_dir()
        names = _listing(self.path) if existed else []
        strangers = [n for n in names if n not in RUN_FILES and not _OURS.match(n)]
        if strangers:
            more = len(strangers) - 3
            shown = ", ".join(strangers[:3]) + (f" and {more} more" if more > 0 else "")
            raise InputError(f"output directory {str(self.path)!r} holds {shown}, not a run "
                             f"(a run folder holds only {', '.join(RUN_FILES)}): give a new or an "
                             f"earlier run's folder")
        # the folders check_out_dir makes, leaf first, for abandon() to remove again
        self.created = [d for d in (self.path, *self.path.parents) if not d.exists()]
        check_out_dir(self.path, create=True)
        self._lock = _lock(self.path)
        self.replaces = [n for n in names if n in RUN_FILES]
        self.work = self.path
        if names:  # an earlier run (or its leftovers): the new one is written beside it
            real = pathlib.Path(os.path.realpath(self.path))
            check_out_dir(real.parent, what="folder holding the output directory")
            self._real = real
            self.work = real.parent / f".{real.name}.tmp-{os.getpid()}"
            shutil.rmtree(self.work, ignore_errors=True)  # a dead process of the same id's
            self.work.mkdir()

    def commit(self) -> None:
        """Makes the run in `work` the one at `path`; abandon() does nothing after it."""
        self.created = []
        if self.work == self.path:
            self._unlock()
            return
        real = self._real
        if not _exchange(self.work, real):
            old = real.parent / f".{real.name}.old-{os.getpid()}"
            os.rename(real, old)
            os.rename(self.work, real)
            self.work = old
        shutil.rmtree(self.work, ignore_errors=True)  # after the exchange: the old run
        self.work = self.path
        self._unlock()

    def abandon(self) -> None:
        """Removes what this run wrote; the earlier run, if any, stays."""
        if self.work != self.path:
            shutil.rmtree(self.work, ignore_errors=True)
            self.work = self.path
        elif self.created:
            with contextlib.suppress(OSError):
                for name in os.listdir(self.path):
                    (self.path / name).unlink()
            for d in self.created:
                with contextlib.suppress(OSError):
                    d.rmdir()
        self._unlock()

    def _unlock(self) -> None:
        if self._lock is not None:
            with contextlib.suppress(OSError):
                os.close(self._lock)
            self._lock = None


def _lock(path: pathlib.Path) -> int:
    """A descriptor of `path` holding an exclusive flock on it (the lock goes with the process);
    raises InputError when another run holds it."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as e:
        raise InputError(f"cannot open output directory {str(path)!r} ({e.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise InputError(f"another run is writing {str(path)!r}; wait for it to end or stop it, "
                         f"or give another --out") from None
    return fd


def _exchange(a: pathlib.Path, b: pathlib.Path) -> bool:
    """Swaps two paths atomically (Linux renameat2 with RENAME_EXCHANGE); False where it cannot."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0
