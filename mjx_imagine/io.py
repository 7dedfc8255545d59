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


def write_json(path, obj) -> None:
    """Atomic: a reader never sees a half-written file, and a crash keeps the old one."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, path)
