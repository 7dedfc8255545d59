"""A sweep's folder: its definition (sweep.json), the runs it recorded (trials.jsonl, one JSON line
per ended run, appended and fsynced by the parent process alone), the lock that keeps a second sweep
out, and its sessions (sessions.jsonl: machine, workers, start and end of each)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pathlib
import platform
import time

from mjx_imagine.config import MJX_ONLY
from mjx_imagine.errors import InputError
from mjx_imagine.io import append_jsonl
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


def read_runs(path) -> tuple[dict[str, dict], dict]:
    """The recorded runs by key (the first line of a key wins) and what was skipped:
    {"lines", "duplicates", "unreadable"}. A missing file holds no runs."""
    runs, info = {}, {"lines": 0, "duplicates": 0, "unreadable": 0}
    try:
        text = pathlib.Path(path).read_text(errors="replace")
    except FileNotFoundError:
        return runs, info
    for line in text.splitlines():
        if not line.strip():
            continue
        info["lines"] += 1
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            info["unreadable"] += 1
            continue
        if not isinstance(row, dict) or not isinstance(row.get("key"), str):
            info["unreadable"] += 1
            continue
        if row["key"] in runs:
            info["duplicates"] += 1
            continue
        runs[row["key"]] = row
    return runs, info


def check_folder(out: pathlib.Path) -> None:
    """Raises InputError unless OUT holds a trials.jsonl whose every run has what `report` reads."""
    if not (out / "trials.jsonl").is_file():
        raise InputError(f"{str(out)!r} holds no trials.jsonl (not a sweep folder)")
    runs, _ = read_runs(out / "trials.jsonl")
    for key, r in runs.items():
        if not REPORT_FIELDS <= set(r):
            raise InputError(f"run {key!r} in trials.jsonl lacks {', '.join(sorted(REPORT_FIELDS - set(r)))}")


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
    import jax
    import mujoco

    model = ""
    with contextlib.suppress(OSError):
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {
        "platform": platform.platform(), "cpu": model or platform.processor(),
        "cpu_count": os.cpu_count(), "python": platform.python_version(),
        "mujoco": mujoco.__version__, "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "git": _git_head(), "source_sha256": source_digest(),
    }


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
        lines = (out / "sessions.jsonl").read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        try:
            s = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "started_at" in s:
            starts[s["session"]] = s
        elif "ended_at" in s:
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
