"""Files written so that a reader never sees half of one, read with one clear line on failure, and
output paths checked before any work (so a run is never computed only to be thrown away)."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import pathlib
import tempfile

from mjx_imagine.errors import InputError


def _reason(e: OSError) -> str:
    return e.strerror or type(e).__name__


def _refusal(where: pathlib.Path, e: OSError) -> str:
    """Why `where` refused a new entry, in words that agree with the system's reason: "not writable"
    only where permissions or a read-only mount say so (/proc refuses new entries with "No such
    file or directory", a full disk with "No space left on device")."""
    if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"{str(where)!r} is not writable ({_reason(e)})"
    if e.errno == errno.ENOENT and where.is_dir():
        return f"{str(where)!r} takes no new files or folders ({_reason(e)})"
    return f"{str(where)!r} refused it ({_reason(e)})"


def _probe(directory: pathlib.Path) -> None:
    """Creates and removes a temporary file in `directory`: the one test of writability that holds
    for root, read-only mounts and /proc alike. Raises OSError."""
    fd, name = tempfile.mkstemp(prefix=".write-check-", dir=directory)
    os.close(fd)
    os.unlink(name)


def given_path(path, what: str) -> pathlib.Path:
    """`path` as a Path; raises InputError for an empty one, which pathlib reads as ".", so that an
    empty --out would quietly write into the current directory."""
    if not str(path).strip():
        raise InputError(f"{what} is empty: give a path")
    return pathlib.Path(path)


def check_out_dir(path, create: bool = False, what: str = "output directory") -> pathlib.Path:
    """An output directory, checked before any work: not a file, and writable. Missing directories
    are made to probe it (a temporary file is created and removed inside); with create=False they are
    removed again, so the check leaves the disk as it found it. Raises InputError with one line."""
    out = given_path(path, what)
    try:
        if out.exists() and not out.is_dir():
            raise InputError(f"{what} {str(out)!r} is a file")
    except OSError as e:
        raise InputError(f"cannot use {what} {str(out)!r} ({_reason(e)})") from None
    made, ok, at = [], False, None
    try:
        for d in reversed([out, *out.parents]):
            if not d.is_dir():
                at = d
                d.mkdir()
                made.append(d)
        at = None
        _probe(out)
        ok = True
    except (FileExistsError, NotADirectoryError):  # "a/file/x": a file where a directory must be
        raise InputError(f"cannot create {what} {str(out)!r}: a file is in the way") from None
    except OSError as e:
        where = out if at is None else at.parent
        raise InputError(f"cannot {'write to' if at is None else 'create'} {what} {str(out)!r}: "
                         f"{_refusal(where, e)}") from None
    finally:
        if not (create and ok):
            for d in reversed(made):
                with contextlib.suppress(OSError):
                    d.rmdir()
    return out


def check_out_file(path, suffixes=(".png",), what: str = "output file", allow_no_suffix: bool = False
                   ) -> pathlib.Path:
    """A file to write, checked before any work: its directory exists and is writable, it is not a
    directory, and its suffix is one of `suffixes` (lower case, with the dot; a file without a suffix
    only if allow_no_suffix). Raises InputError with one line."""
    out = given_path(path, what)
    if out.is_dir():
        raise InputError(f"{str(out)!r} is a directory")
    suffix = out.suffix.lower()
    if suffixes is not None and suffix not in suffixes and not (allow_no_suffix and not suffix):
        shown = ", ".join(suffixes)
        raise InputError(f"{what} {str(out)!r}: " + (f"{suffix} is not a supported format"
                                                      if suffix else "no format suffix")
                         + f" (use {shown})")
    parent = out.parent
    if not parent.is_dir():
        raise InputError(f"directory {str(parent)!r} does not exist")
    try:
        _probe(parent)
    except OSError as e:
        raise InputError(f"cannot write {what} {str(out)!r}: {_refusal(parent, e)}") from None
    return out


def parse_json(text: str):
    """json.loads, every way it can fail (bad syntax, too deep, a number too long) a ValueError."""
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def read_json(path, what: str, error=InputError):
    """Parses a JSON file; raises `error` with one line naming the file and the problem."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise error(f"{what} file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"cannot read {what} file {str(path)!r}: {e}") from None
    try:
        return parse_json(text)
    except ValueError as e:
        raise error(f"{what} file {str(path)!r} is not valid JSON: {e}") from None


def read_jsonl(path, valid=None, error=InputError) -> tuple[list[tuple[int, object]], list[int]]:
    """The lines of a JSON-lines file: ([(line number, value)] of the good lines, [line numbers of
    the damaged ones]), numbered from 1; blank lines are neither. A line is damaged when it is not
    UTF-8, not JSON, or (with `valid`) when valid(value) is false. A missing file has no lines; one
    that cannot be read raises `error` naming it."""
    path = pathlib.Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], []
    except OSError as e:
        raise error(f"cannot read {str(path)!r}: {e}") from None
    good, bad = [], []
    for number, raw in enumerate(data.split(b"\n"), 1):
        if not raw.strip():
            continue
        try:
            value = parse_json(raw.decode("utf-8"))
        except ValueError:  # UnicodeDecodeError is one too
            bad.append(number)
            continue
        if valid is not None and not valid(value):
            bad.append(number)
            continue
        good.append((number, value))
    return good, bad


def line_numbers(numbers, most: int = 10) -> str:
    """[3, 7, 9] -> "3, 7, 9"; after `most` numbers, "... and N more"."""
    shown = ", ".join(str(n) for n in numbers[:most])
    return shown + (f" and {len(numbers) - most} more" if len(numbers) > most else "")


def _tmp(path: pathlib.Path, suffix: str = ".tmp") -> pathlib.Path:
    # Beside the target (same file system, so os.replace is atomic), hidden, and per process, so two
    # writers never share a temporary file.
    return path.with_name(f".{path.name}.{os.getpid()}{suffix}")


def write_text(path, text: str) -> None:
    """Atomic: a reader never sees a half-written file, and a crash keeps the old one."""
    path = pathlib.Path(path)
    tmp = _tmp(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:  # a full disk: no half-written temporary left beside the file
        tmp.unlink(missing_ok=True)
        raise


def write_json(path, obj, compact: bool = False) -> None:
    """Atomic, as write_text; indented by one space, or on one line without spaces if compact."""
    text = json.dumps(obj, separators=(",", ":")) if compact else json.dumps(obj, indent=1)
    write_text(path, text + "\n")


def save_figure(fig, path, dpi: int = 120, **savefig) -> None:
    """A matplotlib figure saved atomically, in the format of path's suffix (PNG without one): the
    temporary name keeps that suffix, from which matplotlib picks the format. `savefig` goes to
    fig.savefig (bbox_inches, say)."""
    path = pathlib.Path(path)
    tmp = _tmp(path.with_name(path.stem), f".tmp{path.suffix or '.png'}")
    try:
        fig.savefig(tmp, dpi=dpi, **savefig)
        os.replace(tmp, path)
    except BaseException:  # as write_text: no half-written temporary left beside the file
        tmp.unlink(missing_ok=True)
        raise


def append_jsonl(path, row: dict) -> None:
    """One compact JSON line appended to `path`, on disk (flushed and fsynced) before this returns."""
    with open(path, "a") as f:
        f.write(json.dumps(row, separators=(",", ":")) + "\n")
        f.flush()
        os.fsync(f.fileno())


def repair_jsonl_tail(path) -> int:
    """Cuts a torn last line (no newline: the writer died mid-line) so appends start on a fresh line;
    returns the bytes dropped (0 for a missing or empty file)."""
    path = pathlib.Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return 0
    data = path.read_bytes()
    if data.endswith(b"\n"):
        return 0
    keep = data.rfind(b"\n") + 1
    with open(path, "r+b") as f:
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())
    return len(data) - keep
