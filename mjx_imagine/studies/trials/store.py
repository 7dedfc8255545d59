"""A sweep's folder: its definition (sweep.json), the runs it recorded (trials.jsonl, one JSON line
per ended run, appended and fsynced by the parent process alone), the lock that keeps a second sweep
out, and its sessions (sessions.jsonl: machine, workers, start and end of each)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pathlib
import re
import time

from mjx_imagine import resources
from mjx_imagine.config import MJX_ONLY
from mjx_imagine.errors import InputError
from mjx_imagine.io import append_jsonl, line_numbers, read_jsonl
from mjx_imagine.studies.trials.grid import FORMAT

# A row's fields that depend on the machine or the session, not on the run.
WALL_FIELDS = ("wall_seconds", "planning_wall_seconds", "session", "ended_at", "device", "load_average")

# What `report` needs of every recorded run.
REPORT_FIELDS = {"config", "terrain", "algo", "trial", "finished", "real_seconds", "max_seconds",
                 "wall_seconds", "stuck_events"}


def _describe_difference(stored: dict, wanted: dict) -> str:
    keys = [k for k in sorted(set(stored) | set(wanted)) if stored.get(k) != wanted.get(k)]
    k = keys[0]
    return f"{k} is {json.dumps(stored.get(k))} there, {json.dumps(wanted.get(k))} here"


def check_resume(out: pathlib.Path, definition: dict) -> bool:
    """True when OUT already holds this sweep; raises InputError when it holds another or is not a
    sweep folder (an empty or missing folder starts a new sweep)."""
    spec = out / "sweep.json"
    if not spec.exists():
        if out.is_dir() and any(p.name != ".lock" for p in out.iterdir()):
            raise InputError(f"{str(out)!r} is not empty and holds no sweep.json; "
                             f"give a new or empty --out")
        return False
    try:
        stored = json.loads(spec.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read {spec}: {e}") from None
    if not isinstance(stored, dict) or stored.get("format") != FORMAT:
        raise InputError(f"{spec} is not a {FORMAT} sweep definition")
    # The robot, the task and the course files are stored only where given (grid.Sweep.definition):
    # absent is the tumblebot, forward and none, whichever side lacks them.
    for name, absent in (("robot", "tumblebot"), ("task", "forward"), ("courses", None)):
        if stored.get(name, absent) != definition.get(name, absent):
            raise InputError(f"{out} holds a different sweep ({name} {stored.get(name, absent)!r:.80}, "
                             f"not {definition.get(name, absent)!r:.80}); rerun it with its own flags to "
                             f"resume, or give another --out")
    stored = {k: v for k, v in stored.items() if k in definition}
    wanted = json.loads(json.dumps(definition))
    if wanted.get("backend") in ("cpu", "warp"):  # MJX's contact caps change nothing C MuJoCo or Warp computes
        for d in (stored, wanted):
            for name in MJX_ONLY:
                d.get("physics", {}).get("imagined", {}).pop(name, None)
    if stored != wanted:
        raise InputError(
            f"{out} holds a different sweep ({_describe_difference(stored, wanted)}); rerun it with "
            f"its own flags to resume, or give another --out")
    return True


_LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,119}")


def _label(name) -> bool:
    """A terrain kind, or a course file's label (grid.course_labels): a folder-safe name."""
    return isinstance(name, str) and _LABEL.fullmatch(name) is not None


def _keyed(row) -> bool:
    return isinstance(row, dict) and isinstance(row.get("key"), str)


def _dedupe(lines, info: dict) -> dict[str, dict]:
    runs = {}
    for _, row in lines:
        if row["key"] in runs:
            info["duplicates"] += 1
            continue
        runs[row["key"]] = row
    return runs


def read_runs(path) -> tuple[dict[str, dict], dict]:
    """The recorded runs by key (the first line of a key wins) and what was skipped:
    {"lines", "duplicates", "unreadable", "unreadable_lines"}: lines that are not JSON objects with a
    string "key" (a torn last line among them). A missing file holds no runs."""
    good, bad = read_jsonl(path, valid=_keyed)
    info = {"lines": len(good) + len(bad), "duplicates": 0, "unreadable": len(bad),
            "unreadable_lines": bad}
    return _dedupe(good, info), info


_CONFIG = re.compile(r"[1-9][0-9]{0,8}x[1-9][0-9]{0,8}")


MAX_SECONDS = 1e9  # a recorded time beyond it (31 years) is damage, not a run


def _finite(v, positive: bool = False) -> bool:
    """A number in [0, MAX_SECONDS] (positive: above 0); an int of any length is compared as is."""
    return (not isinstance(v, bool) and isinstance(v, (int, float))
            and (0 < v if positive else 0 <= v) and v <= MAX_SECONDS)


def report_row_ok(row) -> bool:
    """Whether a trials.jsonl line holds what `report` reads, each field of its kind: a "GxP"
    config, a terrain (a kind, or a course file's label) and a search the package knows, a trial number, finished, and real,
    capped and wall seconds and a stuck count in [0, MAX_SECONDS]."""
    from mjx_imagine.config import ALGOS

    return (_keyed(row) and REPORT_FIELDS <= set(row)
            and isinstance(row["config"], str) and _CONFIG.fullmatch(row["config"]) is not None
            and _label(row["terrain"]) and row["algo"] in ALGOS
            and isinstance(row["trial"], int) and not isinstance(row["trial"], bool)
            and isinstance(row["finished"], bool)
            and _finite(row["real_seconds"]) and _finite(row["max_seconds"], positive=True)
            and _finite(row["wall_seconds"]) and _finite(row["stuck_events"]))


def read_report_rows(path) -> tuple[dict[str, dict], dict]:
    """The runs `report` can use, by key (the first good line of a key wins), and what was skipped,
    as read_runs says it: "unreadable_lines" are the damaged lines, not JSON, torn, or lacking a
    field of the kind report_row_ok asks for."""
    good, bad = read_jsonl(path, valid=report_row_ok)
    info = {"lines": len(good) + len(bad), "duplicates": 0, "unreadable": len(bad),
            "unreadable_lines": bad}
    return _dedupe([(n, _clean(row, OPTIONAL_FIELDS)) for n, row in good], info), info


def _number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and abs(v) <= MAX_SECONDS * 1e3


# Fields the report reads where a row has them; one of another kind is dropped as if missing.
OPTIONAL_FIELDS = {"backend": lambda v: isinstance(v, str), "device": lambda v: isinstance(v, str),
                   "session": lambda v: isinstance(v, str), "course_length": _number,
                   "ended_at": _number, "load_average": _number}
MACHINE_FIELDS = {k: (lambda v: isinstance(v, str)) for k in
                  ("platform", "cpu", "python", "mujoco", "jax", "jax_backend")} | {
    "cpu_count": lambda v: isinstance(v, int) and not isinstance(v, bool)}


def _clean(row: dict, fields: dict) -> dict:
    return {k: v for k, v in row.items() if k not in fields or fields[k](v)}


def check_folder(out: pathlib.Path) -> None:
    """Raises InputError unless OUT holds a trials.jsonl with at least one run `report` can use."""
    log = out / "trials.jsonl"
    if not log.is_file():
        raise InputError(f"{str(out)!r} holds no trials.jsonl (not a sweep folder)")
    runs, info = read_report_rows(log)
    if not runs:
        bad = info["unreadable_lines"]
        raise InputError(f"{log} holds no run to report: " + (
            f"every line is damaged (line {line_numbers(bad)})" if bad else "it is empty"))


def spec_damage(out: pathlib.Path) -> str | None:
    """What is wrong with OUT's sweep.json, in a few words (None when it is a sweep definition):
    `report` goes on from the runs alone, and says so."""
    spec = out / "sweep.json"
    try:
        stored = json.loads(spec.read_text())
    except FileNotFoundError:
        return f"{spec} is missing"
    except (OSError, UnicodeDecodeError) as e:
        return f"cannot read {spec} ({getattr(e, 'strerror', None) or e})"
    except (ValueError, RecursionError) as e:
        return f"{spec} is not valid JSON ({str(e)[:80]})"
    if not isinstance(stored, dict) or stored.get("format") != FORMAT:
        return f"{spec} is not a {FORMAT} sweep definition"
    return None


def read_spec(out: pathlib.Path) -> dict:
    """sweep.json's fields that `report` reads, each kept only if of its kind ({} for a missing or
    damaged file): the report then orders the grid by the runs alone."""
    from mjx_imagine.config import ALGOS

    try:
        spec = json.loads((out / "sweep.json").read_text())
    except (OSError, ValueError, RecursionError):
        return {}
    if not isinstance(spec, dict):
        return {}

    def names(v, ok):
        return isinstance(v, list) and all(isinstance(n, str) and ok(n) for n in v) \
            and len(set(v)) == len(v)

    checks = {
        "configs": lambda v: names(v, lambda n: _CONFIG.fullmatch(n) is not None),
        "terrains": lambda v: names(v, _label),
        "algos": lambda v: names(v, lambda n: n in ALGOS),
        "trials": lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 10**9,
        "seed": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "max_seconds": lambda v: _finite(v, positive=True),
        "command": lambda v: isinstance(v, str),
    }
    return {k: spec[k] for k in checks if k in spec and checks[k](spec[k])}


def record_run(log: pathlib.Path, row: dict) -> None:
    """Appends an ended run's row to trials.jsonl, stamped with when it was recorded."""
    row["ended_at"] = round(time.time(), 3)
    row["load_average"] = round(os.getloadavg()[0], 2)  # explains slow wall clocks
    append_jsonl(log, row)


def record_error(out: pathlib.Path, row: dict, session: str) -> None:
    """A run that raised goes to errors.jsonl, not trials.jsonl, so that a rerun retries it."""
    append_jsonl(out / "errors.jsonl", row | {"session": session, "at": time.time()})


@contextlib.contextmanager
def sweep_lock(out: pathlib.Path):
    """One sweep at a time per folder: a second one would record runs twice. Raises InputError when
    another sweep holds the folder."""
    import fcntl

    f = open(out / ".lock", "w")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(f"another sweep is writing {out}; wait for it or stop it first") from None
        yield
    finally:
        f.close()


# ------------------------------------------------------------------------------------------------
# Sessions


def machine() -> dict:
    """What a session ran on, for sessions.jsonl."""
    return resources.machine() | {"jax_backend": resources.platform(), "git": _git_head(),
                                  "source_sha256": source_digest()}


def _package() -> pathlib.Path:
    import mjx_imagine

    return pathlib.Path(mjx_imagine.__file__).resolve().parent


def source_digest() -> str:
    """A digest of the package's sources, every subpackage included: which code ran, uncommitted
    edits included."""
    h = hashlib.sha256()
    root = _package()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def _git_head() -> str | None:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=_package()).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def sessions_summary(out: pathlib.Path, rows: list[dict]) -> dict:
    """Machine, workers and wall time from sessions.jsonl and the recorded rows (a session that was
    killed ends at its last recorded run)."""
    starts, ends = {}, {}
    try:
        lines, _ = read_jsonl(out / "sessions.jsonl", valid=lambda s: isinstance(s, dict)
                              and isinstance(s.get("session"), str))
    except InputError:  # unreadable: the report goes on without the sessions
        lines = []
    for _, s in lines:  # a damaged line, or one with a field of another kind, is left out
        if "started_at" in s:
            if _number(s["started_at"]) and isinstance(s.get("workers"), int):
                machine = s.get("machine") if isinstance(s.get("machine"), dict) else {}
                starts[s["session"]] = s | {"machine": _clean(machine, MACHINE_FIELDS)}
        elif "ended_at" in s and _number(s["ended_at"]):
            ends[s["session"]] = s["ended_at"]
    for r in rows:
        if r.get("session") in starts and r.get("ended_at"):
            ends[r["session"]] = max(ends.get(r["session"], 0), r["ended_at"])
    used = {k: s for k, s in starts.items() if k in ends}
    wall = sum(ends[k] - s["started_at"] for k, s in used.items())
    last = max(used.values(), key=lambda s: s["started_at"]) if used else None
    loads = [r["load_average"] for r in rows if r.get("load_average") is not None]
    return {"sessions": len(used), "wall_seconds": wall, "last": last,
            "load_average": sum(loads) / len(loads) if loads else None,
            "workers": sorted({s["workers"] for s in used.values()}),
            "run_wall_seconds": sum(r["wall_seconds"] for r in rows)}
