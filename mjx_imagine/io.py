"""Files written so that a reader never sees half of one, and read with one clear line on failure."""

from __future__ import annotations

import json
import os
import pathlib

from mjx_imagine.errors import InputError


def check_out_dir(path) -> pathlib.Path:
    """An output directory that may not exist yet; refuses a path that is a file."""
    out = pathlib.Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"output directory {str(out)!r} is a file")
    return out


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
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{what} file {str(path)!r} is not valid JSON: {e}") from None


def _tmp(path: pathlib.Path, suffix: str = ".tmp") -> pathlib.Path:
    # Beside the target (same file system, so os.replace is atomic), hidden, and per process, so two
    # writers never share a temporary file.
    return path.with_name(f".{path.name}.{os.getpid()}{suffix}")


def write_text(path, text: str) -> None:
    """Atomic: a reader never sees a half-written file, and a crash keeps the old one."""
    path = pathlib.Path(path)
    tmp = _tmp(path)
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json(path, obj, compact: bool = False) -> None:
    """Atomic, as write_text; indented by one space, or on one line without spaces if compact."""
    text = json.dumps(obj, separators=(",", ":")) if compact else json.dumps(obj, indent=1)
    write_text(path, text + "\n")


def save_figure(fig, path, dpi: int = 120) -> None:
    """A matplotlib figure saved atomically as PNG (the temporary name keeps the .png suffix, from
    which matplotlib picks the format)."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=dpi)
    os.replace(tmp, path)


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
