"""The folder a run is written to (plan --out DIR), replaced as a whole.

    folder = RunFolder("runs/x")   # checks it; raises InputError with one line
    ... write into folder.work ...
    folder.commit()                # the new run is DIR now; folder.abandon() keeps what was there

A new or empty DIR is written in place. A DIR holding an earlier run (RUN_FILES, and the hidden
temporaries of their atomic writers) gets the new run in a sibling, .DIR.tmp-PID, which commit()
swaps in for the old one, whose files are then removed: no file of the old run survives, and
whatever stops the process leaves either the old run or the new one at DIR. The swap is one
renameat2(RENAME_EXCHANGE) where Linux and the file system offer it, else two renames. A DIR
holding anything else is refused: it is not ours to replace.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pathlib
import re
import shutil

from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_dir

RUN_FILES = ("run.json", "run.mp4", "run.gif", "memory.json")
# Temporaries of io.write_json (.run.json.PID.tmp), the video writer (.run.PID.tmp.mp4) and
# io.check_out_dir's probe (.write-check-XXXX), left behind by a process that was killed.
_OURS = re.compile(r"^\.(run|memory)\.[\w.]*tmp[\w.]*$|^\.write-check-")


def _listing(path: pathlib.Path) -> list[str]:
    try:
        return sorted(os.listdir(path))
    except OSError as e:
        raise InputError(f"cannot read output directory {str(path)!r} ({e.strerror})") from None


class RunFolder:
    """Where a run goes: `path` as given, `work` the folder written now, `replaces` the earlier
    run's files (empty when there is none)."""

    def __init__(self, path):
        self.path = pathlib.Path(path)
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
            return
        real = self._real
        if not _exchange(self.work, real):
            old = real.parent / f".{real.name}.old-{os.getpid()}"
            os.rename(real, old)
            os.rename(self.work, real)
            self.work = old
        shutil.rmtree(self.work, ignore_errors=True)  # after the exchange: the old run
        self.work = self.path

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


def _exchange(a: pathlib.Path, b: pathlib.Path) -> bool:
    """Swaps two paths atomically (Linux renameat2 with RENAME_EXCHANGE); False where it cannot."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0
